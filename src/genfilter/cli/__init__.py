"""The ``genfilter`` command (DESIGN §3): run, compare, bench, sweep, reproduce, tune, presets, assimilate, plot.

The CLI only parses, validates and prints: every run goes through the one driver
(:mod:`genfilter.experiment.driver`), which writes each record the moment its run ends. Every
bad input is one line on stderr and exit status 2, before any expensive work (reference,
training); a run that fails is a stored record and exit status 1.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Sequence

__all__ = ["main", "build_parser"]


class UsageError(ValueError):
    """Bad command-line input: reported in one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump) and exit status 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        sub = self.prog.split()[-1]
        raise UsageError(message if sub == "genfilter" else f"{sub}: {message}")


# -- argument helpers ---------------------------------------------------------------------------------
def _at_least(lo: int, what: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {text!r}") from None
        if value < lo:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {value}")
        return value
    parse.__name__ = what
    return parse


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
    from .. import filters as gff
    from ..params import parse_value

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
            known = sorted({p[0] for f in target for p in gff.get_class(f).Params.describe()})
            raise UsageError(f"--set {item!r}: no selected filter has a parameter {key!r}; "
                             f"valid keys: {', '.join(known)}")
    return out


def _preset_of(preset: str | None, names: Sequence[str]) -> dict[str, str | None]:
    """Which of ``names`` take ``--preset`` (those with an entry in it); an error if none does."""
    if preset is None:
        return {n: None for n in names}
    from ..presets import read_preset

    entries = read_preset(preset).get("filters", {})
    if not any(n in entries for n in names):
        raise UsageError(f"--preset {preset!r} has no entry for {', '.join(names)} (it has: "
                         f"{', '.join(sorted(entries)) or 'none'})")
    return {n: preset if n in entries else None for n in names}


def _filters(arg: str) -> list[str]:
    from .. import filters as gff

    if arg.strip() == "all":
        return gff.available()
    names = [s.strip() for s in arg.split(",") if s.strip()]
    if not names:
        raise UsageError(f"no filter named in {arg!r}; choose from {', '.join(gff.available())} or 'all'")
    for n in names:
        gff.get_class(n)  # raises ValueError for unknown names
    if len(set(names)) != len(names):
        raise UsageError(f"a filter is named twice in {arg!r}")
    return names


_CREATED: list[Path] = []   # the folders _prepare_out created, in the order it created them


def _prepare_out(path: Path) -> Path:
    """Create the output folder and prove it writable, before any work (a command refused later for bad
    input removes what this created, if it is still empty: see :func:`_remove_unused_out`)."""
    if path.exists() and not path.is_dir():
        raise UsageError(f"--out {str(path)!r} is a file, not a folder")
    _CREATED.extend(reversed([p for p in (path, *path.parents) if not p.exists()]))   # outermost first
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".genfilter-write-test-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise UsageError(f"--out {str(path)!r} is not writable: {exc.strerror or exc}") from None
    return path


def _remove_unused_out() -> None:
    """Remove the folders :func:`_prepare_out` created, last created first, where nothing was written into them."""
    while _CREATED:
        try:
            _CREATED.pop().rmdir()   # only an empty folder goes
        except OSError:
            pass


def _specs(args, names: list[str], tag: str) -> list:
    from ..experiment.spec import RunSpec

    sets = _parse_sets(args.set, names)
    presets = _preset_of(args.preset, names)
    return [RunSpec(model=args.model, filter=name, n_particles=args.N, n_steps=args.steps, seed=args.seed,
                    model_params=_model_params(args), filter_params=sets[name], budget=args.budget,
                    preset=presets[name],
                    device=args.device, reference_size=args.reference_size, tag=tag) for name in names]


def _with_preset(specs: list, preset: str | None) -> list:
    """``specs`` with ``--preset`` applied to the filters that have an entry in it."""
    import dataclasses

    if preset is None:
        return specs
    of = _preset_of(preset, sorted({s.filter for s in specs}))
    return [dataclasses.replace(s, preset=of[s.filter]) if of[s.filter] else s for s in specs]


def _run_driver(specs, out: Path | None, args, *, keep: bool) -> list[dict]:
    from .console import DriverProgress, progress_bar, warn
    from .._torch import set_threads
    from ..experiment.driver import prepare, run_specs
    from ..experiment.store import ResultStore

    set_threads(args.threads)
    prepare(specs)  # every spec resolved (bad --set, --device, sizes) before the reference is computed
    store = ResultStore(out) if out is not None else None
    with progress_bar() as prog:
        records = run_specs(specs, store, workers=args.workers, threads=args.threads, keep=keep,
                            executor=getattr(args, "executor", "local"), scheduler=getattr(args, "scheduler", None),
                            progress=DriverProgress(prog))
    if store is not None:
        for path, why in store.problems:
            warn(f"{path}: {why}; its run was redone")
    skipped = sum(bool(r.get("skipped")) for r in records)
    if skipped:
        warn(f"{skipped} run(s) already stored in {store.runs} were skipped (delete them to rerun)")
    return records


def _rows(records: list[dict]) -> list[dict]:
    rows = []
    for r in records:
        if r["status"] == "ok":
            rows.append({"filter": r["filter"], "status": "ok", **r["summary"]})
        else:
            rows.append({"filter": r["filter"], "status": "failed", "reason": r.get("reason", "")})
    return rows


def _finish(out: Path, records: list[dict], name: str, title: str) -> int:
    """Table, summary JSON and figures of a run/compare; exit status 1 if any run failed."""
    from .. import plots
    from .console import table, warn

    rows = _rows(records)
    table(rows, title)
    (out / f"{name}.json").write_text(json.dumps(rows, indent=1, default=str))
    written = [out / "runs", out / f"{name}.json"]
    ok = [r for r in records if r["status"] == "ok"]
    results = {r["filter"]: r["result"] for r in ok if "result" in r}
    if results:
        written.append(plots.density_over_time(results, out / "density.png"))
    elif ok:
        warn("no fresh run to draw densities from (all runs were stored before); density.png not redrawn")
    if ok:
        written.append(plots.records_error_over_time(ok, out / "error.png"))
    warn("wrote " + ", ".join(str(p) for p in written if p.exists()))
    failed = [r for r in records if r["status"] != "ok"]
    for r in failed:
        warn(f"{r['filter']} failed: {r.get('reason', '')}")
    return 1 if failed else 0


# -- commands -----------------------------------------------------------------------------------------
def cmd_run(args) -> int:
    names = _filters(args.filter)
    if len(names) != 1:
        raise UsageError("run takes exactly one --filter (use compare for several)")
    specs = _specs(args, names, "run")
    out = _prepare_out(Path(args.out or f"results/run-{args.model}-{names[0]}-N{args.N}-s{args.seed}"))
    records = _run_driver(specs, out, args, keep=True)
    return _finish(out, records, "run", f"genfilter run: {args.model}")


def cmd_compare(args) -> int:
    names = _filters(args.filters)
    specs = _specs(args, names, "compare")
    params = _model_params(args)
    dims = "-d" + "-".join(str(v) for v in params.values()) if params else ""
    out = _prepare_out(Path(args.out or f"results/compare-{args.model}{dims}-N{args.N}-s{args.seed}"))
    records = _run_driver(specs, out, args, keep=True)
    return _finish(out, records, "compare", f"genfilter compare: {args.model}, N = {args.N}")


def cmd_bench(args) -> int:
    from .console import table, warn
    from ..experiment.bench import DIM_MODELS, bench_report, bench_specs

    names = _filters(args.filters)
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
    specs = bench_specs(names, sizes, dim=args.dim, n_steps=args.steps, seeds=args.seeds, device=args.device,
                        budget=args.budget, analysis_only=args.analysis_only, filter_params=sets,
                        model=args.model, model_params=mparams, dims=dims)
    specs = _with_preset(specs, args.preset)
    records = _run_driver(specs, out, args, keep=False)
    report = bench_report(records, sizes, names, dim=args.dim, n_steps=args.steps, seeds=args.seeds,
                          device=args.device, budget=args.budget, analysis_only=args.analysis_only,
                          model=args.model, model_params=specs[0].model_params if specs else {}, dims=dims)
    summary = report["summary"]
    path.write_text(json.dumps(report, indent=1, default=str))
    for d in (dims or [args.dim if args.model in DIM_MODELS else None]):
        for n in sizes:
            where = f"n={d}, " if d is not None else ""
            table([r for r in summary if r["N"] == n and r.get("dim", d) == d],
                  f"bench: {args.model} {where}N={n}, {args.seeds} seed(s); paper e/f = the paper code's protocol")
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


def cmd_sweep(args) -> int:
    from .console import warn
    from ..experiment.aggregate import aggregate, markdown_table, write_csv
    from ..experiment.reproduce import _x_value, sweep_plot
    from ..experiment.sweep import load_sweep

    filters = _filters(args.filters) if args.filters else None
    sw = load_sweep(args.name, args.profile, seeds=args.seeds, filters=filters)
    out = _prepare_out(Path(args.out or f"results/sweeps/{sw.name}-{sw.profile}"))
    specs = _with_preset(sw.specs(device=args.device), args.preset)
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
    return 1 if failed else 0


def cmd_reproduce(args) -> int:
    from .console import DriverProgress, progress_bar, warn
    from .._torch import set_threads
    from ..experiment.driver import prepare
    from ..experiment.reproduce import calibration, estimate, plan, reproduce

    filters = _filters(args.filters) if args.filters else None
    if args.dry_run:
        cal = calibration(args.calibrate) if args.calibrate else None
        basis = (f"per-run costs calibrated on {cal['runs']} runs stored in {args.calibrate}" if cal
                 else "per-run costs measured on this project's 2-core machine, calibrated on its quick profile")
        for profile in ([args.profile] if args.profile_given else ["quick", "paper"]):
            est = estimate(profile, workers=args.workers, seeds=args.seeds, filters=filters, calibrated=cal)
            print(f"profile {profile}: {est['runs']} runs, about {est['core_hours']:.1f} core-hours: "
                  f"{est['hours_on_2_cores']:.1f} h on 2 cores, {est['core_hours'] / args.workers:.1f} h on "
                  f"{args.workers} worker(s) (one thread each; {basis})")
            for name, v in est["sweeps"].items():
                print(f"  {name:<14} {v['runs']:>5} runs  {v['core_hours']:8.2f} core-hours")
        return 0
    out = _prepare_out(Path(args.out or f"results/reproduce-{args.profile}"))
    set_threads(args.threads)
    _, specs = plan(args.profile, seeds=args.seeds, filters=filters, device=args.device)
    prepare(specs)
    with progress_bar() as prog:
        path = reproduce(args.profile, out, workers=args.workers, threads=args.threads, executor=args.executor,
                         scheduler=args.scheduler, seeds=args.seeds, filters=filters, device=args.device,
                         progress=DriverProgress(prog), report_only=args.report_only)
    warn(f"wrote {path} (figures in {out / 'figures'}, tables in {out / 'tables'})")
    return 0


def cmd_plot(args) -> int:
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


def cmd_assimilate(args) -> int:
    """Filter a recorded observation series: ensembles (NetCDF), a JSON record and a figure."""
    import re
    import time

    from .. import filters as gff
    from .console import progress_bar, warn
    from .._torch import set_threads
    from ..errors import GenfilterError
    from .. import plots
    from ..cycle import assimilate
    from ..experiment.spec import environment
    from ..experiment.store import write_record
    from ..io import read_initial_ensemble, read_observations, write_ensembles
    from ..models.loading import load_model, observed_coordinates, state_names
    from ..params import parse_params

    names = _filters(args.filter)
    if len(names) != 1:
        raise UsageError("assimilate takes exactly one --filter")
    name = names[0]
    sets = _parse_sets(args.set, names)[name]
    if args.budget is not None:
        if not gff.get_class(name).has_budget:
            raise UsageError(f"--budget: filter {name!r} has no online budget (learned filters only)")
        sets["budget"] = args.budget
    model_params = parse_params(args.model_param)
    model = load_model(args.model, model_params)
    observed_coordinates(model)          # a bad declaration fails now, not at the figure
    series = read_observations(args.observations, model.dim_y, model_name=model.name)
    x0 = read_initial_ensemble(args.x0, args.N, model.dim_x) if args.x0 else None
    n_particles = len(x0) if x0 is not None else (args.N or 1000)
    flt = gff.make(name, device=args.device, seed=args.seed, preset=_preset_of(args.preset, [name])[name], **sets)
    if flt.requires_likelihood and not model.has_likelihood:
        raise UsageError(f"filter {name!r} needs a model with log_likelihood; {model.name!r} has none")
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(model.name)).strip("_") or "model"
    out = _prepare_out(Path(args.out or f"results/assimilate-{safe}-{name}-N{n_particles}-s{args.seed}"))
    set_threads(args.threads)
    state = state_names(model)
    config = {"model": {"spec": args.model, "params": model_params, "config": model.config()},
              "filter": {"name": name, "params": flt.params.as_dict()}, "n_particles": n_particles,
              "seed": args.seed, "keep": args.keep, "device": flt.device,
              "observations": {"file": str(args.observations), "n_steps": series.n_steps,
                               "n_missing": int(series.missing.sum()), "components": series.names,
                               "time": series.time_name},
              "x0": str(args.x0) if args.x0 else None}
    t0 = time.perf_counter()
    try:
        with progress_bar() as prog:
            task = prog.add_task(f"{name} N={n_particles}", total=series.n_steps)
            res = assimilate(model, flt, series.values, n_particles=n_particles, seed=args.seed, x0=x0,
                             keep=args.keep, progress=lambda t, total: prog.update(task, completed=t))
    except GenfilterError as exc:   # the filter or the model failed at some step: a record, exit 1
        reason = f"{type(exc).__name__}: {exc}".splitlines()[0]
        rec = out / "assimilate.json"
        rec.write_text(json.dumps({"status": "failed", "config": config, "reason": reason,
                                   "failed_step": getattr(flt, "step", None),
                                   "environment": environment(flt.device, args.threads)}, indent=1, default=str))
        warn(f"{name} failed: {reason} (record in {rec})")
        return 1
    wall = time.perf_counter() - t0
    ens = write_ensembles(res, series, out / "ensembles.nc", config=config, names=state)
    rec = write_record(res, series, out / "assimilate.json", config=config, names=state,
                             extra={"wall_seconds": wall, "ensembles": str(ens),
                                    "environment": environment(flt.device, args.threads)})
    fig = plots.density_figure(res, series, out / "density.png", model=model, names=state)
    warn(f"wrote {ens}, {rec}, {fig} ({series.n_steps} steps, {int(series.missing.sum())} without data, "
         f"{wall:.1f} s)")
    return 0


