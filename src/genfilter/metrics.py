"""Error metrics: aa-SW2 (paper ``eq:aasw2``), RMSE of the mean, ensemble spread; and trajectory
regularity (mode switches and path crossings between consecutive analyses, paper ``sec:numerics``).

The sampling floor is aa-SW2 between N reference draws and the reference (computed per step by
:func:`genfilter.run` with :meth:`genfilter.reference.Reference.draw`)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validate import as_rows, check_array

__all__ = ["aa_sw2", "w2_per_coordinate", "rmse", "spread", "mode_switching", "path_crossings", "analysis_crossings",
           "truth_switching", "mode_weight_error", "mode_weight_noise", "TimeAverage", "time_average"]


def _as_2d(a, what):
    return check_array(as_rows(a, what), None, what)


def w2_per_coordinate(x, ref, ref_weights=None, x_weights=None) -> np.ndarray:
    """Exact 1-D W2 between the marginals of two (weighted) empirical measures, per coordinate.

    Uses POT's ``wasserstein_1d`` (the quantile-function formula, exact for empirical measures of
    any sizes).

    Parameters
    ----------
    x, ref : array_like
        The two ensembles, shapes (N, n) and (M, n).
    ref_weights, x_weights : array_like, optional
        Non-negative weights of the rows (normalised here); None weighs them equally.

    Returns
    -------
    numpy.ndarray
        Shape (n,): W2 of each coordinate.

    Raises
    ------
    ValueError
        Different numbers of coordinates, or weights of the wrong size, negative or summing to 0.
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


def aa_sw2(x, ref, ref_weights=None, x_weights=None) -> float:
    """Axis-aligned sliced W2 (paper ``eq:aasw2``): the mean over coordinates of the exact 1-D W2.

    Parameters
    ----------
    x, ref : array_like
        The ensemble and the reference (a sample or a quantile grid), shapes (N, n) and (M, n).
    ref_weights, x_weights : array_like, optional
        Weights of the rows, e.g. of a particle filter that has not resampled.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        As :func:`w2_per_coordinate`.
    """
    return float(np.mean(w2_per_coordinate(x, ref, ref_weights, x_weights)))


def rmse(x, truth, weights=None) -> float:
    """Root-mean-square error of the (weighted) ensemble mean against the true state.

    Parameters
    ----------
    x : array_like
        The ensemble, shape (N, n).
    truth : array_like
        The true state, shape (n,).
    weights : array_like, optional
        Normalised weights of the rows.

    Returns
    -------
    float
    """
    x = _as_2d(x, "x")
    mean = x.mean(axis=0) if weights is None else np.asarray(weights, dtype=float) @ x
    return float(np.sqrt(np.mean((mean - np.asarray(truth, dtype=float)) ** 2)))


def spread(x, weights=None) -> float:
    """Root of the mean ensemble variance over coordinates (weighted: the unbiased weighted variance).

    Parameters
    ----------
    x : array_like
        The ensemble, shape (N, n).
    weights : array_like, optional
        Normalised weights of the rows.

    Returns
    -------
    float
    """
    x = _as_2d(x, "x")
    if weights is None:
        return float(np.sqrt(np.mean(x.var(axis=0, ddof=1))))
    w = np.asarray(weights, dtype=float)
    dev = x - w @ x
    return float(np.sqrt(np.mean(w @ dev**2) / max(1.0 - float(w @ w), 1e-12)))


# -- trajectory regularity ------------------------------------------------------------------------------
# The paper says qualitatively (Lorenz-63, Fig. 1b) that OTF/KRF particles keep their mode from one
# analysis to the next while FMF/SIF/SBF particles switch and criss-cross; these measure it. Every
# filter keeps particle identity (particle i of step t+1 descends from particle i of step t), so a
# particle's path is particles[:, i]. Index 0 is the initial ensemble, which no analysis produced:
# transitions run between consecutive analyses t -> t+1, t = 1..T-1, giving T-1 values. A
# coordinate's "mode" is its side of zero: x < 0 or x >= 0.
def _coords(coords, n: int, what: str) -> list[int]:
    if coords is None:
        raise ValueError(f"{what}: coords is None (the model's mode coordinates are unknown); give the "
                         "coordinate indices whose sign tells the mode")
    if isinstance(coords, (int, np.integer)) and not isinstance(coords, bool):
        coords = (coords,)
    try:
        out = list(coords)
    except TypeError:
        raise ValueError(f"{what}: coords must be a sequence of coordinate indices, got {coords!r}") from None
    if not out:
        raise ValueError(f"{what}: coords is empty; give at least one coordinate index")
    for k in out:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise ValueError(f"{what}: coords must be integers, got {k!r}")
        if not 0 <= k < n:
            raise ValueError(f"{what}: coordinate {k} is out of range for a state of dimension {n} "
                             f"(valid: 0..{n - 1})")
    if len(set(int(k) for k in out)) != len(out):
        raise ValueError(f"{what}: coords has repeated indices {out}")
    return [int(k) for k in out]


