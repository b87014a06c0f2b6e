"""``genfilter reproduce``: every figure and table of the paper's §IV from one command.

The four sweeps (dimension, ensemble size, online budget, Lorenz-63 ensemble size) and the two
density figures run as one list of specs through the driver, into one store, so an interrupted
reproduction resumes where it stopped and the workers stay busy across sweeps. The density
figures reuse the sweeps' seed-0 runs (their ensembles are stored beside the records). Then
every sweep is aggregated (mean ± standard error over seeds, beside the floor) into a Markdown
and CSV table and a figure, the mode-switching rates are tabulated, the paper's claims are
checked against our numbers, and ``RESULTS.md`` collects it all.
"""
from __future__ import annotations

import dataclasses
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..metrics import mode_weight_noise
from .aggregate import aggregate, markdown_table, write_csv
from .driver import run_specs
from .store import ResultStore
from .sweep import PAPER_SWEEPS, Sweep, load_sweep

__all__ = ["plan", "density_marked", "reproduce", "sweep_plot"]

# Density figures: (sweep, N) whose seed-0 runs keep their ensembles, per profile
DENSITY = {"paper": {"particles": [10_000], "l63-particles": [100, 1000]},
           "quick": {"particles": [1000], "l63-particles": [100, 1000]}}



def plan(profile: str, *, seeds: int | Sequence[int] | None = None, filters: list[str] | None = None,
         device: str = "cpu") -> tuple[list[Sweep], list]:
    """The sweeps of ``profile`` and all their specs (density runs marked to keep their ensembles)."""
    sweeps = [load_sweep(name, profile, seeds=seeds, filters=filters and [f for f in filters]) for name in PAPER_SWEEPS]
    return sweeps, [spec for sw in sweeps for spec in density_marked(sw, sw.specs(device=device))]


def density_marked(sw: Sweep, specs: Sequence) -> list:
    """``specs`` with the density figures' runs (seed 0 at the :data:`DENSITY` sizes of ``sw``'s
    profile) marked to keep their ensembles, so that ``genfilter sweep NAME`` stores what the report's
    density figures read."""
    density = (DENSITY.get(sw.profile) or DENSITY.get("quick", {})).get(sw.name, [])
    return [dataclasses.replace(s, save_particles=True)
            if s.seed == 0 and s.n_particles in density and sw.axis == "n_particles" else s for s in specs]


def _x_value(sw: Sweep, rec: dict):
    spec = rec.get("spec", {})
    if sw.axis == "n_particles":
        return spec.get("n_particles")
    if sw.axis == "budget":
        return spec.get("budget")
    return spec.get("model_params", {}).get(sw.axis)


class _Stores:
    """The stores a report reads: ``out`` itself, then each sweep's own folder ``out/NAME`` (where
    ``genfilter sweep NAME --out out/NAME`` writes, so sweeps run one at a time report together)."""

    def __init__(self, out: Path, sweeps: Sequence[Sweep]) -> None:
        self.stores = [ResultStore(out)] + [ResultStore(out / sw.name) for sw in sweeps if (out / sw.name / "runs").is_dir()]

    def get(self, key: str) -> dict | None:
        return next((r for r in (st.get(key) for st in self.stores) if r is not None), None)

    def read_particles(self, key: str):
        return next((p for p in (st.read_particles(key) for st in self.stores) if p is not None), None)


