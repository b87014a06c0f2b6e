"""``genfilter bench``: the speed/accuracy benchmark, against N and, with ``--dims``, against n."""
from __future__ import annotations

import json
from pathlib import Path

from .common import (BUDGET_HELP, KEY_VALUE_RULES, UsageError, _at_least, _chosen_seeds, _executor, _filters,
                     _parse_sets,
                     _preset_arg, _prepare_out, _run_driver, _seeds_args, _with_preset)

__all__ = ["cmd_bench"]


def cmd_bench(args) -> int:
    """``genfilter bench``: every filter x N (x n) x seed; the JSON report, tables and, with ``--dims``, the figure."""
    from .console import table, warn
    from ..experiment.bench import DIM_MODELS, bench_report, bench_specs

    names = _filters(args.filters)
    seeds = _chosen_seeds(args, (0,))
    sizes = _int_list(args.sizes, "--sizes", 2)
    dims = _int_list(args.dims, "--dims", 1) if args.dims else None
    if dims is not None and args.model not in DIM_MODELS:
        raise UsageError(f"--dims needs a model with a dimension ({', '.join(DIM_MODELS)}), not {args.model!r}")
    path = Path(args.json)
    if path.is_dir():
        raise UsageError(f"--json {str(path)!r} is a folder; give a file name")
    _prepare_out(path.parent if str(path.parent) else Path("."))
    out = _prepare_out(Path(args.out)) if args.out else None
    sets = _parse_sets(args.set, sorted(set(names) | {"enkf"}))
    mparams = {"obs_dim": args.obs_dim} if args.obs_dim is not None else {}
    specs = bench_specs(names, sizes, dim=args.dim, n_steps=args.steps, seeds=seeds, device=args.device,
                        budget=args.budget, analysis_only=args.analysis_only, filter_params=sets,
                        model=args.model, model_params=mparams, dims=dims)
    specs = _with_preset(specs, args.preset)
    records = _run_driver(specs, out, args, keep=False)
    report = bench_report(records, sizes, names, dim=args.dim, n_steps=args.steps, seeds=seeds,
                          device=args.device, budget=args.budget, analysis_only=args.analysis_only,
                          model=args.model, model_params=specs[0].model_params if specs else {}, dims=dims)
    summary = report["summary"]
    path.write_text(json.dumps(report, indent=1, default=str))
    for d in (dims or [args.dim if args.model in DIM_MODELS else None]):
        for n in sizes:
            where = f"n={d}, " if d is not None else ""
            table([r for r in summary if r["N"] == n and r.get("dim", d) == d],
                  f"bench: {args.model} {where}N={n}, {len(seeds)} seed(s); paper e/f = the paper code's protocol")
    if dims:
        _bench_against_dim(report, path)
    warn(f"benchmark written to {path}")
    return 1 if any(r["status"] != "ok" for r in records) else 0


def _int_list(text: str, flag: str, lo: int) -> list[int]:
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"{flag} expects comma-separated integers, got {text!r}") from None
    if not values or min(values) < lo:
        raise UsageError(f"{flag} must be integers >= {lo}, got {text!r}")
    return values


def _bench_against_dim(report: dict, path: Path) -> None:
    """``bench --dims``: error/floor and online s/step against n (one table per N), the cost slopes,
    and the figure of aa-SW2 against n beside the JSON."""
    from .. import plots
    from .console import plain_table, warn

    rows = [r for r in report["summary"] if r.get("status") == "ok"]
    for n in report["config"]["sizes"]:
        mine = [r for r in rows if r["N"] == n]
        dims = sorted({r["dim"] for r in mine})
        for key, label in (("ratio", "error/floor"), ("online_seconds", "online s/step")):
            cells = {}
            for r in mine:
                cells.setdefault(r["filter"], {"filter": r["filter"]})[f"n={r['dim']}"] = r[key]
            plain_table([{"filter": c["filter"], **{f"n={d}": c.get(f"n={d}") for d in dims}} for c in cells.values()],
                        f"{label}, N={n}")
        fig_rows = [{"filter": r["filter"], "x": r["dim"], "error": r["error"], "error_sem": None, "floor": r["floor"],
                     "seeds": r["seeds"], "level": None} for r in mine]
        if fig_rows:
            fig = plots.sweep_figure(fig_rows, path.with_name(f"{path.stem}-dims-N{n}.png"), x="x",
                                     xlabel="state dimension n", title=f"bench: aa-SW2 against n, N = {n}")
            warn(f"wrote {fig}")
    slopes = [{"filter": s["filter"], **{f"slope vs n (N={k})": v for k, v in s["vs_dim"].items()}}
              for s in report["scaling"] if s["vs_dim"]]
    if slopes:
        plain_table(slopes, "online s/step ∝ n^slope")


def add_bench(sub) -> None:
    p = sub.add_parser("bench", help="speed/accuracy benchmark, the quadratic model by default")
    p.add_argument("--model", default="quadratic", help="model name (quadratic, linear-gaussian, lorenz63, ...)")
    p.add_argument("--obs-dim", type=_at_least(1, "obs-dim"), default=None, help="observation dimension (linear-gaussian)")
    p.add_argument("--json", default="bench.json")
    p.add_argument("--out", default=None, help="store the run records here (a rerun skips stored runs)")
    p.add_argument("--filters", default="all")
    p.add_argument("--sizes", default="1000,10000", help="ensemble sizes, comma-separated")
    p.add_argument("--dim", type=_at_least(2, "dim"), default=10)
    p.add_argument("--dims", default=None, metavar="N1,N2,...",
                   help="several state dimensions: error/floor and online s/step against n, with their log-log slope")
    p.add_argument("--steps", type=_at_least(1, "steps"), default=20)
    _seeds_args(p, "1 (seed 0): the truths to average over")
    p.add_argument("--budget", type=_at_least(0, "budget"), default=None, help=BUDGET_HELP + "; default: each filter's own")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help=f"as for compare: filter.key=value for one filter; {KEY_VALUE_RULES}")
    _preset_arg(p)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=_at_least(1, "threads"), default=None)
    p.add_argument("--workers", type=_at_least(1, "workers"), default=1, help="parallel runs (processes)")
    p.add_argument("--analysis-only", action="store_true",
                   help="also run each filter from reference priors (error of the analysis map alone)")
    _executor(p)
    p.set_defaults(func=cmd_bench)