# -- parser -------------------------------------------------------------------------------------------
def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default="quadratic", help="model name (quadratic, lorenz63, lorenz63-euler, "
                                                        "linear-gaussian)")
    p.add_argument("--dim", type=_at_least(1, "dim"), default=None, help="state dimension (quadratic, linear-gaussian)")
    p.add_argument("--obs-dim", type=_at_least(1, "obs-dim"), default=None, help="observation dimension (linear-gaussian)")
    p.add_argument("-N", type=_at_least(2, "N"), default=1000, help="ensemble size")
    p.add_argument("--steps", type=_at_least(1, "steps"), default=None, help="analysis steps (default: the model's)")
    p.add_argument("--seed", type=_at_least(0, "seed"), default=0)
    p.add_argument("--budget", type=_at_least(0, "budget"), default=None, help="online budget level (0, 1, 4, 16)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="set a hyper-parameter (filter.key=value for one filter); repeatable")
    _preset_arg(p)
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    p.add_argument("--threads", type=_at_least(1, "threads"), default=None, help="PyTorch threads (default: all cores)")
    p.add_argument("--workers", type=_at_least(1, "workers"), default=1, help="parallel runs (processes)")
    p.add_argument("--reference-size", type=_at_least(2, "reference-size"), default=None,
                   help="reference particles (default per model)")
    p.add_argument("--out", default=None, help="output folder")
    _executor(p)


def _preset_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default=None, help="tuned hyper-parameters (a name from 'genfilter presets' or a "
                                                  "JSON file) for the filters it has; --set applies on top")


