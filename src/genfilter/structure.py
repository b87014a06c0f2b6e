"""What a model may declare about itself that filters can use: ``y = h(x) + N(0, R)`` and positions.

A purely simulation-based model declares nothing, and every filter still works from simulated
observations alone. A model that declares additive Gaussian observations lets the ensemble Kalman
filters use ``h`` and ``R`` themselves (a gain that exists for N <= m), and one that declares where
its state coordinates and observations sit lets them localise. Models build a :class:`Structure`;
filters read it. Neither imports the other.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["Structure", "periodic_distance", "signed_offset", "neighbourhood_table", "as_covariance"]


def as_covariance(obs_std=None, obs_cov=None, dim_y: int | None = None, owner: str = "model") -> np.ndarray:
    """The (m, m) observation-noise covariance from a scalar or per-component ``obs_std`` or an ``obs_cov``.

    Raises
    ------
    ValueError
        Both or neither given, a wrong shape, a negative std, or a matrix that is not symmetric
        positive definite.
    """
    if (obs_std is None) == (obs_cov is None):
        raise ValueError(f"{owner}: give exactly one of obs_std (scalar or per component) and obs_cov (m x m)")
    if obs_std is not None:
        std = np.asarray(obs_std, dtype=np.float64).reshape(-1)
        if dim_y is not None and std.size == 1:
            std = np.full(dim_y, std[0])
        if dim_y is not None and std.shape != (dim_y,):
            raise ValueError(f"{owner}: obs_std must be a scalar or have {dim_y} entries, got {std.size}")
        if not np.all(np.isfinite(std)) or np.any(std <= 0):
            raise ValueError(f"{owner}: obs_std must be finite and > 0, got {obs_std!r}")
        return np.diag(std**2)
    cov = np.atleast_2d(np.asarray(obs_cov, dtype=np.float64))
    if cov.ndim != 2 or cov.shape[0] != cov.shape[1] or (dim_y is not None and cov.shape[0] != dim_y):
        raise ValueError(f"{owner}: obs_cov must be a square ({dim_y} x {dim_y}) matrix, got shape {cov.shape}")
    if not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T, rtol=1e-10, atol=1e-12):
        raise ValueError(f"{owner}: obs_cov must be finite and symmetric")
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ValueError(f"{owner}: obs_cov must be positive definite") from None
    return cov


def periodic_distance(a: np.ndarray, b: np.ndarray, period: float | None) -> np.ndarray:
    """|a_i - b_j| for every pair, (len(a), len(b)); on a circle of length ``period`` when given."""
    d = np.abs(np.asarray(a, dtype=np.float64)[:, None] - np.asarray(b, dtype=np.float64)[None, :])
    if period is not None:
        d = np.minimum(d, period - np.mod(d, period))
    return d


def signed_offset(centres: np.ndarray, positions: np.ndarray, period: float | None) -> np.ndarray:
    """``positions_j - centres_i`` for every pair, (len(centres), len(positions)); on a circle of length
    ``period`` the offset in [-period/2, period/2)."""
    off = np.asarray(positions, dtype=np.float64)[None, :] - np.asarray(centres, dtype=np.float64)[:, None]
    if period is not None:
        off = np.mod(off + period / 2.0, period) - period / 2.0
    return off


def neighbourhood_table(centres: np.ndarray, positions: np.ndarray, radius: float,
                        period: float | None) -> np.ndarray:
    """For each centre, the indices of the positions within ``radius``, ordered by signed offset, as rows
    of one (len(centres), k) table padded with -1 (k: the largest neighbourhood). On a regular ring every
    row then lists its neighbours in the same relative order, so a network shared over the rows reads
    each input column as the same relative place."""
    off = signed_offset(centres, positions, period)
    near = np.abs(off) <= radius
    width = max(1, int(near.sum(axis=1).max()))
    table = np.full((len(off), width), -1, dtype=np.int64)
    for i, row in enumerate(off):
        idx = np.flatnonzero(near[i])
        idx = idx[np.argsort(row[idx], kind="stable")]
        table[i, :len(idx)] = idx
    return table


@dataclass(frozen=True)
class Structure:
    """A model's declarations. Every field may be None (not declared).

    Parameters
    ----------
    h : callable, optional
        The noise-free observation map, (N, n) -> (N, m), for ``y = h(x) + N(0, obs_cov)``.
    obs_cov : ndarray, optional
        The (m, m) covariance ``R`` of the additive Gaussian observation noise.
    state_positions, obs_positions : ndarray, optional
        Where each state coordinate (n,) and each observation (m,) sits, in one unit of length.
    period : float, optional
        The length of a periodic domain (Lorenz-96: n), for distances that wrap around.
    """

    h: Callable[[np.ndarray], np.ndarray] | None = None
    obs_cov: np.ndarray | None = None
    state_positions: np.ndarray | None = None
    obs_positions: np.ndarray | None = None
    period: float | None = None

    @property
    def gaussian(self) -> bool:
        """True where ``y = h(x) + N(0, R)`` is declared: the Kalman filters can use ``h`` and ``R``."""
        return self.h is not None and self.obs_cov is not None

    @property
    def located(self) -> bool:
        """True where both state and observation positions are declared: localisation is possible."""
        return self.state_positions is not None and self.obs_positions is not None

    def distances(self) -> np.ndarray:
        """(n, m) distances from every state coordinate to every observation."""
        if not self.located:
            raise ValueError("this model declares no state_positions and obs_positions: nothing to localise by")
        return periodic_distance(self.state_positions, self.obs_positions, self.period)

    def neighbourhoods(self, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """(x_table, y_table): for each state coordinate the state coordinates and the observations within
        ``radius`` (:func:`neighbourhood_table`, padded with -1); the local learned fields read these."""
        if not self.located:
            raise ValueError("this model declares no state_positions and obs_positions: nothing to localise by")
        if not radius >= 0:
            raise ValueError(f"radius must be >= 0, got {radius!r}")
        return (neighbourhood_table(self.state_positions, self.state_positions, radius, self.period),
                neighbourhood_table(self.state_positions, self.obs_positions, radius, self.period))

    @classmethod
    def checked(cls, dim_x: int, dim_y: int, *, h=None, obs_cov=None, state_positions=None, obs_positions=None,
                period=None, owner: str = "model") -> "Structure":
        """A structure with every given declaration validated against the model's sizes."""
        sp = _positions(state_positions, dim_x, "state_positions", owner)
        op = _positions(obs_positions, dim_y, "obs_positions", owner)
        if (sp is None) != (op is None):
            raise ValueError(f"{owner}: declare both state_positions and obs_positions, or neither")
        if period is not None:
            period = float(period)
            if not np.isfinite(period) or period <= 0:
                raise ValueError(f"{owner}: period must be a finite number > 0, got {period!r}")
        if h is not None and not callable(h):
            raise ValueError(f"{owner}: h must be a callable (N, n) -> (N, m), got {type(h).__name__}")
        return cls(h=h, obs_cov=obs_cov, state_positions=sp, obs_positions=op, period=period)


def _positions(pos, size: int, what: str, owner: str) -> np.ndarray | None:
    if pos is None:
        return None
    arr = np.asarray(pos, dtype=np.float64).reshape(-1)
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{owner}: {what} must be {size} finite numbers, got shape {np.shape(pos)}")
    return arr
