"""Resampling schemes for particle filters (Douc, Cappé & Moulines 2005): each inverts the
cumulative weights at uniforms generated in increasing order (a binary search per draw), so the
ancestor indices come back in increasing order (residual sorts its two parts together); callers
that slice the result must shuffle first."""
from __future__ import annotations

import numpy as np

__all__ = ["SCHEMES", "resample", "normalise_log_weights", "ess"]


def normalise_log_weights(logw: np.ndarray) -> np.ndarray:
    """Normalised weights from log-weights, computed stably (max subtracted)."""
    logw = np.asarray(logw, dtype=np.float64)
    if logw.ndim != 1 or logw.size == 0:
        raise ValueError(f"log-weights must be a non-empty 1-D array, got shape {logw.shape}")
    if np.any(np.isnan(logw)) or np.all(logw == -np.inf):
        raise ValueError("log-weights are NaN or all -inf: every particle has zero likelihood")
    w = np.exp(logw - np.max(logw))
    return w / w.sum()


def ess(w: np.ndarray) -> float:
    """Effective sample size 1 / sum w_i^2 of normalised weights."""
    return float(1.0 / np.sum(np.square(w)))


def _invert(w: np.ndarray, u: np.ndarray) -> np.ndarray:
    cdf = np.cumsum(w)
    cdf[-1] = 1.0  # guard against round-off leaving the last bin short
    return np.minimum(np.searchsorted(cdf, u, side="right"), len(w) - 1)


def multinomial(w, n, rng):
    # sorted uniforms via normalised exponential spacings: O(n), no sort needed
    e = rng.exponential(size=n + 1)
    u = np.cumsum(e[:-1]) / e.sum()
    return _invert(w, u)


def stratified(w, n, rng):
    return _invert(w, (np.arange(n) + rng.random(n)) / n)


def systematic(w, n, rng):
    return _invert(w, (np.arange(n) + rng.random()) / n)


def residual(w, n, rng):
    counts = np.floor(n * w).astype(np.int64)
    idx = np.repeat(np.arange(len(w)), counts)
    rest = n - counts.sum()
    if rest > 0:
        r = n * w - counts
        idx = np.concatenate([idx, multinomial(r / r.sum(), rest, rng)])
    return np.sort(idx)


SCHEMES = {"multinomial": multinomial, "stratified": stratified, "systematic": systematic, "residual": residual}


def resample(w: np.ndarray, n: int, rng: np.random.Generator, scheme: str = "systematic") -> np.ndarray:
    """``n`` ancestor indices drawn from normalised weights ``w`` by ``scheme``."""
    if scheme not in SCHEMES:
        raise ValueError(f"unknown resampling scheme {scheme!r}; choose from {', '.join(SCHEMES)}")
    return SCHEMES[scheme](np.asarray(w, dtype=np.float64), int(n), rng)
