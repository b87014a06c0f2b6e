"""Aggregation of run records: mean and standard error over seeds beside the floor, as tables
(Markdown and CSV) for the sweeps, the benchmark and RESULTS.md."""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

__all__ = ["mean_sem", "aggregate", "write_csv", "markdown_table"]

FIGURES = ("error", "floor", "ratio", "paper_ratio", "online_seconds", "spinup_seconds", "rmse",
           "switching", "crossings", "truth_switching", "mode_weight_error")


def mean_sem(values: Iterable[float]) -> tuple[float, float | None]:
    """Mean and standard error of the mean (None for one value) of the finite values; (nan, None) if none."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not len(v):
        return float("nan"), None
    return float(v.mean()), (float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else None)


def aggregate(records: Sequence[dict], x_of: Callable[[dict], Any], *, x_name: str = "x") -> list[dict[str, Any]]:
    """One row per (filter, x): for each figure of :data:`FIGURES`, its mean over the successful runs
    (seeds) and its standard error (``<figure>_sem``); ``seeds`` and ``failed`` count the runs, and
    ``off_posterior`` the successful ones flagged as having left the posterior (their ``flags``).

    Each distinct run (record ``hash``) counts once: a run listed twice (a spec named twice, or one
    record read back for two specs) is one seed, not two, so it cannot shrink the standard error."""
    distinct: dict[tuple[str, Any], dict[Any, dict]] = {}
    for i, r in enumerate(records):
        distinct.setdefault((r["filter"], x_of(r)), {}).setdefault(r.get("hash") or ("no hash", i), r)
    groups = {k: list(v.values()) for k, v in distinct.items()}
    rows = []
    for (name, x), recs in groups.items():
        ok = [r for r in recs if r["status"] == "ok"]
        row: dict[str, Any] = {"filter": name, x_name: x, "seeds": len(ok), "failed": len(recs) - len(ok),
                               "off_posterior": sum(bool(r.get("flags")) for r in ok)}
        for key in FIGURES:
            m, s = mean_sem(r["summary"].get(key) for r in ok)
            row[key], row[f"{key}_sem"] = m, s
        if len(recs) > len(ok):
            row["reason"] = next(r.get("reason", "") for r in recs if r["status"] != "ok")
        rows.append(row)
    order = {n: i for i, n in enumerate(("enkf", "sir", "otf", "krf", "fmf", "sif-ode", "sif-sde", "sbf"))}
    rows.sort(key=lambda r: (order.get(r["filter"], 99), r["filter"], _sortable(r[x_name])))
    return rows


def _sortable(x):
    return (0, x) if isinstance(x, (int, float)) else (1, str(x))


def _fmt(v, sem=None, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, float):
        text = f"{v:.{digits}g}"
        return f"{text} ± {sem:.2g}" if sem is not None and math.isfinite(sem) else text
    return str(v)


def markdown_table(rows: Sequence[dict], x_name: str, *, columns: Sequence[str] = ("error", "floor", "ratio",
                   "paper_ratio", "online_seconds", "mode_weight_error")) -> str:
    """A Markdown table: one row per filter, one column per x value, cells "aa-SW2 ± s.e." with the
    floor as the last row; below it, one small table per extra figure in ``columns`` (a figure no
    row has, such as the mode-weight error of a model without modes, is left out). A cell with runs
    that left the posterior says how many ("(1 off posterior)")."""
    xs = sorted({r[x_name] for r in rows}, key=_sortable)
    names = list(dict.fromkeys(r["filter"] for r in rows))
    cell = {(r["filter"], r[x_name]): r for r in rows}
    out = []
    for key in columns:
        if not any(isinstance(r.get(key), (int, float)) and math.isfinite(r[key]) for r in rows):
            continue
        out.append(f"**{key}** (mean ± standard error over seeds)\n")
        out.append("| filter | " + " | ".join(f"{x_name} = {x}" for x in xs) + " |")
        out.append("|---|" + "---|" * len(xs))
        for n in names:
            vals = []
            for x in xs:
                r = cell.get((n, x))
                if r is None:
                    vals.append("")
                elif not r["seeds"]:
                    vals.append(f"failed ({r['failed']})")
                else:
                    vals.append(_fmt(r[key], r.get(f"{key}_sem")) + (f" ({r['failed']} failed)" if r["failed"] else "")
                                + (f" ({r['off_posterior']} off posterior)" if r.get("off_posterior") else ""))
            out.append(f"| {n} | " + " | ".join(vals) + " |")
        if key == "error":
            floors = [np.nanmean([cell[(n, x)]["floor"] for n in names if (n, x) in cell]) for x in xs]
            out.append("| *floor* | " + " | ".join(_fmt(float(f)) for f in floors) + " |")
        out.append("")
    return "\n".join(out)


def write_csv(rows: Sequence[dict], path: str | Path) -> Path:
    """Every aggregate point as one CSV line (all keys of the rows as columns)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in keys})
    return path
