"""The paper's figures (``sec:numerics``), drawn from run results or aggregated rows (matplotlib, Agg).

Kept apart from the library core: ``import genfilter`` never imports matplotlib. Every function
draws only from the data it is given (it reads no files), saves a PNG and a PDF beside it (same
stem) and returns the PNG's path; ``return_figure=True`` returns ``(png_path, Figure)`` instead,
for tests and notebooks. Figures are built as bare :class:`matplotlib.figure.Figure` objects (no
pyplot state, no backend switch), so drawing from worker threads is safe and nothing leaks.

Conventions shared by all figures: one colour per filter (:data:`PALETTE`), the sampling floor
dashed black, the truth dashed, error bars the standard error of the mean over seeds.
"""
from __future__ import annotations

import textwrap
import warnings
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from .io import ensemble_times
from .metrics import mode_weight_noise
from .models.loading import observed_coordinates

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .cycle import RunResult
    from .io import ObservationSeries
    from .models.base import StateSpaceModel

__all__ = ["PALETTE", "filter_color", "density_over_time", "lorenz_density", "sweep_figure", "switching_figure",
           "error_over_time", "records_error_over_time", "records_error_plot", "density_figure",
           "benchmark_figure"]

# one colour per filter in every figure (colour-blind-friendly Tableau/Okabe-Ito mix); the order is
# the legend order
PALETTE: dict[str, str] = {
    "enkf": "#7f7f7f",
    "sir": "#8c564b",
    "etkf": "#393b79",
    "letkf": "#bcbd22",
    "otf": "#d62728",
    "krf": "#ff7f0e",
    "fmf": "#1f77b4",
    "sif-ode": "#2ca02c",
    "sif-sde": "#17becf",
    "sbf": "#9467bd",
}
REFERENCE_COLOR = "#444444"
_EXTRA = ("#e377c2", "#bcbd22", "#393b79", "#637939", "#843c39", "#7b4173")
_MARK = "#39ff14"      # the slice-time marker on density panels
_PATHS = "#9be7ff"     # particle trajectories over a density


def filter_color(name: str) -> str:
    """The filter's colour in every figure; names outside :data:`PALETTE` get a stable extra one."""
    if name in PALETTE:
        return PALETTE[name]
    if name == "reference":
        return REFERENCE_COLOR
    return _EXTRA[zlib.crc32(name.encode()) % len(_EXTRA)]


def _ordered(names) -> list[str]:
    """Distinct names in palette order, then the others in order of appearance."""
    seen = list(dict.fromkeys(names))
    return [n for n in PALETTE if n in seen] + [n for n in seen if n not in PALETTE]


def _figure(**kw) -> "Figure":
    from matplotlib.figure import Figure

    return Figure(layout="constrained", **kw)


def _save(fig: "Figure", path: str | Path, return_figure: bool):
    """Write ``fig`` as PNG and PDF (same stem) and return the PNG path (and the figure)."""
    path = Path(path)
    suffix = path.suffix.lower()
    png = path if suffix == ".png" else path.with_suffix(".png") if suffix == ".pdf" else path.with_name(path.name + ".png")
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=130)
    # the layout is fixed by now (constrained layout works in figure fractions): keep it for the
    # PDF instead of solving it again, which is most of a small figure's drawing time
    fig.set_layout_engine("none")
    fig.savefig(png.with_suffix(".pdf"))
    return (png, fig) if return_figure else png


