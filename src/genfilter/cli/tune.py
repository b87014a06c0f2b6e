"""``genfilter tune`` (the two-stage tuning, :mod:`genfilter.experiment.tune`) and ``genfilter presets``.

``tune stage1|stage2`` run or resume a study; ``tune report`` prints its best trials and writes
Optuna's plots; ``tune preset`` writes a study's incumbent as a preset entry; ``tune check``
compares a preset with the defaults on fresh seeds; ``tune --show-space NAME`` prints a space.
"""
from __future__ import annotations

import json
from pathlib import Path

from .common import KEY_VALUE_RULES, _at_least, _chosen_seeds, _seeds_args

__all__ = ["cmd_tune", "cmd_presets", "check_markdown"]


def _setup(args, stage: int | None = None):
    from .. import filters as gff
    from ..experiment.tune import TuneSetup, stage1_incumbent
    from ..params import parse_pairs, parse_settings

    gff.get_class(args.filter)
    stage = stage or (1 if args.action == "stage1" else 2)
    budget = getattr(args, "budget", None)
    base = parse_settings(gff.get_class(args.filter).Params, getattr(args, "set", None) or [])
    kw = dict(filter=args.filter, stage=stage, budget=budget if stage == 2 else None,
              model=args.model, model_params={"dim": args.dim} if args.model in ("quadratic", "linear-gaussian")
              else {}, n_particles=args.N, n_steps=args.steps, stage1_steps=args.stage1_steps, seeds=args.seeds,
              space={k: v.strip() for k, v in parse_pairs(getattr(args, "space", None), "--space").items()},
              reference_size=args.reference_size, device=args.device)
    setup = TuneSetup(**kw, base=base)
    if stage == 2:
        setup = TuneSetup(**kw, base={**stage1_incumbent(setup, args.storage), **base})
    setup.dims()       # a bad override fails now
    return setup


def cmd_tune(args) -> int:
    """``genfilter tune``: run, report, write or check a tuning study (or print a search space)."""
    from .console import plain_table as table, warn
    from ..experiment import tune as T

    args.seeds = _chosen_seeds(args, (1000, 1001))
    if args.show_space:
        for stage in (1, 2):
            space = T.search_space(args.show_space, stage)
            table([{"parameter": k, "kind": d.kind, "range": d.describe().split(":", 1)[1]} for k, d in space.items()],
                  f"{args.show_space}: stage {stage} search space")
        return 0
    if not args.action:
        raise ValueError("tune: give stage1, stage2, report, preset or check (or --show-space NAME)")
    if args.filter is None:
        raise ValueError(f"tune {args.action}: --filter is required")
    if args.action == "stage2" and args.budget is None:
        raise ValueError("tune stage2: --budget is required (1, 4 or 16)")
    if args.action == "check":
        return _check(args)
    stage = 1 if (args.action == "stage1" or (args.action in ("report", "preset") and not args.budget)) else 2
    setup = _setup(args, stage)
    if args.action in ("stage1", "stage2"):
        study = T.optimize(setup, args.trials, storage=args.storage, sampler=args.sampler, workers=args.workers,
                           threads=args.threads or 1, progress=warn)
        best = T.incumbent(study)
        warn(f"{study.study_name}: best trial {best['number']}: aa-SW2 {best['value']:.4f} "
             f"(error/floor {best.get('ratio', float('nan')):.2f}); settings {best['settings']}")
        if args.report:
            _report(setup, args)
        return 0
    if args.action == "report":
        _report(setup, args)
        return 0
    if args.action == "preset":
        if not args.force and _preset_current(setup, args):
            warn(f"{args.filter}'s preset entry is up to date with its study; nothing to do")
            return 0
        if stage == 1:     # level 0: the best of the top stage-1 trials over the full cycle, spin-up frozen
            T.confirm_stage1(setup, args.storage, top=args.confirm_top, progress=warn)
        path = T.write_preset(setup, args.storage, name=args.name, out_dir=Path(args.out) if args.out else None)
        warn(f"wrote {args.filter}'s entry of {path}")
        return 0
    raise ValueError(f"tune: unknown action {args.action!r}")


