"""The ``genfilter`` command: run, compare, bench, sweep, reproduce, benchmark, tune, presets, assimilate, plot.

The CLI only parses, validates and prints: every run goes through the one driver
(:mod:`genfilter.experiment.driver`), which writes each record the moment its run ends. Every
bad input is one line on stderr and exit status 2, before any expensive work (reference,
training); a run that fails is a stored record and exit status 1.

One module per command group: :mod:`.runs` (run, compare, assimilate), :mod:`.bench`,
:mod:`.sweeps` (sweep, reproduce, plot), :mod:`.benchmark` (the standard configurations),
:mod:`.tune` (tune, presets); :mod:`.common` holds what they share and :mod:`.console` the
terminal output (progress bars, tables).
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import warnings
from typing import Sequence

from .common import _CREATED, _Parser, _check_scheduler, _remove_unused_out

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    """The ``genfilter`` argument parser, every command with its options (the CLI reference is made from it)."""
    from . import bench, benchmark, runs, sweeps, tune

    ap = _Parser(prog="genfilter", description="Simulation-based filtering with generative models")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in (runs.add_run, runs.add_compare, bench.add_bench, sweeps.add_sweep, sweeps.add_reproduce,
                benchmark.add_benchmark, tune.add_tune, tune.add_presets, sweeps.add_plot, runs.add_assimilate):
        add(sub)
    return ap


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler's or a user's ``kill``), raised where the command is, so that it stops the way an
    interrupt does: pools are shut and their workers stopped, every finished record is kept."""


def _on_sigterm(signum, frame):
    raise Terminated()


def _with_warnings(func, args) -> int:
    """``func(args)`` with each warning one line (no source line), repeats counted (console.WarningTally)."""
    from .console import WarningTally

    tally = WarningTally()
    with warnings.catch_warnings():
        warnings.showwarning = tally
        warnings.filterwarnings("always", category=UserWarning)
        warnings.filterwarnings("always", category=RuntimeWarning)
        try:
            return func(args)
        finally:
            tally.summary()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``genfilter`` command on ``argv`` (default: ``sys.argv[1:]``) and return its exit status."""
    _CREATED.clear()
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        args = build_parser().parse_args(argv)
        _check_scheduler(args)
        if args.command == "reproduce":
            args.profile_given = args.profile is not None
            args.profile = args.profile or "quick"
        return _with_warnings(args.func, args)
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
