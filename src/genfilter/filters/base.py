"""The filter interface: one analysis step turns a forecast ensemble into posterior samples.

Every filter is built by :func:`genfilter.filters.make` and answers
``assimilate(x_forecast, y_simulated, y_observed, log_likelihood=None) -> x_analysis``
(paper eq. 4b). ``assimilate`` validates its input and counts analysis steps; a subclass
implements only :meth:`Filter._analysis` (or, for learned filters, ``build``/``fit``/``transport``
of :class:`genfilter.filters.learned.LearnedFilter`).
"""
from __future__ import annotations

import abc
from typing import Any, Callable, ClassVar

import numpy as np

from ..models.base import check_array
from ..params import Params

__all__ = ["Filter", "NonFiniteError", "resolve_device"]


class NonFiniteError(FloatingPointError):
    """Training or transport produced NaN/inf; the message names the filter and analysis step."""


def resolve_device(device: str | None) -> str:
    """'cpu', 'cuda', 'cuda:K' or 'auto' (CUDA when available) -> a torch device string."""
    import torch

    if device in (None, "auto"):
        return "cuda" if torch.cuda.is_available() else "cpu"
    device = str(device)
    if device == "cpu":
        return device
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r} requested but no CUDA device is available; use device='cpu'")
        return device
    raise ValueError(f"device must be 'cpu', 'cuda', 'cuda:K' or 'auto', got {device!r}")


def _as_2d(a, what: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f"{what} must be a 2-D array (N, dim) with particles as rows, got shape {arr.shape}")
    return check_array(arr, arr.shape[1], what, min_rows=2)


class Filter(abc.ABC):
    """Base class of every filter. Subclasses set ``name`` and ``Params`` and implement ``_analysis``.

    ``seed`` fixes every random draw of the filter (network initialisation, mini-batches,
    perturbations, resampling): the same seed gives bit-identical results on the CPU.
    """

    name: ClassVar[str]
    Params: ClassVar[type[Params]]
    requires_likelihood: ClassVar[bool] = False

    def __init__(self, *, device: str = "cpu", seed: int = 0, params: Params | None = None,
                 **overrides: Any) -> None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"{self.name}: seed must be a non-negative integer, got {seed!r}")
        self.params = self.Params.from_overrides(overrides, base=params)
        self.device = resolve_device(device)
        self.seed = int(seed)
        self.reset()

    # -- public ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget all training and restart the random streams from ``seed``."""
        self.step = 0
        self.rng = np.random.default_rng(self.seed)
        self.info: dict[str, Any] = {}
        self._reset()

    def assimilate(self, x_forecast, y_simulated, y_observed,
                   log_likelihood: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None) -> np.ndarray:
        """One analysis step: forecast particles (N, n) and their simulated observations (N, m),
        the realised observation (m,) -> analysis particles (N, n)."""
        x = _as_2d(x_forecast, "x_forecast")
        y_sim = np.asarray(y_simulated, dtype=np.float64)
        if y_sim.ndim == 1 and y_sim.shape[0] == x.shape[0]:  # scalar observations given as (N,)
            y_sim = y_sim[:, None]
        y_sim = _as_2d(y_sim, "y_simulated")
        if y_sim.shape[0] != x.shape[0]:
            raise ValueError(f"y_simulated has {y_sim.shape[0]} rows but x_forecast has {x.shape[0]}")
        y_obs = np.asarray(y_observed, dtype=np.float64).reshape(-1)
        if y_obs.shape != (y_sim.shape[1],):
            raise ValueError(f"y_observed must have shape ({y_sim.shape[1]},), got {np.shape(y_observed)}")
        if not np.all(np.isfinite(y_obs)):
            raise ValueError("y_observed contains NaN or inf")
        if self.requires_likelihood and log_likelihood is None:
            raise ValueError(f"filter {self.name!r} needs log_likelihood(y, x) -> (N,); pass "
                             "log_likelihood=model.log_likelihood")
        self.step += 1
        out = self._analysis(x, y_sim, y_obs, log_likelihood)
        if out.shape != x.shape or not np.all(np.isfinite(out)):
            raise NonFiniteError(f"filter {self.name!r}, analysis step {self.step}: the analysis ensemble "
                                 "contains NaN or inf")
        return out

    def __repr__(self) -> str:
        items = ", ".join(f"{k}={v!r}" for k, v in self.params.as_dict().items())
        return f"{self.name}({items})"

    # -- for subclasses -------------------------------------------------------------------------
    def _reset(self) -> None:
        """Clear subclass state (networks, optimisers); called by :meth:`reset`."""

    @abc.abstractmethod
    def _analysis(self, x: np.ndarray, y: np.ndarray, y_obs: np.ndarray,
                  log_likelihood: Callable | None) -> np.ndarray:
        """Validated float64 inputs -> analysis ensemble of the same shape as ``x``."""
