"""Bootstrap particle filter (sequential importance resampling; Gordon et al. 1993).

Weights ``w_i ~ h(y_obs | x_i)`` from log-likelihoods (normalised in the log domain), then
resampling every step. Systematic resampling returns ancestors in index order, so the
resampled ensemble is shuffled before it is returned.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import param
from ..resampling import SCHEMES, ess, normalise_log_weights, resample
from .base import Filter, FilterParams


@dataclass(frozen=True, kw_only=True)
class SIRParams(FilterParams):
    owner = "sir"
    resampling: str = param("systematic", choices=tuple(SCHEMES), doc="resampling scheme")
    shuffle: bool = param(True, doc="randomly permute the resampled particles")


class SIR(Filter):
    name = "sir"
    Params = SIRParams
    requires_likelihood = True

    def _analysis(self, x, y, y_obs, log_likelihood):
        logw = np.asarray(log_likelihood(y_obs, x), dtype=np.float64)
        if logw.shape != (len(x),):
            raise ValueError(f"{self.where()}: log_likelihood must return shape ({len(x)},), got {logw.shape}")
        w = normalise_log_weights(logw)
        idx = resample(w, len(x), self.rng, self.params.resampling)
        if self.params.shuffle:
            idx = self.rng.permutation(idx)
        self.info = {"ess": ess(w)}
        return x[idx]
