"""Deterministic square-root ensemble filters: the ETKF and the local LETKF (Hunt, Kostelich & Szunyogh 2007).

Both work in ensemble space. With ``S`` the (N, m) anomalies of ``h(x_i)`` whitened by ``R^{-1/2}``
and ``d`` the whitened innovation of the ensemble mean, the analysis weights are
``P = ((N-1) I + S diag(w) S^T)^{-1}``, mean weights ``P S diag(w) d`` and the symmetric square
root ``W = sqrt((N-1) P)``; member j of the analysis is ``mean + A^T (w_mean + W[:, j])``. The ETKF
has ``w = 1``; the LETKF solves one such problem per state coordinate, with ``w`` the
Gaspari-Cohn taper of the distance from that coordinate to each observation (``R^{-1}``
localisation), all coordinates at once by batched eigendecompositions.
Both need a model that declares ``y = h(x) + N(0, R)``; the LETKF also positions (and a diagonal R).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import param
from .base import DEFAULT_DIVERGENCE, Filter, FilterParams
from .localization import gaspari_cohn

__all__ = ["ETKF", "LETKF", "ETKFParams", "LETKFParams", "square_root_update", "mean_preserving_rotation"]

# the (coordinates x N x N) block of local problems solved at once: bounds the memory of a batch
_BATCH_ENTRIES = 2_000_000


def square_root_update(a: np.ndarray, s: np.ndarray, d: np.ndarray, taper: np.ndarray | None = None,
                       rotation: np.ndarray | None = None) -> np.ndarray:
    """Analysis anomalies ``T^T a`` of the ETKF, with ``T = w_mean 1^T + W`` its ensemble-space transform.

    Parameters
    ----------
    a : ndarray, shape (N, k)
        Forecast anomalies of the k coordinates to update (with a taper, column c is local problem c).
    s, d : ndarray, shapes (N, m) and (m,)
        Whitened observation anomalies ``(h(x_i) - mean) R^{-1/2}`` and innovation ``R^{-1/2} (y_obs - mean)``.
    taper : ndarray, shape (k, m), optional
        The weight of each observation in each coordinate's local problem (``R^{-1}`` localisation).
    rotation : ndarray, shape (N, N), optional
        A mean-preserving orthogonal matrix applied to the anomaly part of the transform.

    Returns
    -------
    ndarray, shape (N, k)
        ``x_analysis - forecast mean`` for each member and coordinate.

    Notes
    -----
    From the thin SVD ``S_c = U diag(sigma) V^T`` of each (tapered) ``S``: ``W = I + U diag(g) U^T``,
    ``g = sqrt((N-1) / (N-1 + sigma^2)) - 1``, ``w_mean = U diag(sigma / (N-1 + sigma^2)) V^T d``; no N x N
    matrix is formed (O(N m^2) per problem).
    """
    n = s.shape[0]
    if taper is None:
        sw, dw, cols = s[None], d[None], a.T[None]                        # one problem, every column
    else:
        root = np.sqrt(taper)
        sw, dw, cols = s[None, :, :] * root[:, None, :], root * d[None, :], a.T[:, None, :]
    u, sig, vt = np.linalg.svd(sw, full_matrices=False)                    # batched: (p, N, r), (p, r), (p, r, m)
    denom = (n - 1) + sig**2
    w_mean = np.einsum("pir,pr->pi", u, sig / denom * np.einsum("prm,pm->pr", vt, dw))   # (p, N)
    g = np.sqrt((n - 1) / denom) - 1.0
    mean_part = np.einsum("pi,pci->pc", w_mean, cols)                       # (p, columns)
    if rotation is None:
        anom = cols + ((cols @ u) * g[:, None, :]) @ np.swapaxes(u, 1, 2)
    else:
        w_c = np.eye(n)[None] + (u * g[:, None, :]) @ np.swapaxes(u, 1, 2) - 1.0 / n   # W minus its mean part
        anom = (cols @ w_c) @ rotation + cols.mean(axis=2, keepdims=True)
    out = anom + mean_part[:, :, None]                                     # (p, columns, N)
    return out[0].T if taper is None else out[:, 0, :].T


def mean_preserving_rotation(n: int, rng: np.random.Generator) -> np.ndarray:
    """A random orthogonal (n, n) matrix with ``Q 1 = 1``: it mixes members, keeping the ensemble mean."""
    basis = np.linalg.qr(np.column_stack([np.ones(n), rng.standard_normal((n, n - 1))]))[0]
    q, r = np.linalg.qr(rng.standard_normal((n - 1, n - 1)))
    q = q * np.sign(np.diag(r))                                            # Haar-distributed
    inner = np.eye(n)
    inner[1:, 1:] = q
    return basis @ inner @ basis.T


def _whitened(flt: Filter, x: np.ndarray, y_obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(anomalies A (N, n), whitened S (N, m), whitened innovation d (m,)) of the declared observations."""
    st = flt.structure
    why = flt.cannot_run(st)
    if why:
        raise ValueError(f"{flt.where()} {why}")
    hx = np.asarray(st.h(x), dtype=np.float64)
    chol = np.linalg.cholesky(st.obs_cov)
    a = x - x.mean(axis=0)
    hm = hx.mean(axis=0)
    s = np.linalg.solve(chol, (hx - hm).T).T
    d = np.linalg.solve(chol, y_obs - hm)
    return a, s, d


