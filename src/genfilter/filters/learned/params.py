"""The settings every learned filter shares: training, networks, time embedding, held-out stopping,
the kernel of the pairs, and the tuning's shared search spaces."""
from __future__ import annotations

from dataclasses import dataclass

from ...nn.mlp import ACTIVATIONS
from ...nn.train import OptimConfig
from ...params import Dim, Params, choice, int_range, log_range, param
from ..base import FilterParams

__all__ = ["BUDGET_LEVELS", "DECORRELATE", "NetParams", "TimeParams", "TrainingParams", "HoldoutParams", "KERNELS",
           "KernelParams", "TRAINING_SPACE", "ONLINE_SPACE"]

BUDGET_LEVELS = (0, 1, 4, 16)
DECORRELATE = ("auto", True, False)


@dataclass(frozen=True, kw_only=True)
class NetParams(Params):
    """Architecture of a residual MLP (``genfilter.nn.ResMLP``): the same meaning in every filter."""

    width: int = param(64, lo=4, hi=8192, doc="hidden width of the residual MLP")
    depth: int = param(2, lo=0, hi=64, doc="number of residual blocks")
    act: str = param("silu", choices=tuple(ACTIVATIONS), doc="activation")
    layernorm: bool = param(False, doc="pre-norm LayerNorm in the residual blocks")


@dataclass(frozen=True, kw_only=True)
class TimeParams(Params):
    """The sinusoidal embedding of artificial time ``τ ∈ [0, 1]`` (``genfilter.nn.TimeEmbedding``)."""

    time_dim: int = param(16, lo=2, hi=1024, doc="size of the sinusoidal time embedding (even)")
    time_scale: float = param(20.0, lo=1e-3, hi=1e4, doc="highest angular frequency of the time embedding")
    time_max_period: float = param(50.0, lo=1.0, hi=1e5, doc="ratio of highest to lowest time frequency")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.time_dim % 2:
            raise ValueError(f"{self._owner()}: parameter 'time_dim' = {self.time_dim!r} is invalid; "
                             "allowed: an even integer")


@dataclass(frozen=True, kw_only=True)
class TrainingParams(FilterParams):
    """Training settings shared by every learned filter (extend with architecture fields)."""

    spinup_iters: int = param(2000, lo=0, hi=10**7, doc="optimizer iterations at the first analysis step")
    online_iters: int = param(64, lo=0, hi=10**7, doc="optimizer iterations at each later step (warm start)")
    lr: float = param(1e-3, lo=1e-8, hi=1.0, doc="spin-up learning rate")
    online_lr: float = param(1e-4, lo=1e-8, hi=1.0, doc="online learning rate")
    batch_size: int = param(256, lo=2, hi=10**6, doc="mini-batch size (capped at N)")
    online_batch_size: int = param(0, lo=0, hi=10**6, doc="mini-batch size online (0 = batch_size)")
    weight_decay: float = param(0.0, lo=0.0, hi=1.0, doc="AdamW weight decay")
    online_weight_decay: float = param(0.0, lo=0.0, hi=1.0, doc="AdamW weight decay online")
    warmup_frac: float = param(0.02, lo=0.0, hi=0.5, doc="fraction of iterations of linear LR warm-up")
    grad_clip: float = param(1.0, lo=0.0, hi=1e6, doc="gradient-norm clip (0 = off)")
    schedule: str = param("cosine", choices=("cosine", "constant"), doc="learning-rate schedule")
    online_schedule: str = param("constant", choices=("cosine", "constant"),
                                 doc="online learning-rate schedule (cosine: decays to zero within each step)")
    decorrelate: bool | str = param("auto", choices=DECORRELATE, doc="learn the transport of u = x − K y, K the "
                                    "ensemble's linear regression of x on y (the EnKF gain), and add K y_obs back: "
                                    "the map learns only what a linear update misses (on a Gaussian problem, "
                                    "nothing); auto: where the first pairs look jointly Gaussian "
                                    "(genfilter.gaussianity), held for the run")
    gain: str = param("simulated", choices=("simulated", "declared"), keyless_default=True,
                      doc="the decorrelation's K: 'simulated', the regression C_xy C_yy^-1 on the simulated "
                          "observations; 'declared', C_xh (C_hh + R)^-1 from the h and R a model declares (less "
                          "noisy; the EnKF's default gain)")
    sizing: str = param("auto", choices=("auto", "fixed"),
                        doc="auto: the settings not given explicitly follow the problem's size (n, m, N) by the "
                            "filter's size_rule; fixed: the defaults as written, at every size")
    obs_draws: int = param(1, lo=1, hi=1000, keyless_default=True,
                           doc="observation draws per particle in the training pairs (a model that declares "
                               "y = h(x) + N(0, R)): each forecast x is paired with its simulated y and M − 1 "
                               "fresh ones, so the map sees the likelihood's spread at every particle, not one "
                               "draw of it (M x the pairs; the transport moves the N particles)")
    members: int = param(1, lo=1, hi=16, keyless_default=True,
                         doc="a committee of K copies of the filter, independently initialised and trained on the "
                             "same pairs, each carrying a fresh random 1/K of the particles at every step: their "
                             "errors in weighing a posterior's modes are independent, so the mixture's are "
                             "smaller (K x the training; README)")

    def batch(self, spinup: bool) -> int:
        """Mini-batch size of the spin-up (``True``) or online (``False``) regime."""
        return self.batch_size if spinup or self.online_batch_size == 0 else self.online_batch_size

    def optim(self, spinup: bool) -> OptimConfig:
        """Optimiser settings of the spin-up (``True``) or online (``False``) regime."""
        if spinup:
            return OptimConfig(lr=self.lr, weight_decay=self.weight_decay, warmup_frac=self.warmup_frac,
                               grad_clip=self.grad_clip, schedule=self.schedule)
        return OptimConfig(lr=self.online_lr, weight_decay=self.online_weight_decay, warmup_frac=0.0,
                           grad_clip=self.grad_clip, schedule=self.online_schedule)


