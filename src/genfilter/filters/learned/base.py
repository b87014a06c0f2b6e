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
import hashlib
import inspect
import json
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, ClassVar, Iterator

import numpy as np
import torch

from ..._torch import synchronize
from ..._validate import check_int
from ...errors import ExtrapolationWarning
from ...gaussianity import GaussianityTest, gaussianity
from ...nn.mlp import ACTIVATIONS
from ...nn.pairs import independent_pairs
from ...nn.train import EarlyStopping, OptimConfig
from ...params import Dim, Params, choice, int_range, log_range, param
from ..base import Filter, FilterParams
from ..enkf import ensemble_gain

__all__ = ["LearnedFilter", "TrainingParams", "NetParams", "TimeParams", "HoldoutParams", "KernelParams",
           "Standardizer", "BUDGET_LEVELS", "MEMBER_SEED_STRIDE",
           "sized_settings", "pairs_per_input", "many_inputs", "few_pairs_for_many_inputs", "input_width", "input_growth",
           "trajectory_growth", "online_passes",
           "reuse_spinups", "ONLINE_SPACE", "TRAINING_SPACE"]

BUDGET_LEVELS = (0, 1, 4, 16)
MEMBER_SEED_STRIDE = 1000   # member i of a committee (members > 1) draws from seed + i * MEMBER_SEED_STRIDE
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
    sizing: str = param("auto", choices=("auto", "fixed"),
                        doc="auto: the settings not given explicitly follow the problem's size (n, m, N) by the "
                            "filter's size_rule; fixed: the defaults as written, at every size")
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
class KernelParams(Params):
    """The shape of the kernel smoothing of the training pairs (:meth:`LearnedFilter.smooth_pairs`), for the
    filters that smooth the pairs' x (OTF, SBF, FMF, SIF; KRF smooths y alone)."""

    kernel: str = param("isotropic", choices=KERNELS, keyless_default=True,
                        doc="'isotropic': each standardised coordinate is smoothed alike; 'regression': x is "
                            "smoothed only in what its linear regression on y leaves, so a posterior is widened "
                            "by h times its own residual spread, not x's (a single analysis with informative "
                            "observations: README); cycles at N = 100 did not gain")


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


# The size rule (issue 14). The written defaults were measured on the quadratic model at n = 10, m = 5,
# N = 10^3 (REFERENCE_N pairs, REFERENCE_N / 15 per network input); there the rule is the identity.
# Elsewhere it reads only the array sizes: r = (N / (n + m)) / (10^3 / 15), pairs per input, relative.
REFERENCE_N = 1000
REFERENCE_INPUTS = 15     # n + m at the reference size
REFERENCE_PAIRS_PER_INPUT = REFERENCE_N / REFERENCE_INPUTS
PASS_EXPONENT = 0.25      # spin-up passes over the pairs x min(1, r)^0.25
WIDTH_EXPONENT = 0.3      # hidden widths x r^0.3, clipped to [1, 2] x the default
WIDTH_CLIP = (1.0, 2.0)
GROWTH_CAP = 4.0          # input_growth's and trajectory_growth's cap: at most 4x the written count or batch


def pairs_per_input(dim_x: int, dim_y: int, n_particles: int) -> float:
    """The size ratio r of the size rule: N / (n + m) relative to the defaults' 10^3 / 15."""
    return n_particles / (dim_x + dim_y) / REFERENCE_PAIRS_PER_INPUT


def many_inputs(dim_x: int, dim_y: int) -> bool:
    """More network inputs than at the measured size (n + m > 15): where the networks' form follows the
    pairs per input (``few_pairs_for_many_inputs`` and OTF's normalised critic)."""
    return dim_x + dim_y > REFERENCE_INPUTS


def few_pairs_for_many_inputs(dim_x: int, dim_y: int, n_particles: int) -> bool:
    """The regime where a filter's network changes form, not only size: fewer pairs per input than at
    the measured size (r < 1) and more inputs than its 15 (quadratic n = 30 at N = 10^3, not Lorenz-63,
    not n = 10, not N = 10^4 up to n = 40). There the interpolants answer per coordinate
    (``interpolant.per_coordinate_rule``) and OTF's networks take a bounded activation (``OTF.size_rule``)."""
    return many_inputs(dim_x, dim_y) and pairs_per_input(dim_x, dim_y, n_particles) < 1