def _analyses(a, ndim: int, shape: str, what: str) -> np.ndarray:
    """The analyses (index 1..T) of a trajectory array, after checking its shape and values."""
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a numeric array of shape {shape}") from None
    if arr.ndim != ndim:
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}")
    if arr.shape[0] < 3:
        raise ValueError(f"{what} has {arr.shape[0]} time(s) (initial + {max(arr.shape[0] - 1, 0)} analyses); "
                         "need the initial time and at least two analyses to compare consecutive analyses")
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1))
        raise ValueError(f"{what} contains NaN or inf at time index(es) {bad[:5].tolist()}")
    return arr[1:]


def mode_switching(particles, coords) -> np.ndarray:
    """Fraction of (particle, coordinate) pairs that change sign between consecutive analyses.

    Parameters
    ----------
    particles : array_like
        Shape (T+1, N, n), index 0 the initial ensemble.
    coords : int or sequence of int
        The coordinates whose sign tells a particle's mode (a model's ``mode_coordinates``).

    Returns
    -------
    numpy.ndarray
        Shape (T-1,): entry t-1 compares analysis t with analysis t+1, particle i with particle i.

    Raises
    ------
    ValueError
        A wrong shape, fewer than two analyses, non-finite values or bad ``coords``.
    """
    x = _analyses(particles, 3, "(T+1, N, n)", "particles")
    ks = _coords(coords, x.shape[2], "mode_switching")
    side = x[:, :, ks] < 0
    return np.mean(side[1:] != side[:-1], axis=(1, 2))


def path_crossings(particles, coords) -> np.ndarray:
    """Fraction of neighbouring particle paths that cross between consecutive analyses.

    For each coordinate and each pair of analyses t, t+1, the particles are sorted by their value at
    t (stable sort); a neighbouring pair (i, j), x_t[i] <= x_t[j], has crossed if x_{t+1}[i] >
    x_{t+1}[j]. The fraction of the N-1 pairs that crossed, averaged over ``coords``.

    Parameters
    ----------
    particles : array_like
        Shape (T+1, N, n), index 0 the initial ensemble; N >= 2.
    coords : int or sequence of int
        The coordinates to sort by.

    Returns
    -------
    numpy.ndarray
        Shape (T-1,), indexed as :func:`mode_switching`.

    Raises
    ------
    ValueError
        As :func:`mode_switching`, or fewer than two particles.
    """
    x = _analyses(particles, 3, "(T+1, N, n)", "particles")
    ks = _coords(coords, x.shape[2], "path_crossings")
    if x.shape[1] < 2:
        raise ValueError(f"path_crossings needs at least 2 particles, got {x.shape[1]}")
    out = np.zeros(len(x) - 1)
    for k in ks:
        now, nxt = x[:-1, :, k], x[1:, :, k]
        order = np.argsort(now, axis=1, kind="stable")
        later = np.take_along_axis(nxt, order, axis=1)
        out += np.mean(later[:, :-1] > later[:, 1:], axis=1)
    return out / len(ks)


def analysis_crossings(forecast, analysis, coords) -> float:
    """Fraction of neighbouring forecast particles whose order the analysis reverses.

    0 for a map monotone in ``coords`` (as an optimal-transport or Knothe-Rosenblatt map is), about
    0.5 for one that scrambles them: the analysis's own share of the criss-crossing of paths, which
    :func:`path_crossings` mixes with the forecast noise.

    Parameters
    ----------
    forecast, analysis : array_like
        The ensembles before and after one analysis, shape (N, n), N >= 2.
    coords : int or sequence of int
        The coordinates to sort by.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        Ensembles of different shapes, fewer than two particles or bad ``coords``.
    """
    f, a = _as_2d(forecast, "forecast"), _as_2d(analysis, "analysis")
    if f.shape != a.shape or len(f) < 2:
        raise ValueError(f"forecast {f.shape} and analysis {a.shape} must have one shape with N >= 2")
    ks = _coords(coords, f.shape[1], "analysis_crossings")
    total = 0.0
    for k in ks:
        later = a[np.argsort(f[:, k], kind="stable"), k]
        total += float(np.mean(later[:-1] > later[1:]))
    return total / len(ks)


