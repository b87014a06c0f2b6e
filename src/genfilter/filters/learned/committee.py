"""A committee of K copies of a learned filter (``members = K > 1``): each copy is trained alike on the
same pairs from its own seed, and each particle keeps the output of one of them, in a fresh random split
per step."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .base import LearnedFilter

__all__ = ["MEMBER_SEED_STRIDE", "committee_analysis", "make_member"]

MEMBER_SEED_STRIDE = 1000   # member i of a committee (members > 1) draws from seed + i * MEMBER_SEED_STRIDE


def committee_analysis(flt: "LearnedFilter", x, y, y_obs, log_likelihood) -> np.ndarray:
    """``flt``'s analysis, or with ``members = K > 1`` the committee's: K copies trained alike on the same
    pairs from seeds ``seed + i * MEMBER_SEED_STRIDE`` each transport every particle (one network
    evaluation or one simulation, cheap beside the training), and each particle keeps the output of one
    of them, in a fresh random split per step."""
    xa = flt._member_analysis(x, y, y_obs, log_likelihood)
    k = flt.params.members
    if k == 1:
        return xa
    if not flt.others:   # the first analysis since reset(): the params are resolved now (configure)
        flt.others = [make_member(flt, i) for i in range(1, k)]
    outs = [xa] + [m.assimilate(x, y, y_obs, log_likelihood) for m in flt.others]
    groups = np.array_split(flt.rng.permutation(x.shape[0]), k)
    for out, rows in zip(outs[1:], groups[1:]):
        xa[rows] = out[rows]
    for key in ("train_seconds", "transport_seconds"):
        flt.info[key] += sum(m.info[key] for m in flt.others)
    flt.info["members"] = k
    return xa


def make_member(flt: "LearnedFilter", i: int) -> "LearnedFilter":
    """Committee member i: ``flt``'s resolved settings (as one member) from its own seed. It keeps
    them as they are (the size rule has been applied once) and knows what the user gave, as the
    filter does (SBF's diffusion reads it)."""
    member = type(flt)(device=flt.device, seed=flt.seed + MEMBER_SEED_STRIDE * i,
                       params=flt.params.replace(members=1))
    member.explicit, member.resolved = flt.explicit, True
    return member
