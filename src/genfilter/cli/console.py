"""Terminal output of the ``genfilter`` command: progress bars and tables (rich)."""
from __future__ import annotations

import math
import sys
from typing import Any

__all__ = ["progress_bar", "table", "DriverProgress", "warn", "WarningTally", "run_warnings"]


def warn(message: str) -> None:
    """Print ``genfilter: message`` on stderr."""
    print(f"genfilter: {message}", file=sys.stderr)


class WarningTally:
    """A ``warnings.showwarning`` for the command line: one line per warning, its category and message
    without Python's source line; the same warning again (same category and place) is counted, and
    :meth:`summary` prints the counts."""

    def __init__(self) -> None:
        self.seen: dict[tuple, list] = {}

    def __call__(self, message, category, filename, lineno, file=None, line=None) -> None:
        key = (category.__name__, filename, lineno)
        if key in self.seen:
            self.seen[key][1] += 1
            return
        text = str(message).splitlines()[0] if str(message) else ""
        self.seen[key] = [text, 1]
        warn(f"warning: {category.__name__}: {text}")

    def summary(self) -> None:
        """One line per warning that came more than once."""
        for (cat, _, _), (text, n) in self.seen.items():
            if n > 1:
                warn(f"warning: the {cat} above came {n} times in all (first: {text[:80]})")


def run_warnings(label: str, rec: dict) -> None:
    """The warnings a run recorded (:func:`genfilter.experiment.spec.count_warnings`), one line each."""
    for w in rec.get("warnings") or ():
        times = f" ({w['count']} times)" if w.get("count", 1) > 1 else ""
        warn(f"warning: {label}: {w['category']}: {w['message']}{times}")


def progress_bar():
    """A rich progress display with a description, a bar, done/total, elapsed time and an ETA."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description:<30}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TextColumn("eta"), TimeRemainingColumn(), transient=False)


class DriverProgress:
    """Renders the driver's events: one bar for all runs (done / failed, ETA), one per running run
    (its analysis steps) and one per reference being computed."""

    def __init__(self, prog) -> None:
        self.prog, self.tasks, self.overall = prog, {}, None

    def __call__(self, ev) -> None:
        p = self.prog
        if self.overall is None:
            self.overall = p.add_task("runs", total=ev.total)
        label = f"{ev.spec.filter} N={ev.spec.n_particles} s={ev.spec.seed}" if ev.spec is not None else ""
        if ev.kind == "reference":
            key = ("ref", id(ev.spec))
            if key not in self.tasks:
                self.tasks[key] = p.add_task(f"reference {ev.spec.model} s={ev.spec.seed}", total=max(ev.n_steps, 1))
            p.update(self.tasks[key], completed=ev.step)
            if ev.total > 12 and ev.step >= ev.n_steps:
                p.remove_task(self.tasks.pop(key))
        elif ev.kind == "start":
            self.tasks[id(ev.spec)] = p.add_task(label + (" (ref prior)" if ev.spec.prior == "reference" else ""),
                                                 total=None)
        elif ev.kind == "step":
            p.update(self.tasks[id(ev.spec)], completed=ev.step, total=ev.n_steps)
        elif ev.kind in ("done", "skipped"):
            if ev.kind == "done" and ev.record is not None:
                run_warnings(label, ev.record)
            if id(ev.spec) in self.tasks:
                t = self.tasks.pop(id(ev.spec))
                if ev.total > 12:      # a sweep: keep the screen to the runs in flight
                    p.remove_task(t)
                else:
                    p.update(t, completed=p.tasks[t].total or 1, total=p.tasks[t].total or 1)
        if ev.kind in ("done", "skipped", "queued", "start"):
            failed = f", {ev.failed} failed" if ev.failed else ""
            p.update(self.overall, completed=ev.done, description=f"runs ({ev.running} running{failed})")


def table(rows: list[dict[str, Any]], title: str) -> None:
    """The summary table of compare/run/bench: one row per filter (failed rows say why)."""
    from rich.console import Console
    from rich.table import Table

    t = Table(title=title)
    extra = any("analysis_ratio" in r for r in rows)
    paper = any("paper_ratio" in r for r in rows)
    modes = any(_fmt_finite(r.get("mode_weight_error"), ".3f") for r in rows)
    cols = ("filter", "aa-SW2", "floor", "error/floor") + (("paper e/f",) if paper else ()) + (
        ("analysis-only e/f",) if extra else ()) + (("mode-weight err",) if modes else ()) + ("online s/step", "spin-up s")
    for col in cols:
        t.add_column(col, justify="left" if col == "filter" else "right")
    for r in rows:
        if r.get("status") == "failed":
            t.add_row(r["filter"], "failed", *[""] * (len(cols) - 3), str(r.get("reason", ""))[:70])
            continue
        mid = ((f"{r['paper_ratio']:.2f}",) if paper else ()) + (
            (f"{r['analysis_ratio']:.2f}" if "analysis_ratio" in r else "",) if extra else ()) + (
            (_fmt_finite(r.get("mode_weight_error"), ".3f"),) if modes else ())
        t.add_row(r["filter"] + (" (off posterior)" if r.get("flags") else ""), f"{r['error']:.4f}", f"{r['floor']:.4f}", f"{r['ratio']:.2f}", *mid,
                  f"{r['online_seconds']:.4f}", f"{r['spinup_seconds']:.3f}")
    Console(stderr=False, width=None if sys.stdout.isatty() else 160).print(t)   # a file or pipe gets every column


def _fmt_finite(v: Any, spec: str) -> str:
    """``v`` formatted, or "" where it is missing or not finite (a model without modes)."""
    return f"{v:{spec}}" if isinstance(v, (int, float)) and math.isfinite(v) else ""


def plain_table(rows: list[dict[str, Any]], title: str) -> None:
    """Any rows as a table: the union of their keys as columns, floats to 4 significant digits."""
    from rich.console import Console
    from rich.table import Table

    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    t = Table(title=title)
    for c in cols:
        t.add_column(str(c), justify="right")

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return "" if v is None else str(v)

    for r in rows:
        t.add_row(*[fmt(r.get(c)) for c in cols])
    Console(stderr=False, width=None if sys.stdout.isatty() else 220).print(t)   # a file gets every column