@dataclass(frozen=True, kw_only=True)
class HoldoutParams(Params):
    """Held-out early stopping of the spin-up, for filters whose training loss can be scored on pairs
    it was not fitted on (FMF, SIF: the flow-matching loss; KRF: the negative log-likelihood)."""

    holdout: float = param(0.0, lo=0.0, hi=0.5,
                           doc="fraction of the pairs kept aside at the spin-up; training stops once their loss "
                               "has not improved for 'patience' checks and keeps the best weights (0 = off)")
    patience: int = param(6, lo=1, hi=10**6, doc="held-out checks without improvement before the spin-up stops")
    holdout_checks: int = param(20, lo=2, hi=10**6, doc="held-out checks spread over the spin-up's iterations")


KERNELS = ("isotropic", "regression")


@dataclass(frozen=True, kw_only=True)
class LocalParams(Params):
    """The neighbourhood of a local map (a model that declares positions: Lorenz-96): the interpolants'
    ``field="local"``, KRF's and OTF's ``local=True``."""

    radius: float = param(3.0, lo=0.0, hi=1e9, keyless_default=True,
                          doc="a local map: the distance, in the model's position units, within which a "
                              "coordinate's map reads the state and the observations")
    gain_radius: float = param(0.0, lo=0.0, hi=1e9, keyless_default=True,
                               doc="a local map: the Gaspari-Cohn half-width of the decorrelation gain's taper "
                                   "(0: radius / 2, so that the gain holds only the observations the map reads)")


@dataclass(frozen=True, kw_only=True)
class LocalMapParams(LocalParams):
    """``local=True`` for the filters whose networks are otherwise dense (KRF, OTF, SBF); a local map cannot
    take the dense options its filter names in ``dense_options``."""

    dense_options = ("affine",)
    local: bool = param(False, keyless_default=True,
                        doc="a local map (a model that declares positions; Lorenz-96): each coordinate's part of "
                            "the map reads only the state and the observations within `radius` (the filter's "
                            "page says what that means for it)")

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in self.dense_options:
            if self.local and getattr(self, name):
                raise ValueError(f"{self._owner()}: local=True cannot take {name}=True (a dense map); "
                                 "use decorrelate=True, whose gain a local map tapers")


@dataclass(frozen=True, kw_only=True)
class KernelParams(Params):
    """The shape of the kernel smoothing of the training pairs (:meth:`LearnedFilter.smooth_pairs`), for the
    filters that smooth the pairs' x (OTF, SBF, FMF, SIF; KRF smooths y alone)."""

    kernel: str = param("isotropic", choices=KERNELS, keyless_default=True,
                        doc="'isotropic': each standardised coordinate is smoothed alike; 'regression': x is "
                            "smoothed only in what its linear regression on y leaves, so a posterior is widened "
                            "by h times its own residual spread, not x's (a single analysis with informative "
                            "observations: README)")


# Stage 2 of the tuning (paper sec. IV-A): the online optimiser at a budget level. The level fixes the
# iterations; these settings decide what they buy. Shared by every learned filter.
# The spin-up dimensions every learned filter shares (stage 1); a filter adds its own.
TRAINING_SPACE: dict[str, Dim] = {
    "width": int_range(32, 192, log=True),
    "depth": int_range(1, 3),
    "lr": log_range(3e-4, 1e-2),
    "batch_size": int_range(128, 1024, log=True),
    "spinup_iters": int_range(500, 4000, log=True),
    "weight_decay": choice(0.0, 1e-3, 1e-2),
}

ONLINE_SPACE: dict[str, Dim] = {
    "online_lr": log_range(1e-5, 1e-2),
    "online_batch_size": int_range(64, 1024, log=True),
    "online_weight_decay": choice(0.0, 1e-3, 1e-2, 1e-1),
}
