"""The ``genfilter`` command (DESIGN §3): run, compare, bench, plot.

Every command prints a progress bar on long work, writes JSON records and human-readable output
(a table, PNG figures) and exits with status 2 and a one-line reason on bad input.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

__all__ = ["main"]


class UsageError(ValueError):
    """Bad command-line input: reported in one line, exit status 2."""


# -- argument helpers ---------------------------------------------------------------------------------
def _model_params(args) -> dict[str, Any]:
    params: dict[str, Any] = {}
    if getattr(args, "dim", None) is not None:
        params["dim"] = args.dim
    elif args.command == "compare" and args.model == "quadratic":
        params["dim"] = 4  # the main job's default: small enough for minutes on a laptop
    if getattr(args, "obs_dim", None) is not None:
        params["obs_dim"] = args.obs_dim
    return params


def _parse_sets(items: Sequence[str], filters: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``--set key=value`` (all filters that have ``key``) or ``--set fmf.key=value``."""
    from . import filters as gff
    from .params import parse_value

    out: dict[str, dict[str, Any]] = {f: {} for f in filters}
    for item in items or []:
        if "=" not in item:
            raise UsageError(f"--set expects key=value or filter.key=value, got {item!r}")
        key, text = item.split("=", 1)
        target = list(filters)
        if "." in key:
            fname, key = key.split(".", 1)
            if fname not in filters:
                raise UsageError(f"--set {item!r}: filter {fname!r} is not among {', '.join(filters)}")
            target = [fname]
        used = False
        for f in target:
            cls = gff.get_class(f).Params
            if key in {p[0] for p in cls.describe()}:
                out[f][key] = parse_value(cls, key, text)
                used = True
        if not used:
            raise UsageError(f"--set {item!r}: no selected filter has a parameter {key!r}")
    return out


def _filters(arg: str) -> list[str]:
    from . import filters as gff

    names = gff.available() if arg in ("all", "") else [s.strip() for s in arg.split(",") if s.strip()]
    for n in names:
        gff.get_class(n)  # raises ValueError for unknown names
    return names


def _progress():
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description:<22}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    transient=False)


def _table(rows: list[dict[str, Any]], title: str):
    from rich.console import Console
    from rich.table import Table

    t = Table(title=title)
    extra = any("analysis_ratio" in r for r in rows)  # bench --analysis-only
    cols = ("filter", "aa-SW2", "floor", "error/floor") + (("analysis-only e/f",) if extra else ()) + (
        "online s/step", "spin-up s")
    for col in cols:
        t.add_column(col, justify="left" if col == "filter" else "right")
    for r in rows:
        if r.get("status") == "failed":
            t.add_row(r["filter"], "failed", *[""] * (len(cols) - 3), r["reason"][:60])
            continue
        mid = (f"{r['analysis_ratio']:.2f}" if "analysis_ratio" in r else "",) if extra else ()
        t.add_row(r["filter"], f"{r['error']:.4f}", f"{r['floor']:.4f}", f"{r['ratio']:.2f}", *mid,
                  f"{r['online_seconds']:.4f}", f"{r['spinup_seconds']:.3f}")
    Console().print(t)


# -- commands -----------------------------------------------------------------------------------------
def _compare_filters(args, names: list[str], title: str) -> tuple[dict, list[dict]]:
    """Run ``names`` on one shared truth and reference; return results and summary rows."""
    import genfilter as gf
    from .experiment.run import simulate_observations
    from .experiment.spec import set_threads

    set_threads(args.threads)
    model = gf.models.make(args.model, **_model_params(args))
    sets = _parse_sets(args.set, names)
    n_steps = args.steps or model.n_steps
    truth, obs = simulate_observations(model, n_steps, args.seed)
    results, rows = {}, []
    with _progress() as prog:
        method = gf.reference.method_for(model)
        units = len(model.block_models() or []) if method == "block-sir" else n_steps
        task = prog.add_task(f"reference ({method})", total=units if method != "kalman" else 1)
        ref = gf.reference.compute(model, obs, size=args.reference_size, seed=args.seed,
                                   progress=lambda k: prog.update(task, completed=k))
        prog.update(task, completed=prog.tasks[task].total)
        for name in names:
            task = prog.add_task(name, total=n_steps)
            kw = dict(sets[name])
            if args.budget is not None and name not in ("enkf", "sir"):
                kw["budget"] = args.budget
            try:
                flt = gf.filters.make(name, device=args.device, seed=args.seed, **kw)
                res = gf.run(model, flt, n_particles=args.N, n_steps=n_steps, seed=args.seed, reference=ref,
                             progress=lambda k, T, task=task: prog.update(task, completed=k))
            except (ValueError, FloatingPointError, RuntimeError) as exc:
                if isinstance(exc, ValueError) and len(names) == 1:
                    raise
                rows.append({"filter": name, "status": "failed", "reason": f"{type(exc).__name__}: {exc}"})
                continue
            results[name] = res
            rows.append({"status": "ok", **res.summary()})
    _table(rows, title)
    return results, rows


