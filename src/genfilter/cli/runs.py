"""``genfilter run``, ``compare`` and ``assimilate``: one truth and reference, or your own observations."""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from .common import (BUDGET_HELP, KEY_VALUE_RULES, UsageError, _at_least, _executor, _filters, _parse_sets, _preset_arg,
                     _preset_of, _prepare_out, _run_driver, _unsaved)

__all__ = ["cmd_run", "cmd_compare", "cmd_assimilate"]

_ASSIMILATE_OUTPUTS = ("assimilate.json", "ensembles.nc", "ensembles.npz", "density.png")


def _model_params(args) -> dict[str, Any]:
    params: dict[str, Any] = {}
    if getattr(args, "dim", None) is not None:
        params["dim"] = args.dim
    elif args.command == "compare" and args.model == "quadratic":
        params["dim"] = 4  # the main job's default: small enough for minutes on a laptop
    if getattr(args, "obs_dim", None) is not None:
        params["obs_dim"] = args.obs_dim
    return params


def _specs(args, names: list[str], tag: str) -> list:
    from ..experiment.spec import RunSpec

    sets = _parse_sets(args.set, names)
    presets = _preset_of(args.preset, names)
    return [RunSpec(model=args.model, filter=name, n_particles=args.N, n_steps=args.steps, seed=args.seed,
                    model_params=_model_params(args), filter_params=sets[name], budget=args.budget,
                    preset=presets[name],
                    device=args.device, reference_size=args.reference_size, tag=tag) for name in names]


def _rows(records: list[dict]) -> list[dict]:
    rows = []
    for r in records:
        if r["status"] == "ok":
            rows.append({"filter": r["filter"], "status": "ok", **r["summary"],
                         **({"flags": r["flags"]} if r.get("flags") else {})})
        else:
            rows.append({"filter": r["filter"], "status": "failed", "reason": r.get("reason", "")})
    return rows


def _finish(out: Path, records: list[dict], name: str, title: str) -> int:
    """Table, summary JSON and figures of a run/compare; exit status 1 if any run failed."""
    from .. import plots
    from .console import table, warn

    rows = _rows(records)
    table(rows, title)
    try:
        (out / f"{name}.json").write_text(json.dumps(rows, indent=1, default=str))
    except OSError as exc:
        warn(f"could not write {out / f'{name}.json'}: {exc.strerror or exc}; the table above is the result")
        return 1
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
    return 1 if failed or _unsaved(records) else 0


def cmd_run(args) -> int:
    """``genfilter run``: one filter, one run; table, JSON record and figures."""
    names = _filters(args.filter)
    if len(names) != 1:
        raise UsageError("run takes exactly one --filter (use compare for several)")
    specs = _specs(args, names, "run")
    out = _prepare_out(Path(args.out or f"results/run-{args.model}-{names[0]}-N{args.N}-s{args.seed}"))
    records = _run_driver(specs, out, args, keep=True)
    return _finish(out, records, "run", f"genfilter run: {args.model}")


def cmd_compare(args) -> int:
    """``genfilter compare``: every selected filter on one truth and reference; table and figures."""
    names = _filters(args.filters)
    specs = _specs(args, names, "compare")
    params = _model_params(args)
    dims = "-d" + "-".join(str(v) for v in params.values()) if params else ""
    out = _prepare_out(Path(args.out or f"results/compare-{args.model}{dims}-N{args.N}-s{args.seed}"))
    records = _run_driver(specs, out, args, keep=True)
    return _finish(out, records, "compare", f"genfilter compare: {args.model}, N = {args.N}")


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
    out = Path(args.out or f"results/assimilate-{safe}-{name}-N{n_particles}-s{args.seed}")
    held = [f for f in _ASSIMILATE_OUTPUTS if (out / f).exists()] if out.is_dir() else []
    if held and not args.overwrite:
        raise UsageError(f"--out {str(out)!r} already holds an assimilation ({', '.join(held)}); give another "
                         "--out, or --overwrite to replace it")
    out = _prepare_out(out)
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


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default="quadratic", help="model name (quadratic, lorenz63, lorenz63-euler, "
                                                        "linear-gaussian)")
    p.add_argument("--dim", type=_at_least(1, "dim"), default=None, help="state dimension (quadratic, linear-gaussian)")
    p.add_argument("--obs-dim", type=_at_least(1, "obs-dim"), default=None, help="observation dimension (linear-gaussian)")
    p.add_argument("-N", type=_at_least(2, "N"), default=1000, help="ensemble size")
    p.add_argument("--steps", type=_at_least(1, "steps"), default=None, help="analysis steps (default: the model's)")
    p.add_argument("--seed", type=_at_least(0, "seed"), default=0)
    p.add_argument("--budget", type=_at_least(0, "budget"), default=None, help=BUDGET_HELP)
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="set a hyper-parameter; filter.key=value for one filter (over a plain key); "
                        f"{KEY_VALUE_RULES}; repeatable")
    _preset_arg(p)
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    p.add_argument("--threads", type=_at_least(1, "threads"), default=None, help="PyTorch threads (default: all cores)")
    p.add_argument("--workers", type=_at_least(1, "workers"), default=1, help="parallel runs (processes)")
    p.add_argument("--reference-size", type=_at_least(2, "reference-size"), default=None,
                   help="reference particles (default per model)")
    p.add_argument("--out", default=None, help="output folder")
    _executor(p)


def add_run(sub) -> None:
    p = sub.add_parser("run", help="one filter, one run: table, JSON record, figures")
    _common(p)
    p.add_argument("--filter", required=True)
    p.set_defaults(func=cmd_run)


def add_compare(sub) -> None:
    p = sub.add_parser("compare", help="every filter on one truth and reference: table and figures")
    _common(p)
    p.add_argument("--filters", default="all", help="comma-separated names or 'all'")
    p.set_defaults(func=cmd_compare)


def add_assimilate(sub) -> None:
    p = sub.add_parser("assimilate", help="filter your own observation series: ensembles, record, figure")
    p.add_argument("--model", required=True, help="a built-in name (quadratic, lorenz63, lorenz63-euler, "
                   "linear-gaussian), package.module:Class or path/to/file.py:Class (a StateSpaceModel)")
    p.add_argument("--model-param", action="append", metavar="KEY=VALUE",
                   help="a constructor argument of the model (true/false, none, int, float, a JSON list or dict, "
                        "else a string); a key at most once; repeatable")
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
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="set a filter hyper-parameter; "
                                                                       f"{KEY_VALUE_RULES}; repeatable")
    _preset_arg(p)
    p.add_argument("--budget", type=_at_least(0, "budget"), default=None, help=BUDGET_HELP)
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    p.add_argument("--threads", type=_at_least(1, "threads"), default=None, help="PyTorch threads (default: all cores)")
    p.add_argument("--out", default=None, help="output folder (default results/assimilate-MODEL-FILTER-NN-sSEED); "
                                                "one that holds an earlier assimilation is refused")
    p.add_argument("--overwrite", action="store_true", help="replace the assimilation already in --out")
    p.set_defaults(func=cmd_assimilate)
