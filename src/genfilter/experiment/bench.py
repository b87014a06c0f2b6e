"""``genfilter bench``: speed and accuracy of every filter on the quadratic benchmark, or
on any other model (the linear-Gaussian one scores against the exact Kalman posterior).

For each filter and ensemble size: spin-up seconds (first analysis step), online seconds per
step (mean of the later steps), mean aa-SW2 and sampling floor over the steps, under our
protocol (the whole reference) and the paper code's protocol (reference = 2000 random draws
of the reference, floor = N further draws; error/floor is the figure to compare). Timings are
also given as ratios to the EnKF measured in the same run. With ``analysis_only`` each filter
also runs with ``prior="reference"`` (every forecast starts from reference draws, see
:func:`genfilter.run`): its ``analysis_ratio`` is the error/floor of the analysis map alone.

With several dimensions (``dims``, ``bench --dims 2,10,30``) every row also carries its ``dim``,
and ``scaling`` gives, per filter, the log-log slope of online seconds per step against n (at each
N) and against N (at each n): how the cost grows with the problem's size.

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

__all__ = ["bench_specs", "run_bench", "bench_report", "summarise", "cost_slopes", "PAPER_CODE"]

# The paper's own code on 2 CPU cores, N = 10^3, budget level 4, as measured for this project
PAPER_CODE = {
    "online_seconds": {"fmf": 6.6, "sif-sde": 15.8, "sif-ode": 23.7, "otf": 12.6, "krf": 73.0, "sbf": 700.0,
                       "enkf": 0.0003, "sir": 0.0004},
    "error_over_floor": {"fmf": 2.1, "sif-sde": 2.2, "otf": 3.0, "enkf": 6.4, "sir": 10.8},
}


DIM_MODELS = ("quadratic", "linear-gaussian")   # the models whose state dimension is a parameter


def seed_list(seeds: int | Sequence[int]) -> tuple[int, ...]:
    """The seeds that ``seeds`` names: a count K is the seeds 0..K-1, a sequence is the seeds themselves."""
    return tuple(range(seeds)) if isinstance(seeds, int) else tuple(int(s) for s in seeds)


def bench_specs(filters: Sequence[str], sizes: Sequence[int], *, dim: int = 10, n_steps: int = 20,
                seeds: int | Sequence[int] = 1,
                device: str = "cpu", budget: int | None = None, analysis_only: bool = False,
                filter_params: dict[str, dict] | None = None, model: str = "quadratic",
                model_params: dict | None = None, dims: Sequence[int] | None = None) -> list[RunSpec]:
    """The runs of a benchmark: every filter (EnKF always, as the timing baseline) x n x N x seed, on
    the quadratic model of dimension ``dim`` (or of each of ``dims``) unless ``model``/``model_params``
    say otherwise (``linear-gaussian`` has the exact Kalman posterior as its reference; with ``dims``
    and no ``obs_dim`` given its observation dimension is n/2 at each n). ``seeds``: a count K (seeds
    0..K-1) or the seeds themselves."""
    if dims is not None and model not in DIM_MODELS:
        raise ValueError(f"bench: several dimensions need a model with a dimension parameter {DIM_MODELS}, "
                         f"not {model!r}")
    filters = list(filters)
    if "enkf" not in filters:
        filters = ["enkf"] + filters
    specs = []
    for d in (dims if dims is not None else [dim]):
        mparams = {"dim": int(d), **(model_params or {})} if model in DIM_MODELS else dict(model_params or {})
        if dims is not None and model == "linear-gaussian" and "obs_dim" not in (model_params or {}):
            mparams["obs_dim"] = max(1, int(d) // 2)   # m = n/2 at every n (the model's default m is 2)
        for n in sizes:
            for name in filters:
                for s in seed_list(seeds):
                    kw = dict(model=model, filter=name, n_particles=int(n), n_steps=n_steps, seed=s,
                              model_params=dict(mparams), filter_params=dict((filter_params or {}).get(name, {})),
                              budget=budget, device=device, tag="bench")
                    specs.append(RunSpec(**kw))
                    if analysis_only and n <= 4000:   # the reference's joint sample holds 4000 draws
                        specs.append(RunSpec(**kw, prior="reference"))
    return specs


def _dim_of(record: dict) -> int | None:
    return record.get("spec", {}).get("model_params", {}).get("dim")


def _sem(values) -> float | None:
    v = np.asarray(values, dtype=float)
    return float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else None


def summarise(records: Sequence[dict], sizes: Sequence[int], filters: Sequence[str],
              by_dim: bool = False) -> list[dict[str, Any]]:
    """One row per (filter, N), or per (filter, n, N) where the records hold several dimensions or
    ``by_dim`` asks for it (``bench --dims``, even with one n; the rows then carry ``dim``): means
    over seeds, the paper-protocol ratio with its standard error, the EnKF timing ratio and the
    speed-up over the paper code's figures."""
    dims = sorted({d for d in map(_dim_of, records) if d is not None})
    if len(dims) == 0 or (len(dims) == 1 and not by_dim):
        return _summarise_one(records, sizes, filters)
    rows = []
    for d in dims:
        rows += [{"dim": d, **row} for row in _summarise_one([r for r in records if _dim_of(r) == d], sizes, filters)]
    return rows