def input_width(written: int, dim_x: int, dim_y: int, floor: int) -> int:
    """A width for a network that must hold more functions than at the measured size: the written width
    × (n + m) / 15 within [1, 2]×, never below ``floor`` (the width rule's value). Used where
    ``few_pairs_for_many_inputs`` holds: the interpolants' per-coordinate fields and OTF's networks."""
    lo, hi = WIDTH_CLIP
    return max(floor, int(round(written * min(hi, max(lo, (dim_x + dim_y) / REFERENCE_INPUTS)))))


def input_growth(dim_x: int, dim_y: int, n_particles: int) -> float:
    """How much more a problem with more inputs than the reference's is given, as far as the pairs
    beyond 10^3 support it: ``min(N / 10^3, (n + m) / 15)`` within [1, 4]."""
    return min(GROWTH_CAP, max(1.0, min(n_particles / REFERENCE_N, (dim_x + dim_y) / REFERENCE_INPUTS)))


def trajectory_growth(dim_x: int, dim_y: int, n_particles: int) -> float:
    """How many more trajectories a simulated-bridge step gets (SBF): the larger of ``(n + m) / 15``
    and ``sqrt(N / 10^3)``, within [1, 4]. More inputs make each IPF half-step noisier; more pairs
    make the sampling error smaller, so the same trajectory noise becomes the larger share of the error.
    The square root grows the cost more slowly than the pairs."""
    grow = max((dim_x + dim_y) / REFERENCE_INPUTS, math.sqrt(n_particles / REFERENCE_N))
    return min(GROWTH_CAP, max(1.0, grow))


