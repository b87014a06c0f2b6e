"""Common machinery of the learned-transport filters (paper ``sec:transport`` and ``sec:tuning``).

From the pairs ``(Y^i, X^i)`` and a fresh permutation ``X̄`` a filter learns a triangular
transport from ``P_Y ⊗ P_X`` to ``P_{Y,X}`` and pushes each forecast particle through
``T(y_obs, .)``. This class does what every such filter shares:

* standardises ``x`` and ``y`` with the ensemble mean and standard deviation of each analysis
  step, so networks see unit-scale inputs on every model;
* runs the two training regimes: ``spinup_iters`` from scratch at the first analysis step, and
  ``online_iters`` warm-started from the previous step's weights later on (``online_iters = 0``
  freezes the spin-up network); budget levels 0, 1, 4, 16 map to ``online_iters`` through
  ``online_iters_per_level``;
* seeds network initialisation and every mini-batch draw from ``seed``, and times training and
  transport separately (with CUDA synchronisation) into ``self.info``.

A subclass implements :meth:`build` (make networks for given dimensions), :meth:`fit` (train for
a number of iterations on standardised tensors) and :meth:`transport` (standardised forecast
particles at ``y_obs`` -> standardised analysis particles), and nothing else.
"""
from __future__ import annotations

import abc
import copy
import dataclasses
import math
import time
import warnings
from typing import Any, ClassVar

import numpy as np
import torch

from ..._torch import synchronize
from ..._validate import check_int
from ...errors import ExtrapolationWarning
from ...gaussianity import GaussianityTest, gaussianity
from ...nn.pairs import independent_pairs
from ...nn.train import EarlyStopping
from ...params import Dim, Params
from ...structure import Structure
from ..base import Filter
from ..enkf import declared_gain, ensemble_gain
from ..localization import gaspari_cohn
from .committee import committee_analysis
from .params import BUDGET_LEVELS, ONLINE_SPACE
from .projection import EXTRAPOLATION_WARN, _beyond_range, _keep_determined, _pair_regression
from .sizing import _call_size_rule, sized_settings
from .spinup_cache import active_store, spinup_key
from .standardize import Standardizer, _safe_std

__all__ = ["LearnedFilter", "linear_share", "LINEAR_SHARE"]

# Where the first pairs are not Gaussian, "auto" still decorrelates when the regression on y explains at
# least this share of the forecast's variance (averaged over coordinates): Lorenz-63 all observed
# (l63-sakov2012) about 0.75–0.83 at its first analysis over 5 seeds, where decorrelated pairs halve FMF's
# error; the problems where the regression folds the posterior instead, 0.32 (Lorenz-63, x_3 observed)
# and 0.00–0.01 (quadratic). See the notes page on Gaussian posteriors.
LINEAR_SHARE = 0.5


def linear_share(x: np.ndarray, y: np.ndarray) -> float:
    """The share of the forecast's variance that the linear regression of x on y explains, averaged over
    the coordinates with spread, adjusted for the m fitted slopes: ``1 − mean(var(x − K y) / var(x)) ·
    (N − 1) / (N − 1 − m)`` (1: the observations fix x linearly; 0 where N ≤ m + 1, whose in-sample
    regression is exact whatever the law, and below 0 where y says nothing)."""
    N, m = y.shape
    var = x.var(axis=0)
    live = var > 0
    if not live.any() or N - 1 - m <= 0:
        return 0.0
    residual = (x - y @ ensemble_gain(x, y).T).var(axis=0)
    return float(1.0 - np.mean(residual[live] / var[live]) * (N - 1) / (N - 1 - m))


