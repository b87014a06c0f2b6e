"""The field's standard benchmark configurations as data: one TOML file each under ``benchmarks/``.

A configuration names its source, the model and its parameters, the number of observation
cycles, the burn-in (in model time units, converted to cycles by ``interval``), the
climatological RMSE, default settings per filter and the published scores with the settings
that reached them. :func:`benchmark_specs` turns it into long-run :class:`RunSpec` objects for
the one driver; :func:`benchmark_table` puts our time averages beside the published values.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from .spec import RunSpec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["BenchmarkConfig", "Published", "load_config", "available_configs", "benchmark_specs", "benchmark_table",
           "markdown_benchmark", "CONFIG_DIR"]

CONFIG_DIR = Path(__file__).resolve().parent / "benchmarks"
_TOP_KEYS = {"name", "title", "source", "cycles", "interval", "burn_in", "climatology", "model", "filters",
             "published", "baselines"}
_PUBLISHED_KEYS = {"filter", "N", "settings", "rmse_a", "method"}


@dataclass(frozen=True)
class Published:
    """A published score: ``filter`` at ``N`` with ``settings`` reached time-averaged ``rmse_a``."""

    filter: str
    N: int
    settings: dict
    rmse_a: float
    method: str = ""


@dataclass
class BenchmarkConfig:
    """One standard configuration (see the module docstring)."""

    name: str
    title: str
    source: str
    model: str
    model_params: dict
    cycles: int
    interval: float
    burn_in: float
    climatology: float | None
    filter_settings: dict[str, dict] = field(default_factory=dict)
    published: list[Published] = field(default_factory=list)
    baselines: tuple[str, ...] = ()     # run where no filter is named and no score is published

    @property
    def burn_in_cycles(self) -> int:
        """The burn-in in observation cycles."""
        return int(round(self.burn_in / self.interval))

    def settings_for(self, name: str, n_particles: int) -> dict:
        """The published settings of ``name`` at ``n_particles`` where a score names them, else the
        configuration's defaults for ``name`` (possibly none)."""
        for p in self.published:
            if p.filter == name and p.N == n_particles:
                return dict(p.settings)
        return dict(self.filter_settings.get(name, {}))

    def published_score(self, name: str, n_particles: int, settings: dict) -> Published | None:
        """The published score of exactly this filter, N and settings, or None."""
        for p in self.published:
            if p.filter == name and p.N == n_particles and _same(p.settings, settings):
                return p
        return None


def _same(a: dict, b: dict) -> bool:
    return set(a) == set(b) and all(a[k] == b[k] for k in a)


