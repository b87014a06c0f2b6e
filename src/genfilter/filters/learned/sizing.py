"""The size rule: training length, mini-batches and network widths from the array sizes n, m and N.

The written defaults were measured on the quadratic model at n = 10, m = 5, N = 10^3 (``REFERENCE_N``
pairs, ``REFERENCE_N / 15`` per network input); there the rule is the identity. Elsewhere it reads only
the array sizes, through ``r = (N / (n + m)) / (10^3 / 15)``, the pairs per input relative to the
reference's. Never the model's structure.
"""
from __future__ import annotations

import inspect
import math
from typing import TYPE_CHECKING, Any

from ...params import Params

if TYPE_CHECKING:
    from .base import LearnedFilter

__all__ = ["REFERENCE_N", "REFERENCE_INPUTS", "sized_settings", "pairs_per_input", "many_inputs",
           "few_pairs_for_many_inputs", "input_width", "input_growth", "trajectory_growth", "online_passes",
           "level_rate"]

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


def _call_size_rule(flt: "LearnedFilter", dim_x: int, dim_y: int, n_particles: int) -> dict[str, Any]:
    """``flt.size_rule`` with the settings the user gave, where the rule takes them (a filter written
    before ``given`` existed keeps its four-argument rule)."""
    args = (flt.nominal, dim_x, dim_y, n_particles)
    if "given" in inspect.signature(flt.size_rule).parameters:
        return flt.size_rule(*args, given=flt.explicit)
    return flt.size_rule(*args)
