"""``genfilter sweep``, ``reproduce`` and ``plot``: the paper's sweeps, all of its section IV, and figures
from stored records."""
from __future__ import annotations

from pathlib import Path

from .common import (UsageError, _at_least, _chosen_seeds, _executor, _filters, _preset_arg, _prepare_out,
                     _run_driver, _seeds_args, _unsaved, _with_preset)

__all__ = ["cmd_sweep", "cmd_reproduce", "cmd_plot"]


def cmd_sweep(args) -> int:
    """``genfilter sweep``: a shipped sweep or a TOML file at a profile; table (Markdown, CSV) and figure."""
    from .console import warn
    from ..experiment.aggregate import aggregate, markdown_table, write_csv
    from ..experiment.reproduce import _x_value, density_marked, sweep_plot
    from ..experiment.sweep import load_sweep

    filters = _filters(args.filters) if args.filters else None
    sw = load_sweep(args.name, args.profile, seeds=_chosen_seeds(args, None), filters=filters)
    out = _prepare_out(Path(args.out or f"results/sweeps/{sw.name}-{sw.profile}"))
    specs = density_marked(sw, _with_preset(sw.specs(device=args.device), args.preset))
    records = _run_driver(specs, out, args, keep=False)
    rows = aggregate(records, lambda r: _x_value(sw, r), x_name=sw.axis)
    write_csv(rows, out / "table.csv")
    md = markdown_table(rows, sw.axis)
    (out / "table.md").write_text(md)
    print(md)
    fig = sweep_plot(sw, rows, out / f"{sw.name}.png")
    if fig is not None:
        warn(f"wrote {out / 'table.md'}, {out / 'table.csv'}, {fig}")
    failed = [r for r in records if r["status"] != "ok"]
    if failed:
        warn(f"{len(failed)} run(s) failed; first: {failed[0]['filter']}: {failed[0].get('reason', '')}")
    return 1 if failed or _unsaved(records) else 0


def cmd_reproduce(args) -> int:
    """``genfilter reproduce``: every sweep of a profile (or, with ``--dry-run``, their cost estimates)."""
    from .console import DriverProgress, progress_bar, warn
    from .._torch import set_threads
    from ..experiment.driver import prepare
    from ..experiment.reproduce import plan, reproduce

    filters = _filters(args.filters) if args.filters else None
    seeds = _chosen_seeds(args, None)
    if args.check and not args.dry_run:
        raise UsageError("reproduce --check goes with --dry-run")
    if args.dry_run:
        return _dry_run(args, seeds, filters)
    out = Path(args.out or f"results/reproduce-{args.profile}")
    if args.stored and not args.report_only:
        raise UsageError("reproduce --from goes with --report-only (a run writes its records to --out)")
    src = Path(args.stored) if args.stored else out
    if args.report_only and not any(src.glob("runs/*.json")) and not any(src.glob("*/runs/*.json")):
        raise UsageError(f"reproduce --report-only: no stored runs in {str(src / 'runs')!r} "
                         f"({'empty' if (src / 'runs').is_dir() else 'no such folder'}) or in its sweeps' folders "
                         f"({str(src / 'NAME' / 'runs')!r}); run reproduce first, or give the --out (or --from) "
                         "of an earlier one")
    out = _prepare_out(out)
    set_threads(args.threads)
    _, specs = plan(args.profile, seeds=seeds, filters=filters, device=args.device)
    prepare(specs)
    with progress_bar() as prog:
        path = reproduce(args.profile, out, workers=args.workers, threads=args.threads, executor=args.executor,
                         scheduler=args.scheduler, seeds=seeds, filters=filters, device=args.device,
                         progress=DriverProgress(prog), report_only=args.report_only,
                         stored=args.stored)
    warn(f"wrote {path} (figures in {out / 'figures'}, tables in {out / 'tables'})")
    return 0