def available_configs() -> list[str]:
    """Names of the shipped configurations."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))


def _fail(path, why: str):
    raise ValueError(f"benchmark configuration {path}: {why}")


def _unknown(path, where: str, keys, known) -> None:
    bad = sorted(set(keys) - set(known))
    if bad:
        _fail(path, f"unknown key(s) {', '.join(map(repr, bad))} in {where}; valid: {', '.join(sorted(known))}")


def load_config(name_or_path: str) -> BenchmarkConfig:
    """A shipped configuration by name (:func:`available_configs`) or a TOML file of the same form.

    Raises
    ------
    ValueError
        An unknown name, a missing or unknown key, or a value of the wrong kind, naming the file.
    """
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = CONFIG_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise ValueError(f"unknown benchmark configuration {name_or_path!r}; shipped: "
                             f"{', '.join(available_configs())}, or give a .toml file")
    elif not path.exists():
        raise ValueError(f"benchmark configuration file {str(path)!r} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"benchmark configuration {path}: {exc}") from None
    _unknown(path, "the file", data, _TOP_KEYS)
    for key in ("name", "model", "cycles", "interval", "burn_in"):
        if key not in data:
            _fail(path, f"missing key {key!r}")
    model = data["model"]
    if not isinstance(model, dict) or "name" not in model:
        _fail(path, "[model] needs a name")
    _unknown(path, "[model]", model, {"name", "params"})
    cycles = data["cycles"]
    if isinstance(cycles, bool) or not isinstance(cycles, int) or cycles < 2:
        _fail(path, f"cycles must be an integer >= 2, got {cycles!r}")
    for key in ("interval", "burn_in"):
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 \
                or (key == "interval" and v == 0):
            _fail(path, f"{key} must be a finite number {'> 0' if key == 'interval' else '>= 0'}, got {v!r}")
    published = []
    for i, entry in enumerate(data.get("published", [])):
        _unknown(path, f"published entry {i + 1}", entry, _PUBLISHED_KEYS)
        for key in ("filter", "N", "rmse_a"):
            if key not in entry:
                _fail(path, f"published entry {i + 1} misses {key!r}")
        published.append(Published(filter=entry["filter"], N=int(entry["N"]), settings=dict(entry.get("settings", {})),
                                   rmse_a=float(entry["rmse_a"]), method=entry.get("method", "")))
    cfg = BenchmarkConfig(name=data["name"], title=data.get("title", data["name"]), source=data.get("source", ""),
                          model=model["name"], model_params=dict(model.get("params", {})), cycles=cycles,
                          interval=float(data["interval"]), burn_in=float(data["burn_in"]),
                          climatology=data.get("climatology"),
                          filter_settings={k: dict(v) for k, v in data.get("filters", {}).items()},
                          published=published, baselines=_names(path, data.get("baselines", [])))
    if cfg.burn_in_cycles >= cycles - 1:
        _fail(path, f"the burn-in of {cfg.burn_in} time units ({cfg.burn_in_cycles} cycles) leaves fewer than "
                    f"two of the {cycles} cycles to average")
    return cfg


def _names(path, value) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        _fail(path, f"baselines must be a list of filter names, got {value!r}")
    return tuple(value)


def benchmark_specs(cfg: BenchmarkConfig, filters: Sequence[str] | None = None,
                    n_particles: Sequence[int] | None = None, seeds: Sequence[int] = (0,), *,
                    cycles: int | None = None, overrides: dict[str, dict] | None = None,
                    device: str = "cpu") -> list[RunSpec]:
    """Long-run specs of ``cfg``: every (filter, N, seed). With neither ``filters`` nor
    ``n_particles``: every published entry at its own N (where none is published, the configuration's
    ``baselines``, else every filter it sets, at N = 100). With ``filters`` alone: each at the sizes
    its published entries name (N = 100 where none does). With ``n_particles`` alone: the published
    filters at those sizes.

    Settings: the published ones at that N where a score names them, else the configuration's
    defaults for the filter, then ``overrides[filter]``. ``cycles`` shortens the run (the burn-in
    shrinks in proportion, so a short check still averages something).
    """
    from .. import filters as gff

    overrides = overrides or {}
    if filters is not None and not filters:
        raise ValueError("filters: name at least one filter")
    if n_particles is not None and not n_particles:
        raise ValueError("n_particles: give at least one ensemble size")
    if filters is None and n_particles is None and not cfg.published:
        pairs = [(f, 100) for f in (cfg.baselines or cfg.filter_settings)]   # nothing published
    elif filters is None and n_particles is None:
        pairs = [(p.filter, p.N) for p in cfg.published]
    elif n_particles is None:
        pairs = [(f, n) for f in filters for n in (sorted({p.N for p in cfg.published if p.filter == f}) or [100])]
    else:
        names = filters if filters is not None else list(dict.fromkeys(p.filter for p in cfg.published))
        pairs = [(f, int(n)) for f in names for n in n_particles]
    total = cfg.cycles if cycles is None else int(cycles)
    burn = cfg.burn_in_cycles if cycles is None else int(cfg.burn_in_cycles * total / cfg.cycles)
    if total < 2 or burn >= total - 1:
        raise ValueError(f"cycles = {total} leaves nothing to average after a burn-in of {burn} cycles")
    seen, out = set(), []
    for name, n in pairs:
        gff.get_class(name)
        for s in seeds:
            if (name, n, s) in seen:
                continue
            seen.add((name, n, s))
            fp = {**cfg.settings_for(name, n), **overrides.get(name, {})}
            out.append(RunSpec(model=cfg.model, filter=name, n_particles=n, n_steps=total, seed=int(s),
                               model_params=dict(cfg.model_params), filter_params=fp, device=device,
                               burn_in=burn, tag=f"{cfg.name}:{name}:N={n}"))
    return out


def benchmark_table(cfg: BenchmarkConfig, records: Sequence[dict]) -> list[dict[str, Any]]:
    """One row per (filter, N, settings): rmse.a over seeds with a 95 % interval, spread.a, rmse.f,
    online seconds per cycle, the published score where one names these settings (and the runs have
    the configuration's length), failures and divergences (a time average above the climatological RMSE)."""
    import numpy as np

    groups: dict[tuple, list[dict]] = {}
    for rec in records:
        spec = rec.get("spec", {})
        settings = dict(spec.get("filter_params", {}))
        key = (rec.get("filter", spec.get("filter")), int(rec.get("n_particles", spec.get("n_particles", 0))),
               tuple(sorted(settings.items())))
        groups.setdefault(key, []).append(rec)
    rows = []
    for (name, n, settings), recs in groups.items():
        ok = [r for r in recs if r.get("status") == "ok"]
        row: dict[str, Any] = {"filter": name, "N": n, "settings": dict(settings), "seeds": len(ok),
                               "failed": len(recs) - len(ok),
                               "reasons": sorted({r.get("reason", "") for r in recs if r.get("status") != "ok"})}
        if ok:
            s = [r["summary"] for r in ok]
            a = np.array([x["rmse_a"] for x in s])
            row.update(rmse_a=float(a.mean()),
                       rmse_a_ci=float(np.sqrt(np.sum(np.square([x["rmse_a_ci"] for x in s]))) / len(s)),
                       spread_a=float(np.mean([x["spread_a"] for x in s])),
                       rmse_f=float(np.mean([x["rmse_f"] for x in s])),
                       online_seconds=float(np.mean([x["online_seconds"] for x in s])),
                       diverged=int(np.sum(a > cfg.climatology)) if cfg.climatology else 0)
        # a published score is for the configuration's own length: a shorter run is not beside it
        full = all(int(r.get("spec", {}).get("n_steps") or cfg.cycles) == cfg.cycles for r in recs)
        pub = cfg.published_score(name, n, dict(settings)) if full else None
        row["published"] = pub.rmse_a if pub else None
        if pub and ok:
            row["vs_published"] = row["rmse_a"] / pub.rmse_a
        rows.append(row)
    return rows


def _settings_text(settings: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in sorted(settings.items())) or "defaults"


def markdown_benchmark(cfg: BenchmarkConfig, rows: Sequence[dict], *, cycles: int | None = None,
                       burn_in: int | None = None) -> str:
    """The rows of :func:`benchmark_table` as a Markdown table under the configuration's title, with
    the averaging window (``cycles`` after ``burn_in``, default the configuration's) and the
    climatological RMSE."""
    def num(v, fmt=".3f"):
        return "–" if v is None else format(v, fmt)

    cycles = cfg.cycles if cycles is None else cycles
    burn_in = cfg.burn_in_cycles if burn_in is None else burn_in
    lines = [f"### {cfg.name}: {cfg.title}", "",
             f"Time-averaged analysis RMSE of cycles {burn_in + 1}–{cycles} (a burn-in of {burn_in} cycles, "
             f"{burn_in * cfg.interval:g} time units, left out); "
             f"± the 95 % interval (autocorrelation-corrected, pooled over seeds). "
             f"Climatology: {num(cfg.climatology, '.2f')}.", "",
             "| filter | N | settings | seeds | rmse.a | spread.a | rmse.f | s/cycle | published | ours / published |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["filter"], r["N"])):
        if "rmse_a" in r:
            a = f"{r['rmse_a']:.3f} ± {r['rmse_a_ci']:.3f}"
            if r.get("diverged"):
                a += f" ({r['diverged']} diverged)"
        else:
            a = "failed: " + "; ".join(x for x in r["reasons"] if x)[:80]
        seeds = f"{r['seeds']}" + (f" (+{r['failed']} failed)" if r["failed"] else "")
        ratio = num(r.get("vs_published"), ".2f")
        lines.append(f"| {r['filter']} | {r['N']} | {_settings_text(r['settings'])} | {seeds} | {a} | "
                     f"{num(r.get('spread_a'))} | {num(r.get('rmse_f'))} | {num(r.get('online_seconds'), '.4f')} | "
                     f"{num(r.get('published'), '.2f')} | {ratio} |")
    return "\n".join(lines) + "\n"
