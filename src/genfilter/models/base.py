"""The state-space model protocol (paper ``eq:hmm``): initial law, transition, observation.

A model is three vectorised methods over particles (rows): ``sample_initial(N, rng)``,
``transition(x, rng)`` (one analysis interval, noise included) and ``observe(x, rng)``
(simulated observations). ``log_likelihood(y, x)`` is optional and enables SIR and SIR
references. Randomness comes only from the generator passed in: a ``numpy.random.Generator``
or a ``torch.Generator`` (CPU), never global state. Everything is float64 NumPy.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from .._validate import check_array, check_int
from ..errors import ModelOutputError
from ..structure import Structure, as_covariance

__all__ = ["StateSpaceModel", "FunctionModel", "from_functions", "standard_normal", "model_output",
           "checked_transition", "checked_observe", "checked_log_likelihood"]


def standard_normal(rng, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal float64 draws from a NumPy or torch generator.

    Parameters
    ----------
    rng : numpy.random.Generator or torch.Generator
        The generator to draw from (a torch generator on the CPU).
    shape : tuple of int
        The shape of the draws.

    Returns
    -------
    numpy.ndarray
        float64 draws of ``shape``.

    Raises
    ------
    TypeError
        ``rng`` is neither kind of generator.
    """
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
    ``mode_coordinates`` lists the coordinates whose sign tells a particle's mode, for the
    mode-switching metrics (None: not bimodal by sign, or unknown). The recipe is in the user guide,
    [Models](../../guide/models.md).
    """

    name: str = "custom"
    dim_x: int
    dim_y: int
    n_steps: int = 20
    reference_method: str | None = None
    mode_coordinates: Sequence[int] | None = None

    # -- the three required pieces -------------------------------------------------------------
    def sample_initial(self, n: int, rng) -> np.ndarray:
        """Draw the initial ensemble from the initial law.

        Parameters
        ----------
        n : int
            Number of particles N.
        rng : numpy.random.Generator or torch.Generator
            The only source of randomness.

        Returns
        -------
        numpy.ndarray
            The particles, shape (N, n).
        """
        raise NotImplementedError

    def transition(self, x: np.ndarray, rng) -> np.ndarray:
        """Move every particle over one analysis interval, model noise included.

        Parameters
        ----------
        x : numpy.ndarray
            The particles, shape (N, n).
        rng : numpy.random.Generator or torch.Generator
            The only source of randomness.

        Returns
        -------
        numpy.ndarray
            The forecast particles, shape (N, n).
        """
        raise NotImplementedError

    def observe(self, x: np.ndarray, rng) -> np.ndarray:
        """Simulate one observation of every particle.

        Parameters
        ----------
        x : numpy.ndarray
            The particles, shape (N, n).
        rng : numpy.random.Generator or torch.Generator
            The only source of randomness.

        Returns
        -------
        numpy.ndarray
            The simulated observations, shape (N, m).
        """
        raise NotImplementedError

    # -- optional pieces ----------------------------------------------------------------------
    def log_likelihood(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The log-density log h(y | x_i) of one observation under each particle (optional).

        Parameters
        ----------
        y : numpy.ndarray
            One observation, shape (m,).
        x : numpy.ndarray
            The particles, shape (N, n).

        Returns
        -------
        numpy.ndarray
            Shape (N,); -inf is allowed, NaN and +inf are not.

        Raises
        ------
        NotImplementedError
            The model has no likelihood (the default): SIR and SIR references are unavailable.
        """
        raise NotImplementedError(f"model {self.name!r} has no log_likelihood")

    @property
    def has_likelihood(self) -> bool:
        """True when the model implements :meth:`log_likelihood`."""
        return type(self).log_likelihood is not StateSpaceModel.log_likelihood

    def sample_truth_initial(self, rng) -> np.ndarray:
        """Draw the true initial state; by default one draw of the initial law.

        Parameters
        ----------
        rng : numpy.random.Generator or torch.Generator
            The only source of randomness.

        Returns
        -------
        numpy.ndarray
            The state, shape (n,).
        """
        return self.sample_initial(1, rng)[0]

    def transition_truth(self, x: np.ndarray, rng) -> np.ndarray:
        """One interval of the true dynamics; by default the forecast :meth:`transition`.

        Parameters
        ----------
        x : numpy.ndarray
            The true state as one row, shape (1, n).
        rng : numpy.random.Generator or torch.Generator
            The only source of randomness.

        Returns
        -------
        numpy.ndarray
            The next true state, shape (1, n).
        """
        return self.transition(x, rng)

    def config(self) -> dict:
        """Parameters identifying this model, which key caches and run records.

        Returns
        -------
        dict
            JSON-ready values, ``name`` among them.
        """
        return {"name": self.name, "dim_x": self.dim_x, "dim_y": self.dim_y}

    def structure(self) -> Structure:
        """What this model declares to the filters: by default nothing, so filters work from
        simulated observations alone.

        Returns
        -------
        genfilter.structure.Structure
            ``h`` and ``R`` of additive Gaussian observations and the positions, where declared.
        """
        return Structure()

    def block_models(self) -> list[tuple[np.ndarray, np.ndarray, "StateSpaceModel"]] | None:
        """Independent blocks of a model that factorises, for the block-SIR reference.

        Returns
        -------
        list of (numpy.ndarray, numpy.ndarray, StateSpaceModel) or None
            ``(state_idx, obs_idx, submodel)`` per block, or None (the default) when the model
            does not factorise.
        """
        return None

    def __repr__(self) -> str:
        items = ", ".join(f"{k}={v!r}" for k, v in self.config().items() if k != "name")
        return f"{type(self).__name__}({items})"

    # -- helpers -------------------------------------------------------------------------------
    def check_ensemble(self, x: np.ndarray, what: str = "ensemble") -> np.ndarray:
        """Validate an ensemble of this model's states.

        Parameters
        ----------
        x : array_like
            The particles, shape (N, dim_x).
        what : str
            The name used in the error message.

        Returns
        -------
        numpy.ndarray
            ``x`` as finite float64.

        Raises
        ------
        ValueError
            A wrong shape or a non-finite value.
        """
        return check_array(x, self.dim_x, what)

    def simulate_truth(self, n_steps: int, rng) -> tuple[np.ndarray, np.ndarray]:
        """Simulate a true trajectory and its observations, every model output checked.

        Parameters
        ----------
        n_steps : int
            Number of analysis steps T.
        rng : numpy.random.Generator or torch.Generator
            The only source of randomness.

        Returns
        -------
        truth : numpy.ndarray
            The states at times 0..T, shape (T+1, n).
        observations : numpy.ndarray
            The observations at times 1..T, shape (T, m).

        Raises
        ------
        genfilter.errors.ModelOutputError
            A model function returned the wrong shape, type or a non-finite value.
        """
        x = np.empty((n_steps + 1, self.dim_x))
        y = np.empty((n_steps, self.dim_y))
        x0 = np.asarray(self.sample_truth_initial(rng), dtype=np.float64).reshape(-1)
        x[0] = model_output(x0[None, :], (1, self.dim_x), f"model {self.name!r}: sample_truth_initial")[0]
        for t in range(n_steps):
            x[t + 1] = checked_transition(self, x[t:t + 1], rng, t + 1, truth=True)[0]
            y[t] = checked_observe(self, x[t + 1:t + 2], rng, t + 1)[0]
        return x, y


