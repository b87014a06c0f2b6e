"""Declared additive Gaussian observations ``y = h(x) + N(0, R)``, shared by the built-in models.

A subclass sets ``h`` and either ``obs_std`` (a scalar or one std per component) or ``obs_cov``
(an m x m matrix); ``observe`` and the exact ``log_likelihood`` follow, and :meth:`structure`
declares ``h`` and ``R`` (and the positions, where set) to the filters that can use them.
"""
from __future__ import annotations

import numpy as np

from ..structure import Structure, as_covariance
from .base import StateSpaceModel, standard_normal


class AdditiveGaussianObservation(StateSpaceModel):
    """Base for models with ``observe(x) = h(x) + noise``, the noise N(0, R) declared.

    A subclass implements :meth:`h` and sets ``obs_std``, a float (the built-in models:
    R = obs_std² I) or an array of m stds, or ``obs_cov`` (m, m), which takes precedence.
    ``state_positions``, ``obs_positions`` and ``period`` may be set for localisation.
    ``observe``, ``log_likelihood`` and ``structure`` follow.
    """

    obs_std: float | np.ndarray | None = None
    obs_cov: np.ndarray | None = None
    state_positions: np.ndarray | None = None
    obs_positions: np.ndarray | None = None
    period: float | None = None

    def h(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        """The noise-free observation of every particle.

        Parameters
        ----------
        x : numpy.ndarray
            The particles, shape (N, n).

        Returns
        -------
        numpy.ndarray
            Shape (N, m).
        """
        raise NotImplementedError

    # -- the noise, derived once from obs_std or obs_cov --------------------------------------------
    @property
    def observation_cov(self) -> np.ndarray:
        """The (m, m) covariance R of the observation noise."""
        if self.obs_cov is not None:
            return np.asarray(self.obs_cov, dtype=np.float64)
        return as_covariance(obs_std=self.obs_std, dim_y=self.dim_y, owner=self.name)

    def _noise_factor(self):
        """(kind, factor): a "scalar" std, "diagonal" stds (m,), or the "full" lower Cholesky factor (m, m)."""
        if self.obs_cov is not None:
            cov = self.observation_cov
            if np.count_nonzero(cov - np.diag(np.diag(cov))):
                return "full", np.linalg.cholesky(cov)
            return "diagonal", np.sqrt(np.diag(cov))
        if np.ndim(self.obs_std) == 0:
            return "scalar", float(self.obs_std)
        return "diagonal", np.asarray(self.obs_std, dtype=np.float64).reshape(self.dim_y)

    def observe(self, x, rng):
        hx = self.h(np.asarray(x, dtype=float))
        kind, f = self._noise_factor()
        z = standard_normal(rng, hx.shape)
        return hx + (z @ f.T if kind == "full" else f * z)

    def log_likelihood(self, y, x):
        r = np.asarray(y, dtype=float)[None, :] - self.h(np.asarray(x, dtype=float))
        kind, f = self._noise_factor()
        if kind == "scalar":
            return -0.5 * np.sum(r * r, axis=1) / f**2
        if kind == "diagonal":
            return -0.5 * np.sum((r / f) ** 2, axis=1)
        w = np.linalg.solve(f, r.T)            # L^{-1} r for every particle
        return -0.5 * np.sum(w * w, axis=0)

    def structure(self) -> Structure:
        return Structure(h=self.h, obs_cov=self.observation_cov, state_positions=self.state_positions,
                         obs_positions=self.obs_positions, period=self.period)