def reproduce(profile: str = "quick", out: str | os.PathLike | None = None, *, workers: int = 2,
              threads: int | None = None, executor: str = "local", scheduler: str | None = None,
              seeds: int | Sequence[int] | None = None, filters: list[str] | None = None, device: str = "cpu",
              progress: Callable | None = None, report_only: bool = False,
              stored: str | os.PathLike | None = None) -> Path:
    """Run (or resume) every sweep of ``profile``, then write figures, tables and RESULTS.md to ``out``.

    ``report_only=True`` runs nothing: the report covers the runs stored so far in ``stored`` (default
    ``out``) and in the sweeps' own folders under it (``stored/budget``, ...), and says how many of the
    plan's runs are missing."""
    t0 = time.perf_counter()
    out = Path(out or f"results/reproduce-{profile}")
    sweeps, specs = plan(profile, seeds=seeds, filters=filters, device=device)
    if stored is not None and not report_only:
        raise ValueError("stored= goes with report_only=True: a run writes its records to out")
    store = _Stores(Path(stored or out), sweeps) if report_only else ResultStore(out)
    if report_only:
        planned = len(specs)
        pairs = [(s, store.get(s.key())) for s in specs]
        pairs = [(s, {**r, "tag": s.tag}) for s, r in pairs if r is not None]
        specs, records = [s for s, _ in pairs], [r for _, r in pairs]
        missing = planned - len(records)
    else:
        records = run_specs(specs, store, workers=workers, threads=threads, executor=executor,
                            scheduler=scheduler, progress=progress)
        missing = 0
    wall = time.perf_counter() - t0
    if report_only:   # the runs' own time, summed, is the honest figure for a report of stored runs
        wall = sum(r.get("wall_seconds", 0.0) for r in records) / max(workers, 1)
    return write_results(out, profile, sweeps, specs, records, store, wall=wall, workers=workers, missing=missing,
                         stored=Path(stored or out) if report_only else None)


def write_results(out: Path, profile: str, sweeps: list[Sweep], specs, records, store: ResultStore, *,
                  wall: float, workers: int, missing: int = 0, stored: Path | None = None) -> Path:
    """Tables, figures and RESULTS.md from the records of :func:`reproduce`."""
    fig_dir, tab_dir = out / "figures", out / "tables"
    fig_dir.mkdir(parents=True, exist_ok=True)
    tab_dir.mkdir(parents=True, exist_ok=True)
    sections, aggregates = [], {}
    for sw in sweeps:
        mine = [r for r in records if str(r.get("tag", "")).startswith(sw.name + ":")]
        rows = aggregate(mine, lambda r, sw=sw: _x_value(sw, r), x_name=sw.axis)
        aggregates[sw.name] = rows
        write_csv(rows, tab_dir / f"{sw.name}.csv")
        md = markdown_table(rows, sw.axis)
        (tab_dir / f"{sw.name}.md").write_text(md)
        fig = sweep_plot(sw, rows, fig_dir / f"{sw.name}.png")
        sections.append((sw, md, fig))
    density_figs = _density_figures(out, fig_dir, sweeps, specs, records, store, profile)
    switching_md, switching_figs = _switching(aggregates, fig_dir, tab_dir, profile)
    claims = check_claims(aggregates)
    path = out / "RESULTS.md"
    path.write_text(_results_md(profile, sweeps, sections, density_figs, switching_md, switching_figs, claims,
                                records, wall, workers, out, missing, stored=stored))
    return path


def sweep_plot(sw, rows: list[dict], path: Path) -> Path | None:
    """The figure of one sweep from its aggregate rows (None when no point has a finished run)."""
    fig_rows = [{"filter": r["filter"], "x": r["online_seconds"] if sw.x_measure == "online_seconds" else r[sw.axis],
                 "error": r["error"], "error_sem": r["error_sem"], "floor": r["floor"], "seeds": r["seeds"],
                 "level": r[sw.axis] if sw.axis == "budget" else None} for r in rows if r["seeds"]]
    if not fig_rows:
        return None
    from .. import plots

    return plots.sweep_figure(fig_rows, path, x="x", xlabel=sw.x_label, logx=sw.log_x, ring_zero=sw.axis == "budget",
                              floor_flat=sw.x_measure is not None, title=f"{sw.title} ({sw.profile})")


