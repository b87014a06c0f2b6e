"""Lorenz-63 with only the third component observed (paper ``sec:l63``).

Two set-ups: ``lorenz63`` (the paper's code: one analysis interval = 10 RK4 substeps of 0.01,
50 analysis steps, truth ``x_0 ~ N(0, 100 I)``) and ``lorenz63-euler`` (al-jarrah2025error: one
explicit Euler step of 0.01 per observation, 499 analysis steps, truth ``x_0 = 5 + N(0, I)``).
Both: forecast noise ``N(0, 0.1 I)`` once per interval, noiseless truth, ``y = x_3 + sqrt(10) W``,
ensemble ``X_0 ~ N(0, 100 I)``. The posterior is bimodal in (x_1, x_2) by the sign symmetry.
``observed="all"``, ``initial_mean`` and ``state_std=0`` give the field's standard set-up
(Sakov et al. 2012: every coordinate observed, no model noise; see the ``l63-sakov2012``
benchmark configuration).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .._validate import check_int
from .base import check_model_numbers, standard_normal
from .gaussian import AdditiveGaussianObservation


def lorenz_rhs(x: np.ndarray, sigma: float = 10.0, rho: float = 28.0, beta: float = 8.0 / 3.0) -> np.ndarray:
    """The Lorenz-63 vector field for each row of ``x`` (N, 3)."""
    return _rhs_rows(np.ascontiguousarray(np.asarray(x, dtype=float).T), sigma, rho, beta).T


def _rhs_rows(z: np.ndarray, sigma: float, rho: float, beta: float) -> np.ndarray:
    """The vector field on a (3, N) array: rows are contiguous, so each line is one fast vector op."""
    out = np.empty_like(z)
    np.subtract(z[1], z[0], out=out[0])
    out[0] *= sigma
    np.subtract(rho, z[2], out=out[1])
    out[1] *= z[0]
    out[1] -= z[1]
    np.multiply(z[0], z[1], out=out[2])
    out[2] -= beta * z[2]
    return out


def rk4_step(x: np.ndarray, dt: float, **kw) -> np.ndarray:
    """One classical RK4 step for rows of ``x`` (N, 3)."""
    z = np.ascontiguousarray(np.asarray(x, dtype=float).T)
    return _rk4_rows(z, dt, **kw).T


def _rk4_rows(z: np.ndarray, dt: float, sigma: float = 10.0, rho: float = 28.0, beta: float = 8.0 / 3.0):
    p = (sigma, rho, beta)
    k1 = _rhs_rows(z, *p)
    k2 = _rhs_rows(z + (0.5 * dt) * k1, *p)
    k3 = _rhs_rows(z + (0.5 * dt) * k2, *p)
    k4 = _rhs_rows(z + dt * k3, *p)
    k2 += k3
    k2 *= 2.0
    k1 += k2
    k1 += k4
    k1 *= dt / 6.0
    return z + k1


class Lorenz63(AdditiveGaussianObservation):
    """Lorenz-63 with additive Gaussian observations of some coordinates (by default x_3 alone).

    Parameters
    ----------
    scheme, substeps, dt : {"rk4", "euler"}, int, float
        The integrator and its ``substeps`` steps of ``dt`` per analysis interval.
    sigma, rho, beta : float
        The parameters of the vector field.
    state_std, obs_std, initial_std : float
        Model-noise std (>= 0, once per interval), observation-noise std and initial-law std.
    truth_initial : {"prior", "five"}
        The true initial state: a draw of the initial law, or ``5 + N(0, I)``.
    n_steps : int
        Default number of analysis steps.
    observed : "x3", "all" or list of int
        The observed coordinates.
    initial_mean : array_like of 3 floats, optional
        Mean of the initial law (default 0).

    Raises
    ------
    ValueError
        An unknown scheme, truth or observed set, or a bad number.
    """

    name = "lorenz63"
    reference_method = "sir"
    mode_coordinates = (0,)   # y sees x_3 only: the two modes are the signs of (x_1, x_2)

    def __init__(self, *, scheme: str = "rk4", substeps: int = 10, dt: float = 0.01,
                 sigma: float = 10.0, rho: float = 28.0, beta: float = 8.0 / 3.0,
                 state_std: float = math.sqrt(10) / 10, obs_std: float = math.sqrt(10),
                 initial_std: float = 10.0, truth_initial: str = "prior", n_steps: int = 50,
                 observed: str | Sequence[int] = "x3", initial_mean=None) -> None:
        if scheme not in ("rk4", "euler"):
            raise ValueError(f"lorenz63: scheme must be 'rk4' or 'euler', got {scheme!r}")
        if truth_initial not in ("prior", "five"):
            raise ValueError(f"lorenz63: truth_initial must be 'prior' or 'five', got {truth_initial!r}")
        substeps = check_int(substeps, "lorenz63: substeps", lo=1)
        n_steps = check_model_numbers("lorenz63", positive={"dt": dt, "obs_std": obs_std,
                                      "initial_std": initial_std}, finite={"sigma": sigma, "rho": rho, "beta": beta},
                                      n_steps=n_steps)
        if isinstance(state_std, bool) or not np.isfinite(state_std) or state_std < 0:
            raise ValueError(f"lorenz63: state_std must be a finite number >= 0, got {state_std!r}")
        self.observed = _observed(observed)
        self.dim_x, self.dim_y = 3, len(self.observed)
        self.initial_mean = None if initial_mean is None else np.asarray(initial_mean, dtype=np.float64).reshape(-1)
        if self.initial_mean is not None and (self.initial_mean.shape != (3,) or not np.isfinite(self.initial_mean).all()):
            raise ValueError(f"lorenz63: initial_mean must be 3 finite numbers, got {initial_mean!r}")
        if self.observed != (2,):
            self.mode_coordinates = None   # x_1 or x_2 observed: the sign symmetry is broken
        self.scheme, self.substeps, self.dt = scheme, int(substeps), float(dt)
        self.params = dict(sigma=float(sigma), rho=float(rho), beta=float(beta))
        self.state_std, self.obs_std, self.initial_std = float(state_std), float(obs_std), float(initial_std)
        self.truth_initial, self.n_steps = truth_initial, int(n_steps)
        if scheme == "euler":
            self.name = "lorenz63-euler"

    def propagate(self, x: np.ndarray) -> np.ndarray:
        """The deterministic flow over one analysis interval.

        Parameters
        ----------
        x : numpy.ndarray
            The particles, shape (N, 3).

        Returns
        -------
        numpy.ndarray
            The particles after the flow, shape (N, 3).
        """
        z = np.ascontiguousarray(np.asarray(x, dtype=float).T)
        p = self.params
        for _ in range(self.substeps):
            if self.scheme == "rk4":
                z = _rk4_rows(z, self.dt, **p)
            else:
                z = z + self.dt * _rhs_rows(z, p["sigma"], p["rho"], p["beta"])
        return np.ascontiguousarray(z.T)

    def sample_initial(self, n, rng):
        x = self.initial_std * standard_normal(rng, (n, 3))
        return x if self.initial_mean is None else self.initial_mean + x

    def sample_truth_initial(self, rng):
        if self.truth_initial == "five":
            return 5.0 + standard_normal(rng, (3,))
        return self.sample_initial(1, rng)[0]

    def transition(self, x, rng):
        fx = self.propagate(x)
        if self.state_std == 0:
            return fx
        return fx + self.state_std * standard_normal(rng, fx.shape)

    def transition_truth(self, x, rng):
        return self.propagate(x)

    def h(self, x):
        return np.asarray(x)[:, list(self.observed)]

    def config(self):
        out = {"name": self.name, "scheme": self.scheme, "substeps": self.substeps, "dt": self.dt,
               **self.params, "state_std": self.state_std, "obs_std": self.obs_std,
               "initial_std": self.initial_std, "truth_initial": self.truth_initial, "n_steps": self.n_steps}
        if self.observed != (2,):             # keyed only away from the paper's set-up: stored keys stay
            out["observed"] = list(self.observed)
        if self.initial_mean is not None:
            out["initial_mean"] = self.initial_mean.tolist()
        return out


def _observed(observed) -> tuple[int, ...]:
    """"x3" (the paper's), "all", or a list of coordinate indices in 0..2, as a tuple of indices."""
    if isinstance(observed, str):
        named = {"x3": (2,), "all": (0, 1, 2)}
        if observed not in named:
            raise ValueError(f"lorenz63: observed must be 'x3', 'all' or a list of indices in 0..2, got {observed!r}")
        return named[observed]
    idx = tuple(int(i) for i in observed)
    if not idx or len(set(idx)) != len(idx) or min(idx) < 0 or max(idx) > 2 or \
            any(isinstance(i, bool) or int(i) != i for i in observed):
        raise ValueError(f"lorenz63: observed must list distinct indices in 0..2, got {observed!r}")
    return idx


def lorenz63(**kw) -> Lorenz63:
    """The paper code's set-up: 10 RK4 substeps of 0.01 per interval, 50 analysis steps."""
    return Lorenz63(**kw)


def lorenz63_euler(**kw) -> Lorenz63:
    """al-jarrah2025error: one Euler step of 0.01 per observation, 499 analyses, truth 5 + N(0, I)."""
    kw = {"scheme": "euler", "substeps": 1, "truth_initial": "five", "n_steps": 499, **kw}
    return Lorenz63(**kw)
