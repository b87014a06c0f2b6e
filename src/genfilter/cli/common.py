"""What the ``genfilter`` commands share: one-line usage errors, argument types (counts, seeds),
``--set`` and ``--preset`` resolution, the output folder, and the one call of the driver."""
from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any, Sequence

__all__ = ["UsageError", "SEEDS_HELP", "KEY_VALUE_RULES", "BUDGET_HELP"]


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


SEEDS_HELP = ("which seeds, the same in every command: K for the seeds 0..K-1, or the seeds themselves, A,B,C "
              "or A-B (inclusive); --seed S for one")
# --budget: the level scales the online iterations linearly, so every level is meaningful, not only the paper's
BUDGET_HELP = ("online budget level L: online_iters = L x the filter's iterations per level, so any integer >= 0 is a budget (0 freezes the spin-up network); the paper's levels are 0, 1, 4, 16")
# what every key=value option accepts (genfilter.params.parse_pairs, parse_value)
KEY_VALUE_RULES = "booleans true/false or 1/0 (any case); a key at most once"


def _seeds_arg(text: str) -> tuple[int, ...]:
    """``--seeds``: ``K`` (a count: the seeds 0..K-1), or the seeds themselves, ``A,B,C`` or ``A-B``."""
    s = text.strip()
    bad = argparse.ArgumentTypeError(f"must be a count K >= 1 (the seeds 0..K-1) or seeds such as 1000,1001 "
                                     f"or 2000-2003, got {text!r}")
    if s.isdigit():
        if int(s) < 1:
            raise bad
        return tuple(range(int(s)))
    out: list[int] = []
    try:
        for part in (q.strip() for q in s.split(",")):
            if "-" in part[1:]:
                a, b = (int(v) for v in part.split("-"))
                if b < a:
                    raise ValueError
                out += range(a, b + 1)
            elif part:
                out.append(int(part))
    except ValueError:
        raise bad from None
    if not out or min(out) < 0:
        raise bad
    twice = next((v for v in out if out.count(v) > 1), None)
    if twice is not None:
        raise argparse.ArgumentTypeError(f"seed {twice} is named twice in {text!r}")
    return tuple(out)


def _seeds_args(p: argparse.ArgumentParser, default: str) -> None:
    """``--seeds`` and ``--seed`` (one or the other) on a command that runs several seeds."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--seeds", type=_seeds_arg, default=None, metavar="K|A,B|A-B",
                   help=f"{SEEDS_HELP}; default {default}")
    g.add_argument("--seed", type=_at_least(0, "seed"), default=None, help="one seed S (the same as --seeds S-S)")


def _chosen_seeds(args, default: tuple[int, ...] | None) -> tuple[int, ...] | None:
    """The seeds of ``--seed`` or ``--seeds``, else ``default``."""
    if getattr(args, "seed", None) is not None:
        return (args.seed,)
    return args.seeds if args.seeds is not None else default


def _parse_sets(items: Sequence[str] | None, filters: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``--set key=value`` (every selected filter that has ``key``) or ``--set fmf.key=value`` (that
    filter alone, over a plain ``key`` whatever their order); a key given twice is refused."""
    from .. import filters as gff
    from ..params import parse_pairs, parse_value

    out: dict[str, dict[str, Any]] = {f: {} for f in filters}
    pairs = parse_pairs(items, "--set")
    for key, text in sorted(pairs.items(), key=lambda kv: "." in kv[0]):   # plain keys first, filter.key on top
        item = f"{key}={text}"
        target = list(filters)
        if "." in key:
            fname, key = key.split(".", 1)
            if fname not in filters:
                raise UsageError(f"--set {item!r}: filter {fname!r} is not among {', '.join(filters)}")
            if not key:
                raise UsageError(f"--set {item!r}: the key after {fname + '.'!r} is empty")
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


def _with_preset(specs: list, preset: str | None) -> list:
    """``specs`` with ``--preset`` applied to the filters that have an entry in it."""
    import dataclasses

    if preset is None:
        return specs
    of = _preset_of(preset, sorted({s.filter for s in specs}))
    return [dataclasses.replace(s, preset=of[s.filter]) if of[s.filter] else s for s in specs]


def _runnable(specs: list, args) -> list:
    """With ``--filters all``, ``specs`` less those whose filter cannot run on their model (the
    square-root filters need declared Gaussian observations): one line names what was left out.
    A filter named explicitly is kept, and the driver refuses it with the reason."""
    from .. import filters as gff
    from .console import warn

    chosen = getattr(args, "filters", None)
    if not isinstance(chosen, str) or chosen.strip() != "all":
        return specs
    keep, dropped, memo = [], {}, {}
    for spec in specs:
        mkey = (spec.model, repr(sorted(spec.model_params.items())))
        if mkey not in memo:
            memo[mkey] = spec.build()[0].structure()
        why = gff.get_class(spec.filter).cannot_run(memo[mkey])
        if why:
            dropped.setdefault(spec.filter, (spec.model, why))
        else:
            keep.append(spec)
    for name, (model, why) in dropped.items():
        warn(f"--filters all: left out {name!r}, which {why} ({model!r} does not)")
    return keep


def _run_driver(specs, out: Path | None, args, *, keep: bool) -> list[dict]:
    from .console import DriverProgress, progress_bar, warn
    from .._torch import set_threads
    from ..experiment.driver import prepare, run_specs
    from ..experiment.store import ResultStore

    _check_scheduler(args)
    specs = _runnable(specs, args)
    set_threads(args.threads)
    prepare(specs)  # every spec resolved (bad --set, --device, sizes) before the reference is computed
    store = ResultStore(out) if out is not None else None
    if store is not None:
        if not store.runs.exists():
            _CREATED.append(store.runs)
        store.check_writable()   # runs/ itself, not only --out, before any work
    with progress_bar() as prog:
        records = run_specs(specs, store, workers=args.workers, threads=args.threads, keep=keep,
                            executor=getattr(args, "executor", "local"), scheduler=getattr(args, "scheduler", None),
                            progress=DriverProgress(prog))
    if store is not None:
        for path, why in store.problems:
            warn(f"{path}: {why}; its run was redone")
    for r in records:
        if r.get("unsaved"):
            warn(f"could not store the run {r['filter']} N={r.get('n_particles')} seed {r.get('seed')}: "
                 f"{r['unsaved']}; its result is kept in this command's output only (a rerun computes it again)")
    skipped = sum(bool(r.get("skipped")) for r in records)
    if skipped:
        warn(f"{skipped} run(s) already stored in {store.runs} were skipped (delete them to rerun)")
    return records


def _check_scheduler(args) -> None:
    """``--scheduler`` names a Dask cluster: without ``--executor dask`` it would be ignored."""
    if getattr(args, "scheduler", None) and getattr(args, "executor", "local") != "dask":
        raise UsageError("--scheduler applies to --executor dask only (add --executor dask)")


def _unsaved(records: list[dict]) -> bool:
    """Whether a record could not be written to the store (the command then exits 1)."""
    return any(r.get("unsaved") for r in records)


def _preset_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default=None, help="tuned hyper-parameters (a name from 'genfilter presets' or a "
                                                  "JSON file) for the filters it has; --set applies on top")


def _executor(p: argparse.ArgumentParser) -> None:
    p.add_argument("--executor", default="local", choices=("local", "dask"),
                   help="local processes (default) or a Dask cluster")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://HOST:PORT (default: a "
                                                     "LocalCluster of --workers processes)")
