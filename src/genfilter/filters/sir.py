"""Bootstrap particle filter (sequential importance resampling; Gordon et al. 1993), optionally regularised.

Weights ``w_i ~ w_i^prev h(y_obs | x_i)`` from log-likelihoods (normalised in the log domain).
By default it resamples every step (``ess_threshold = 1``); below 1 it resamples only when the
effective sample size falls under ``ess_threshold * N`` and otherwise carries the weights to the
next step (:attr:`SIR.weights`; the cycle's means, spreads and scores use them). ``jitter`` > 0
makes it the regularised particle filter (Musso, Oudjane & Le Gland 2001): after resampling,
Gaussian noise with covariance ``(jitter * h_N)^2 C`` is added, ``C`` the unbiased weighted
ensemble covariance before resampling (``sum w_i a_i a_i^T / (1 - sum w_i^2)``) and ``h_N = (4 / ((n + 2) N))^(1 / (n + 4))`` the optimal kernel
bandwidth, so ``jitter`` is the factor DAPPER calls ``reg``. Systematic resampling returns
ancestors in index order, so the resampled ensemble is shuffled before it is returned.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import param
from ..resampling import SCHEMES, ess, normalise_log_weights, resample
from .base import Filter, FilterParams

__all__ = ["SIR", "SIRParams", "kernel_bandwidth"]


def kernel_bandwidth(dim: int, n_particles: int) -> float:
    """The bandwidth of a Gaussian kernel that is optimal for a Gaussian density (Silverman's rule)."""
    return (4.0 / ((dim + 2.0) * n_particles)) ** (1.0 / (dim + 4.0))


@dataclass(frozen=True, kw_only=True)
class SIRParams(FilterParams):
    owner = "sir"
    resampling: str = param("systematic", choices=tuple(SCHEMES), doc="resampling scheme")
    shuffle: bool = param(True, doc="randomly permute the resampled particles")
    ess_threshold: float = param(1.0, lo=0.0, hi=1.0, keyless_default=True,
                                 doc="resample when the effective sample size is below this fraction of N (1: every "
                                     "step; otherwise the weights are carried to the next step)")
    jitter: float = param(0.0, lo=0.0, hi=100.0, keyless_default=True,
                          doc="regularisation after resampling: Gaussian noise of covariance (jitter * h_N)^2 times "
                              "the weighted ensemble covariance, h_N the optimal kernel bandwidth (0: none)")


class SIR(Filter):
    name = "sir"
    Params = SIRParams
    requires_likelihood = True

    def _reset(self) -> None:
        self._logw: np.ndarray | None = None     # carried log-weights (None: equal)

    @property
    def weights(self) -> np.ndarray | None:
        return None if self._logw is None else normalise_log_weights(self._logw)

    def _analysis(self, x, y, y_obs, log_likelihood):
        p = self.params
        logw = np.asarray(log_likelihood(y_obs, x), dtype=np.float64)
        if logw.shape != (len(x),):
            raise ValueError(f"{self.where()}: log_likelihood must return shape ({len(x)},), got {logw.shape}")
        if self._logw is not None:
            if len(self._logw) != len(x):
                raise ValueError(f"{self.where()}: carries weights of {len(self._logw)} particles but got {len(x)}; "
                                 "reset() before filtering another ensemble")
            logw = logw + self._logw
        w = normalise_log_weights(logw)
        n_eff = ess(w)
        self.info = {"ess": n_eff, "resampled": True}
        if p.ess_threshold < 1.0 and n_eff >= p.ess_threshold * len(x):
            self._logw = np.log(np.maximum(w, 1e-300))
            self.info["resampled"] = False
            return x
        self._logw = None
        idx = resample(w, len(x), self.rng, p.resampling)
        if p.shuffle:
            idx = self.rng.permutation(idx)
        out = x[idx]
        if p.jitter > 0:
            anomalies = x - w @ x
            unbias = 1.0 / max(1.0 - float(w @ w), 1e-12)    # large where the weights degenerate: it re-spreads
            vals, vecs = np.linalg.eigh(unbias * (w[:, None] * anomalies).T @ anomalies)   # weighted covariance C
            root = vecs * np.sqrt(np.maximum(vals, 0.0))                         # C = root root^T
            scale = p.jitter * kernel_bandwidth(x.shape[1], len(x))
            out = out + scale * self.rng.standard_normal(out.shape) @ root.T
        return out