def sized_settings(base: Params, dim_x: int, dim_y: int, n_particles: int, *,
                   widths: tuple[str, ...] = ("width",), longer: bool = False,
                   larger_batch: bool | str = False) -> dict[str, Any]:
    """The shared size rule: training length and network widths from the array sizes n, m, N.

    * **Spin-up length in passes over the pairs.** The defaults make ``P0 = spinup_iters ·
      batch / 10^3`` passes at the reference size. At N pairs the spin-up makes at most
      ``P0 · min(1, r)^0.25`` passes, and never more iterations than written (but see the next
      point): with a batch capped at N, the written count at N = 100 would be 4× the passes of
      N = 10^3 on a tenth of the pairs, and the map overfits them (Lorenz-63, N = 100, 5 seeds,
      mean aa-SW2: FMF 6.24 at 2000 iterations, 3.71 at 400; KRF 5.83 and 4.18; the EnKF 5.56).
    * **Longer spin-ups for larger problems** (``longer``; FMF and SIF). The written count suffices
      for n + m = 15 inputs. A problem with more inputs gets ``min(N / 10^3, (n + m) / 15)`` times
      it, within [1, 4]x, so the count grows with the inputs as far as the pairs beyond 10^3 support
      it, and still within the passes above. Quadratic, N = 10^4, seed 0, mean aa-SW2 over 20 steps:
      at n = 40 the written 2000 left FMF's first analysis at the EnKF's (0.368 against 0.374), and
      FMF at 0.706 (6000: 0.396; EnKF 0.724). Growth with N alone was worse at n = 2 (FMF 0.378 ->
      0.456 at 6325 iterations).
    * **Larger mini-batches for larger problems** (``larger_batch``; OTF and SBF), by the same factor:
      their objectives (a max-min, the IPF half-steps) are noisy in the mini-batch, more so with more
      inputs. Quadratic, N = 10^4, seed 0, first analysis: OTF at n = 20 0.269 with 256 pairs, 0.133
      with 1024 (FMF 0.121); SBF at n = 20 0.215 with 32 trajectories, 0.138 with 128. Over 20 steps:
      OTF n = 20 0.657 -> 0.332, n = 40 0.633 / 0.686 -> 0.490 / 0.570 (seeds 0 / 1); SBF n = 20
      0.532 -> 0.384. At n = 10 (where the factor is 1) 1024 pairs were worse over the cycle (3 seeds:
      0.355 against 0.317). The online batch follows it unless set (both filters keep their own).
      With ``larger_batch="trajectories"`` (SBF) the factor is :func:`trajectory_growth`, the larger
      of ``(n + m) / 15`` and ``sqrt(N / 10^3)`` within [1, 4]: SBF's batch counts trajectories simulated
      afresh at each half-step, not a refit of the pairs, so the pairs' cap does not apply, and with
      more pairs its IPF noise is a larger share of the error. Quadratic n = 30, N = 10^3, seeds 0-2: 96
      trajectories 0.713 (0.764 / 0.691 / 0.685) against 0.752 with 32 (EnKF 0.924); n = 10, N = 10^4,
      seeds 0-2: 101 trajectories 0.401 / 0.363 / 0.468 against 0.506 / 0.425 / 0.622 with 32 (EnKF 0.846).
    * **Online passes.** Below N = 10^3 the online mini-batch shrinks in proportion to N, so each
      online step makes as many passes over its pairs as at 10^3 (the budget level keeps its
      iteration count): at N = 100 the written batch, capped at N, would refit all pairs at every
      iteration (Lorenz-63, N = 100, mean aa-SW2: FMF 2.88 at the written batch, 2.57 at 26).
      Applied by FMF and SIF; OTF and KRF keep their batch (N = 250: OTF 5.40 against 3.80, KRF
      3.25 against 2.48).
    * **Online rate (SBF only).** SBF keeps its online batch of trajectories, so below N = 10^3 an
      online step makes more passes over them (20 at N = 100, 2 at 10^3); its online rate falls as
      ``√(N / 10^3)`` there. At N = 100 on Lorenz-63 the written rate sent particles 11-14
      forecast std beyond the forecast's range within 25 steps (3 of 3 seeds), the reduced one at
      most 6.5.
    * **Widths** grow as ``s^0.3`` with ``s = max(r, N / 10^3)`` above s = 1, up to 2x the default:
      more capacity where there are pairs to fit it (quadratic n = 10, N = 10^4: FMF width 128 0.28
      against 0.42 at 64). They follow N itself, not only the pairs per input, so a larger problem at
      the same N is not given a narrower network (quadratic n = 30, N = 10^4, seed 0: width 128
      against r's 92, FMF 0.642 against 0.783, SIF-ODE 0.605 against 0.782, EnKF 0.868).
      They never shrink below the default: at n = 30, N = 10^3 (r = 1/3) FMF at width 46 had twice
      the aa-SW2 of width 64 (1.96 against 1.07, EnKF 0.94), and 256 was worse as well.

    Never reads the model's structure, only ``n = dim_x``, ``m = dim_y``, ``N = n_particles``.
    """
    r = pairs_per_input(dim_x, dim_y, n_particles)
    growth = input_growth(dim_x, dim_y, n_particles)
    out: dict[str, Any] = {}
    batch = min(base.batch_size, n_particles)
    if larger_batch:
        batch_growth = trajectory_growth(dim_x, dim_y, n_particles) if larger_batch == "trajectories" else growth
        batch = min(n_particles, int(round(base.batch_size * batch_growth)))
        out["batch_size"] = batch
    grown = growth if longer else 1.0
    out["spinup_iters"] = min(int(round(base.spinup_iters * grown)),
                              _iterations_for_passes(base.spinup_iters, base.batch_size, batch, n_particles,
                                                     share=min(1.0, r) ** PASS_EXPONENT))
    if n_particles < REFERENCE_N:
        online = base.online_batch_size or base.batch_size
        out["online_batch_size"] = max(4, int(round(min(online, REFERENCE_N) * n_particles / REFERENCE_N)))
        out["online_lr"] = base.online_lr * math.sqrt(n_particles / REFERENCE_N)
    else:
        out["online_lr"] = base.online_lr
    lo, hi = WIDTH_CLIP
    grow = min(hi, max(lo, max(r, n_particles / REFERENCE_N) ** WIDTH_EXPONENT))
    for name in (w for w in widths if hasattr(base, w)):   # a user's filter may have no width
        out[name] = max(4, int(round(getattr(base, name) * grow)))
    return out


def _iterations_for_passes(iters: int, written_batch: int, batch: int, n_particles: int, *,
                           share: float = 1.0) -> int:
    """Iterations of ``batch`` over N pairs that make ``share`` × the passes over the pairs that
    ``iters`` iterations of the written batch make at N = 10^3 (at least one)."""
    passes = iters * min(written_batch, REFERENCE_N) / REFERENCE_N * share
    return max(1, math.ceil(passes * n_particles / batch))


def online_passes(base: Params, n_particles: int) -> int:
    """The online iterations that make, over N pairs, the passes the written count makes at N = 10^3
    (at most the written count): below 10^3 a batch capped at N would otherwise refit the same few
    pairs ``online_iters`` times per step. Used by KRF, which keeps its batch (a smaller one was
    worse); nothing changes at N >= 10^3."""
    batch = min(base.batch_size, n_particles)
    return min(base.online_iters, _iterations_for_passes(base.online_iters, base.batch_size, batch, n_particles))


