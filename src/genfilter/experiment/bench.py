"""``genfilter bench``: speed and accuracy of every filter on the quadratic benchmark (DESIGN §9), or
on any other model (the linear-Gaussian one scores against the exact Kalman posterior).

For each filter and ensemble size: spin-up seconds (first analysis step), online seconds per
step (mean of the later steps), mean aa-SW2 and sampling floor over the steps, under our
protocol (the whole reference) and the paper code's protocol (reference = 2000 random draws
of the reference, floor = N further draws; error/floor is the figure to compare). Timings are
also given as ratios to the EnKF measured in the same run. With ``analysis_only`` each filter
also runs with ``prior="reference"`` (every forecast starts from reference draws, see
:func:`genfilter.run`): its ``analysis_ratio`` is the error/floor of the analysis map alone.

The runs go through the one driver (:func:`genfilter.experiment.driver.run_specs`); this module
only declares them and aggregates their records.
"""
from __future__ import annotations

import os
import platform
import sys
from typing import Any, Callable, Sequence

import numpy as np

from .driver import run_specs
from .spec import RunSpec
from .store import ResultStore

__all__ = ["bench_specs", "run_bench", "bench_report", "summarise", "PAPER_CODE"]

# The paper's own code on 2 CPU cores, N = 10^3, budget level 4 (DESIGN §9; notes/reference_impl.md §5)
PAPER_CODE = {
    "online_seconds": {"fmf": 6.6, "sif-sde": 15.8, "sif-ode": 23.7, "otf": 12.6, "krf": 73.0, "sbf": 700.0,
                       "enkf": 0.0003, "sir": 0.0004},
    "error_over_floor": {"fmf": 2.1, "sif-sde": 2.2, "otf": 3.0, "enkf": 6.4, "sir": 10.8},
}


def bench_specs(filters: Sequence[str], sizes: Sequence[int], *, dim: int = 10, n_steps: int = 20, seeds: int = 1,
                device: str = "cpu", budget: int | None = None, analysis_only: bool = False,
                filter_params: dict[str, dict] | None = None, model: str = "quadratic",
                model_params: dict | None = None) -> list[RunSpec]:
    """The runs of a benchmark: every filter (EnKF always, as the timing baseline) x N x seed, on
    the quadratic model of dimension ``dim`` unless ``model``/``model_params`` say otherwise
    (``linear-gaussian`` has the exact Kalman posterior as its reference)."""
    mparams = {"dim": dim, **(model_params or {})} if model in ("quadratic", "linear-gaussian") else dict(model_params or {})
    filters = list(filters)
    if "enkf" not in filters:
        filters = ["enkf"] + filters
    specs = []
    for n in sizes:
        for name in filters:
            for s in range(seeds):
                kw = dict(model=model, filter=name, n_particles=int(n), n_steps=n_steps, seed=s,
                          model_params=dict(mparams), filter_params=dict((filter_params or {}).get(name, {})),
                          budget=budget, device=device, tag="bench")
                specs.append(RunSpec(**kw))
                if analysis_only and n <= 4000:   # the reference's joint sample holds 4000 draws
                    specs.append(RunSpec(**kw, prior="reference"))
    return specs


def _sem(values) -> float | None:
    v = np.asarray(values, dtype=float)
    return float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else None


def summarise(records: Sequence[dict], sizes: Sequence[int], filters: Sequence[str]) -> list[dict[str, Any]]:
    """One row per (filter, N): means over seeds, the paper-protocol ratio with its standard error,
    the EnKF timing ratio and the speed-up over the paper code's figures."""
    cycle = [r for r in records if r.get("spec", {}).get("prior", "filter") == "filter"]
    analysis = [r for r in records if r.get("spec", {}).get("prior") == "reference" and r["status"] == "ok"]
    rows = []
    for n in sizes:
        ok = [r for r in cycle if r["n_particles"] == n and r["status"] == "ok"]
        enkf_online = np.mean([r["summary"]["online_seconds"] for r in ok if r["filter"] == "enkf"] or [np.nan])
        for name in (["enkf"] + [f for f in filters if f != "enkf"]):
            rs = [r for r in ok if r["filter"] == name]
            if not rs:
                reason = next((r.get("reason", "") for r in cycle if r["filter"] == name and r["n_particles"] == n),
                              "no run")
                rows.append({"filter": name, "N": n, "status": "failed", "reason": reason})
                continue
            m = {k: float(np.mean([r["summary"][k] for r in rs])) for k in
                 ("error", "floor", "online_seconds", "spinup_seconds", "paper_error", "paper_floor")}
            ratios = [r["summary"]["paper_ratio"] for r in rs]
            row = {"filter": name, "N": n, "status": "ok", "seeds": len(rs), **m, "ratio": m["error"] / m["floor"],
                   "paper_ratio": float(np.mean(ratios)), "paper_ratio_sem": _sem(ratios),
                   "online_vs_enkf": m["online_seconds"] / enkf_online,
                   "paper_code_online_seconds": PAPER_CODE["online_seconds"].get(name) if n == 1000 else None,
                   "speedup_vs_paper_code": (PAPER_CODE["online_seconds"][name] / m["online_seconds"]
                                             if n == 1000 and name in PAPER_CODE["online_seconds"] else None)}
            alone = [r["summary"]["paper_ratio"] for r in analysis if r["filter"] == name and r["n_particles"] == n]
            if alone:
                row["analysis_ratio"] = float(np.mean(alone))
            rows.append(row)
    return rows


def run_bench(filters: Sequence[str], sizes: Sequence[int] = (1000, 10000), *, dim: int = 10, n_steps: int = 20,
              seeds: int = 1, device: str = "cpu", threads: int | None = None, budget: int | None = None,
              analysis_only: bool = False, store: ResultStore | None = None, workers: int = 1,
              filter_params: dict[str, dict] | None = None, progress: Callable | None = None) -> dict[str, Any]:
    """Run the benchmark and return the report written by ``genfilter bench --json``."""
    specs = bench_specs(filters, sizes, dim=dim, n_steps=n_steps, seeds=seeds, device=device, budget=budget,
                        analysis_only=analysis_only, filter_params=filter_params)
    records = run_specs(specs, store, workers=workers, threads=threads, progress=progress)
    return bench_report(records, sizes, filters, dim=dim, n_steps=n_steps, seeds=seeds, device=device,
                        budget=budget, analysis_only=analysis_only)


def bench_report(records: Sequence[dict], sizes: Sequence[int], filters: Sequence[str], *, dim: int, n_steps: int,
                 seeds: int, device: str, budget: int | None, analysis_only: bool,
                 model: str = "quadratic", model_params: dict | None = None) -> dict[str, Any]:
    """The JSON report of a benchmark's records: machine, configuration, summary rows and the runs."""
    import torch

    plain = [{k: v for k, v in r.items() if k not in ("truth", "observations", "traceback", "info")} for r in records]
    return {"machine": {"platform": platform.platform(), "python": sys.version.split()[0], "torch": torch.__version__,
                        "cpus": os.cpu_count(), "threads": torch.get_num_threads(), "device": device},
            "config": {"model": model, "model_params": model_params or {}, "dim": dim, "n_steps": n_steps, "sizes": list(sizes), "seeds": seeds,
                       "budget": budget, "analysis_only": analysis_only},
            "paper_code": PAPER_CODE, "summary": summarise(records, sizes, filters), "runs": plain}