def _preset_current(setup, args) -> bool:
    """True if the preset already holds this study's incumbent (same study, trial, trial count and
    settings: a fresh study of the same name, after a filter changed, has the same counts)."""
    from ..experiment import tune as T

    path = T.preset_file(setup, args.name, Path(args.out) if args.out else None)
    if not path.exists():
        return False
    entry = json.loads(path.read_text()).get("filters", {}).get(setup.filter)
    if not entry:
        return False
    # an entry gated to the defaults (tune check --gate) is current while the study's incumbent is the one it rejected
    entry = entry.get("source", {}).get("gate", {}).get("rejected", entry)
    study = T.open_study(setup, args.storage, create=False)
    finished = [t for t in study.get_trials(deepcopy=False) if t.state.is_finished()]
    src, best = entry.get("source", {}), T.incumbent(study)
    # the settings as write_preset stores them; a field added to the filter after the trial ran is not in
    # its params, and the entry may pin it by hand (the value that keeps the tuned behaviour)
    params = {k: v for k, v in best["params"].items() if k != "online_iters"}
    stored = {k: v for k, v in entry.get("params", {}).items() if k in params}
    return (src.get("study") == study.study_name and src.get("trials") == len(finished)
            and src.get("trial") == best["number"] and stored == json.loads(json.dumps(params, default=str)))


def _report(setup, args) -> None:
    from .console import plain_table as table, warn
    from ..experiment import tune as T

    rows, paths = T.report(setup, args.storage, out_dir=Path(args.out or "tuning/plots"))
    table(rows, f"tune report: {T.study_name(setup)}")
    for p in paths:
        warn(f"wrote {p}")


def _check(args) -> int:
    """Default against preset at one level on fresh seeds (spin-ups shared across levels)."""
    from .console import plain_table as table, warn
    from .._torch import set_threads
    from ..experiment.tune import compare_preset, gate_preset

    set_threads(args.threads or 1)
    if not args.preset:
        raise ValueError("tune check: --preset NAME (or a list NAME,NAME) is required")
    rows = compare_preset(args.filter, args.preset.split(","), seeds=args.seeds, model=args.model,
                          model_params={"dim": args.dim}, n_particles=args.N, n_steps=args.steps,
                          device=args.device, progress=warn,
                          store_dir=Path(args.out) if args.out else None)
    table([{"level": r["level"], "default aa-SW2": _mean_sem(r, "default"), "preset aa-SW2": _mean_sem(r, "preset"),
            "default e/f": r["default e/f"], "preset e/f": r["preset e/f"],
            "paper e/f (d/p)": f"{r['default paper e/f']:.2f} / {r['preset paper e/f']:.2f}",
            "online s/step (d/p)": f"{r['default online s']:.3g} / {r['preset online s']:.3g}",
            "change (paired)": _change(r), "verdict": r.get("verdict", "")} for r in rows],
          f"tune check: {args.filter}, defaults (d) vs preset (p), N = {args.N}, seeds {args.seeds}")
    if args.json:
        from ..presets import file_lock

        path = Path(args.json)
        md = path.with_suffix(".md")
        with file_lock(path):   # checks of other levels write too
            old = json.loads(path.read_text()) if path.exists() else []
            done = {x["preset"] for x in rows}
            keep = [r for r in old if r.get("filter") != args.filter or r.get("preset") not in done]
            path.write_text(json.dumps(keep + rows, indent=1, default=str))
            md.write_text(check_markdown(keep + rows))
        warn(f"wrote {path} and {md}")
    if args.gate:
        for r in rows:
            if gate_preset(r):
                warn(f"tune check --gate: {args.filter}'s entry of {r['preset']} is worse than the defaults "
                     f"({_change(r)}): replaced by the defaults, the rejected entry kept in its source")
    return 0


def _mean_sem(r: dict, which: str) -> str:
    """A check row's mean aa-SW2 of ``which`` (default or preset), with its standard error over seeds."""
    sem = r.get(f"{which} sem")
    return f"{r[f'{which} aa-SW2']:.4f}" + (f" ± {sem:.4f}" if sem is not None else "")


def _change(r: dict) -> str:
    """The paired relative change of a check row, e.g. ``-7.1 % ± 3.0``; empty for rows written before it."""
    if "change" not in r:
        return ""
    sem = r.get("change sem")
    return f"{100 * r['change']:+.1f} %" + (f" ± {100 * sem:.1f}" if sem is not None else "")


def check_markdown(rows: list[dict]) -> str:
    """The check rows as a Markdown table: per filter and level, defaults against preset."""
    head = ("| filter | level | seeds | aa-SW2 default | aa-SW2 preset | change (paired ± s.e.) | verdict "
            "| error/floor default | error/floor preset "
            "| paper protocol default | paper protocol preset | online s/step default | online s/step preset |")
    lines = [head, "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"]

    for r in sorted(rows, key=lambda r: (r["filter"], r["level"])):
        lines.append(f"| {r['filter']} | {r['level']} | {r['seeds']} | {_mean_sem(r, 'default')} | {_mean_sem(r, 'preset')} | "
                     f"{_change(r)} | {r.get('verdict', '')} | "
                     f"{r['default e/f']:.2f} | {r['preset e/f']:.2f} | {r['default paper aa-SW2']:.4f} | "
                     f"{r['preset paper aa-SW2']:.4f} | {r['default online s']:.3g} | {r['preset online s']:.3g} |")
    return "\n".join(lines) + "\n"