def level_rate(filter_cls, base: Params) -> dict[str, Any]:
    """The online rate for a budget level above the written online iterations: it falls in proportion
    to the iterations, so a higher level spends them on a more precise step, not a longer one (the
    step's length in parameter space stays that of the written level). Used by OTF and KRF, where
    the written rate sent the highest level past the lower ones; nothing changes at or below the
    written level."""
    written = filter_cls.Params().online_iters
    if base.online_iters > written:
        return {"online_lr": base.online_lr * written / base.online_iters}
    return {}


class Standardizer:
    """Per-coordinate affine standardisation of x and y by ensemble statistics.

    A coordinate with no spread in the ensemble (a fixed parameter in the state, an observation that
    every particle predicts alike) is *degenerate*: ``fixed_x`` / ``fixed_y`` mark them. Its scale is
    1, and a degenerate observation coordinate maps to 0 for the realised observation too, so a
    network never conditions on a value that no training pair had (the pairs carry no information
    on how x depends on it)."""

    def __init__(self, x: np.ndarray, y: np.ndarray) -> None:
        self.mx, self.sx, self.fixed_x = x.mean(axis=0), *_safe_std(x)
        self.my, self.sy, self.fixed_y = y.mean(axis=0), *_safe_std(y)

    def x(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mx) / self.sx

    def y(self, y: np.ndarray) -> np.ndarray:
        return np.where(self.fixed_y, 0.0, (y - self.my) / self.sy)

    def x_inverse(self, z: np.ndarray) -> np.ndarray:
        return self.mx + self.sx * z


