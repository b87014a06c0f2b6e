"""The filter interface: one analysis step turns a forecast ensemble into posterior samples.

Every filter is built by :func:`genfilter.filters.make` and answers
``assimilate(x_forecast, y_simulated, y_observed, log_likelihood=None) -> x_analysis``
(paper ``eq:particle-analysis``). ``assimilate`` validates its input and counts analysis steps; a subclass
implements only :meth:`Filter._analysis` (or, for learned filters, ``build``/``fit``/``transport``
of :class:`genfilter.filters.learned.LearnedFilter`).
"""
from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, Callable, ClassVar

import numpy as np

from .._torch import resolve_device
from .._validate import check_array
from ..errors import DivergenceError, NonFiniteError
from ..params import Params, param
from ..structure import Structure

__all__ = ["Filter", "FilterParams", "NonFiniteError", "DivergenceError", "resolve_device", "divergence_check"]


DEFAULT_DIVERGENCE = 10.0


@dataclass(frozen=True, kw_only=True)
class FilterParams(Params):
    """Settings every filter has; a filter's own ``Params`` subclasses it (``owner`` names the filter).

    Each setting is a :func:`genfilter.params.param` field with its range and a one-line doc, which
    the CLI's ``--set`` and the filter pages of the user guide read.

    Parameters
    ----------
    divergence : float
        The bound of :func:`divergence_check`, in forecast std (0: off).
    inflation : float
        Multiplicative inflation of the forecast anomalies (1: none).
    additive_inflation : float
        Std of Gaussian noise added to every forecast coordinate (0: none).

    Raises
    ------
    ValueError
        A value outside its range or of the wrong type.
    """

    divergence: float = param(DEFAULT_DIVERGENCE, lo=0.0, hi=1e9,
                              doc="DivergenceError when an analysis particle lies beyond the forecast range by "
                                  "more than this many forecast std (per coordinate), or, in a scored run, the "
                                  "aa-SW2 exceeds this many reference posterior std (0 = off)")
    inflation: float = param(1.0, lo=1.0, hi=10.0, keyless_default=True,
                             doc="multiplicative inflation of the forecast anomalies, applied in the cycle before "
                                 "the forecast's observations are simulated (1 = none)")
    additive_inflation: float = param(0.0, lo=0.0, hi=1e6, keyless_default=True,
                                      doc="std of Gaussian noise added to every forecast coordinate in the cycle, "
                                          "after the multiplicative inflation (0 = none)")


def divergence_check(x_forecast: np.ndarray, x_analysis: np.ndarray, factor: float, where: str) -> None:
    """Refuse an analysis that left the range of its forecast by far.

    A posterior lies inside its prior's support, so a map that sends particles far outside it has
    diverged even when the values are finite.

    Parameters
    ----------
    x_forecast, x_analysis : numpy.ndarray
        The ensembles before and after the analysis, shape (N, n).
    factor : float
        The allowed distance beyond ``[min, max]`` of each forecast coordinate, in forecast std
        (0 or less: no check).
    where : str
        The filter and step, for the message.

    Raises
    ------
    DivergenceError
        Some analysis coordinate lies beyond ``factor`` forecast std outside the forecast range.
    """
    if factor <= 0:
        return
    lo, hi, sd = x_forecast.min(0), x_forecast.max(0), x_forecast.std(0)
    scale = np.maximum(sd, 1e-12 * np.maximum(1.0, np.abs(x_forecast).max(0)))
    beyond = np.maximum(x_analysis - hi, lo - x_analysis) / scale      # in forecast std, per entry
    worst = float(np.max(beyond))
    if worst > factor:
        i, k = np.unravel_index(int(np.argmax(beyond)), beyond.shape)
        n_bad = int(np.sum((beyond > factor).any(axis=1)))
        raise DivergenceError(f"{where}: the analysis diverged: {n_bad} particle(s) beyond the forecast range by "
                              f"more than {factor:g} forecast std (worst: particle {i}, coordinate {k + 1} at "
                              f"{x_analysis[i, k]:.4g}, forecast range [{lo[k]:.4g}, {hi[k]:.4g}], std "
                              f"{sd[k]:.3g}); raise or disable with divergence=0")


def _as_2d(a, what: str) -> np.ndarray:
    return check_array(a, None, what, min_rows=2)


