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
    the measured size (r < 1) and more inputs than its 15 (e.g. quadratic n = 30 at N = 10^3). There the
    interpolants answer per coordinate (``interpolant.per_coordinate_rule``) and OTF's networks take a
    bounded activation (``OTF.size_rule``)."""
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
    """The shared size rule: training length, mini-batches and network widths from n, m and N alone.

    * Spin-up length: at most ``min(1, r)^0.25`` times the passes over the pairs that the written
      count makes at the reference size, and never more iterations than written (few pairs overfit).
    * ``longer`` (FMF, SIF): the count grows by :func:`input_growth` with the inputs, within those passes.
    * ``larger_batch`` (OTF, SBF): the mini-batch grows by :func:`input_growth` (or, with
      ``"trajectories"``, by :func:`trajectory_growth`): max-min and IPF objectives are noisy in it.
    * Below N = 10^3 the online batch shrinks with N (the same passes per online step) and the online
      rate falls as ``sqrt(N / 10^3)`` (applied where a filter declares it, ``sized_online*``).
    * Widths grow as ``max(r, N / 10^3)^0.3`` within [1, 2] x the written width.

    The measurements behind each point are in ``docs/notes/code-notes.md`` (*The size rule*).

    Returns
    -------
    dict
        Settings by name; a filter keeps those its ``sized_*`` declarations name.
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
    pairs ``online_iters`` times per step. Used by KRF, which keeps its batch; nothing changes at
    N >= 10^3."""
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
