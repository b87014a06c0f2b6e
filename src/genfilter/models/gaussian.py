"""Shared piece of the built-in models: additive Gaussian observation noise ``y = h(x) + gamma W``."""
from __future__ import annotations

import numpy as np

from .base import StateSpaceModel, standard_normal


class AdditiveGaussianObservation(StateSpaceModel):
    """Mixin for models with ``observe(x) = h(x) + obs_std * W``; gives the exact log-likelihood."""

    obs_std: float

    def h(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def observe(self, x, rng):
        hx = self.h(np.asarray(x, dtype=float))
        return hx + self.obs_std * standard_normal(rng, hx.shape)

    def log_likelihood(self, y, x):
        r = np.asarray(y, dtype=float)[None, :] - self.h(np.asarray(x, dtype=float))
        return -0.5 * np.sum(r * r, axis=1) / self.obs_std**2
