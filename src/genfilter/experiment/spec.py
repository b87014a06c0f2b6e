"""A run as data: :class:`RunSpec` is the full configuration of one run, and :func:`execute`
turns it into a JSON-ready record (its figures, or the reason it failed)."""
from __future__ import annotations

import os
import time
import traceback
from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = ["RunSpec", "execute", "set_threads"]


@dataclass(frozen=True)
class RunSpec:
    model: str
    filter: str
    n_particles: int = 1000
    n_steps: int | None = None
    seed: int = 0
    model_params: dict = field(default_factory=dict)
    filter_params: dict = field(default_factory=dict)
    preset: str | None = None
    budget: int | None = None
    device: str = "cpu"
    reference_size: int | None = None
    tag: str = ""                 # free label, e.g. the sweep it belongs to

    def config(self) -> dict[str, Any]:
        """What identifies the run (device excluded: a CPU and a GPU run of one spec are the same run)."""
        d = asdict(self)
        d.pop("device")
        return d

    def build(self):
        import genfilter as gf

        model = gf.models.make(self.model, **self.model_params)
        kw = dict(self.filter_params)
        if self.budget is not None and self.filter not in ("enkf", "sir"):
            kw["budget"] = self.budget
        flt = gf.filters.make(self.filter, device=self.device, seed=self.seed, preset=self.preset, **kw)
        return model, flt


def set_threads(n: int | None) -> None:
    """Set PyTorch's intra-op thread count (all cores by default)."""
    import torch

    torch.set_num_threads(max(1, n or os.cpu_count() or 1))


def execute(spec: RunSpec, *, threads: int | None = None, keep: bool = False) -> dict[str, Any]:
    """Run ``spec``; return ``{"status": "ok", ...figures}`` or ``{"status": "failed", "reason": ...}``.

    With ``keep=True`` the :class:`RunResult` itself is returned under ``"result"`` (not JSON).
    """
    import genfilter as gf

    if threads is not None:
        set_threads(threads)
    t0 = time.perf_counter()
    try:
        model, flt = spec.build()
        res = gf.run(model, flt, n_particles=spec.n_particles, n_steps=spec.n_steps, seed=spec.seed,
                     reference_size=spec.reference_size, keep_particles=keep)
    except Exception as exc:  # a failed run is a record with its reason
        return {"status": "failed", "reason": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(limit=4), "wall_seconds": time.perf_counter() - t0}
    rec = {"status": "ok", **res.to_record(), "wall_seconds": time.perf_counter() - t0}
    if keep:
        rec["result"] = res
    return rec