def model_output(value, shape: tuple[int, int], what: str) -> np.ndarray:
    """A model function's output as a finite float64 array of exactly ``shape``, else
    :class:`ModelOutputError` naming the function and step (``what``)."""
    if np.iscomplexobj(value):
        raise ModelOutputError(f"{what} returned complex values")
    arr = check_array(value, shape[1], what, rows=shape[0], error=ModelOutputError)
    return arr


def checked_transition(model, x, rng, t: int, *, truth: bool = False) -> np.ndarray:
    """``model.transition`` (or ``transition_truth``) of ``x`` at step ``t``, its output checked."""
    fn = model.transition_truth if truth else model.transition
    with np.errstate(over="ignore", invalid="ignore"):
        out = fn(x, rng)
    if truth:
        own = type(model).transition_truth is not StateSpaceModel.transition_truth
        own = own and getattr(model, "_trans_truth", True) is not None   # FunctionModel without one
        name = "transition_truth" if own else "transition (simulating the truth)"
    else:
        name = "transition"
    return model_output(out, x.shape, f"model {model.name!r}: {name} at step {t}")


def checked_observe(model, x, rng, t: int) -> np.ndarray:
    """``model.observe`` of ``x`` at step ``t``, its output checked (a 1-D output of a scalar observation
    becomes a column)."""
    with np.errstate(over="ignore", invalid="ignore"):
        out = model.observe(x, rng)
    if np.ndim(out) == 1 and model.dim_y == 1 and len(x) > 1:
        out = np.asarray(out)[:, None]
    return model_output(out, (len(x), model.dim_y), f"model {model.name!r}: observe at step {t}")


def checked_log_likelihood(model: StateSpaceModel) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """``model.log_likelihood`` with its output checked: shape (N,), real, no NaN (-inf allowed)."""
    def ll(y, x):
        out = np.asarray(model.log_likelihood(y, x))
        what = f"model {model.name!r}: log_likelihood"
        if np.iscomplexobj(out) or out.dtype == object:
            raise ModelOutputError(f"{what} must return real numbers, got dtype {out.dtype}")
        out = out.astype(np.float64)
        if out.shape != (len(x),):
            raise ModelOutputError(f"{what} must return shape ({len(x)},), got {out.shape}")
        if np.isnan(out).any() or np.isposinf(out).any():
            raise ModelOutputError(f"{what} returned NaN or +inf for {int(np.sum(~np.isfinite(out) & (out != -np.inf)))}"
                                   " particle(s)")
        return out
    return ll