def _summarise_one(records: Sequence[dict], sizes: Sequence[int], filters: Sequence[str]) -> list[dict[str, Any]]:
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


def _slope(xs: Sequence[float], ys: Sequence[float]) -> float | None:
    """Least-squares slope of log y against log x (None with fewer than two usable points)."""
    pts = [(np.log(x), np.log(y)) for x, y in zip(xs, ys) if x > 0 and y is not None and y > 0 and np.isfinite(y)]
    if len(pts) < 2 or len({p[0] for p in pts}) < 2:
        return None
    lx, ly = np.array(pts).T
    return float(np.polyfit(lx, ly, 1)[0])


def cost_slopes(rows: Sequence[dict]) -> list[dict[str, Any]]:
    """Per filter: the log-log slope of online seconds per step against n at each N (``vs_dim``)
    and against N at each n (``vs_N``); a slope of 1 is linear growth. Only the pairs with at least
    two points appear."""
    ok = [r for r in rows if r.get("status") == "ok"]
    out = []
    for name in dict.fromkeys(r["filter"] for r in ok):
        mine = [r for r in ok if r["filter"] == name]
        vs_dim, vs_n = {}, {}
        for n in sorted({r["N"] for r in mine}):
            pts = sorted((r["dim"], r["online_seconds"]) for r in mine if r["N"] == n and "dim" in r)
            if (s := _slope(*zip(*pts)) if pts else None) is not None:
                vs_dim[n] = s
        for d in sorted({r.get("dim") for r in mine}, key=lambda v: (v is None, v)):
            pts = sorted((r["N"], r["online_seconds"]) for r in mine if r.get("dim") == d)
            if (s := _slope(*zip(*pts)) if pts else None) is not None:
                vs_n[d] = s
        if vs_dim or vs_n:
            out.append({"filter": name, "vs_dim": vs_dim, "vs_N": vs_n})
    return out


def run_bench(filters: Sequence[str], sizes: Sequence[int] = (1000, 10000), *, dim: int = 10, n_steps: int = 20,
              seeds: int | Sequence[int] = 1, device: str = "cpu", threads: int | None = None,
              budget: int | None = None,
              analysis_only: bool = False, store: ResultStore | None = None, workers: int = 1,
              filter_params: dict[str, dict] | None = None, progress: Callable | None = None,
              dims: Sequence[int] | None = None) -> dict[str, Any]:
    """Run the benchmark and return the report written by ``genfilter bench --json``."""
    specs = bench_specs(filters, sizes, dim=dim, n_steps=n_steps, seeds=seeds, device=device, budget=budget,
                        analysis_only=analysis_only, filter_params=filter_params, dims=dims)
    records = run_specs(specs, store, workers=workers, threads=threads, progress=progress)
    return bench_report(records, sizes, filters, dim=dim, n_steps=n_steps, seeds=seeds, device=device,
                        budget=budget, analysis_only=analysis_only, dims=dims)


def bench_report(records: Sequence[dict], sizes: Sequence[int], filters: Sequence[str], *, dim: int, n_steps: int,
                 seeds: int | Sequence[int], device: str, budget: int | None, analysis_only: bool,
                 model: str = "quadratic", model_params: dict | None = None,
                 dims: Sequence[int] | None = None) -> dict[str, Any]:
    """The JSON report of a benchmark's records: machine, configuration, summary rows, the cost
    slopes (:func:`cost_slopes`) and the runs."""
    import torch

    plain = [{k: v for k, v in r.items() if k not in ("truth", "observations", "traceback", "info")} for r in records]
    summary = summarise(records, sizes, filters, by_dim=dims is not None)
    return {"machine": {"platform": platform.platform(), "python": sys.version.split()[0], "torch": torch.__version__,
                        "cpus": os.cpu_count(), "threads": torch.get_num_threads(), "device": device},
            "config": {"model": model, "model_params": model_params or {}, "dim": dim,
                       "dims": list(dims) if dims is not None else None, "n_steps": n_steps,
                       "sizes": list(sizes), "seeds": len(seed_list(seeds)),
                       "seed_values": list(seed_list(seeds)), "budget": budget, "analysis_only": analysis_only},
            "paper_code": PAPER_CODE, "summary": summary, "scaling": cost_slopes(summary), "runs": plain}
