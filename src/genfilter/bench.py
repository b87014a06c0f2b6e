"""``genfilter bench``: speed and accuracy of every filter on the quadratic benchmark (DESIGN §9).

For each filter and ensemble size: spin-up seconds (first analysis step), online seconds per
step (mean of the later steps), mean aa-SW2 and sampling floor over the steps, under our
protocol (the whole reference) and the paper code's protocol (reference = 2000 random draws
of the reference, floor = N further draws; error/floor is the figure to compare). Timings are
also given as ratios to the EnKF measured in the same run.

With ``analysis_only`` each filter also runs with ``prior="reference"`` (every forecast starts
from reference draws, see :func:`genfilter.run`): its ``analysis_ratio`` is the error/floor of
the analysis map alone, and the gap to ``paper_ratio`` is what the cycle's compounding adds.
"""
from __future__ import annotations

import os
import platform
import sys
import time
from typing import Any, Sequence

import numpy as np

__all__ = ["run_bench", "PAPER_CODE"]

# The paper's own code on 2 CPU cores, N = 10^3, budget level 4 (DESIGN §9; notes/reference_impl.md §5)
PAPER_CODE = {
    "online_seconds": {"fmf": 6.6, "sif-sde": 15.8, "sif-ode": 23.7, "otf": 12.6, "krf": 73.0, "sbf": 700.0,
                       "enkf": 0.0003, "sir": 0.0004},
    "error_over_floor": {"fmf": 2.1, "sif-sde": 2.2, "otf": 3.0, "enkf": 6.4, "sir": 10.8},
}


def paper_protocol(res, rng: np.random.Generator, n_ref: int = 2000) -> tuple[float, float]:
    """(error, floor) of a kept-particle run under the paper code's protocol."""
    from .metrics import aa_sw2

    errs, floors = [], []
    for t in range(len(res.error)):
        ref = res.reference.draw(t, n_ref, rng)
        errs.append(aa_sw2(res.particles[t + 1], ref))
        floors.append(aa_sw2(res.reference.draw(t, res.n_particles, rng), ref))
    return float(np.mean(errs)), float(np.mean(floors))


def run_bench(filters: Sequence[str], sizes: Sequence[int] = (1000, 10000), *, dim: int = 10, n_steps: int = 20,
              seeds: int = 1, device: str = "cpu", threads: int | None = None,
              budget: int | None = None, analysis_only: bool = False) -> dict[str, Any]:
    import torch

    import genfilter as gf
    from .cli import _progress, _table
    from .experiment.run import simulate_observations
    from .experiment.spec import set_threads

    set_threads(threads)
    model = gf.models.make("quadratic", dim=dim)
    filters = list(filters)
    if "enkf" not in filters:
        filters = ["enkf"] + filters  # the timing baseline
    runs: list[dict[str, Any]] = []
    refs = {}
    with _progress() as prog:
        task = prog.add_task("references", total=seeds)
        for s in range(seeds):
            _, obs = simulate_observations(model, n_steps, s)
            refs[s] = gf.reference.compute(model, obs, seed=s)
            prog.update(task, completed=s + 1)
        for n in sizes:
            for name in filters:
                task = prog.add_task(f"{name} N={n}", total=seeds * n_steps)
                for s in range(seeds):
                    kw = {"budget": budget} if budget is not None and name not in ("enkf", "sir") else {}
                    flt = gf.filters.make(name, device=device, seed=s, **kw)
                    t0 = time.perf_counter()
                    try:
                        res = gf.run(model, flt, n_particles=n, n_steps=n_steps, seed=s, reference=refs[s],
                                     progress=lambda k, T, task=task, s=s: prog.update(task, completed=s * T + k))
                    except (FloatingPointError, RuntimeError, ValueError) as exc:
                        runs.append({"filter": name, "N": n, "seed": s, "status": "failed",
                                     "reason": f"{type(exc).__name__}: {exc}"})
                        continue
                    pe, pf = paper_protocol(res, np.random.default_rng([s, n, 99]))
                    rec = {"filter": name, "N": n, "seed": s, "status": "ok", **res.summary(),
                           "paper_error": pe, "paper_floor": pf, "paper_ratio": pe / pf,
                           "wall_seconds": time.perf_counter() - t0, "params": repr(flt)}
                    if analysis_only and n <= refs[s].samples.shape[1]:
                        res = gf.run(model, flt, n_particles=n, n_steps=n_steps, seed=s, reference=refs[s],
                                     prior="reference")
                        ae, af = paper_protocol(res, np.random.default_rng([s, n, 98]))
                        rec["analysis_ratio"] = ae / af
                    runs.append(rec)
    summary = []
    for n in sizes:
        ok = [r for r in runs if r["N"] == n and r["status"] == "ok"]
        enkf_online = np.mean([r["online_seconds"] for r in ok if r["filter"] == "enkf"] or [np.nan])
        for name in filters:
            rs = [r for r in ok if r["filter"] == name]
            if not rs:
                summary.append({"filter": name, "N": n, "status": "failed",
                                "reason": next((r["reason"] for r in runs if r["filter"] == name and r["N"] == n),
                                               "no run")})
                continue
            m = {k: float(np.mean([r[k] for r in rs])) for k in
                 ("error", "floor", "online_seconds", "spinup_seconds", "paper_error", "paper_floor")}
            ratios = np.array([r["paper_ratio"] for r in rs])
            analysis = [r["analysis_ratio"] for r in rs if "analysis_ratio" in r]
            if analysis:
                m["analysis_ratio"] = float(np.mean(analysis))
            summary.append({"filter": name, "N": n, "status": "ok", "seeds": len(rs), **m,
                            "ratio": m["error"] / m["floor"], "paper_ratio": float(ratios.mean()),
                            "paper_ratio_sem": float(ratios.std(ddof=1) / np.sqrt(len(rs))) if len(rs) > 1 else None,
                            "online_vs_enkf": m["online_seconds"] / enkf_online,
                            "paper_code_online_seconds": PAPER_CODE["online_seconds"].get(name) if n == 1000 else None,
                            "speedup_vs_paper_code": (PAPER_CODE["online_seconds"][name] / m["online_seconds"]
                                                      if n == 1000 and name in PAPER_CODE["online_seconds"] else None)})
    for n in sizes:
        _table([dict(r, ratio=r.get("paper_ratio", 0)) for r in summary if r["N"] == n],
               f"bench: quadratic n={dim}, N={n}, {seeds} seed(s); error/floor under the paper protocol")
    return {"machine": {"platform": platform.platform(), "python": sys.version.split()[0], "torch": torch.__version__,
                        "cpus": os.cpu_count(), "threads": torch.get_num_threads(), "device": device},
            "config": {"model": "quadratic", "dim": dim, "n_steps": n_steps, "sizes": list(sizes), "seeds": seeds,
                       "budget": budget, "analysis_only": analysis_only},
            "paper_code": PAPER_CODE, "summary": summary, "runs": runs}