def _density(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Histogram density of each row of ``values`` (T, M) on ``edges``: (bins, T)."""
    return np.stack([np.histogram(v, bins=edges, density=True)[0] for v in values], axis=1)


def _edges(pool: Sequence[np.ndarray], bins: int) -> np.ndarray:
    pool = np.concatenate([np.ravel(p) for p in pool])
    lo, hi = np.quantile(pool, [0.002, 0.998])
    pad = 0.05 * (hi - lo) or 0.5
    return np.linspace(lo - pad, hi + pad, bins + 1)


def _particles(res, name: str) -> np.ndarray:
    if getattr(res, "particles", None) is None:
        raise ValueError(f"the run of {name!r} kept no particles (run it keeping all ensembles to draw densities)")
    return np.asarray(res.particles)


def _num(v) -> float:
    """``v`` as a float; NaN for None or anything not a number (a failed run's aggregate)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


# -- Fig. 1a ---------------------------------------------------------------------------------------------
def density_over_time(results: Mapping[str, "RunResult"], path: str | Path, *,
                      coords: Sequence[int] | None = None, reference=None, bins: int = 80,
                      title: str | None = None, mark: int | None = None, return_figure: bool = False):
    """Paper Fig. 1a: the marginal density of unobserved coordinates over time, one column per
    filter and the reference first; shared colour scale and vertical range; truth dashed (white);
    the reference density drawn in outline (cyan contour) on every filter's panel.

    ``coords`` default: the unobserved mode coordinates x_2, x_4 of the quadratic model (those of
    (1, 3) inside the state; x_1 if neither is). ``mark``: an analysis step 1..T; when given, a
    last row shows each column's histogram of the last of ``coords`` at that step (the reference
    in black outline on every filter's panel, the truth's value dashed) and a vertical dashed
    marker at that step on every density panel.
    """
    if not results:
        raise ValueError("density_over_time needs at least one run result")
    clouds_all = {name: _particles(res, name) for name, res in results.items()}
    first = next(iter(results.values()))
    reference = reference if reference is not None else first.reference
    n = first.truth.shape[1]
    coords = list(coords) if coords is not None else [k for k in (1, 3) if k < n][:2] or [0]
    for k in coords:
        if not 0 <= k < n:
            raise ValueError(f"coordinate {k} out of range for a state of dimension {n}")
    T = len(first.error)
    if mark is not None and (isinstance(mark, bool) or not isinstance(mark, (int, np.integer)) or not 1 <= mark <= T):
        raise ValueError(f"mark must be an analysis step in 1..{T}, got {mark!r}")
    times = np.arange(1, T + 1)
    names = (["reference"] if reference is not None else []) + list(results)
    n_rows = len(coords) + (mark is not None)
    fig = _figure(figsize=(2.1 * len(names) + 1, 2.4 * n_rows))
    axes = fig.subplots(n_rows, len(names), squeeze=False)
    sliced = None
    for r, k in enumerate(coords):
        clouds = {name: c[1:T + 1, :, k] for name, c in clouds_all.items()}
        ref_vals = reference.quantiles[:T, :, k] if reference is not None else None
        edges = _edges(list(clouds.values()) + ([ref_vals] if ref_vals is not None else []), bins)
        dens = {name: _density(c, edges) for name, c in clouds.items()}
        if ref_vals is not None:
            dens = {"reference": _density(ref_vals, edges), **dens}
        # one colour scale for all panels, set by the reference (or the densest filter without
        # one): a collapsed SIR ensemble saturates instead of washing every other panel out
        scale_from = [dens["reference"]] if "reference" in dens else list(dens.values())
        vmax = max(float(d.max()) for d in scale_from) or 1.0
        for c, name in enumerate(names):
            ax = axes[r, c]
            ax.imshow(dens[name], origin="lower", aspect="auto", cmap="magma", vmin=0, vmax=vmax,
                      extent=(times[0] - 0.5, times[-1] + 0.5, edges[0], edges[-1]), interpolation="nearest")
            if ref_vals is not None and name != "reference" and dens["reference"].max() > 0 and len(times) > 1:
                ax.contour(times, 0.5 * (edges[1:] + edges[:-1]), dens["reference"], levels=[0.25 * vmax],
                           colors="cyan", linewidths=0.6)
            ax.plot(times, first.truth[1:T + 1, k], "w--", lw=1.0, gid="truth")
            if mark is not None:
                ax.axvline(mark, color=_MARK, ls="--", lw=1.0, gid="mark")
            if r == 0:
                ax.set_title(name, fontsize=9, color=filter_color(name))
            if c == 0:
                ax.set_ylabel(f"$x_{{{k + 1}}}$")
            else:   # the row shares one vertical range: tick labels on the first column only
                ax.tick_params(labelleft=False)
            if r == len(coords) - 1:
                ax.set_xlabel("analysis step")
            else:
                ax.tick_params(labelbottom=False)
        if r == len(coords) - 1:
            sliced = (k, edges)
    if mark is not None:
        k, edges = sliced
        ref_h = (np.histogram(reference.quantiles[mark - 1, :, k], bins=edges, density=True)[0]
                 if reference is not None else None)
        hists = {name: np.histogram(c[mark, :, k], bins=edges, density=True)[0] for name, c in clouds_all.items()}
        if ref_h is not None:
            hists = {"reference": ref_h, **hists}
        top = 1.08 * max(float(h.max()) for h in hists.values()) or 1.0
        for c, name in enumerate(names):
            ax = axes[-1, c]
            ax.stairs(hists[name], edges, fill=True, color=filter_color(name), alpha=0.75, gid="slice")
            if ref_h is not None and name != "reference":
                ax.stairs(ref_h, edges, color="k", lw=0.9, gid="reference-outline")
            ax.axvline(first.truth[mark, k], color="k", ls="--", lw=1.0, gid="truth")
            ax.set_xlim(edges[0], edges[-1])
            ax.set_ylim(0, top)
            ax.set_xlabel(f"$x_{{{k + 1}}}$ at step {mark}")
            if c == 0:
                ax.set_ylabel("density")
            else:
                ax.tick_params(labelleft=False)
    fig.suptitle(title or f"{first.model}: marginal posterior density over time (N = {first.n_particles})",
                 fontsize=10)
    return _save(fig, path, return_figure)


# -- Fig. 1b ---------------------------------------------------------------------------------------------
def lorenz_density(results_by_n: Mapping[int, Mapping[str, "RunResult"]], path: str | Path, coord: int = 0,
                   n_paths: int = 12, *, bins: int = 80, title: str | None = None, return_figure: bool = False):
    """Paper Fig. 1b: one row per ensemble size N, one column per filter (the reference first): the
    density of x_{coord+1} over time with ``n_paths`` particle trajectories over it (thin lines,
    particles picked evenly by index; a filter keeps particle identity, so these are paths),
    truth dashed. One colour scale (set by the references) and one vertical range for the figure."""
    if not results_by_n or not all(results_by_n.values()):
        raise ValueError("lorenz_density needs at least one run result for every ensemble size")
    if isinstance(n_paths, bool) or not isinstance(n_paths, (int, np.integer)) or n_paths < 0:
        raise ValueError(f"n_paths must be an integer >= 0, got {n_paths!r}")
    sizes = sorted(results_by_n)
    firsts = {N: next(iter(results_by_n[N].values())) for N in sizes}
    n = next(iter(firsts.values())).truth.shape[1]
    if isinstance(coord, bool) or not isinstance(coord, (int, np.integer)) or not 0 <= coord < n:
        raise ValueError(f"coord must be a coordinate index in 0..{n - 1}, got {coord!r}")
    refs = {N: firsts[N].reference for N in sizes}
    filters = list(dict.fromkeys(name for N in sizes for name in results_by_n[N]))
    names = (["reference"] if any(r is not None for r in refs.values()) else []) + filters
    T = {N: len(firsts[N].error) for N in sizes}
    clouds = {N: {name: _particles(res, name)[1:T[N] + 1, :, coord] for name, res in results_by_n[N].items()}
              for N in sizes}
    ref_vals = {N: refs[N].quantiles[:T[N], :, coord] for N in sizes if refs[N] is not None}
    edges = _edges([c for N in sizes for c in clouds[N].values()] + list(ref_vals.values()), bins)
    dens = {N: {name: _density(c, edges) for name, c in clouds[N].items()} for N in sizes}
    for N, v in ref_vals.items():
        dens[N]["reference"] = _density(v, edges)
    # one colour scale for the figure, set by the references (else by every panel)
    scale_from = ([dens[N]["reference"] for N in ref_vals] if ref_vals
                  else [d for N in sizes for d in dens[N].values()])
    vmax = max(float(d.max()) for d in scale_from) or 1.0
    fig = _figure(figsize=(2.1 * len(names) + 1, 2.4 * len(sizes)))
    axes = fig.subplots(len(sizes), len(names), squeeze=False)
    for r, N in enumerate(sizes):
        times = np.arange(1, T[N] + 1)
        truth = firsts[N].truth[1:T[N] + 1, coord]
        for c, name in enumerate(names):
            ax = axes[r, c]
            if r == 0:
                ax.set_title(name, fontsize=9, color=filter_color(name))
            if name not in dens[N]:
                ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes, fontsize=8)
                ax.set_xticks([])
                ax.set_yticks([])
                continue
            ax.imshow(dens[N][name], origin="lower", aspect="auto", cmap="magma", vmin=0, vmax=vmax,
                      extent=(times[0] - 0.5, times[-1] + 0.5, edges[0], edges[-1]), interpolation="nearest")
            if name != "reference" and n_paths:
                cloud = clouds[N][name]
                idx = np.unique(np.linspace(0, cloud.shape[1] - 1, min(n_paths, cloud.shape[1])).round().astype(int))
                for i in idx:
                    ax.plot(times, cloud[:, i], color=_PATHS, lw=0.5, alpha=0.8, gid="path")
            ax.plot(times, truth, "w--", lw=1.0, gid="truth")
            ax.set_ylim(edges[0], edges[-1])
            if c == 0:
                ax.set_ylabel(f"N = {N}\n$x_{{{coord + 1}}}$")
            else:
                ax.tick_params(labelleft=False)
            if r == len(sizes) - 1:
                ax.set_xlabel("analysis step")
            else:
                ax.tick_params(labelbottom=False)
    model = next(iter(firsts.values())).model
    fig.suptitle(title or f"{model}: density of $x_{{{coord + 1}}}$ and {n_paths} particle paths", fontsize=10)
    return _save(fig, path, return_figure)


# -- Fig. 2 ----------------------------------------------------------------------------------------------
def sweep_figure(rows: Sequence[Mapping[str, Any]], path: str | Path, *, x: str, xlabel: str, logx: bool = False,
                 logy: bool = True, ring_zero: bool = False, title: str | None = None, floor_flat: bool = False,
                 return_figure: bool = False):
    """Paper Fig. 2: time-averaged aa-SW2 against ``rows[i][x]``, one line per filter with error bars
    (standard error over seeds), the sampling floor dashed black (one value per x: the mean floor of
    the rows at that x; with ``floor_flat`` one horizontal line at the mean of all rows' floors, for
    an x that is a measured cost and does not change the floor, such as online seconds).

    ``rows``: dicts with "filter", ``x``, "error", "error_sem" (or None), "floor", "seeds", and
    optionally "level" (the budget level). ``ring_zero`` draws an open ring around the zero-budget
    points: the rows whose "level" is 0 when rows carry "level", else the rows with x == 0. Points
    that cannot be drawn (x <= 0 on a log x axis, error missing, or <= 0 on a log y axis) are
    skipped with a warning.
    """
    if not rows:
        raise ValueError("sweep_figure needs at least one row")
    for i, r in enumerate(rows):
        missing = [key for key in ("filter", x, "error") if key not in r]
        if missing:
            raise ValueError(f"row {i} lacks {missing}: {dict(r)}")
    by_level = any("level" in r for r in rows)
    skipped: list[str] = []

    def x_ok(r) -> bool:
        xv = _num(r[x])
        return bool(np.isfinite(xv) and (xv > 0 or not logx))

    def drawable(r) -> bool:
        xv, ev = _num(r[x]), _num(r["error"])
        why = ("x is not a number" if not np.isfinite(xv) else f"{x} = {xv:g} <= 0 on a log axis" if not x_ok(r)
               else "no error" if not np.isfinite(ev) else f"error {ev:g} <= 0 on a log axis" if logy and ev <= 0
               else None)
        if why:
            skipped.append(f"{r['filter']} at {x} = {r[x]!r} ({why})")
        return why is None

    good = [r for r in rows if drawable(r)]
    if skipped:
        warnings.warn(f"sweep_figure: skipped {len(skipped)} point(s): " + "; ".join(skipped), stacklevel=2)
    if len({_num(r[x]) for r in good}) == 1 and not ring_zero:
        return _ranking_figure(good, rows, path, x=x, xlabel=xlabel, title=title, return_figure=return_figure)
    fig = _figure(figsize=(4.6, 3.6))
    ax = fig.subplots()
    ringed = False
    for name in _ordered(r["filter"] for r in good):
        mine = sorted((r for r in good if r["filter"] == name), key=lambda r: _num(r[x]))
        xs = np.array([_num(r[x]) for r in mine])
        ys = np.array([_num(r["error"]) for r in mine])
        sem = np.array([_num(r.get("error_sem")) for r in mine])
        sem = np.where(np.isfinite(sem), sem, 0.0)
        lower = np.minimum(sem, 0.9 * ys) if logy else sem   # keep the lower bar on a log axis
        color = filter_color(name)
        cont = ax.errorbar(xs, ys, yerr=[lower, sem], color=color, marker="o", ms=4, lw=1.3, capsize=2,
                           label=name)
        cont.lines[0].set_gid(f"filter:{name}")
        if ring_zero:
            zero = [r.get("level") == 0 if by_level else _num(r[x]) == 0 for r in mine]
            for xv, yv, z in zip(xs, ys, zero):
                if z:
                    ax.plot([xv], [yv], "o", ms=11, mfc="none", mec=color, mew=1.3, gid="ring",
                            label="_nolegend_")
                    ringed = True
    floors: dict[float, list[float]] = {}
    for r in filter(x_ok, rows):   # a failed filter's row still carries its x's floor
        f = _num(r.get("floor"))
        if np.isfinite(f):
            floors.setdefault(_num(r[x]), []).append(f)
    if floors and floor_flat:
        ax.axhline(float(np.mean([f for v in floors.values() for f in v])), color="k", ls="--", lw=1.0,
                   label="sampling floor", gid="floor")
    elif floors:
        fx = sorted(floors)
        ax.plot(fx, [float(np.mean(floors[v])) for v in fx], "k--", lw=1.0, label="sampling floor", gid="floor")
    if ringed:
        ax.plot([], [], "o", ms=9, mfc="none", mec="k", mew=1.1, label="no online refinement")
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("aa-SW2 (time average)")
    seeds = sorted({int(r["seeds"]) for r in good if np.isfinite(_num(r.get("seeds")))})
    if title or seeds:
        # a long title (a sweep's, with its profile) on two lines, not clipped at the figure's edge
        ax.set_title(textwrap.fill(title, 60) if title else f"mean ± s.e. over {'/'.join(map(str, seeds))} seed(s)",
                     fontsize=9)
    handles, labels = ax.get_legend_handles_labels()
    last = ("sampling floor", "no online refinement")   # filters first, in palette order
    pairs = sorted(zip(handles, labels), key=lambda hl: hl[1] in last)
    ax.legend([h for h, _ in pairs], [lab for _, lab in pairs], fontsize=7, ncol=2)
    return _save(fig, path, return_figure)


def _ranking_figure(good: Sequence[Mapping[str, Any]], rows: Sequence[Mapping[str, Any]], path: str | Path, *,
                    x: str, xlabel: str, title: str | None, return_figure: bool):
    """A sweep with one x value (a study at a single size): the filters ranked by their error, best on top,
    with horizontal error bars (standard error over seeds) and the mean floor as a dashed vertical line.
    Lines through one point would only stack markers under the legend."""
    value = _num(good[0][x])   # the caller's one x value
    by_filter: dict[str, list[Mapping[str, Any]]] = {}
    for r in good:
        by_filter.setdefault(r["filter"], []).append(r)
    errors = {name: [_num(r["error"]) for r in mine] for name, mine in by_filter.items()}
    order = sorted(by_filter, key=lambda name: float(np.mean(errors[name])))
    fig = _figure(figsize=(4.6, 0.9 + 0.32 * max(1, len(order))))
    ax = fig.subplots()
    for i, name in enumerate(order):
        mine = by_filter[name]
        # one aggregated row carries its s.e.; several rows of one filter are its seeds' errors
        sem = (_num(mine[0].get("error_sem")) if len(mine) == 1
               else float(np.std(errors[name], ddof=1) / np.sqrt(len(mine))))
        cont = ax.errorbar([float(np.mean(errors[name]))], [i], xerr=[[sem if np.isfinite(sem) else 0.0]] * 2,
                           color=filter_color(name), marker="o", ms=5, lw=1.3, capsize=2, ls="none", label=name)
        cont.lines[0].set_gid(f"filter:{name}")
    floors = [_num(r.get("floor")) for r in rows if np.isfinite(_num(r.get("floor")))]
    if floors:
        floor = ax.axvline(float(np.mean(floors)), color="k", ls="--", lw=1.0, label="sampling floor", gid="floor")
        ax.legend(handles=[floor], fontsize=7, loc="upper right")   # the best, on top, lie to the left
    ax.set_yticks(range(len(order)), order)
    ax.invert_yaxis()   # best on top
    ax.set_xlim(left=0.0)
    ax.set_xlabel("aa-SW2 (time average)")
    seeds = sorted({int(r["seeds"]) for r in good if np.isfinite(_num(r.get("seeds")))})
    head = title or (f"mean ± s.e. over {'/'.join(map(str, seeds))} seed(s)" if seeds else "")
    where = f"{xlabel} = {value:g}"
    ax.set_title(f"{head}\n{where}" if head else where, fontsize=9)
    return _save(fig, path, return_figure)


def switching_figure(rows: Sequence[Mapping[str, Any]], path: str | Path, *, title: str | None = None,
                     return_figure: bool = False):
    """Trajectory regularity (paper ``sec:numerics``, Lorenz-63): per filter, the fraction of particles switching
    mode per analysis step and the fraction of neighbouring paths crossing per step, as two bar
    panels (error bars: standard error over seeds); the truth's own switching dashed on the first.

    ``rows``: dicts with "filter", "switching", "switching_sem", "crossings", "crossings_sem",
    "truth_switching" (sems and truth may be None); bars in palette order.
    """
    if not rows:
        raise ValueError("switching_figure needs at least one row")
    order = {name: i for i, name in enumerate(_ordered(r["filter"] for r in rows))}
    rows = sorted(rows, key=lambda r: order[r["filter"]])
    labels = [str(r.get("label", r["filter"])) for r in rows]
    colors = [filter_color(r["filter"]) for r in rows]
    pos = np.arange(len(rows))
    fig = _figure(figsize=(max(5.0, 1.1 * len(rows) + 2.5), 3.4))
    axes = fig.subplots(1, 2)
    panels = (("switching", "mode switches per particle and step"),
              ("crossings", "neighbour pairs the analysis crosses"))
    for ax, (key, ylabel) in zip(axes, panels):
        vals = np.array([_num(r.get(key)) for r in rows])
        sem = np.array([_num(r.get(f"{key}_sem")) for r in rows])
        ax.bar(pos, np.nan_to_num(vals), color=colors, gid=key)
        has = np.isfinite(sem) & np.isfinite(vals)
        if has.any():
            ax.errorbar(pos[has], vals[has], yerr=sem[has], fmt="none", ecolor="k", capsize=3, lw=1.0)
        ax.set_xticks(pos, labels, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.set_ylim(bottom=0)
    truth = [t for t in (_num(r.get("truth_switching")) for r in rows) if np.isfinite(t)]
    if truth:
        axes[0].axhline(float(np.mean(truth)), color="k", ls="--", lw=1.0, label="truth", gid="truth")
        axes[0].legend(fontsize=7)
    fig.suptitle(title or "trajectory regularity between consecutive analyses", fontsize=10)
    return _save(fig, path, return_figure)


# -- error per analysis step --------------------------------------------------------------------------------
def _error_axes(ax, title: str) -> None:
    ax.set_yscale("log")
    ax.set_xlabel("analysis step")
    ax.set_ylabel("aa-SW2")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(title, fontsize=10)


def error_over_time(results: Mapping[str, "RunResult"], path: str | Path, title: str | None = None, *,
                    return_figure: bool = False):
    """aa-SW2 of each filter per analysis step, with the sampling floor dashed (log scale)."""
    fig = _figure(figsize=(6.4, 3.6))
    ax = fig.subplots()
    first = next(iter(results.values()))
    steps = np.arange(1, len(first.error) + 1)
    for name, res in results.items():
        ax.plot(steps, res.error, marker="o", ms=3, lw=1.2, label=name, color=filter_color(name),
                gid=f"filter:{name}")
    ax.plot(steps, first.floor, "k--", lw=1.0, label="sampling floor", gid="floor")
    _error_axes(ax, title or f"{first.model}, N = {first.n_particles}")
    return _save(fig, path, return_figure)


def records_error_over_time(records: Sequence[dict], path: str | Path, title: str | None = None, *,
                            return_figure: bool = False):
    """aa-SW2 per analysis step of stored records (one line per filter), floor dashed (log scale); where
    the records have a mode-weight error (a model with modes), a second panel draws it per step beside
    the sampling noise of N particles' shares, 0.4 / √N (dashed)."""
    modes = [r for r in records if r.get("mode_weight_error") is not None]
    fig = _figure(figsize=(11.0, 3.6) if modes else (6.4, 3.6))
    ax, *rest = np.atleast_1d(fig.subplots(1, 2 if modes else 1))
    if modes:
        _mode_weight_axes(rest[0], modes)
    for r in records:
        err = np.asarray(r["error"], dtype=float)
        ax.plot(np.arange(1, len(err) + 1), err, marker="o", ms=3, lw=1.2, label=r["filter"],
                color=filter_color(r["filter"]), gid=f"filter:{r['filter']}")
    floor = np.asarray(records[0]["floor"], dtype=float)
    ax.plot(np.arange(1, len(floor) + 1), floor, "k--", lw=1.0, label="sampling floor", gid="floor")
    _error_axes(ax, title or f"{records[0].get('model', '')}, N = {records[0]['n_particles']}")
    return _save(fig, path, return_figure)


def _mode_weight_axes(ax, records: Sequence[dict]) -> None:
    for r in records:
        mw = np.asarray(r["mode_weight_error"], dtype=float)
        ax.plot(np.arange(1, len(mw) + 1), mw, marker="o", ms=3, lw=1.2, label=r["filter"],
                color=filter_color(r["filter"]), gid=f"modes:{r['filter']}")
    noise = mode_weight_noise(records[0]["n_particles"])
    ax.axhline(noise, color="k", ls="--", lw=1.0, label="sampling noise, 0.4/√N", gid="noise")
    ax.set_xlabel("analysis step")
    ax.set_ylabel("mode-weight error")
    ax.set_title("share of each mode against the reference's", fontsize=10)
    ax.legend(fontsize=7, ncol=2)


def records_error_plot(records: Sequence[dict], path: str | Path, *, return_figure: bool = False):
    """Mean aa-SW2 per step for each (filter, N) group of stored records, ± standard error over runs,
    in the filter's colour with one marker per N; each ensemble size's sampling floor dashed grey."""
    groups: dict[tuple[str, int], list[dict]] = {}
    for r in records:
        groups.setdefault((r["filter"], int(r["n_particles"])), []).append(r)
    sizes = sorted({n for _, n in groups})
    markers = dict(zip(sizes, "osD^v<>ph*" * (len(sizes) // 10 + 1)))
    order = {name: i for i, name in enumerate(_ordered(name for name, _ in groups))}
    fig = _figure(figsize=(6.8, 3.8))
    ax = fig.subplots()
    floors: dict[int, list[np.ndarray]] = {}
    for (name, n), recs in sorted(groups.items(), key=lambda g: (order[g[0][0]], g[0][1])):
        length = len(recs[0]["error"])
        same = [r for r in recs if len(r["error"]) == length]
        err = np.array([np.asarray(r["error"], dtype=float) for r in same])
        steps = np.arange(1, length + 1)
        mean = err.mean(axis=0)
        sem = err.std(axis=0, ddof=1) / np.sqrt(len(err)) if len(err) > 1 else np.zeros_like(mean)
        ax.errorbar(steps, mean, yerr=sem, marker=markers[n], ms=3, lw=1.2, capsize=2, color=filter_color(name),
                    label=f"{name} (N={n}, {len(err)} runs)")
        floors.setdefault(n, []).extend(np.asarray(r["floor"], dtype=float) for r in same)
    for n, fl in sorted(floors.items()):
        length = min(len(f) for f in fl)
        floor = np.mean([f[:length] for f in fl], axis=0)
        ax.plot(np.arange(1, length + 1), floor, "--", color="0.3", lw=1.0, marker=markers[n], ms=2,
                label=f"sampling floor, N={n}", gid="floor")
    ax.set_yscale("log")
    ax.set_xlabel("analysis step")
    ax.set_ylabel("aa-SW2")
    ax.legend(fontsize=6, ncol=2)
    return _save(fig, path, return_figure)


def density_figure(res, series: "ObservationSeries", path, *, model: "StateSpaceModel | None" = None,
                   names: Sequence[str] | None = None, max_rows: int = 8, max_obs_rows: int = 4, bins: int = 60,
                   title: str | None = None, return_figure: bool = False):
    """Each state coordinate's ensemble density over time (a heat map; mean +/- 1 and 2 sd bands
    where no ensembles were kept), with the observations overlaid: on the state panel of the
    coordinate a component measures directly (:func:`~genfilter.models.loading.observed_coordinates`), else on their own
    panel rows below. Steps without data are marked grey (a strip at the foot of a density
    panel, a band elsewhere). Writes a PNG; returns its path (and the figure with
    ``return_figure=True``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = res.mean.shape[1]
    names = list(names) if names is not None else [f"x{k + 1}" for k in range(n)]
    oc = observed_coordinates(model) if model is not None else None
    oc = oc or [None] * len(series.names)
    coords = list(range(min(n, max_rows)))
    own = [j for j, c in enumerate(oc) if c is None or c not in coords][:max_obs_rows]
    T = series.n_steps
    t_all = ensemble_times(series)
    numeric = t_all.dtype.kind in "iuf"
    x = t_all.astype(np.float64) if numeric else np.arange(T + 1, dtype=np.float64)
    xlabel = (series.time_name or "step") if numeric else "step (0: initial; times in the ensemble file)"
    mid = 0.5 * (x[1:] + x[:-1])
    x_edges = np.concatenate([[x[0] - (mid[0] - x[0]) if T else x[0] - 0.5], mid,
                              [x[-1] + (x[-1] - mid[-1]) if T else x[-1] + 0.5]])
    missing = np.flatnonzero(~res.assimilated) + 1
    rows = len(coords) + len(own)
    fig = Figure(figsize=(8, 1.9 * rows + 0.8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, squeeze=False, sharex=True)[:, 0]
    parts = res.particles
    for r, ax in enumerate(axes):   # steps without data: a strip at the foot of a density, else a band
        on_density = parts is not None and r < len(coords)
        for i in missing:
            ax.axvspan(x_edges[i], x_edges[i + 1], ymax=0.06 if on_density else 1, color="0.8",
                       alpha=0.9 if on_density else 0.5, lw=0, zorder=3 if on_density else 0, gid="missing")
    for r, k in enumerate(coords):
        ax = axes[r]
        if parts is not None:
            vals = parts[:, :, k]
            lo, hi = np.quantile(vals, [0.002, 0.998])
            pad = 0.05 * (hi - lo) or 0.5
            edges = np.linspace(lo - pad, hi + pad, bins + 1)
            dens = np.stack([np.histogram(v, bins=edges, density=True)[0] for v in vals], axis=1)
            vmax = float(np.quantile(dens[dens > 0], 0.99)) if (dens > 0).any() else 1.0
            ax.pcolormesh(x_edges, edges, dens, cmap="magma", vmin=0, vmax=vmax, shading="flat", gid="density")
            ax.plot(x, res.mean[:, k], color="w", lw=0.8, alpha=0.8, gid="mean")
        else:
            m, s = res.mean[:, k], res.std[:, k]
            ax.fill_between(x, m - 2 * s, m + 2 * s, color="#1f77b4", alpha=0.2, lw=0, gid="band2")
            ax.fill_between(x, m - s, m + s, color="#1f77b4", alpha=0.35, lw=0, gid="band1")
            ax.plot(x, m, color="#1f77b4", lw=1.0, gid="mean")
        for j, c in enumerate(oc):
            if c == k:
                ax.plot(x[1:], series.values[:, j], "o", ms=3.5, mfc="#39ff14", mec="k", mew=0.5,
                        label=f"observed {series.names[j]}", gid="observations")
        if r == 0 and len(missing):
            from matplotlib.patches import Patch

            ax.add_artist(ax.legend(handles=[Patch(color="0.75", alpha=0.6, label="no observation")],
                                    loc="upper left", fontsize=7, framealpha=0.7))
        if any(c == k for c in oc):
            ax.legend(loc="upper right", fontsize=7, framealpha=0.7)
        ax.set_ylabel(names[k])
    for r, j in enumerate(own, start=len(coords)):
        ax = axes[r]
        ax.plot(x[1:], series.values[:, j], "o-", ms=3, lw=0.6, color="#d62728", gid="observations")
        ax.set_ylabel(f"{series.names[j]}\n(observed)")
    axes[-1].set_xlabel(xlabel)
    axes[-1].set_xlim(x_edges[0], x_edges[-1])
    shown = "" if n <= max_rows else f", first {max_rows} of {n} coordinates"
    kind = "ensemble density" if parts is not None else "ensemble mean \u00b1 1, 2 sd (no ensembles kept)"
    fig.suptitle(title or f"{res.model}: {res.filter} {kind} over time (N = {res.last.shape[0]}, {T} steps, "
                          f"{len(missing)} without data{shown})", fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return (path, fig) if return_figure else path


def benchmark_figure(records: Sequence[dict], path: str | Path, *, title: str, burn_in: int,
                     climatology: float | None = None, published: Mapping[tuple[str, int], float] | None = None,
                     window: int = 20, return_figure: bool = False):
    """Analysis RMSE per cycle of long runs (one line per filter and N: the mean over seeds, smoothed
    over ``window`` cycles), the burn-in shaded, the climatological RMSE dotted and each published
    time average as a short dashed mark at the right edge (log scale)."""
    groups: dict[tuple[str, int], list[np.ndarray]] = {}
    for r in records:
        if r.get("status") == "ok" and r.get("rmse"):
            groups.setdefault((r["filter"], int(r["n_particles"])), []).append(np.asarray(r["rmse"], dtype=float))
    fig = _figure(figsize=(7.2, 3.8))
    ax = fig.subplots()
    end = 0
    for (name, n), series in sorted(groups.items(), key=lambda kv: (_ordered([k[0] for k in groups]).index(kv[0][0]),
                                                                     kv[0][1])):
        length = min(len(s) for s in series)
        mean = np.mean([s[:length] for s in series], axis=0)
        k = max(1, min(window, length // 5))
        smooth = np.convolve(mean, np.ones(k) / k, mode="valid")
        cycles = np.arange(1, length + 1)[k - 1:]
        color = filter_color(name)
        ax.plot(cycles, smooth, lw=1.2, color=color, label=f"{name}, N = {n}", gid=f"filter:{name}:{n}")
        end = max(end, length)
        if published and (name, n) in published:
            ax.plot([0.93 * length, length], [published[(name, n)]] * 2, ls="--", lw=2.0, color=color,
                    gid=f"published:{name}:{n}")
    if climatology:
        ax.axhline(climatology, color="k", ls=":", lw=1.0, label="climatology", gid="climatology")
    if burn_in > 0:
        ax.axvspan(0, burn_in, color="0.9", zorder=0, label="burn-in")
    ax.set_yscale("log")
    ax.set_xlim(0, max(end, 1))
    ax.set_xlabel("observation cycle")
    ax.set_ylabel(f"analysis RMSE ({window}-cycle mean)")
    ax.set_title(textwrap.shorten(title, 90) + "\n(dashes at the right: published time averages)", fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    return _save(fig, path, return_figure)