class Filter(abc.ABC):
    """Base class of every filter: subclasses set ``name`` and ``Params`` and implement ``_analysis``.

    ``requires_likelihood`` marks a filter that needs ``log_likelihood``; ``has_budget`` one to
    which an online budget level (0, 1, 4, 16) applies; ``range_checked`` (default True) runs
    :func:`divergence_check` on each analysis. The recipe is in the user guide,
    [Add a filter](../../guide/filters/add.md).

    Parameters
    ----------
    device : str
        ``"cpu"``, ``"cuda"``, ``"cuda:K"`` or ``"auto"`` (see :func:`resolve_device`).
    seed : int
        Fixes every random draw of the filter: the same seed gives bit-identical results on the CPU.
    params : FilterParams, optional
        Settings to start from (a preset's); None starts from the defaults.
    **overrides
        Settings of ``Params`` by name.

    Raises
    ------
    ValueError
        A bad seed, device, or an unknown setting or value.
    """

    name: ClassVar[str]
    Params: ClassVar[type[FilterParams]]
    requires_likelihood: ClassVar[bool] = False
    has_budget: ClassVar[bool] = False
    range_checked: ClassVar[bool] = True

    def __init__(self, *, device: str = "cpu", seed: int = 0, params: Params | None = None,
                 **overrides: Any) -> None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"{self.name}: seed must be a non-negative integer, got {seed!r}")
        self.params = self.Params.from_overrides(overrides, base=params)
        self.device = resolve_device(device)
        self.seed = int(seed)
        self.structure = Structure()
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
        """One analysis step: validate the inputs, count the step, call ``_analysis``, check its output.

        Parameters
        ----------
        x_forecast : array_like
            The forecast particles, shape (N, n).
        y_simulated : array_like
            Their simulated observations, shape (N, m) (or (N,) when m = 1).
        y_observed : array_like
            The realised observation, shape (m,).
        log_likelihood : callable, optional
            ``log_likelihood(y, x) -> (N,)``; required where ``requires_likelihood``.

        Returns
        -------
        numpy.ndarray
            The analysis particles, shape (N, n).

        Raises
        ------
        ValueError
            Inputs of the wrong shape or non-finite, or a missing likelihood.
        NonFiniteError, DivergenceError
            The analysis contains NaN or inf, or left the forecast's range by far.
        """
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
        if out.shape != x.shape:
            raise ValueError(f"{self.where()}: _analysis returned shape {out.shape}, expected {x.shape}")
        if not np.all(np.isfinite(out)):
            raise NonFiniteError(f"{self.where()}, analysis step {self.step}: the analysis ensemble "
                                 "contains NaN or inf")
        if self.range_checked:
            divergence_check(x, out, getattr(self.params, "divergence", DEFAULT_DIVERGENCE),
                             f"{self.where()}, analysis step {self.step}")
        return out

    def inflate(self, x_forecast: np.ndarray) -> np.ndarray:
        """Apply this filter's inflation to a forecast: anomalies scaled by ``inflation``, then
        ``additive_inflation`` noise from the filter's own random stream.

        The cycle calls it before the forecast's observations are simulated, so each pair
        ``(x_i, y_i)`` stays a draw of the joint law of the inflated forecast.

        Parameters
        ----------
        x_forecast : numpy.ndarray
            Shape (N, n).

        Returns
        -------
        numpy.ndarray
            The inflated forecast (``x_forecast`` itself when there is no inflation).
        """
        rho = getattr(self.params, "inflation", 1.0)
        add = getattr(self.params, "additive_inflation", 0.0)
        if rho == 1.0 and add == 0.0:
            return x_forecast
        x = np.asarray(x_forecast, dtype=np.float64)
        if rho != 1.0:
            mean = self._mean(x)
            x = mean + rho * (x - mean)
        if add > 0.0:
            x = x + add * self.rng.standard_normal(x.shape)
        return x

    def _mean(self, x: np.ndarray) -> np.ndarray:
        w = self.weights
        return x.mean(axis=0) if w is None else w @ x

    @property
    def weights(self) -> np.ndarray | None:
        """Normalised weights (N,) of the particles this filter returned last, or None where they are
        equally weighted (every filter but a particle filter that has not resampled)."""
        return None

    @classmethod
    def cannot_run(cls, structure: Structure) -> str | None:
        """Say why this filter cannot run on a model that declares ``structure``.

        Every filter runs from simulated observations alone; the square-root filters need more.

        Parameters
        ----------
        structure : genfilter.structure.Structure
            What the model declares.

        Returns
        -------
        str or None
            The reason, or None where the filter can run.
        """
        return None

    def declare(self, structure: Structure | None) -> None:
        """Tell the filter what the model declares; the cycle calls it before the first step.

        Parameters
        ----------
        structure : genfilter.structure.Structure or None
            ``h`` and ``R``, positions; filters that cannot use them ignore them.
        """
        self.structure = structure if structure is not None else Structure()

    def configure(self, dim_x: int, dim_y: int, n_particles: int) -> Params:
        """Resolve the settings that follow the problem's size; the cycle calls it before the first step.

        The baselines have none: a no-op.

        Parameters
        ----------
        dim_x, dim_y, n_particles : int
            State dimension, observation dimension and ensemble size.

        Returns
        -------
        FilterParams
            The resolved settings (also kept as ``self.params``).
        """
        return self.params

    def where(self) -> str:
        """How messages name this filter.

        Returns
        -------
        str
        """
        return f"filter {self.name!r}"

    def __repr__(self) -> str:
        items = ", ".join(f"{k}={v!r}" for k, v in self.params.as_dict().items())
        return f"{self.name}({items})"

    # -- for subclasses -------------------------------------------------------------------------
    def _reset(self) -> None:
        """Clear subclass state (networks, optimisers); called by :meth:`reset`."""

    @abc.abstractmethod
    def _analysis(self, x: np.ndarray, y: np.ndarray, y_obs: np.ndarray,
                  log_likelihood: Callable | None) -> np.ndarray:
        """The analysis itself, which a subclass implements.

        Parameters
        ----------
        x, y : numpy.ndarray
            Validated float64 forecast particles (N, n) and simulated observations (N, m).
        y_obs : numpy.ndarray
            The realised observation (m,).
        log_likelihood : callable or None
            As given to :meth:`assimilate`.

        Returns
        -------
        numpy.ndarray
            The analysis ensemble, of the shape of ``x``.
        """
