"""Error metrics: aa-SW2 (paper eq. 11), the sampling floor, RMSE of the mean, ensemble spread."""
from __future__ import annotations

import numpy as np

__all__ = ["aa_sw2", "w2_per_coordinate", "sampling_floor", "rmse", "spread"]


def _as_2d(a, what):
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] < 1:
        raise ValueError(f"{what} must be an (N, n) array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} contains NaN or inf")
    return arr


def w2_per_coordinate(x, ref, ref_weights=None, x_weights=None) -> np.ndarray:
    """Exact 1-D W2 between the marginals of two (weighted) empirical measures, per coordinate.

    Uses POT's ``wasserstein_1d`` (quantile-function formula, exact for empirical measures of any
    sizes), which returns W2^2; the square root is taken here.
    """
    import ot

    x, ref = _as_2d(x, "x"), _as_2d(ref, "ref")
    if x.shape[1] != ref.shape[1]:
        raise ValueError(f"x has {x.shape[1]} coordinates, ref has {ref.shape[1]}")
    weights = []
    for w, a, what in ((x_weights, x, "x_weights"), (ref_weights, ref, "ref_weights")):
        if w is None:
            weights.append(None)
            continue
        w = np.asarray(w, dtype=np.float64).reshape(-1)
        if w.shape != (len(a),) or np.any(w < 0) or not np.isfinite(w).all() or w.sum() <= 0:
            raise ValueError(f"{what} must be {len(a)} non-negative finite weights with a positive sum")
        weights.append(w / w.sum())
    w2sq = ot.wasserstein_1d(x, ref, weights[0], weights[1], p=2)
    return np.sqrt(np.maximum(np.asarray(w2sq, dtype=np.float64), 0.0))


def aa_sw2(x, ref, ref_weights=None) -> float:
    """Axis-aligned sliced W2: the mean over coordinates of the exact 1-D W2 (paper eq. 11)."""
    return float(np.mean(w2_per_coordinate(x, ref, ref_weights)))


def sampling_floor(draw, ref, ref_weights=None, n: int = 1000, rng=None, repeats: int = 1) -> float:
    """aa-SW2 between ``n`` independent draws from the reference and the reference itself.

    ``draw(n, rng)`` returns n samples from the reference posterior; averaged over ``repeats``.
    """
    rng = np.random.default_rng(rng)
    return float(np.mean([aa_sw2(draw(n, rng), ref, ref_weights) for _ in range(repeats)]))


def rmse(x, truth) -> float:
    """Root-mean-square error of the ensemble mean against the true state."""
    x = _as_2d(x, "x")
    return float(np.sqrt(np.mean((x.mean(axis=0) - np.asarray(truth, dtype=float)) ** 2)))


def spread(x) -> float:
    """Root of the mean ensemble variance over coordinates."""
    x = _as_2d(x, "x")
    return float(np.sqrt(np.mean(x.var(axis=0, ddof=1))))