def cmd_presets(args) -> int:
    """``genfilter presets``: the shipped presets with their expected scores."""
    from .console import plain_table as table
    from ..presets import list_presets

    rows = []
    for name, filters in list_presets().items():
        for fname, entry in filters.items():
            exp, src = entry.get("expected", {}), entry.get("source", {})
            gate = src.get("gate")
            settings = (f"defaults (tuned {_change(gate)}, gated)" if gate
                        else f"trial {src['trial']}" if "trial" in src else "")
            rows.append({"preset": name, "filter": fname, "aa-SW2": exp.get("score"), "error/floor": exp.get("ratio"),
                         "paper e/f": exp.get("paper_ratio"), "online s/step": exp.get("online_seconds"),
                         "settings": settings, "trials": (gate["rejected"]["source"] if gate else src).get("trials"),
                         "seeds": ",".join(map(str, exp.get("seeds") or [])), "date": src.get("date")})
    if not rows:
        print("no presets shipped yet (genfilter tune ... then genfilter tune preset)")
        return 0
    table(rows, "shipped presets (expected scores on the seeds shown: tuning seeds, or check seeds where gated)")
    return 0


def add_tune(sub) -> None:
    from ..experiment.tune import DEFAULT_STORAGE, SAMPLERS

    p = sub.add_parser("tune", help="two-stage Bayesian-optimisation tuning (Optuna) and presets")
    p.add_argument("action", nargs="?", choices=("stage1", "stage2", "report", "preset", "check"))
    p.add_argument("--show-space", metavar="FILTER", default=None, help="print FILTER's search spaces and exit")
    p.add_argument("--filter", default=None)
    p.add_argument("--budget", type=_at_least(1, "budget"), default=None, help="stage 2: the budget level L >= 1 (online_iters = L x the filter's iterations per level, so any integer works; the paper's levels are 1, 4, 16)")
    p.add_argument("--model", default="quadratic")
    p.add_argument("--dim", type=_at_least(1, "dim"), default=10)
    p.add_argument("-N", type=_at_least(2, "N"), default=10_000)
    p.add_argument("--steps", type=_at_least(1, "steps"), default=20, help="the full cycle (stage 2, level 0)")
    p.add_argument("--stage1-steps", type=_at_least(1, "stage1-steps"), default=1,
                   help="analysis steps scored in stage 1")
    _seeds_args(p, "1000,1001 (tuning seeds: keep them apart from the seeds you evaluate on, which bench and the "
                   "sweeps count from 0)")
    p.add_argument("--trials", type=_at_least(1, "trials"), default=12, help="finished trials the study should hold")
    p.add_argument("--sampler", default="gp", choices=SAMPLERS, help="gp (GPSampler, default), tpe or random")
    p.add_argument("--storage", default=DEFAULT_STORAGE, help="Optuna RDB URL (sqlite:///F.db, postgresql://...)")
    p.add_argument("--space", action="append", metavar="NAME=KIND:LO:HI",
                   help="override a dimension (log:1e-4:1e-2, int:1:4, choice:a,b) or NAME=off; a NAME at most once; "
                        "repeatable")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help=f"fix a setting under the search; {KEY_VALUE_RULES}")
    p.add_argument("--workers", type=_at_least(1, "workers"), default=1, help="tuning processes on this machine")
    p.add_argument("--threads", type=_at_least(1, "threads"), default=None, help="PyTorch threads per process")
    p.add_argument("--reference-size", type=_at_least(2, "reference-size"), default=None)
    p.add_argument("--device", default="cpu")
    p.add_argument("--report", action="store_true", help="after tuning, print the best trials and write plots")
    p.add_argument("--name", default=None, help="preset: its name (default MODEL-NN-LLEVEL)")
    p.add_argument("--force", action="store_true", help="preset: rewrite the entry even if it is up to date")
    p.add_argument("--confirm-top", type=_at_least(1, "confirm-top"), default=3,
                   help="preset, level 0: how many of the best stage-1 trials (and the defaults) to score over the "
                        "full cycle with the spin-up frozen")
    p.add_argument("--preset", default=None, help="check: preset name(s), comma-separated")
    p.add_argument("--json", default=None, help="check: add the rows to this JSON file")
    p.add_argument("--gate", action="store_true",
                   help="check: replace an entry judged worse than the defaults by the defaults (kept in its source)")
    p.add_argument("--out", default=None, help="report: plot folder; preset: folder of the preset file; check: "
                                               "store the runs here (a rerun skips them)")
    p.set_defaults(func=cmd_tune)


def add_presets(sub) -> None:
    p = sub.add_parser("presets", help="the shipped presets with their expected scores")
    p.set_defaults(func=cmd_presets)
