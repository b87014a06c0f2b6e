"""Lorenz-96 (Lorenz 1996): the field's standard chaotic test bed for high-dimensional filters.

``dx_i/dt = (x_{i+1} - x_{i-2}) x_{i-1} - x_i + F`` on a ring of n coordinates, integrated by RK4
with ``substeps`` steps of ``dt`` per observation interval, optional additive model noise.
Observations ``y = h(x_obs) + N(0, R)`` of all coordinates, every k-th or a list, with
``h`` the identity or a nonlinear map (``"abs"``, ``"square"``: posteriors bimodal by sign).
The defaults are the set-up of Sakov & Oke (2008): n = 40, F = 8, one RK4 step of 0.05 per
observation, every coordinate observed with unit variance, no model noise, X0 ~ N(e_1, 0.001 I).
Positions are the coordinate indices on a ring of length n, for localisation.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .._validate import check_int
from ..structure import as_covariance
from .base import check_model_numbers, standard_normal
from .gaussian import AdditiveGaussianObservation

__all__ = ["Lorenz96", "lorenz96_rhs", "OBS_MAPS"]

OBS_MAPS = {"identity": lambda v: v, "abs": np.abs, "square": np.square}


def lorenz96_rhs(x: np.ndarray, forcing: float = 8.0) -> np.ndarray:
    """The Lorenz-96 vector field for each row of ``x`` (N, n)."""
    x = np.asarray(x, dtype=np.float64)
    return (np.roll(x, -1, axis=1) - np.roll(x, 2, axis=1)) * np.roll(x, 1, axis=1) - x + forcing


def _rk4(x: np.ndarray, dt: float, forcing: float) -> np.ndarray:
    k1 = lorenz96_rhs(x, forcing)
    k2 = lorenz96_rhs(x + 0.5 * dt * k1, forcing)
    k3 = lorenz96_rhs(x + 0.5 * dt * k2, forcing)
    k4 = lorenz96_rhs(x + dt * k3, forcing)
    return x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def _observed_indices(observed, n: int) -> np.ndarray:
    if isinstance(observed, str):
        if observed != "all":
            raise ValueError(f"lorenz96: observed must be 'all', an integer k (every k-th) or a list of "
                             f"indices, got {observed!r}")
        return np.arange(n)
    if isinstance(observed, (int, np.integer)) and not isinstance(observed, bool):
        k = check_int(observed, "lorenz96: observed (every k-th coordinate)", lo=1, hi=n)
        return np.arange(0, n, k)
    idx = np.asarray(observed)
    if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer) \
            or idx.min() < 0 or idx.max() >= n or len(np.unique(idx)) != idx.size:
        raise ValueError(f"lorenz96: observed must list distinct coordinate indices in 0..{n - 1}, got {observed!r}")
    return idx.astype(int)


class Lorenz96(AdditiveGaussianObservation):
    """Lorenz-96 with additive Gaussian observations; the defaults are Sakov & Oke's (2008) set-up.

    Parameters
    ----------
    dim, forcing, dt, substeps : int, float, float, int
        Number of coordinates n, the forcing F; ``substeps`` RK4 steps of ``dt`` per observation interval.
    state_std, n_steps : float, int
        Std of the additive model noise (0: none); the default number of analysis steps.
    observed : "all", int or list of int
        Every coordinate, every k-th one, or a list of indices.
    obs_std, obs_cov : float, array_like
        Observation noise: a std (scalar or one per observation) or a covariance (m, m), which wins.
    obs_map : {"identity", "abs", "square"}
        ``h`` on the observed coordinates; "abs" and "square" leave the sign undetermined (bimodal posteriors).
    map_every : int
        Apply ``obs_map`` to every k-th observation only (the others are observed directly); 1: all.
    initial_mean, initial_std : array_like, float
        The initial law N(initial_mean, initial_std² I); the mean defaults to e_1.

    Raises
    ------
    ValueError
        A bad dimension, observed set, map, covariance or number.
    """

    name = "lorenz96"
    reference_method = "sir"

    def __init__(self, dim: int = 40, *, forcing: float = 8.0, dt: float = 0.05, substeps: int = 1,
                 state_std: float = 0.0, observed: str | int | Sequence[int] = "all", obs_std=1.0, obs_cov=None,
                 obs_map: str = "identity", map_every: int = 1, initial_mean=None,
                 initial_std: float = 0.001 ** 0.5, n_steps: int = 1000) -> None:
        n = check_int(dim, "lorenz96: dim", lo=4)
        substeps = check_int(substeps, "lorenz96: substeps", lo=1)
        n_steps = check_model_numbers("lorenz96", positive={"dt": dt, "initial_std": initial_std},
                                      finite={"forcing": forcing}, n_steps=n_steps)
        if isinstance(state_std, bool) or not np.isfinite(state_std) or state_std < 0:
            raise ValueError(f"lorenz96: state_std must be a finite number >= 0, got {state_std!r}")
        if obs_map not in OBS_MAPS:
            raise ValueError(f"lorenz96: obs_map must be one of {', '.join(OBS_MAPS)}, got {obs_map!r}")
        self.dim_x = n
        self.observed = _observed_indices(observed, n)
        self.dim_y = len(self.observed)
        self.map_every = check_int(map_every, "lorenz96: map_every", lo=1, hi=max(1, self.dim_y))
        self.mapped = np.arange(self.dim_y) % self.map_every == 0 if obs_map != "identity" else \
            np.zeros(self.dim_y, dtype=bool)
        self.forcing, self.dt, self.substeps = float(forcing), float(dt), substeps
        self.state_std, self.initial_std, self.n_steps, self.obs_map = float(state_std), float(initial_std), n_steps, obs_map
        if obs_cov is not None:
            obs_std = None
        cov = as_covariance(obs_std, obs_cov, self.dim_y, "lorenz96")
        if obs_cov is not None:
            self.obs_cov = cov
        else:
            self.obs_std = float(obs_std) if np.ndim(obs_std) == 0 else np.sqrt(np.diag(cov))
        mean = np.zeros(n) if initial_mean is None else np.asarray(initial_mean, dtype=np.float64).reshape(-1)
        if initial_mean is None:
            mean[0] = 1.0
        if mean.shape != (n,) or not np.all(np.isfinite(mean)):
            raise ValueError(f"lorenz96: initial_mean must be {n} finite numbers")
        self.initial_mean = mean
        self.state_positions = np.arange(n, dtype=np.float64)
        self.obs_positions = self.observed.astype(np.float64)
        self.period = float(n)
        # a sign-symmetric h leaves each observed coordinate's sign undetermined: two modes each
        self.mode_coordinates = tuple(int(i) for i in self.observed[self.mapped]) if self.mapped.any() else None

    def propagate(self, x: np.ndarray) -> np.ndarray:
        """The deterministic flow over one observation interval.

        Parameters
        ----------
        x : numpy.ndarray
            The particles, shape (N, n).

        Returns
        -------
        numpy.ndarray
            The particles after the flow, shape (N, n).
        """
        x = np.asarray(x, dtype=np.float64)
        for _ in range(self.substeps):
            x = _rk4(x, self.dt, self.forcing)
        return x

    def sample_initial(self, n, rng):
        return self.initial_mean + self.initial_std * standard_normal(rng, (n, self.dim_x))

    def transition(self, x, rng):
        fx = self.propagate(x)
        if self.state_std > 0:
            fx = fx + self.state_std * standard_normal(rng, fx.shape)
        return fx

    def h(self, x):
        v = np.asarray(x)[:, self.observed]
        if not self.mapped.any():
            return v
        if self.mapped.all():
            return OBS_MAPS[self.obs_map](v)
        out = v.copy()
        out[:, self.mapped] = OBS_MAPS[self.obs_map](v[:, self.mapped])
        return out

    def config(self):
        noise = {"obs_cov": np.round(self.obs_cov, 12).tolist()} if self.obs_cov is not None else \
            {"obs_std": self.obs_std if np.ndim(self.obs_std) == 0 else np.asarray(self.obs_std).tolist()}
        return {"name": self.name, "dim": self.dim_x, "forcing": self.forcing, "dt": self.dt,
                "substeps": self.substeps, "state_std": self.state_std, "observed": self.observed.tolist(),
                **noise, "obs_map": self.obs_map, **({"map_every": self.map_every} if self.map_every != 1 else {}),
                "initial_mean": self.initial_mean.tolist(),
                "initial_std": self.initial_std, "n_steps": self.n_steps}