def _dry_run(args, seeds, filters) -> int:
    """``reproduce --dry-run``: run counts and core-hours from the fitted cost model; ``--check``: its
    error on each stored store's total, each predicted by a fit that leaves that store out."""
    from ..experiment import costs

    if args.calibrate:
        try:
            pts = costs.points(args.calibrate)
            model = costs.fit(pts)
        except ValueError as exc:
            raise UsageError(f"reproduce --calibrate: {exc}") from None
        basis = f"per-run costs fitted on {model.runs} runs in {len(model.stores)} stores under {', '.join(args.calibrate)}"
    else:
        model = costs.default_model()
        basis = (f"per-run costs fitted on {model.runs} stored runs ({len(model.stores)} stores, {model.made}); "
                 "--calibrate DIR refits on yours")
    for profile in ([args.profile] if args.profile_given else ["quick", "paper"]):
        est = costs.estimate(profile, model, workers=args.workers, seeds=seeds, filters=filters)
        print(f"profile {profile}: {est['runs']} runs, about {est['core_hours']:.1f} core-hours: "
              f"{est['hours_on_2_cores']:.1f} h on 2 cores, {est['core_hours'] / args.workers:.1f} h on "
              f"{args.workers} worker(s) (one thread each; {basis})")
        for name, v in est["sweeps"].items():
            print(f"  {name:<14} {v['runs']:>5} runs  {v['core_hours']:8.2f} core-hours")
    if args.check:
        dirs = args.calibrate or [d for d in model.stores if Path(d).is_dir()]
        if not dirs:
            raise UsageError("reproduce --check: none of the calibration's stores is here; give --calibrate DIR")
        try:
            rows = costs.check(costs.points(dirs))
        except ValueError as exc:
            raise UsageError(f"reproduce --check: {exc}") from None
        print("held-out check: each store's runs predicted by a fit on the other stores (run seconds, no reference)")
        print(f"  {'store':<48} {'runs':>5} {'measured h':>11} {'predicted h':>12} {'error':>7}")
        for r in rows:
            print(f"  {r['store']:<48} {r['runs']:>5} {r['measured_s'] / 3600:11.3f} {r['predicted_s'] / 3600:12.3f} "
                  f"{100 * r['error']:+6.0f}%")
        worst = max(rows, key=lambda r: abs(r["error"]))
        inside = sum(abs(r["error"]) <= 0.3 for r in rows)
        print(f"  {inside} of {len(rows)} stores within 30 %; worst {worst['store']} ({100 * worst['error']:+.0f}%)")
    return 0


def cmd_plot(args) -> int:
    """``genfilter plot``: the error figure from the run records stored in a folder."""
    from .. import plots
    from .console import warn
    from ..experiment.store import ResultStore

    folder = Path(args.dir)
    if not folder.is_dir():
        raise UsageError(f"{str(folder)!r} is not a folder")
    store = ResultStore(folder)
    recs = list(store.records())
    for path, why in store.problems:
        warn(f"skipped {path}: {why}")
    if not recs:
        raise UsageError(f"no successful run records under {folder / 'runs'}")
    out = plots.records_error_plot(recs, folder / "errors-from-records.png")
    warn(f"figure written to {out}")
    return 0


def _sweep_options(p, *, seeds: str, filters: str, workers: int, out: str) -> None:
    """The options sweep and reproduce share: seeds, a subset of filters, device, threads, workers, output."""
    _seeds_args(p, seeds)
    p.add_argument("--filters", default=None, help=f"comma-separated subset of {filters}")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=_at_least(1, "threads"), default=None)
    p.add_argument("--workers", type=_at_least(1, "workers"), default=workers, help="parallel runs (processes)")
    p.add_argument("--out", default=None, help=f"output folder (default {out})")


def add_sweep(sub) -> None:
    p = sub.add_parser("sweep", help="one of the paper's sweeps (dim, particles, budget, l63-particles) or a TOML file")
    p.add_argument("name")
    p.add_argument("--profile", default="quick", help="quick (a laptop) or paper (the paper's sizes)")
    _sweep_options(p, seeds="the profile's count", filters="the sweep's filters", workers=1,
                   out="results/sweeps/NAME-PROFILE")
    _preset_arg(p)
    _executor(p)
    p.set_defaults(func=cmd_sweep)


def add_reproduce(sub) -> None:
    p = sub.add_parser("reproduce", help="every figure and table of the paper's §IV (resumable)")
    p.add_argument("--profile", default=None, help="quick (default; a 2-core laptop) or paper")
    p.add_argument("--dry-run", action="store_true", help="print run counts and cost estimates only")
    p.add_argument("--calibrate", default=None, nargs="+", action="extend", metavar="DIR",
                   help="with --dry-run: refit the cost model on the run records stored at or under DIR (several allowed)")
    p.add_argument("--check", action="store_true",
                   help="with --dry-run: the cost model's error on each stored store's total, that store left out of the fit")
    p.add_argument("--report-only", action="store_true", help="run nothing: write the report of the runs stored so far")
    p.add_argument("--from", dest="stored", metavar="DIR",
                   help="with --report-only: read the stored runs from DIR and its sweeps' folders DIR/NAME "
                        "(default --out)")
    _sweep_options(p, seeds="each sweep's count in the profile", filters="filters", workers=2,
                   out="results/reproduce-PROFILE")
    _executor(p)
    p.set_defaults(func=cmd_reproduce)


def add_plot(sub) -> None:
    p = sub.add_parser("plot", help="figures from stored records in DIR")
    p.add_argument("dir")
    p.set_defaults(func=cmd_plot)
