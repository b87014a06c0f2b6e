"""``genfilter benchmark``: a standard data-assimilation configuration (Lorenz-63, Lorenz-96 as the field
publishes them), time-averaged RMSE beside the published scores."""
from __future__ import annotations

from pathlib import Path

from .common import (KEY_VALUE_RULES, UsageError, _at_least, _chosen_seeds, _executor, _filters, _parse_sets,
                     _prepare_out, _run_driver, _seeds_args)

__all__ = ["cmd_benchmark"]


def cmd_benchmark(args) -> int:
    """``genfilter benchmark``: every (filter, N, seed) of a configuration; Markdown and CSV table, figure."""
    from .. import plots
    from .console import warn
    from ..experiment.aggregate import write_csv
    from ..experiment.configs import available_configs, benchmark_specs, benchmark_table, load_config, markdown_benchmark

    if args.list:
        for name in available_configs():
            cfg = load_config(name)
            print(f"{name:<16} {cfg.title}")
        return 0
    if args.config is None:
        raise UsageError(f"name a configuration ({', '.join(available_configs())}) or a .toml file; --list shows them")
    cfg = load_config(args.config)
    names = _filters(args.filters) if args.filters else None
    seeds = _chosen_seeds(args, (0, 1, 2))
    probe = benchmark_specs(cfg, names, args.N, (0,), cycles=args.cycles, device=args.device)
    chosen = list(dict.fromkeys(s.filter for s in probe))
    overrides = _parse_sets(args.set, chosen)
    specs = benchmark_specs(cfg, names, args.N, seeds, cycles=args.cycles, overrides=overrides, device=args.device)
    out = _prepare_out(Path(args.out or f"results/benchmarks/{cfg.name}"))
    records = _run_driver(specs, out, args, keep=False)
    rows = benchmark_table(cfg, records)
    burn = specs[0].burn_in if specs else cfg.burn_in_cycles
    md = markdown_benchmark(cfg, rows, cycles=specs[0].n_steps if specs else None, burn_in=burn)
    (out / "table.md").write_text(md)
    write_csv([{k: (v if not isinstance(v, (dict, list)) else str(v)) for k, v in r.items()} for r in rows],
              out / "table.csv")
    print(md)
    published = {(p.filter, p.N): p.rmse_a for p in cfg.published}
    fig = plots.benchmark_figure(records, out / f"{cfg.name}.png", title=f"{cfg.name}: {cfg.title}", burn_in=burn,
                                 climatology=cfg.climatology, published=published)
    warn(f"wrote {out / 'table.md'}, {out / 'table.csv'}, {fig}")
    failed = [r for r in records if r["status"] != "ok"]
    if failed:
        warn(f"{len(failed)} run(s) failed; first: {failed[0]['filter']}: {failed[0].get('reason', '')}")
    return 1 if failed else 0


def add_benchmark(sub) -> None:
    p = sub.add_parser("benchmark", help="a standard data-assimilation configuration (l63-sakov2012, l96-sakov2008 "
                                         "or a TOML file): time-averaged RMSE beside the published scores")
    p.add_argument("config", nargs="?", default=None, help="a shipped configuration's name or a .toml file")
    p.add_argument("--list", action="store_true", help="list the shipped configurations and exit")
    p.add_argument("--filters", default=None,
                   help="comma-separated names or 'all' (default: the filters with a published score)")
    p.add_argument("-N", type=_at_least(2, "N"), action="append", default=None,
                   help="ensemble size, repeatable (default: each filter's published sizes, else 100)")
    p.add_argument("--cycles", type=_at_least(3, "cycles"), default=None,
                   help="a shorter run for a check (the burn-in shrinks in proportion); default: the configuration's")
    p.add_argument("--set", action="append", default=None, metavar="[FILTER.]KEY=VALUE",
                   help=f"a filter setting over the configuration's ({KEY_VALUE_RULES})")
    _seeds_args(p, "3 (the seeds 0, 1, 2)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=_at_least(1, "threads"), default=None)
    p.add_argument("--workers", type=_at_least(1, "workers"), default=1, help="parallel runs (processes)")
    p.add_argument("--out", default=None, help="output folder (default results/benchmarks/CONFIG)")
    _executor(p)
    p.set_defaults(func=cmd_benchmark)