def _write_outputs(out: Path, results: dict, rows: list[dict], args, name: str) -> None:
    from . import plots
    from .experiment.store import ResultStore

    store = ResultStore(out)
    for fname, res in results.items():
        cfg = {"command": name, "model": args.model, "model_params": _model_params(args), "filter": fname,
               "n_particles": args.N, "n_steps": len(res.error), "seed": args.seed, "budget": args.budget,
               "set": args.set or []}
        store.write(cfg, {"status": "ok", **res.to_record()})
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(rows, indent=1))
    if results:
        plots.density_over_time(results, out / "density.png")
        plots.error_over_time(results, out / "error.png")
    print(f"records in {out / 'runs'}, summary {out / (name + '.json')}, figures {out / 'density.png'}, "
          f"{out / 'error.png'}", file=sys.stderr)


def cmd_run(args) -> int:
    names = _filters(args.filter)
    if len(names) != 1:
        raise UsageError("run takes exactly one --filter (use compare for several)")
    results, rows = _compare_filters(args, names, f"genfilter run: {args.model}")
    out = Path(args.out or f"results/run-{args.model}-{names[0]}-N{args.N}-s{args.seed}")
    _write_outputs(out, results, rows, args, "run")
    return 0 if results else 1


def cmd_compare(args) -> int:
    names = _filters(args.filters)
    results, rows = _compare_filters(args, names, f"genfilter compare: {args.model}, N = {args.N}")
    dims = "-d" + "-".join(str(v) for v in _model_params(args).values()) if _model_params(args) else ""
    out = Path(args.out or f"results/compare-{args.model}{dims}-N{args.N}-s{args.seed}")
    _write_outputs(out, results, rows, args, "compare")
    return 0 if results else 1


def cmd_bench(args) -> int:
    from .bench import run_bench

    report = run_bench(filters=_filters(args.filters), sizes=[int(s) for s in args.sizes.split(",")],
                       dim=args.dim, n_steps=args.steps, seeds=args.seeds, device=args.device,
                       threads=args.threads, budget=args.budget, analysis_only=args.analysis_only)
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1))
    print(f"benchmark written to {path}", file=sys.stderr)
    return 0


def cmd_plot(args) -> int:
    from . import plots
    from .experiment.store import ResultStore

    store = ResultStore(args.dir)
    recs = list(store.records())
    if not recs:
        raise UsageError(f"no run records under {Path(args.dir) / 'runs'}")
    out = plots.records_error_plot(recs, Path(args.dir) / "errors-from-records.png")
    print(f"figure written to {out}", file=sys.stderr)
    return 0


# -- parser -------------------------------------------------------------------------------------------
def _common(p: argparse.ArgumentParser, *, model_default: str, dim_default: int | None) -> None:
    p.add_argument("--model", default=model_default, help="model name (quadratic, lorenz63, lorenz63-euler, "
                                                          "linear-gaussian)")
    p.add_argument("--dim", type=int, default=dim_default, help="state dimension (quadratic, linear-gaussian)")
    p.add_argument("--obs-dim", type=int, default=None, help="observation dimension (linear-gaussian)")
    p.add_argument("-N", type=int, default=1000, help="ensemble size")
    p.add_argument("--steps", type=int, default=None, help="analysis steps (default: the model's horizon)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--budget", type=int, default=None, help="online budget level (0, 1, 4, 16)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="set a hyper-parameter (filter.key=value for one filter); repeatable")
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    p.add_argument("--threads", type=int, default=None, help="PyTorch threads (default: all cores)")
    p.add_argument("--reference-size", type=int, default=None, help="reference particles (default per model)")
    p.add_argument("--out", default=None, help="output folder")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="genfilter", description="Simulation-based filtering with generative models")
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="one filter, one run: table, JSON record, figures")
    _common(p, model_default="quadratic", dim_default=None)
    p.add_argument("--filter", required=True)
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("compare", help="every filter on one truth and reference: table and figures")
    _common(p, model_default="quadratic", dim_default=None)
    p.add_argument("--filters", default="all", help="comma-separated names or 'all'")
    p.set_defaults(func=cmd_compare)
    p = sub.add_parser("bench", help="speed/accuracy benchmark on the quadratic model (DESIGN §9)")
    p.add_argument("--json", default="bench.json")
    p.add_argument("--filters", default="all")
    p.add_argument("--sizes", default="1000,10000", help="ensemble sizes, comma-separated")
    p.add_argument("--dim", type=int, default=10)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--seeds", type=int, default=1, help="number of seeds (truths) to average over")
    p.add_argument("--budget", type=int, default=None, help="online budget level (default: each filter's own)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--analysis-only", action="store_true",
                   help="also run each filter from reference priors (error of the analysis map alone)")
    p.set_defaults(func=cmd_bench)
    p = sub.add_parser("plot", help="figures from stored records in DIR")
    p.add_argument("dir")
    p.set_defaults(func=cmd_plot)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "N", 2) < 2:
        print("genfilter: error: -N must be >= 2", file=sys.stderr)
        return 2
    try:
        return args.func(args)
    except ValueError as exc:  # UsageError included
        print(f"genfilter: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("genfilter: interrupted (stored records are kept)", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