def _executor(p: argparse.ArgumentParser) -> None:
    p.add_argument("--executor", default="local", choices=("local", "dask"),
                   help="local processes (default) or a Dask cluster")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://HOST:PORT (default: a "
                                                     "LocalCluster of --workers processes)")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="genfilter", description="Simulation-based filtering with generative models")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("run", help="one filter, one run: table, JSON record, figures")
    _common(p)
    p.add_argument("--filter", required=True)
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("compare", help="every filter on one truth and reference: table and figures")
    _common(p)
    p.add_argument("--filters", default="all", help="comma-separated names or 'all'")
    p.set_defaults(func=cmd_compare)
    p = sub.add_parser("bench", help="speed/accuracy benchmark, the quadratic model by default (DESIGN §9)")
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
    p.add_argument("--seeds", type=_at_least(1, "seeds"), default=1, help="number of seeds (truths) to average over")
    p.add_argument("--budget", type=_at_least(0, "budget"), default=None, help="online budget level (default: each filter's own)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="as for compare")
    _preset_arg(p)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=_at_least(1, "threads"), default=None)
    p.add_argument("--workers", type=_at_least(1, "workers"), default=1, help="parallel runs (processes)")
    p.add_argument("--analysis-only", action="store_true",
                   help="also run each filter from reference priors (error of the analysis map alone)")
    _executor(p)
    p.set_defaults(func=cmd_bench)
    p = sub.add_parser("sweep", help="one of the paper's sweeps (dim, particles, budget, l63-particles) or a TOML file")
    p.add_argument("name")
    p.add_argument("--profile", default="quick", help="quick (a laptop) or paper (the paper's sizes)")
    p.add_argument("--seeds", type=_at_least(1, "seeds"), default=None, help="override the profile's seed count")
    p.add_argument("--filters", default=None, help="comma-separated subset of the sweep's filters")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=_at_least(1, "threads"), default=None)
    p.add_argument("--workers", type=_at_least(1, "workers"), default=1, help="parallel runs (processes)")
    p.add_argument("--out", default=None, help="output folder (default results/sweeps/NAME-PROFILE)")
    _preset_arg(p)
    _executor(p)
    p.set_defaults(func=cmd_sweep)
    p = sub.add_parser("reproduce", help="every figure and table of the paper's §IV (resumable)")
    p.add_argument("--profile", default=None, help="quick (default; a 2-core laptop) or paper")
    p.add_argument("--dry-run", action="store_true", help="print run counts and cost estimates only")
    p.add_argument("--calibrate", default=None, metavar="DIR",
                   help="with --dry-run: correct the cost model with the run records stored in DIR")
    p.add_argument("--report-only", action="store_true", help="run nothing: write the report of the runs stored so far")
    p.add_argument("--seeds", type=_at_least(1, "seeds"), default=None, help="override every sweep's seed count")
    p.add_argument("--filters", default=None, help="comma-separated subset of filters")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=_at_least(1, "threads"), default=None)
    p.add_argument("--workers", type=_at_least(1, "workers"), default=2, help="parallel runs (processes)")
    p.add_argument("--out", default=None, help="output folder (default results/reproduce-PROFILE)")
    _executor(p)
    p.set_defaults(func=cmd_reproduce)
    from .tune import add_parsers

    add_parsers(sub, _at_least)
    p = sub.add_parser("plot", help="figures from stored records in DIR")
    p.add_argument("dir")
    p.set_defaults(func=cmd_plot)
    p = sub.add_parser("assimilate", help="filter your own observation series: ensembles, record, figure")
    p.add_argument("--model", required=True, help="a built-in name (quadratic, lorenz63, lorenz63-euler, "
                   "linear-gaussian), package.module:Class or path/to/file.py:Class (a StateSpaceModel)")
    p.add_argument("--model-param", action="append", metavar="KEY=VALUE",
                   help="a constructor argument of the model (int, float, bool, JSON list, else a string); "
                        "repeatable")
    p.add_argument("--observations", required=True, metavar="FILE",
                   help="CSV (header row; optional time or t column), .npy or NetCDF: time x observed "
                        "components; an empty or NaN row is a step without data")
    p.add_argument("--filter", required=True)
    p.add_argument("-N", type=_at_least(2, "N"), default=None, help="ensemble size (default 1000, or --x0's)")
    p.add_argument("--seed", type=_at_least(0, "seed"), default=0)
    p.add_argument("--keep", default="all", choices=("all", "moments", "last"),
                   help="store every ensemble (all), only means and stds (moments) or the last ensemble")
    p.add_argument("--x0", default=None, metavar="FILE.npy", help="initial ensemble (N, dim_x) instead of the "
                                                                  "model's initial law")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="set a filter hyper-parameter; repeatable")
    _preset_arg(p)
    p.add_argument("--budget", type=_at_least(0, "budget"), default=None, help="online budget level (learned filters)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    p.add_argument("--threads", type=_at_least(1, "threads"), default=None, help="PyTorch threads (default: all cores)")
    p.add_argument("--out", default=None, help="output folder (default results/assimilate-MODEL-FILTER-NN-sSEED)")
    p.set_defaults(func=cmd_assimilate)
    return ap


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler's or a user's ``kill``), raised where the command is, so that it stops the way an
    interrupt does: pools are shut and their workers stopped, every finished record is kept."""


def _on_sigterm(signum, frame):
    raise Terminated()


def main(argv: Sequence[str] | None = None) -> int:
    _CREATED.clear()
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        args = build_parser().parse_args(argv)
        if args.command == "reproduce":
            args.profile_given = args.profile is not None
            args.profile = args.profile or "quick"
        return args.func(args)
    except ValueError as exc:  # UsageError included: bad input, one line
        _remove_unused_out()
        print(f"genfilter: error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return 2
    except MemoryError as exc:
        _remove_unused_out()
        print(f"genfilter: error: out of memory ({exc}); reduce -N, --dim or --reference-size", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        how = "terminated" if isinstance(exc, Terminated) else "interrupted"
        print(f"genfilter: {how}; every finished run is stored, a rerun skips it", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