def check_model_numbers(owner: str, *, positive: dict | None = None, finite: dict | None = None,
                        n_steps=None) -> int | None:
    """Validate a model's constructor arguments: ``positive`` values finite and > 0, ``finite``
    values finite (scalars or arrays), ``n_steps`` an integer >= 1 (returned)."""
    for key, val in (positive or {}).items():
        if isinstance(val, bool) or not isinstance(val, (int, float, np.integer, np.floating)) \
                or not math.isfinite(val) or not val > 0:
            raise ValueError(f"{owner}: {key} must be a finite number > 0, got {val!r}")
    for key, val in (finite or {}).items():
        arr = np.asarray(val, dtype=np.float64) if val is not None else np.zeros(1)
        if not np.isfinite(arr).all():
            raise ValueError(f"{owner}: {key} must be finite, got {val!r}")
    if n_steps is not None:
        return check_int(n_steps, f"{owner}: n_steps", lo=1)
    return None


class FunctionModel(StateSpaceModel):
    """A model built from plain vectorised functions: :func:`from_functions` documents its parameters."""

    def __init__(self, *, dim_x: int, dim_y: int, sample_initial: Callable, transition: Callable,
                 observe: Callable | None = None, log_likelihood: Callable | None = None,
                 transition_truth: Callable | None = None, sample_truth_initial: Callable | None = None,
                 h: Callable | None = None, obs_std=None, obs_cov=None, state_positions=None,
                 obs_positions=None, period: float | None = None,
                 n_steps: int = 20, name: str = "custom") -> None:
        dim_x, dim_y = check_int(dim_x, "from_functions: dim_x", lo=1), check_int(dim_y, "from_functions: dim_y", lo=1)
        n_steps = check_model_numbers("from_functions", n_steps=n_steps)
        self.dim_x, self.dim_y, self.n_steps, self.name = dim_x, dim_y, n_steps, name
        cov = None
        if h is not None or obs_std is not None or obs_cov is not None:
            if h is None:
                raise ValueError("from_functions: obs_std/obs_cov declare y = h(x) + N(0, R) and need h as well")
            if observe is not None or log_likelihood is not None:
                raise ValueError("from_functions: with h and obs_std/obs_cov, observe and log_likelihood are "
                                 "derived; give one or the other")
            cov = as_covariance(obs_std, obs_cov, dim_y, "from_functions")
            observe, log_likelihood = self._gaussian_observe, self._gaussian_log_likelihood
            self._chol = np.linalg.cholesky(cov)
        for key, fn in (("sample_initial", sample_initial), ("transition", transition), ("observe", observe)):
            if not callable(fn):
                raise ValueError(f"from_functions: {key} must be a callable, got {type(fn).__name__}"
                                 + (" (or declare h with obs_std or obs_cov)" if key == "observe" else ""))
        self._init, self._trans, self._obs = sample_initial, transition, observe
        self._ll, self._trans_truth, self._init_truth = log_likelihood, transition_truth, sample_truth_initial
        self._h = h
        self._structure = Structure.checked(dim_x, dim_y, h=self._checked_h if h is not None else None,
                                            obs_cov=cov, state_positions=state_positions,
                                            obs_positions=obs_positions, period=period, owner="from_functions")

    def _checked_h(self, x):
        return model_output(self._h(x), (len(x), self.dim_y), f"model {self.name!r}: h")

    def _gaussian_observe(self, x, rng):
        hx = self._checked_h(np.asarray(x, dtype=np.float64))
        return hx + standard_normal(rng, hx.shape) @ self._chol.T

    def _gaussian_log_likelihood(self, y, x):
        r = np.asarray(y, dtype=np.float64)[None, :] - self._checked_h(np.asarray(x, dtype=np.float64))
        w = np.linalg.solve(self._chol, r.T)
        return -0.5 * np.sum(w * w, axis=0)

    def structure(self) -> Structure:
        return self._structure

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
    """Build a model from plain vectorised functions (keyword arguments only).

    Parameters
    ----------
    dim_x, dim_y : int
        State and observation dimensions.
    sample_initial, transition : callable
        ``sample_initial(N, rng) -> (N, n)``; ``transition(x, rng) -> (N, n)``: one interval, with noise.
    observe, log_likelihood, h, obs_std, obs_cov : optional
        ``observe(x, rng) -> (N, m)`` and ``log_likelihood(y, x) -> (N,)`` (enables SIR and SIR references);
        or, deriving both, ``y = h(x) + N(0, R)`` with ``R = diag(obs_std**2)`` or ``obs_cov``.
    state_positions, obs_positions, period : optional
        Positions of the coordinates and observations, a periodic length: for localisation.
    transition_truth, sample_truth_initial, n_steps, name : optional
        Other dynamics for the truth, its initial state, the default horizon and a label.

    Returns
    -------
    FunctionModel

    Raises
    ------
    ValueError
        A missing or non-callable function, a bad covariance or positions of the wrong size.
    """
    return FunctionModel(**kwargs)