def _density_figures(out, fig_dir, sweeps, specs, records, store, profile) -> list[Path]:
    """Paper Fig. density-quad and density-l63 from the stored ensembles of the seed-0 runs."""
    from .. import models, plots
    from .. import reference as refmod
    from ..cycle import RunResult, simulate_observations

    def result_of(spec, rec):
        particles = store.read_particles(rec["hash"])
        if particles is None or rec["status"] != "ok":
            return None
        model = models.make(spec.model, **spec.model_params)
        n_steps = rec["n_steps"]
        _, obs = simulate_observations(model, n_steps, spec.seed)
        ref = refmod.compute(model, obs, size=spec.reference_size, seed=spec.seed)
        return RunResult(filter=rec["filter"], model=spec.model, n_particles=spec.n_particles, seed=spec.seed,
                         error=np.asarray(rec["error"]), floor=np.asarray(rec["floor"]),
                         seconds=np.asarray(rec["seconds"]), rmse=np.asarray(rec["rmse"]),
                         spread=np.asarray(rec["spread"]), truth=np.asarray(rec["truth"]),
                         observations=np.asarray(rec["observations"]), particles=particles, reference=ref)

    by_spec = {id(s): r for s, r in zip(specs, records)}
    figs = []
    for sw in sweeps:
        chosen = [s for s in specs if s.save_particles and s.tag.startswith(sw.name + ":")]
        if not chosen:
            continue
        by_n: dict[int, dict] = {}
        for s in chosen:
            res = result_of(s, by_spec[id(s)])
            if res is not None:
                by_n.setdefault(s.n_particles, {})[s.filter] = res
        if not by_n:
            continue
        if sw.model.startswith("lorenz"):
            figs.append(plots.lorenz_density(by_n, fig_dir / "density-l63.png"))
        else:
            (n, results), = list(by_n.items())[:1]
            T = len(next(iter(results.values())).error)
            figs.append(plots.density_over_time(results, fig_dir / "density-quad.png", mark=max(1, (T * 2) // 3),
                                                title=f"quadratic n = {sw.model_params.get('dim')}, N = {n} ({profile})"))
    return figs


def _switching(aggregates, fig_dir, tab_dir, profile):
    """Mode switching and analysis crossings per filter (at each density N), beside the truth's switching."""
    from .. import plots

    lines, figs = [], []
    density = DENSITY.get(profile) or DENSITY.get("quick", {})
    points = [("particles", n) for n in density.get("particles", [])[:1]]
    points += [("l63-particles", n) for n in density.get("l63-particles", [])]
    for name, n in points:
        rows = [r for r in aggregates.get(name, []) if r.get("n_particles") == n and r["seeds"]]
        if not rows or all(not math.isfinite(r["switching"]) for r in rows):
            continue
        label = f"{name} at N = {n}"
        lines.append(f"**{label}**: fraction of particles (x mode coordinates) changing sign between consecutive "
                     "analyses, and fraction of neighbouring particle paths crossing; the truth's own switching "
                     "beside them; the mode-weight error (each mode's share against the reference's; sampling "
                     f"noise 0.4/√N = {mode_weight_noise(n):.3f}).\n")
        lines.append("| filter | mode switches / step | analysis crossings / step | truth switches / step | "
                     "mode-weight error |")
        lines.append("|---|---|---|---|---|")
        for r in rows:
            lines.append(f"| {r['filter']} | {_pm(r['switching'], r['switching_sem'])} | "
                         f"{_pm(r['crossings'], r['crossings_sem'])} | {_pm(r['truth_switching'], None)} | "
                         f"{_pm(r.get('mode_weight_error'), r.get('mode_weight_error_sem'))} |")
        lines.append("")
        fig_rows = [{"filter": r["filter"], "switching": r["switching"], "switching_sem": r["switching_sem"],
                     "crossings": r["crossings"], "crossings_sem": r["crossings_sem"],
                     "truth_switching": r["truth_switching"]} for r in rows]
        stem = f"switching-{name}-N{n}"
        figs.append(plots.switching_figure(fig_rows, fig_dir / f"{stem}.png", title=f"{label} ({profile})"))
        write_csv(rows, tab_dir / f"{stem}.csv")
    md = "\n".join(lines)
    (tab_dir / "switching.md").write_text(md)
    return md, figs


def _pm(v, s) -> str:
    if v is None or not math.isfinite(v):
        return "–"
    return f"{v:.3f} ± {s:.3f}" if s is not None else f"{v:.3f}"


LEARNED = ("otf", "krf", "fmf", "sif-ode", "sif-sde", "sbf")


def _below(a: dict, b: dict, key: str = "error") -> int:
    """+1 where ``a[key]`` is below ``b[key]`` by more than two standard errors of the difference, -1
    where above by as much, 0 otherwise or where either side has no standard error (one seed)."""
    ma, mb, sa, sb = a.get(key), b.get(key), a.get(f"{key}_sem"), b.get(f"{key}_sem")
    if ma is None or mb is None or sa is None or sb is None or not (math.isfinite(ma) and math.isfinite(mb)):
        return 0
    d, s = mb - ma, math.hypot(sa, sb)
    return 1 if d > 2 * s else -1 if d < -2 * s else 0


def _ratio(a: dict, b: dict, key: str = "error") -> tuple[float, float | None]:
    """``a[key] / b[key]`` and its standard error (first order; None where a side has none)."""
    ma, mb, sa, sb = a[key], b[key], a.get(f"{key}_sem"), b.get(f"{key}_sem")
    if not mb:
        return math.nan, None
    r = ma / mb
    return r, (abs(r) * math.hypot(sa / ma, sb / mb) if sa is not None and sb is not None and ma and mb else None)


def _at_least(r: float, s: float | None, t: float) -> int:
    """+1 where ``r`` is at least ``t`` beyond two standard errors, -1 where below ``t`` beyond them, 0 otherwise."""
    if s is None or not math.isfinite(r):
        return 0
    return 1 if r - 2 * s >= t else -1 if r + 2 * s < t else 0


def _verdict(parts: Sequence[int], rows: Sequence[dict]) -> str:
    """Supported where every part agrees beyond two standard errors, contradicted where one disagrees
    beyond them, otherwise not resolved at the fewest seeds among ``rows``."""
    if parts and all(p > 0 for p in parts):
        return "supported"
    if any(p < 0 for p in parts):
        return "contradicted"
    k = min((r["seeds"] for r in rows), default=0)
    return f"not resolved at {k} seed{'' if k == 1 else 's'}"


def _pm_ratio(r: float, s: float | None) -> str:
    return f"{r:.2f} ± {s:.2f}" if s is not None else f"{r:.2f}"


def check_claims(aggregates: dict[str, list[dict]]) -> list[tuple[str, str, str]]:
    """The paper's §IV claims as (claim, verdict, evidence), judged on our aggregates.

    Every claim is split into parts (a comparison of two means, or a ratio against the paper's
    word: "about 2x" as at least 1.6, "little" as below 1.2, "quickly" as at least 1.3, "weakly" and
    "well above" as 1.5). A part counts only where its difference is beyond two standard errors
    (of the difference, or of the ratio to first order). A claim is supported when every part
    agrees, contradicted when one disagrees, and otherwise "not resolved at K seeds"."""
    out = []

    def table(name, axis):
        return {(r["filter"], r[axis]): r for r in aggregates.get(name, []) if r["seeds"]}

    def pm(r, key="error"):
        return _pm(r.get(key), r.get(f"{key}_sem"))

    dim = table("dim", "dim")
    dims = sorted({k[1] for k in dim})
    pairs = [(f, n, b) for n in dims for f in LEARNED for b in ("enkf", "sir") if (f, n) in dim and (b, n) in dim]
    if pairs:
        parts = [_below(dim[(f, n)], dim[(b, n)]) for f, n, b in pairs]
        above = [f"{f} at n={n} (vs {b})" for (f, n, b), p in zip(pairs, parts) if p < 0]
        level = [f"{f} at n={n} (vs {b})" for (f, n, b), p in zip(pairs, parts) if p == 0]
        out.append(("Every generative filter lies well below the EnKF and SIR at every dimension (fig:sw2_dim)",
                    _verdict(parts, dim.values()),
                    f"below beyond 2 s.e. in {sum(p > 0 for p in parts)} of {len(parts)} comparisons"
                    + (f"; above: {', '.join(above)}" if above else "") + (f"; within 2 s.e.: {', '.join(level)}" if level else "")))
    if dims:
        if ("sir", dims[0]) in dim and ("sir", dims[-1]) in dim and ("enkf", dims[0]) in dim and len(dims) > 1:
            s0, s1 = dim[("sir", dims[0])], dim[("sir", dims[-1])]
            enkf = [dim[("enkf", n)] for n in dims if ("enkf", n) in dim]
            hi, lo = max(enkf, key=lambda r: r["error"]), min(enkf, key=lambda r: r["error"])
            (rs, ss), (re, se) = _ratio(s1, s0), _ratio(hi, lo)
            out.append(("SIR degrades quickly with n while the EnKF is nearly independent of n",
                        _verdict([_at_least(rs, ss, 1.3), -_at_least(re, se, 1.3)], [s0, s1, *enkf]),
                        f"SIR {pm(s0)} → {pm(s1)} (×{_pm_ratio(rs, ss)}); EnKF highest / lowest ×{_pm_ratio(re, se)}"))
        per_n = []
        for n in dims:
            if ("sbf", n) in dim:
                others = [f for f in LEARNED if f != "sbf" and (f, n) in dim]
                per_n += [(n, f, _below(dim[(f, n)], dim[("sbf", n)])) for f in others]
        if per_n:
            worse = [f"{f} at n={n}" for n, f, p in per_n if p < 0]
            out.append(("SBF is the weakest generative filter across dimensions",
                        _verdict([p for *_, p in per_n], dim.values()),
                        f"SBF above the other filter beyond 2 s.e. in {sum(p > 0 for *_, p in per_n)} of {len(per_n)} "
                        f"comparisons" + (f"; worse than SBF: {', '.join(worse)}" if worse else "")))
    bud = table("budget", "budget")
    levels = sorted({k[1] for k in bud})
    if ("otf", 0) in bud and levels and ("otf", levels[-1]) in bud:
        top = levels[-1]
        r, s = _ratio(bud[("otf", 0)], bud[("otf", top)])
        out.append(("OTF's error falls about 2x from budget level 0 to the highest level (fig:sw2_time; at least 1.6x)",
                    _verdict([_at_least(r, s, 1.6)], [bud[("otf", 0)], bud[("otf", top)]]),
                    f"level 0 / level {top} = {_pm_ratio(r, s)} ({pm(bud[('otf', 0)])} → {pm(bud[('otf', top)])})"))
        gains = {f: _ratio(bud[(f, 0)], bud[(f, top)]) for f in LEARNED if (f, 0) in bud and (f, top) in bud}
        parts = [-_at_least(*gains[f], 1.2) for f in ("sbf", "krf") if f in gains]
        sifs = [f for f in ("sif-ode", "sif-sde") if (f, top) in bud]
        best = min(sifs, key=lambda f: bud[(f, top)]["error"]) if sifs else None
        if best:
            parts += [_below(bud[(best, top)], bud[(f, top)]) for f in LEARNED if f not in sifs and (f, top) in bud]
        lowest = min((f for f in LEARNED if (f, top) in bud), key=lambda f: bud[(f, top)]["error"])
        out.append(("SBF and KRF gain little from online refinement (below 1.2x); a SIF attains the lowest error at "
                    "the highest budget", _verdict(parts, bud.values()),
                    "level-0/level-top ratios " + ", ".join(f"{f} {_pm_ratio(*g)}" for f, g in gains.items())
                    + f"; lowest at level {top}: {lowest} {pm(bud[(lowest, top)])}"
                    + (f", best SIF {best} {pm(bud[(best, top)])}" if best and best != lowest else "")))
    part = table("particles", "n_particles")
    ns = sorted({k[1] for k in part})
    if len(ns) > 1:
        parts, ev = [], []
        for f in LEARNED:
            mine = [part[(f, n)] for n in ns if (f, n) in part]
            if len(mine) < 2:
                continue
            r, s = _ratio(max(mine, key=lambda x: x["error"]), min(mine, key=lambda x: x["error"]))
            parts.append(-_at_least(r, s, 1.5))
            parts += [_at_least(x["ratio"], x.get("ratio_sem"), 1.5) for x in mine]
            ev.append(f"{f} ×{_pm_ratio(r, s)} over N, error/floor {min(x['ratio'] for x in mine):.1f}–"
                      f"{max(x['ratio'] for x in mine):.1f}")
        out.append(("Every method's error depends only weakly on N (less than 1.5x over the sweep) and stays well "
                    "above the floor (at least 1.5x; fig:sw2_N)", _verdict(parts, part.values()), "; ".join(ev)))
    l63 = table("l63-particles", "n_particles")
    ns = sorted({k[1] for k in l63})
    if ns:
        n0 = ns[0]
        here = [f for f in LEARNED + ("enkf", "sir") if (f, n0) in l63]
        ranked = sorted(here, key=lambda f: l63[(f, n0)]["error"])
        parts = [_below(l63[(f, n0)], l63[(g, n0)]) for f in ("otf", "krf") if f in here
                 for g in here if g not in ("otf", "krf")]
        out.append((f"On Lorenz-63 OTF and KRF reach the lowest error at small N (N = {n0})",
                    _verdict(parts, [l63[(f, n0)] for f in here]),
                    "ranking: " + " < ".join(f"{f} {pm(l63[(f, n0)])}" for f in ranked)))
        weighed = sorted((f for f in LEARNED if (f, n0) in l63 and math.isfinite(l63[(f, n0)].get("mode_weight_error",
                                                                                                   math.nan))),
                         key=lambda f: l63[(f, n0)]["mode_weight_error"])
        if weighed:
            key = "mode_weight_error"
            parts = [_below(l63[(f, n0)], l63[(g, n0)], key) for f in ("otf", "krf") if f in weighed
                     for g in weighed if g not in ("otf", "krf")]
            out.append((f"On Lorenz-63 OTF and KRF resolve both modes most consistently at small N (N = {n0}; "
                        "their mode-weight errors below every other generative filter's)",
                        _verdict(parts, [l63[(f, n0)] for f in weighed]),
                        "mode-weight error: " + " < ".join(f"{f} {pm(l63[(f, n0)], key)}" for f in weighed)
                        + f"; sampling noise {mode_weight_noise(n0):.3f}"))
    l63_ns = sorted({r["n_particles"] for r in aggregates.get("l63-particles", [])})
    n_sw = 1000 if 1000 in l63_ns else (l63_ns[-1] if l63_ns else None)
    sw = {r["filter"]: r for r in aggregates.get("l63-particles", []) if r["seeds"] and r.get("n_particles") == n_sw}
    if all(f in sw and math.isfinite(sw[f]["switching"]) for f in ("otf", "krf", "fmf")):
        movers = [f for f in ("fmf", "sif-ode", "sif-sde", "sbf") if f in sw and math.isfinite(sw[f]["switching"])]
        parts = [_below(sw[k], sw[m], "switching") for k in ("otf", "krf") for m in movers]
        out.append((f"OTF and KRF particles keep their mode while FMF/SIF/SBF particles switch (Lorenz-63, N = {n_sw})",
                    _verdict(parts, [sw[f] for f in ("otf", "krf", *movers)]),
                    ", ".join(f"{f} {pm(sw[f], 'switching')}" for f in sw if math.isfinite(sw[f]['switching']))
                    + f"; truth {sw['otf']['truth_switching']:.3f}"))
    return out


def _results_md(profile, sweeps, sections, density_figs, switching_md, switching_figs, claims, records, wall,
                workers, out: Path, missing: int = 0, stored: Path | None = None) -> str:
    import torch

    from .._version import __version__

    ok = sum(r["status"] == "ok" for r in records)
    failed = [r for r in records if r["status"] != "ok"]
    rel = lambda p: os.path.relpath(p, out)  # noqa: E731
    if stored is None:
        made = (f"Made by `genfilter reproduce --profile {profile}` (genfilter {__version__}). {len(records)} runs "
                f"({ok} ok, {len(failed)} failed); this invocation's wall time {wall / 60:.1f} min with {workers} "
                "worker(s) (stored runs are not rerun); the runs' own time, summed, ")
    else:
        made = (f"Made by `genfilter reproduce --profile {profile} --report-only` (genfilter {__version__}) from the "
                f"runs stored under `{stored}` and its sweeps' folders: {len(records)} runs ({ok} ok, {len(failed)} "
                "failed); the runs' own time, summed, ")
    lines = [f"# genfilter reproduction of the paper's §IV — profile `{profile}`", "",
             made +
             f"{sum(r.get('wall_seconds', 0.0) for r in records) / 60:.1f} min, on {platform.platform()} ({os.cpu_count()} CPUs, PyTorch {torch.__version__}, "
             f"Python {sys.version.split()[0]}). Every figure is the mean ± standard error over independent seeds, "
             "each seed with its own truth, reference and spin-up; the sampling floor is dashed. A rerun of the "
             "same command resumes: stored runs are skipped.", ""]
    if missing:
        lines += [f"**Partial report:** {missing} of the profile's {missing + len(records)} runs are not stored yet "
                  f"(made with `--report-only`); run `genfilter reproduce --profile {profile}` (or each sweep, "
                  f"`genfilter sweep NAME --profile {profile} --out {stored or out}/NAME`) to complete them.", ""]
    if profile != "paper":
        lines += ["This is a reduced profile (smaller N, fewer steps and seeds, shorter spin-ups; see "
                  "`src/genfilter/experiment/sweeps/`): it checks the machinery and the direction of the paper's "
                  "claims, not their magnitudes. The `paper` profile runs the paper's sizes.", ""]
    lines += ["## Claims of the paper, checked", "", "| claim | verdict | evidence |", "|---|---|---|"]
    lines += [f"| {c} | {v} | {e} |" for c, v, e in claims]
    lines += ["", "## Density figures", ""]
    lines += [f"![{p.stem}]({rel(p)})" for p in density_figs]
    for sw, md, fig in sections:
        lines += ["", f"## {sw.title}", "", f"![{sw.name}]({rel(fig)})", "",
                  f"Values: {sw.axis} ∈ {sw.values}; N = {sw.n_particles or 'as the axis'}; {sw.n_steps} steps; "
                  f"{sw.seeds} seeds. Table as CSV: `tables/{sw.name}.csv`.", "", md]
    lines += ["", "## Trajectory regularity", "", switching_md]
    lines += [f"![{p.stem}]({rel(p)})" for p in switching_figs]
    if failed:
        lines += ["", "## Failed runs", "", "| filter | N | seed | tag | reason |", "|---|---|---|---|---|"]
        lines += [f"| {r['filter']} | {r.get('n_particles')} | {r.get('seed')} | {r.get('tag', '')} | "
                  f"{str(r.get('reason', ''))[:120]} |" for r in failed]
    return "\n".join(lines) + "\n"