def mode_weight_error(x, ref, coords) -> float:
    """How wrongly an ensemble weighs the two sign modes of each coordinate of ``coords``.

    The mean over ``coords`` of |share of the particles with ``x_k >= 0`` − the reference's share|:
    0 up to the sampling noise (:func:`mode_weight_noise`) for the right weights, 0.5 at worst (every
    particle in one mode of an even posterior). aa-SW2 mixes the weights with the modes' shapes.

    Parameters
    ----------
    x : array_like
        The analysis ensemble, shape (N, n).
    ref : array_like
        A reference sample or quantile grid (M, n) (a midpoint grid gives the reference's CDF).
    coords : int or sequence of int
        The coordinates whose sign tells the mode.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        Different numbers of coordinates or bad ``coords``.
    """
    a, r = _as_2d(x, "x"), _as_2d(ref, "ref")
    if a.shape[1] != r.shape[1]:
        raise ValueError(f"x has {a.shape[1]} coordinates, ref has {r.shape[1]}")
    ks = _coords(coords, a.shape[1], "mode_weight_error")
    return float(np.mean(np.abs(np.mean(a[:, ks] >= 0, axis=0) - np.mean(r[:, ks] >= 0, axis=0))))


def mode_weight_noise(n_particles: int) -> float:
    """The mode-weight error that sampling alone gives N particles of an even two-mode law.

    E|p̂ − ½| = ½ √(2/π) / √N ≈ 0.4 / √N (0.013 at N = 10³): the level a right filter sits at.

    Parameters
    ----------
    n_particles : int
        The ensemble size N.

    Returns
    -------
    float
    """
    return 0.4 / float(np.sqrt(n_particles))


def truth_switching(truth, coords) -> np.ndarray:
    """Fraction of ``coords`` whose sign changes between consecutive times of the true trajectory.

    The switching a filter's particles need to follow the truth.

    Parameters
    ----------
    truth : array_like
        Shape (T+1, n), index 0 the initial time.
    coords : int or sequence of int
        The coordinates whose sign tells the mode.

    Returns
    -------
    numpy.ndarray
        Shape (T-1,), indexed as :func:`mode_switching`.

    Raises
    ------
    ValueError
        A wrong shape, fewer than two analyses, non-finite values or bad ``coords``.
    """
    x = _analyses(truth, 2, "(T+1, n)", "truth")
    ks = _coords(coords, x.shape[1], "truth_switching")
    side = x[:, ks] < 0
    return np.mean(side[1:] != side[:-1], axis=1)


# -- long-run statistics, as the data-assimilation literature reports them ------------------------------
@dataclass(frozen=True)
class TimeAverage:
    """The time average of a per-step series after a burn-in, with an autocorrelation-aware interval.

    Made by :func:`time_average`. The effective number of independent values is
    ``n (1 - rho) / (1 + rho)`` for the lag-1 autocorrelation ``rho`` (an AR(1) model of the series,
    the correction DAPPER's averages make too).

    Parameters
    ----------
    mean : float
        The average.
    ci : float
        Half-width of the ``level`` confidence interval.
    n, n_eff : int, float
        The number of values averaged and the effective number of independent ones.
    autocorr : float
        The lag-1 autocorrelation, clipped to [0, 0.999].
    level : float
        The interval's confidence level.
    """

    mean: float
    ci: float
    n: int
    n_eff: float
    autocorr: float
    level: float = 0.95

    def as_dict(self) -> dict:
        """The fields as a JSON-ready dict.

        Returns
        -------
        dict
        """
        return {"mean": self.mean, "ci": self.ci, "n": self.n, "n_eff": self.n_eff, "autocorr": self.autocorr,
                "level": self.level}

    def __str__(self) -> str:
        return f"{self.mean:.4g} ± {self.ci:.2g}"


def time_average(series, burn_in: int = 0, level: float = 0.95) -> TimeAverage:
    """The time average of ``series[burn_in:]``; NaN entries (e.g. steps without data) are dropped.

    Parameters
    ----------
    series : array_like
        One value per step.
    burn_in : int
        Steps left out at the start.
    level : float
        Confidence level of the interval, in (0, 1).

    Returns
    -------
    TimeAverage

    Raises
    ------
    ValueError
        Fewer than two values after the burn-in, or a level outside (0, 1).
    """
    from scipy import stats

    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    v = np.asarray(series, dtype=np.float64).reshape(-1)[int(burn_in):]
    v = v[np.isfinite(v)]
    n = len(v)
    if n < 2:
        raise ValueError(f"a time average needs at least two values after the burn-in of {burn_in}, got {n}")
    mean, dev = float(v.mean()), v - v.mean()
    var = float(dev @ dev) / n
    rho = float(dev[:-1] @ dev[1:]) / (n * var) if var > 0 else 0.0
    rho = min(max(rho, 0.0), 0.999)
    n_eff = max(1.0, n * (1.0 - rho) / (1.0 + rho))
    s = float(np.std(v, ddof=1))
    half = float(stats.t.ppf(0.5 + level / 2.0, max(n_eff - 1.0, 1.0)) * s / np.sqrt(n_eff))
    return TimeAverage(mean=mean, ci=half, n=n, n_eff=n_eff, autocorr=rho, level=level)