class LearnedFilter(Filter):
    """Base class of OTF, KRF, FMF, SIF and SBF (see the module docstring)."""

    online_iters_per_level: ClassVar[int] = 16
    has_budget = True
    # The tuning's search spaces: "stage1" the spin-up's architecture and training,
    # "stage2" the online optimiser. Ranges are bounded so one trial costs at most a few default runs.
    search_space: ClassVar[dict[str, dict[str, Dim]]] = {"stage1": {}, "stage2": ONLINE_SPACE}

    def __init__(self, *, device: str = "cpu", seed: int = 0, params: Params | None = None,
                 budget: int | None = None, **overrides: Any) -> None:
        if budget is not None:
            budget = check_int(budget, f"{self.name}: budget level (paper levels {BUDGET_LEVELS})", lo=0)
            if "online_iters" in overrides:
                raise ValueError(f"{self.name}: give either budget or online_iters, not both")
            overrides["online_iters"] = self.online_iters_per_level * budget
        super().__init__(device=device, seed=seed, params=params, **overrides)
        # a preset is a complete setting: every field counts as given
        self.explicit = (frozenset(f.name for f in dataclasses.fields(self.params)) if params is not None
                         else frozenset(overrides))
        self.nominal = self.params
        self.resolved = False   # True for a committee's member (committee.make_member), whose settings are not re-sized

    # -- size-following settings ----------------------------------------------------------------
    @classmethod
    def size_rule(cls, base: Params, dim_x: int, dim_y: int, n_particles: int,
                  given: frozenset[str] = frozenset()) -> dict[str, Any]:
        """Settings for a problem of state dimension ``dim_x``, observation dimension ``dim_y`` and
        ``n_particles`` pairs, from the nominal settings ``base`` (see :func:`sized_settings`).

        ``given`` names the settings the user gave (their values are in ``base``). :meth:`configure`
        drops the rule's value for each of them anyway; a rule reads ``given`` where its settings come
        as a package, so that a setting given alone does not leave the others at the package's values
        (OTF's tanh and its widths, the interpolants' field and its width)."""
        rule = sized_settings(base, dim_x, dim_y, n_particles, widths=cls.sized_widths, longer=cls.sized_longer,
                              larger_batch=cls.sized_batch)
        keep = set(cls.sized_widths) | ({"spinup_iters"} if cls.sized_length else set()) \
            | ({"batch_size"} if cls.sized_batch else set()) \
            | ({"online_batch_size"} if cls.sized_online else set()) \
            | ({"online_lr"} if cls.sized_online_lr else set())
        return {k: v for k, v in rule.items() if k in keep}

    # What the rule may set: a filter declares it (a user's filter gets no rule unless it does,
    # since what its iterations and widths mean is its own).
    sized_widths: ClassVar[tuple[str, ...]] = ()   # the widths the rule scales
    sized_length: ClassVar[bool] = False           # whether it sets spinup_iters
    sized_longer: ClassVar[bool] = False           # whether that length grows with n + m (above N = 10^3)
    # whether the mini-batch grows with n + m: True above N = 10^3 (as the pairs allow); "trajectories"
    # with n + m or sqrt(N / 10^3) at every N (trajectory_growth)
    sized_batch: ClassVar[bool | str] = False
    sized_online: ClassVar[bool] = False           # whether it sets online_batch_size
    sized_online_lr: ClassVar[bool] = False        # whether it sets online_lr

    def configure(self, dim_x: int, dim_y: int, n_particles: int) -> Params:
        """Resolve ``sizing="auto"`` for this problem: every setting the user did not give (by
        override or preset) takes the value of :meth:`size_rule`. Called by ``run`` before the
        first step (so records hold the resolved settings) and by the first analysis otherwise."""
        if self.resolved:   # a committee member: the settings are its filter's, already resolved
            return self.params
        rule = {} if self.nominal.sizing == "fixed" else _call_size_rule(self, dim_x, dim_y, n_particles)
        self.params = self.nominal.replace(**{k: v for k, v in rule.items() if k not in self.explicit})
        return self.params

    # -- shared driver --------------------------------------------------------------------------
    def _reset(self) -> None:
        self.built = False
        self.others: list[LearnedFilter] = []   # a committee's other members (members > 1), made at the first analysis
        self.gen = torch.Generator(device=self.device).manual_seed(self.seed)
        self.dims: tuple[int, int] | None = None
        self.decorrelated: bool | None = None   # decided at the first analysis (_decide_decorrelation)
        self.linear_route = False   # decorrelated because the regression explains most of the variance
        self.gaussianity: GaussianityTest | None = None
        self.fixed_x: torch.Tensor | None = None   # this step's coordinates without spread (Standardizer)
        # this step's (gain, residual std) of the standardised pairs where kernel="regression" (smooth_pairs)
        self.pair_regression: tuple[torch.Tensor, torch.Tensor] | None = None

    def tensor(self, a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a, dtype=np.float32), device=self.device)

    def _analysis(self, x, y, y_obs, log_likelihood):
        """The filter's analysis, or with ``members = K > 1`` the committee's (:mod:`.committee`)."""
        return committee_analysis(self, x, y, y_obs, log_likelihood)

    def _member_analysis(self, x, y, y_obs, log_likelihood):
        """One filter's analysis: standardise, train (spin-up or warm start), transport, map back."""
        n, m = x.shape[1], y.shape[1]
        if self.dims is not None and self.dims != (n, m):
            raise ValueError(f"{self.name}: dimensions changed from {self.dims} to {(n, m)}; call reset()")
        respun = self._left_gaussian(x, y)
        if respun:   # the network's input changes meaning (u becomes x): train afresh
            self.built = False
        spinup = not self.built
        if spinup:   # from the written settings: the same result as run's own call, or the data's size
            self.configure(n, m, x.shape[0])
            self.decorrelated = False if respun else self._decide_decorrelation(x, y)
        p = self.params
        gain = self.decorrelation_gain(x, y) if self.decorrelated else None
        x_forecast = x
        if gain is not None:
            x = x - y @ gain.T
        std = Standardizer(x, y)
        self.fixed_x = torch.as_tensor(std.fixed_x, device=self.device)
        x_std, y_std = std.x(x), std.y(y)
        xs, ys, yo = self.tensor(x_std), self.tensor(y_std), self.tensor(std.y(y_obs[None, :]))
        xs_fit, ys_fit = xs, ys
        if p.obs_draws > 1:   # the training pairs: each particle with its own y and M - 1 fresh draws
            xd, yd = self._more_draws(x_forecast, y, gain)
            xs_fit, ys_fit = self.tensor(std.x(xd)), self.tensor(std.y(yd))
        self.pair_regression = (_pair_regression(x_std, y_std, self.tensor)
                                if getattr(p, "kernel", "isotropic") == "regression" else None)
        iters = p.spinup_iters if spinup else p.online_iters
        store = active_store() if spinup else None
        key = spinup_key(self, xs_fit, ys_fit) if store is not None else None
        if key is not None and key in store:
            state, log, seconds = store[key]
            self.__dict__.update(copy.deepcopy(state))
            t1 = time.perf_counter()
            t0 = t1 - seconds
        else:
            if spinup:
                with torch.random.fork_rng(devices=[self.device] if self.device.startswith("cuda") else []):
                    torch.manual_seed(self.seed)
                    self.build(n, m)
                self.built, self.dims = True, (n, m)
            synchronize(self.device)
            t0 = time.perf_counter()
            log = self.fit(xs_fit, ys_fit, iters=iters, spinup=spinup) or {}
            synchronize(self.device)
            t1 = time.perf_counter()
            if key is not None:
                state = {k: v for k, v in self.__dict__.items() if k not in ("params", "info")}
                store[key] = (copy.deepcopy(state), log, t1 - t0)
        self.transport_info: dict[str, Any] = {}  # a subclass may record transport diagnostics here
        with torch.no_grad():
            xa = self.transport(xs, ys, yo)
        synchronize(self.device)
        t2 = time.perf_counter()
        out = xa.detach().cpu().double().numpy()  # Filter.assimilate checks finiteness and divergence
        self.standardizer = std
        beyond = _beyond_range(ys, yo)
        self.info = {"spinup": spinup, "iters": iters, "train_seconds": t1 - t0,
                     "transport_seconds": t2 - t1, "decorrelated": self.decorrelated, "y_obs_beyond": beyond,
                     **log, **self.transport_info}
        if beyond > EXTRAPOLATION_WARN:
            warnings.warn(f"{self.where()}, analysis step {self.step}: the observation lies {beyond:.2g} spreads beyond "
                          "the range of the simulated observations; the learned map extrapolates there",
                          ExtrapolationWarning, stacklevel=3)
        if spinup and self.gaussianity is not None:
            self.info.update({f"gaussianity_{k}": v for k, v in self.gaussianity.as_dict().items()})
        if spinup and self.linear_route:
            self.info["linear_route"] = True
        if respun:
            self.info["respun"] = True
        xa = std.x_inverse(out)
        if gain is not None:
            xa = xa + y_obs @ gain.T
        # A coordinate without spread in the forecast has a point-mass prior, and so a point-mass
        # posterior at the same value: the networks' displacement there is noise (KRF spread a fixed
        # coordinate over 0.5 units, and the range check rightly called every learned analysis diverged).
        fixed = _safe_std(x_forecast)[1]
        xa[:, fixed] = x_forecast[:, fixed]
        _keep_determined(xa, x_forecast, y, y_obs, gain)
        return xa

    def _more_draws(self, x: np.ndarray, y: np.ndarray, gain: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """``obs_draws = M`` pairs per particle: (x^i, y^i) and M − 1 fresh ``y = h(x^i) + N(0, R)`` from the
        declared observation model (from the filter's seed and step), decorrelated by the same gain."""
        structure = self.declared("obs_draws > 1")
        M, N = self.params.obs_draws, x.shape[0]
        rng = np.random.default_rng([self.seed, self.step, 7919])
        hx = np.asarray(structure.h(x), dtype=np.float64)
        chol = np.linalg.cholesky(np.asarray(structure.obs_cov, dtype=np.float64))
        fresh = hx[None] + rng.standard_normal((M - 1, N, hx.shape[1])) @ chol.T
        yd = np.concatenate([y[None], fresh]).reshape(M * N, -1)
        xd = np.tile(x, (M, 1))
        return (xd if gain is None else xd - yd @ gain.T), yd

    def decorrelation_gain(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The gain K of ``u = x − K y``: the ensemble's regression of x on y (or the declared one). A filter
        whose map is local tapers it by Gaspari–Cohn at :meth:`local_taper` (the far entries of a sampled
        gain are noise that a local map cannot undo)."""
        if self.params.gain == "declared":
            structure = self.declared("gain='declared'")
            gain = declared_gain(x, np.asarray(structure.h(x), dtype=np.float64), structure.obs_cov)
        else:
            gain = ensemble_gain(x, y)
        half = self.local_taper()
        if half is not None:
            gain = gain * gaspari_cohn(self.located().distances(), half)
        return gain

    def declared(self, what: str) -> Structure:
        """The declared structure, which ``what`` needs to hold ``y = h(x) + N(0, R)``."""
        structure = getattr(self, "structure", None)
        if structure is None or not structure.gaussian:
            raise ValueError(f"{self.name}: {what} needs a model that declares y = h(x) + N(0, R)")
        return structure

    def is_local(self) -> bool:
        """Whether the map is local (``local=True``; the interpolants say it by ``field="local"``)."""
        return bool(getattr(self.params, "local", False))

    def local_taper(self) -> float | None:
        """The half-width of the decorrelation gain's taper where the map is local (``gain_radius``, or
        half the radius), else None (global)."""
        p = self.params
        return (p.gain_radius or p.radius / 2.0) if self.is_local() else None

    def neighbourhood_tables(self) -> tuple[np.ndarray, np.ndarray] | None:
        """A local map's (x_table, y_table) at ``radius`` (:meth:`Structure.neighbourhoods`), else None."""
        return self.located().neighbourhoods(self.params.radius) if self.is_local() else None

    def located(self) -> Structure:
        """The declared structure, which a local map needs positions in."""
        structure = getattr(self, "structure", None)
        if structure is None or not structure.located:
            raise ValueError(f"{self.name}: a local map needs a model that declares state_positions and "
                             "obs_positions (see StateSpaceModel.structure)")
        return structure

    def _decide_decorrelation(self, x: np.ndarray, y: np.ndarray) -> bool:
        """``decorrelate`` as given, or for "auto": whether the first pairs look jointly Gaussian, or
        else whether the observations' linear regression explains most of the forecast's variance
        (:func:`linear_share` ≥ ``LINEAR_SHARE``). Then the map starts where the EnKF ends and learns
        only what the regression leaves; decided once, held for the run (``self.linear_route``)."""
        self.gaussianity, self.linear_route = None, False
        if self.params.decorrelate != "auto":
            return bool(self.params.decorrelate)
        if self._test_pairs(x, y).gaussian:
            return True
        self.linear_route = linear_share(x, y) >= LINEAR_SHARE
        return self.linear_route

    def _left_gaussian(self, x: np.ndarray, y: np.ndarray) -> bool:
        """Under "auto", whether the pairs of a later step no longer look Gaussian while the filter
        transports u = x − K y. Then decorrelation ends for the rest of the run and the network is
        trained afresh on x: a first forecast can look Gaussian (a narrow initial law) and the
        posterior stop being so later (``lorenz63-euler``). One-way, since the warm-started network's
        input must keep its meaning, and at a level of 10⁻⁵ per step, so that a long Gaussian run
        rarely leaves by chance."""
        if not (self.built and self.decorrelated and self.params.decorrelate == "auto") or self.linear_route:
            return False
        return not self._test_pairs(x, y).gaussian

    def _test_pairs(self, x: np.ndarray, y: np.ndarray) -> GaussianityTest:
        """The Gaussianity test of the joint pairs, kept for ``info``."""
        self.gaussianity = gaussianity(np.hstack([x, y]))
        return self.gaussianity

    # -- helpers for subclasses -----------------------------------------------------------------
    def kernel_smooth(self, v: torch.Tensor, h: float) -> torch.Tensor:
        """``√(1−h²) v + h ξ`` (ξ standard normal, from the filter's generator): a kernel-smoothed draw
        that keeps each standardised coordinate's mean and variance."""
        return math.sqrt(1.0 - h * h) * v + h * torch.randn(v.shape, generator=self.gen, device=self.device)

    def smooth_pairs(self, x: torch.Tensor, y: torch.Tensor, h_x: float, h_y: float
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        """Kernel-smoothed joint pairs (standardised) at bandwidths ``h_x`` and ``h_y`` (0: that half as it is).

        ``kernel="isotropic"``: each coordinate becomes ``√(1−h²) v + h ξ`` (:meth:`kernel_smooth`), which
        keeps every coordinate's mean and variance and shrinks the correlations by ``1 − h²``: a posterior
        much narrower than x's spread is widened by ``h`` times that spread.
        ``kernel="regression"``: y as above, and ``x̃ = K ỹ + √(1−h_x²) u + h_x s ξ`` for the residual
        ``u = x − K y`` of the pairs' linear regression (gain ``K``, residual std ``s`` per coordinate, from
        this step's whole ensemble). The kernel then smooths only what the regression leaves: a Gaussian
        joint keeps its law (at ``h_x = h_y``: means and covariance), and a conditional is widened by ``h_x``
        times its residual spread. With ``K = 0`` the two kernels are the same."""
        if self.pair_regression is None:
            return (self.kernel_smooth(x, h_x) if h_x > 0 else x), (self.kernel_smooth(y, h_y) if h_y > 0 else y)
        gain, spread = self.pair_regression
        u = x - y @ gain.T
        if h_x > 0:   # x's draws first, as the isotropic kernel's: with K = 0 the two are the same draw for draw
            u = math.sqrt(1.0 - h_x * h_x) * u + h_x * spread * torch.randn(u.shape, generator=self.gen,
                                                                            device=self.device)
        y_s = self.kernel_smooth(y, h_y) if h_y > 0 else y
        return u + y_s @ gain.T, y_s

    def batch_indices(self, n: int, size: int) -> torch.Tensor:
        """``size`` (capped at n) distinct random indices in [0, n) from the filter's generator."""
        size = min(size, n)
        return torch.randperm(n, generator=self.gen, device=self.device)[:size]

    def independent_pairs(self, x: torch.Tensor, y: torch.Tensor, size: int):
        """A mini-batch ``(x_joint, y, x_bar)``: joint pairs and an independent source draw.

        ``x_bar`` is drawn with fresh indices, independently of the joint pair's index, so it is
        never paired with its own observation (that would break the conditioning).
        """
        i, j = independent_pairs(x.shape[0], size, self.gen)
        return x[i], y[i], x[j]

    def holdout_split(self, n: int, spinup: bool) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Indices (fit, held out) of n pairs when the spin-up keeps some aside (``holdout > 0``,
        at least 2 pairs on each side), else None: online steps always fit every pair."""
        frac = getattr(self.params, "holdout", 0.0)
        held = int(round(frac * n))
        if not spinup or held < 2 or n - held < 2:
            return None
        perm = torch.randperm(n, generator=self.gen, device=self.device)
        return perm[held:], perm[:held]

    def early_stopping(self, validate, iters: int, *modules: torch.nn.Module) -> EarlyStopping:
        """The stopping rule of :class:`HoldoutParams` for a spin-up of ``iters`` iterations."""
        p = self.params
        return EarlyStopping(validate, every=max(1, iters // p.holdout_checks), patience=p.patience,
                             modules=tuple(m for m in modules if m is not None))

    @staticmethod
    def stopping_log(stop: EarlyStopping | None) -> dict[str, Any]:
        """What a held-out spin-up reports in ``info``: iterations run, the kept ones, the best loss."""
        if stop is None:
            return {}
        return {"stopped_at": stop.stopped_at, "best_at": stop.best_at, "holdout_loss": stop.best}

    # -- the three abstract pieces --------------------------------------------------------------
    @abc.abstractmethod
    def build(self, dim_x: int, dim_y: int) -> None:
        """Create networks for these dimensions (called once, under the filter's seed)."""

    @abc.abstractmethod
    def fit(self, x: torch.Tensor, y: torch.Tensor, *, iters: int, spinup: bool) -> dict | None:
        """Train for ``iters`` iterations on standardised pairs ``(x, y)``; return diagnostics."""

    @abc.abstractmethod
    def transport(self, x: torch.Tensor, y: torch.Tensor, y_obs: torch.Tensor) -> torch.Tensor:
        """Standardised forecast ``x`` (with own simulated ``y``) at ``y_obs`` (1, m) -> analysis."""
