"""Reusing trained spin-ups across runs: inside :func:`reuse_spinups` a learned filter whose spin-up
repeats one already trained restores that trained state instead of training again."""
from __future__ import annotations

import hashlib
import json
from contextlib import contextmanager
from typing import TYPE_CHECKING, Iterator

import torch

if TYPE_CHECKING:
    from .base import LearnedFilter

__all__ = ["reuse_spinups", "active_store", "spinup_key"]

# The store of the innermost reuse_spinups block (None: no reuse). Module state, rebound by
# reuse_spinups alone and read through active_store(), so that every importer sees the same store.
_SPINUPS: dict | None = None


def active_store() -> dict | None:
    """The store of the innermost :func:`reuse_spinups` block, or None outside one."""
    return _SPINUPS


def spinup_key(flt: "LearnedFilter", xs: torch.Tensor, ys: torch.Tensor) -> str:
    """What decides the spin-up: class, every setting but the online ones, seed, device, the pairs."""
    settings = {k: v for k, v in flt.params.as_dict().items()
                if not k.startswith("online_") and k != "divergence"}
    h = hashlib.sha1(json.dumps([type(flt).__qualname__, settings, flt.seed, flt.device],
                                sort_keys=True, default=str).encode())
    h.update(xs.cpu().numpy().tobytes())
    h.update(ys.cpu().numpy().tobytes())
    return h.hexdigest()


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