@dataclass(frozen=True, kw_only=True)
class ETKFParams(FilterParams):
    owner = "etkf"
    divergence: float = param(DEFAULT_DIVERGENCE, lo=0.0, hi=1e9,
                              doc="in a scored run, DivergenceError when the aa-SW2 exceeds this many reference "
                                  "posterior std (0 = off); no per-particle range check (a linear update)")
    rotation: bool = param(False, doc="apply a random mean-preserving rotation to the analysis anomalies each step")


class ETKF(Filter):
    """The ensemble transform Kalman filter: a deterministic square root, no perturbed observations."""

    name = "etkf"
    Params = ETKFParams
    range_checked = False

    @classmethod
    def cannot_run(cls, structure):
        if not structure.gaussian:
            return ("needs a model that declares y = h(x) + N(0, R) (h and obs_std or obs_cov); for a purely "
                    "simulation-based model use 'enkf'")
        return None

    def _analysis(self, x, y, y_obs, log_likelihood):
        a, s, d = _whitened(self, x, y_obs)
        rot = mean_preserving_rotation(len(x), self.rng) if self.params.rotation else None
        self.info = {}
        return x.mean(axis=0) + square_root_update(a, s, d, rotation=rot)


@dataclass(frozen=True, kw_only=True)
class LETKFParams(ETKFParams):
    owner = "letkf"
    radius: float = param(4.0, lo=1e-9, hi=float("inf"),
                          doc="Gaspari-Cohn half-width, in the model's position units: an observation at distance "
                              "d weighs GC(d / radius) in a coordinate's local analysis, none from 2 radius on "
                              "(inf: the global ETKF); DAPPER's loc_rad r is radius = 1.82 r")


class LETKF(Filter):
    """The local ETKF: one ensemble-space analysis per state coordinate with tapered ``R^{-1}``."""

    name = "letkf"
    Params = LETKFParams
    range_checked = False

    @classmethod
    def cannot_run(cls, structure):
        why = super().cannot_run(structure)
        if why:
            return why
        if not structure.located:
            return "needs a model that declares state_positions and obs_positions (and a period on a periodic domain)"
        cov = structure.obs_cov
        if np.count_nonzero(cov - np.diag(np.diag(cov))):
            return "tapers each observation by its distance and needs independent observation errors (a diagonal R)"
        return None

    def _tapers(self) -> np.ndarray:
        """(n, m) Gaspari-Cohn weights of every observation in every coordinate's local analysis."""
        return gaspari_cohn(self.structure.distances(), self.params.radius)

    def _analysis(self, x, y, y_obs, log_likelihood):
        a, s, d = _whitened(self, x, y_obs)
        n_part = len(x)
        taper = self._tapers()
        rot = mean_preserving_rotation(n_part, self.rng) if self.params.rotation else None
        mean, out = x.mean(axis=0), x.copy()
        local = np.flatnonzero(taper.any(axis=1))          # coordinates that some observation reaches
        step = max(1, _BATCH_ENTRIES // (n_part * s.shape[1]))
        for lo in range(0, len(local), step):
            idx = local[lo:lo + step]                        # a batch of local problems, solved at once
            out[:, idx] = mean[idx] + square_root_update(a[:, idx], s, d, taper[idx], rot)
        self.info = {"local_coordinates": int(len(local))}
        return out