def _safe_std(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each column's std (1 where it has none) and the mask of the columns without spread."""
    s = a.std(axis=0)
    scale = max(float(np.max(s)), 1.0)
    fixed = s <= 1e-12 * scale
    return np.where(fixed, 1.0, s), fixed


# A state coordinate whose regression residual on y has at most this share of its own spread is taken as
# determined by the observations (10^-6: the gain's ridge leaves a noise-free observation's residual at 10^-9).
DETERMINED_RESIDUAL = 1e-6
# The largest state dimension for which combinations of coordinates are checked too (_keep_determined). The
# check costs an N × n² product and an n × n eigenproblem per step; on one BLAS thread +5 ms at n = 40, N = 10^4,
# +0.15 s at n = 500, N = 10^4, +3.2 s at this bound (n = 2048, N = 4000).
MAX_COMBINATION_DIM = 2048
# How far (in spreads of the simulated observations) the realised observation may lie beyond their range
# before a learned filter warns that its map extrapolates. Static bimodal prior, y = x + noise (N = 2000, the
# simulated y reach 4.44; exact posterior mean 3.5 at y_obs = 5, 4.5 at 7): OTF gave 2.90 and 3.44, KRF 3.11 and
# 3.70, SBF 3.15 and 3.65, where FMF (3.40, 4.38) and the interpolants follow the observation.
EXTRAPOLATION_WARN = 0.5


def _pair_regression(x: np.ndarray, y: np.ndarray, tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The least-squares gain ``K`` (n, m) of the standardised pairs' x on y and the std of each coordinate's
    residual ``x − K y`` (n,), as the filter's tensors: the shape of the "regression" kernel."""
    gain = ensemble_gain(x, y)
    return tensor(gain), tensor((x - y @ gain.T).std(axis=0))


def _beyond_range(y: torch.Tensor, y_obs: torch.Tensor) -> float:
    """How far ``y_obs`` (1, m) lies outside the per-coordinate range of the pairs' ``y`` (N, m), both
    standardised, so in units of each coordinate's spread (0 inside)."""
    lo, hi = y.min(dim=0).values, y.max(dim=0).values
    return float(torch.clamp(torch.maximum(y_obs[0] - hi, lo - y_obs[0]), min=0.0).max()) if y.shape[1] else 0.0


def _keep_determined(xa: np.ndarray, x: np.ndarray, y: np.ndarray, y_obs: np.ndarray,
                     gain: np.ndarray | None = None) -> None:
    """Set, in place, the analysis of each coordinate, and of each linear combination of coordinates, that
    the ensemble makes an affine function of y.

    There ``x_k = (K y)_k + u_k`` with u_k (nearly) the same for every particle (a noise-free linear
    observation of x_k, or of x_k plus observed terms), so the posterior is the point mass at
    ``(K y_obs)_k + u_k``. The networks cannot represent a conditional without spread: with y_0 = x_0
    exactly (N = 1000, x_0's prior std 2) OTF's analysis of x_0 had a std of 0.41, FMF's 0.38, SBF's 0.48,
    KRF's 0.08, where the EnKF's is exact. Each particle keeps its own residual u_k, so a residual of tiny spread
    keeps it. With no more particles than m + 1 the regression fits every coordinate exactly in the sample
    (N = 8, m = 10 left every residual at 10⁻⁸), which says nothing, so nothing is set there.

    The same holds for a combination c·x whose residual has no spread: a conserved quantity of the model
    (x_2 = x_0 + x_1 in every particle, so c·K = 0) or a noise-free observation of a sum. Each particle's
    analysis is moved, by the shortest step in units of each coordinate's spread, onto the value its forecast
    gives that combination (before, x_2 − x_0 − x_1 came out with a std of 0.004 (KRF) to 0.12 (SIF-SDE) where
    it is 0 in every particle). This needs more particles than n + m + 1, or the sample alone leaves
    directions without spread, and at most ``MAX_COMBINATION_DIM`` coordinates (its cost: there)."""
    n_particles, dim_x = x.shape
    if n_particles <= y.shape[1] + 1:
        return
    spread = x.std(axis=0)
    if gain is None:
        gain = ensemble_gain(x, y)
    resid = x - y @ gain.T
    target = resid + y_obs @ gain.T   # each particle's analysis along a direction its residual fixes
    determined = (resid.std(axis=0) <= DETERMINED_RESIDUAL * spread) & (spread > 0)
    if np.any(determined):
        xa[:, determined] = target[:, determined]
    if n_particles <= dim_x + y.shape[1] + 1 or dim_x > MAX_COMBINATION_DIM:
        return
    scale = np.where(spread > 0, spread, 1.0)
    r = (resid - resid.mean(axis=0)) / scale
    variance, directions = np.linalg.eigh(r.T @ r / n_particles)
    null = directions[:, variance <= DETERMINED_RESIDUAL ** 2]
    if null.shape[1] == 0:
        return
    xs = xa / scale
    xs += ((target / scale - xs) @ null) @ null.T
    xa[:] = xs * scale


class LearnedFilter(Filter):
    """Base class of OTF, KRF, FMF, SIF and SBF (see the module docstring)."""

    online_iters_per_level: ClassVar[int] = 16
    has_budget = True
    # The tuning's search spaces (DESIGN §8): "stage1" the spin-up's architecture and training,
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
        self.resolved = False   # True for a committee's member (_member), whose settings are not re-sized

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
        self.gaussianity: GaussianityTest | None = None
        self.fixed_x: torch.Tensor | None = None   # this step's coordinates without spread (Standardizer)
        # this step's (gain, residual std) of the standardised pairs where kernel="regression" (smooth_pairs)
        self.pair_regression: tuple[torch.Tensor, torch.Tensor] | None = None

    def tensor(self, a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a, dtype=np.float32), device=self.device)

    def _analysis(self, x, y, y_obs, log_likelihood):
        """This filter's analysis, or with ``members = K > 1`` the committee's: K copies trained alike on the same
        pairs from seeds ``seed + i * MEMBER_SEED_STRIDE`` each transport every particle (one network
        evaluation or one simulation, cheap beside the training), and each particle keeps the output of one
        of them, in a fresh random split per step."""
        xa = self._member_analysis(x, y, y_obs, log_likelihood)
        k = self.params.members
        if k == 1:
            return xa
        if not self.others:   # the first analysis since reset(): the params are resolved now (configure)
            self.others = [self._member(i) for i in range(1, k)]
        outs = [xa] + [m.assimilate(x, y, y_obs, log_likelihood) for m in self.others]
        groups = np.array_split(self.rng.permutation(x.shape[0]), k)
        for out, rows in zip(outs[1:], groups[1:]):
            xa[rows] = out[rows]
        for key in ("train_seconds", "transport_seconds"):
            self.info[key] += sum(m.info[key] for m in self.others)
        self.info["members"] = k
        return xa

    def _member(self, i: int) -> "LearnedFilter":
        """Committee member i: this filter's resolved settings (as one member) from its own seed. It keeps
        them as they are (the size rule has been applied once) and knows what the user gave, as the
        filter does (SBF's diffusion reads it)."""
        member = type(self)(device=self.device, seed=self.seed + MEMBER_SEED_STRIDE * i,
                            params=self.params.replace(members=1))
        member.explicit, member.resolved = self.explicit, True
        return member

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
        gain = ensemble_gain(x, y) if self.decorrelated else None
        x_forecast = x
        if gain is not None:
            x = x - y @ gain.T
        std = Standardizer(x, y)
        self.fixed_x = torch.as_tensor(std.fixed_x, device=self.device)
        x_std, y_std = std.x(x), std.y(y)
        xs, ys, yo = self.tensor(x_std), self.tensor(y_std), self.tensor(std.y(y_obs[None, :]))
        self.pair_regression = (_pair_regression(x_std, y_std, self.tensor)
                                if getattr(p, "kernel", "isotropic") == "regression" else None)
        iters = p.spinup_iters if spinup else p.online_iters
        key = self._spinup_key(xs, ys) if spinup and _SPINUPS is not None else None
        if key is not None and key in _SPINUPS:
            state, log, seconds = _SPINUPS[key]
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
            log = self.fit(xs, ys, iters=iters, spinup=spinup) or {}
            synchronize(self.device)
            t1 = time.perf_counter()
            if key is not None:
                state = {k: v for k, v in self.__dict__.items() if k not in ("params", "info")}
                _SPINUPS[key] = (copy.deepcopy(state), log, t1 - t0)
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

    def _decide_decorrelation(self, x: np.ndarray, y: np.ndarray) -> bool:
        """``decorrelate`` as given, or for "auto" whether the first pairs look jointly Gaussian."""
        self.gaussianity = None
        if self.params.decorrelate != "auto":
            return bool(self.params.decorrelate)
        return self._test_pairs(x, y).gaussian

    def _left_gaussian(self, x: np.ndarray, y: np.ndarray) -> bool:
        """Under "auto", whether the pairs of a later step no longer look Gaussian while the filter
        transports u = x − K y. Then decorrelation ends for the rest of the run and the network is
        trained afresh on x: a first forecast can look Gaussian (a narrow initial law) and the
        posterior stop being so later (Lorenz-63 with one Euler step per observation, seed 0:
        Henze–Zirkler z −1.3 at the first step, 4.3 at the sixth at N = 100, 9.0 at the third at
        N = 1000). One-way, since the warm-started network's input must keep its meaning, and at a
        level of 10⁻⁵ per step, so that a long Gaussian run rarely leaves by chance."""
        if not (self.built and self.decorrelated and self.params.decorrelate == "auto"):
            return False
        return not self._test_pairs(x, y).gaussian

    def _test_pairs(self, x: np.ndarray, y: np.ndarray) -> GaussianityTest:
        """The Gaussianity test of the joint pairs, kept for ``info``."""
        self.gaussianity = gaussianity(np.hstack([x, y]))
        return self.gaussianity

    def _spinup_key(self, xs: torch.Tensor, ys: torch.Tensor) -> str:
        """What decides the spin-up: class, every setting but the online ones, seed, device, the pairs."""
        settings = {k: v for k, v in self.params.as_dict().items()
                    if not k.startswith("online_") and k != "divergence"}
        h = hashlib.sha1(json.dumps([type(self).__qualname__, settings, self.seed, self.device],
                                    sort_keys=True, default=str).encode())
        h.update(xs.cpu().numpy().tobytes())
        h.update(ys.cpu().numpy().tobytes())
        return h.hexdigest()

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
        never paired with its own observation (that would break the conditioning, notes §0).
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


_SPINUPS: dict | None = None


def _call_size_rule(flt: LearnedFilter, dim_x: int, dim_y: int, n_particles: int) -> dict[str, Any]:
    """``flt.size_rule`` with the settings the user gave, where the rule takes them (a filter written
    before ``given`` existed keeps its four-argument rule)."""
    args = (flt.nominal, dim_x, dim_y, n_particles)
    if "given" in inspect.signature(flt.size_rule).parameters:
        return flt.size_rule(*args, given=flt.explicit)
    return flt.size_rule(*args)


@contextmanager
def reuse_spinups(store: dict | None = None) -> Iterator[dict]:
    """Inside this block a learned filter whose spin-up would repeat one already trained (same class,
    same settings but the online ones, same seed and device, same standardised pairs) restores that
    trained state instead of training again: on the CPU the result is bit-identical to training.

    The tuning's stage 2 and the preset comparison use it to warm-start every trial from its seed's
    own spin-up, as the paper's procedure prescribes, at the cost of one spin-up per seed.
    """
    global _SPINUPS
    previous, _SPINUPS = _SPINUPS, ({} if store is None else store)
    try:
        yield _SPINUPS
    finally:
        _SPINUPS = previous
