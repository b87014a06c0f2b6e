"""The state-space model protocol (paper eq. 1): initial law, transition, observation.

A model is three vectorised methods over particles (rows): ``sample_initial(N, rng)``,
``transition(x, rng)`` (one analysis interval, noise included) and ``observe(x, rng)``
(simulated observations). ``log_likelihood(y, x)`` is optional and enables SIR and SIR
references. Randomness comes only from the generator passed in: a ``numpy.random.Generator``
or a ``torch.Generator`` (CPU), never global state. Everything is float64 NumPy.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["StateSpaceModel", "FunctionModel", "from_functions", "standard_normal", "as_numpy_rng"]

Rng = "np.random.Generator | torch.Generator"


def as_numpy_rng(rng) -> np.random.Generator:
    """A NumPy Generator from a NumPy Generator, a torch.Generator or an int seed."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)):
        return np.random.default_rng(int(rng))
    try:
        import torch
        if isinstance(rng, torch.Generator):
            # draw a 63-bit seed from the torch generator: deterministic given its state
            seed = int(torch.randint(0, 2**62, (1,), generator=rng).item())
            return np.random.default_rng(seed)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    raise TypeError(f"rng must be a numpy.random.Generator or torch.Generator, got {type(rng).__name__}")


def standard_normal(rng, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal float64 draws of ``shape`` from a NumPy or torch generator."""
    if isinstance(rng, np.random.Generator):
        return rng.standard_normal(shape)
    import torch
    if isinstance(rng, torch.Generator):
        return torch.randn(shape, generator=rng, dtype=torch.float64).numpy()
    raise TypeError(f"rng must be a numpy.random.Generator or torch.Generator, got {type(rng).__name__}")


class StateSpaceModel:
    """Base class for a hidden Markov model ``X_t ~ a(.|X_{t-1})``, ``Y_t ~ h(.|X_t)``.

    Subclasses set ``dim_x``, ``dim_y``, ``n_steps`` (default horizon) and ``name`` and implement
    :meth:`sample_initial`, :meth:`transition`, :meth:`observe`; optionally
    :meth:`log_likelihood`, :meth:`sample_truth_initial` and :meth:`transition_truth` (the truth
    may follow other dynamics than the forecast model, e.g. noiseless Lorenz-63).
    ``reference_method`` names how :mod:`genfilter.reference` computes the exact or near-exact
    posterior: ``"kalman"``, ``"block-sir"`` or ``"sir"`` (the default when a likelihood exists).
    """

    name: str = "custom"
    dim_x: int
    dim_y: int
    n_steps: int = 20
    reference_method: str | None = None

    # -- the three required pieces -------------------------------------------------------------
    def sample_initial(self, n: int, rng) -> np.ndarray:
        raise NotImplementedError

    def transition(self, x: np.ndarray, rng) -> np.ndarray:
        raise NotImplementedError

    def observe(self, x: np.ndarray, rng) -> np.ndarray:
        raise NotImplementedError

    # -- optional pieces ----------------------------------------------------------------------
    def log_likelihood(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """log h(y | x_i) for each row of ``x``, shape (N,); ``y`` is one observation (m,)."""
        raise NotImplementedError(f"model {self.name!r} has no log_likelihood")

    @property
    def has_likelihood(self) -> bool:
        return type(self).log_likelihood is not StateSpaceModel.log_likelihood

    def sample_truth_initial(self, rng) -> np.ndarray:
        """The true initial state, shape (n,); by default one draw of the initial law."""
        return self.sample_initial(1, rng)[0]

    def transition_truth(self, x: np.ndarray, rng) -> np.ndarray:
        """One interval of the true dynamics; by default the forecast transition."""
        return self.transition(x, rng)

    def config(self) -> dict:
        """Parameters identifying this model (used to key caches and run records)."""
        return {"name": self.name, "dim_x": self.dim_x, "dim_y": self.dim_y}

    def block_models(self) -> list[tuple[np.ndarray, np.ndarray, "StateSpaceModel"]] | None:
        """Independent blocks ``(state_idx, obs_idx, submodel)`` if the model factorises, else None."""
        return None

    def __repr__(self) -> str:
        items = ", ".join(f"{k}={v!r}" for k, v in self.config().items() if k != "name")
        return f"{type(self).__name__}({items})"

    # -- helpers -------------------------------------------------------------------------------
    def check_ensemble(self, x: np.ndarray, what: str = "ensemble") -> np.ndarray:
        """Validate an (N, dim_x) ensemble and return it as float64."""
        return check_array(x, self.dim_x, what)

    def simulate_truth(self, n_steps: int, rng) -> tuple[np.ndarray, np.ndarray]:
        """A true trajectory (n_steps+1, n) and its observations (n_steps, m)."""
        x = np.empty((n_steps + 1, self.dim_x))
        y = np.empty((n_steps, self.dim_y))
        x[0] = self.sample_truth_initial(rng)
        for t in range(n_steps):
            x[t + 1] = self.transition_truth(x[t:t + 1], rng)[0]
            y[t] = self.observe(x[t + 1:t + 2], rng)[0]
        return x, y


def check_array(a, dim: int, what: str, *, min_rows: int = 1) -> np.ndarray:
    """``a`` as a finite float64 array of shape (N, dim) with N >= min_rows, else ValueError."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{what} must have shape (N, {dim}), got {arr.shape}")
    if arr.shape[0] < min_rows:
        raise ValueError(f"{what} needs at least {min_rows} rows (particles), got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.sum(~np.isfinite(arr).all(axis=1)))
        raise ValueError(f"{what} contains NaN or inf in {bad} row(s)")
    return arr


class FunctionModel(StateSpaceModel):
    """A model built from plain vectorised functions (see :func:`from_functions`)."""

    def __init__(self, *, dim_x: int, dim_y: int, sample_initial: Callable, transition: Callable,
                 observe: Callable, log_likelihood: Callable | None = None,
                 transition_truth: Callable | None = None, sample_truth_initial: Callable | None = None,
                 n_steps: int = 20, name: str = "custom") -> None:
        if int(dim_x) < 1 or int(dim_y) < 1:
            raise ValueError(f"dim_x and dim_y must be >= 1, got {dim_x}, {dim_y}")
        self.dim_x, self.dim_y, self.n_steps, self.name = int(dim_x), int(dim_y), int(n_steps), name
        self._init, self._trans, self._obs = sample_initial, transition, observe
        self._ll, self._trans_truth, self._init_truth = log_likelihood, transition_truth, sample_truth_initial

    def sample_initial(self, n, rng):
        return self._init(n, rng)

    def transition(self, x, rng):
        return self._trans(x, rng)

    def observe(self, x, rng):
        return self._obs(x, rng)

    def log_likelihood(self, y, x):
        if self._ll is None:
            raise NotImplementedError(f"model {self.name!r} was built without log_likelihood")
        return self._ll(y, x)

    @property
    def has_likelihood(self) -> bool:
        return self._ll is not None

    def transition_truth(self, x, rng):
        return (self._trans_truth or self._trans)(x, rng)

    def sample_truth_initial(self, rng):
        if self._init_truth is not None:
            return np.asarray(self._init_truth(rng), dtype=float).reshape(self.dim_x)
        return super().sample_truth_initial(rng)


def from_functions(**kwargs) -> FunctionModel:
    """Build a model from plain functions: ``dim_x, dim_y, sample_initial(N, rng),
    transition(x, rng), observe(x, rng)`` and optionally ``log_likelihood(y, x)``,
    ``transition_truth``, ``sample_truth_initial(rng)``, ``n_steps``, ``name``."""
    return FunctionModel(**kwargs)
