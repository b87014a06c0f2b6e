"""The paper's figures, drawn from run results or stored records (matplotlib, Agg backend).

Kept apart from the library core: ``import genfilter`` never imports matplotlib.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

if TYPE_CHECKING:
    from .experiment.run import RunResult

__all__ = ["density_over_time", "error_over_time"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _density(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Histogram density of each row of ``values`` (T, M) on ``edges``: (bins, T)."""
    return np.stack([np.histogram(v, bins=edges, density=True)[0] for v in values], axis=1)


def density_over_time(results: Mapping[str, "RunResult"], path: str | Path, *,
                      coords: Sequence[int] | None = None, reference=None, bins: int = 80,
                      title: str | None = None) -> Path:
    """Paper Fig. 1a: the marginal density of unobserved coordinates over time, one column per
    filter and the reference first; shared colour scale and vertical range; truth dashed;
    the reference density drawn in outline on every panel."""
    plt = _plt()
    first = next(iter(results.values()))
    reference = reference if reference is not None else first.reference
    n = first.truth.shape[1]
    coords = list(coords) if coords is not None else [k for k in (1, 3) if k < n][:2] or [0]
    T = len(first.error)
    times = np.arange(1, T + 1)
    names = (["reference"] if reference is not None else []) + list(results)
    fig, axes = plt.subplots(len(coords), len(names), figsize=(2.1 * len(names) + 1, 2.4 * len(coords)),
                             sharex=True, squeeze=False, constrained_layout=True)
    for r, k in enumerate(coords):
        clouds = {name: res.particles[1:, :, k] for name, res in results.items()}
        ref_vals = reference.quantiles[:T, :, k] if reference is not None else None
        pool = np.concatenate([c.ravel() for c in clouds.values()] +
                              ([ref_vals.ravel()] if ref_vals is not None else []))
        lo, hi = np.quantile(pool, [0.002, 0.998])
        pad = 0.05 * (hi - lo)
        edges = np.linspace(lo - pad, hi + pad, bins + 1)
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
            if ref_vals is not None and name != "reference":
                ax.contour(times, 0.5 * (edges[1:] + edges[:-1]), dens["reference"], levels=[0.25 * vmax],
                           colors="cyan", linewidths=0.6)
            ax.plot(times, first.truth[1:, k], "w--", lw=1.0)
            if r == 0:
                ax.set_title(name, fontsize=9)
            if c == 0:
                ax.set_ylabel(f"$x_{{{k + 1}}}$")
            if r == len(coords) - 1:
                ax.set_xlabel("analysis step")
    fig.suptitle(title or f"{first.model}: marginal posterior density over time (N = {first.n_particles})",
                 fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def error_over_time(results: Mapping[str, "RunResult"], path: str | Path, title: str | None = None) -> Path:
    """aa-SW2 of each filter per analysis step, with the sampling floor dashed (log scale)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.6), constrained_layout=True)
    first = next(iter(results.values()))
    steps = np.arange(1, len(first.error) + 1)
    for name, res in results.items():
        ax.plot(steps, res.error, marker="o", ms=3, lw=1.2, label=name)
    ax.plot(steps, first.floor, "k--", lw=1.0, label="sampling floor")
    ax.set_yscale("log")
    ax.set_xlabel("analysis step")
    ax.set_ylabel("aa-SW2")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(title or f"{first.model}, N = {first.n_particles}", fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def records_error_plot(records: Sequence[dict], path: str | Path) -> Path:
    """Mean aa-SW2 per filter and ensemble size from stored records, with the floor dashed."""
    plt = _plt()
    groups: dict[tuple[str, int], list[dict]] = {}
    for r in records:
        groups.setdefault((r["filter"], int(r["n_particles"])), []).append(r)
    fig, ax = plt.subplots(figsize=(6.4, 3.6), constrained_layout=True)
    for (name, n), recs in sorted(groups.items()):
        err = np.array([np.asarray(r["error"]) for r in recs if len(r["error"]) == len(recs[0]["error"])])
        steps = np.arange(1, err.shape[1] + 1)
        mean = err.mean(axis=0)
        sem = err.std(axis=0, ddof=1) / np.sqrt(len(err)) if len(err) > 1 else np.zeros_like(mean)
        ax.errorbar(steps, mean, yerr=sem, marker="o", ms=3, lw=1.2, capsize=2, label=f"{name} (N={n}, {len(err)} runs)")
    floor = np.mean([np.asarray(r["floor"]) for r in records if len(r["floor"]) == len(records[0]["floor"])], axis=0)
    ax.plot(np.arange(1, len(floor) + 1), floor, "k--", lw=1.0, label="sampling floor")
    ax.set_yscale("log")
    ax.set_xlabel("analysis step")
    ax.set_ylabel("aa-SW2")
    ax.legend(fontsize=6, ncol=2)
    path = Path(path)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
