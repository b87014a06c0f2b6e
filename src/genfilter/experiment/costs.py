"""A run's cost, fitted from stored run records: what ``reproduce --dry-run`` estimates with.

A record times its analysis steps (``seconds``: the first is the spin-up, the rest online) and the
whole run (``wall_seconds``, without the shared reference). Per filter, the spin-up seconds and the
online seconds per step are each fitted as a power law, ``log s = a + b log N + c log(n + m)``
(n the state, m the observation dimension), by least squares over the records' distinct
configurations; a term is dropped where the records cannot identify it (too little spread, too few
configurations). The rest of a run (building, forecasts, metrics) is fitted per step, pooled over
filters, per reference method. The reference's cost is not in the records and stays a written
constant (:data:`REFERENCE_SECONDS`).

Where the records' steps time their training apart from the rest of the analysis (the sweeps'
records do; the long benchmark runs keep no step info), each analysis is split: its iterations
times the seconds of one gradient step, plus the rest (the transport), which a run at budget level
0 still pays. A gradient step is fitted per unit of network work (width² x depth x the rows of a
batch), the rest per unit of network size, so that a preset's smaller network or a budget level's
iterations change the estimate as they change the run. Without that split (older records), the
laws describe whole analyses at today's defaults, scaled by a run's iterations over the defaults'.

The shipped calibration (``costs.json``) is remade from the committed stores by
``python -m genfilter.experiment.costs --out src/genfilter/experiment/costs.json
benchmarks/stores benchmarks/standard benchmarks/paper`` (any store folders will do).
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

__all__ = ["CostModel", "Point", "find_stores", "points", "fit", "fit_law", "default_model", "estimate",
           "check", "DEFAULT_PATH", "REFERENCE_SECONDS"]

DEFAULT_PATH = Path(__file__).with_name("costs.json")
TERMS = ("N", "n+m")
# The split laws (for records whose steps time their training apart): a gradient step's seconds per
# unit of network work (``spin_iter``, ``iter``: width² x depth x the rows of a batch) and the rest of an
# analysis (the transport: ``spin_rest``, ``step_rest``) per unit of network size (width² x depth), each
# a power law in N and n + m. The work is a fixed normalisation, not a fitted term: the stores mostly
# hold one network per filter, and an exponent fitted on them extrapolates wildly to a preset's.
MIN_SPREAD = math.log(1.5)        # a term needs its values to span at least 1.5x to be fitted
# the reference posterior's seconds on this project's 2-core CPU: per block-step of 10^5 particles
# (block-wise SIR, quadratic model) and per step of 10^6 particles (SIR, Lorenz-63)
REFERENCE_SECONDS = {"block-sir": 0.17, "sir": 0.8}


@dataclasses.dataclass
class Point:
    """One stored run, reduced to what the cost model reads (seconds; iterations from its configuration)."""

    store: str
    filter: str
    n: int
    m: int
    N: int
    steps: int
    spin_scale: float = 1.0
    online_scale: float = 1.0
    field: str = ""
    reference: str = "none"
    spinup: float = math.nan
    online: float = math.nan
    rest: float = math.nan
    wall: float = math.nan
    # the configuration's iterations and sizes (None where the filter has none) and, where the record's
    # steps time their training, the seconds split into training and the rest of each analysis
    spin_iters: float | None = None
    online_iters: float | None = None
    width: float | None = None
    depth: float | None = None
    spin_batch: float | None = None
    batch: float | None = None
    ode_steps: float | None = None
    spin_train: float = math.nan
    online_train: float = math.nan

    @property
    def kind(self) -> str:
        """The filter, with its learned field where not the shared one (``fmf[per-coordinate]``)."""
        return f"{self.filter}[{self.field}]" if self.field and self.field != "shared" else self.filter

    def x(self) -> dict[str, float]:
        return {"N": math.log(self.N), "n+m": math.log(self.n + self.m)}

    @property
    def net(self) -> float:
        """Network size: width² x depth (1 where the filter has no network)."""
        return (self.width or 1.0) ** 2 * (self.depth or 1.0)

    def work(self, online: bool) -> float:
        """Network work of one gradient step: size x the rows of a batch (an SBF trajectory is one
        row per time step)."""
        rows = (self.batch if online else self.spin_batch) or 1.0
        if self.filter == "sbf":
            rows *= self.ode_steps or 1.0
        return self.net * rows

    @property
    def split(self) -> bool:
        """Whether the record timed its training apart from the rest of each analysis."""
        return math.isfinite(self.spin_train) and math.isfinite(self.online_train)


_DIMS: dict[str, tuple[int, int]] = {}


def _dims(model: str, params: dict) -> tuple[int, int]:
    key = json.dumps([model, params], sort_keys=True, default=str)
    if key not in _DIMS:
        from .. import models

        mod = models.make(model, **params)
        _DIMS[key] = (int(mod.dim_x), int(mod.dim_y))
    return _DIMS[key]


_DEFAULT_ITERS: dict[str, tuple] = {}


def _iters(params: dict, name: str) -> float | None:
    v = params.get(name)
    return float(max(v, 1)) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def _scales(params: dict, model: str, model_params: dict, flt: str, N: int, steps: int) -> tuple[float, float]:
    """Spin-up and online iterations of a run over those of the same run at today's defaults (1 where
    the filter has none): the laws describe default runs, and iterations scale them linearly."""
    from .spec import RunSpec

    key = json.dumps([model, model_params, flt, N, steps], sort_keys=True, default=str)
    if key not in _DEFAULT_ITERS:
        try:
            dp = RunSpec(model=model, filter=flt, n_particles=N, n_steps=steps, model_params=model_params).config()
            _DEFAULT_ITERS[key] = (_iters(dp["params"], "spinup_iters"), _iters(dp["params"], "online_iters"))
        except Exception:  # noqa: BLE001 - a filter or model this version cannot make: unscaled
            _DEFAULT_ITERS[key] = (None, None)
    out = []
    for name, default in zip(("spinup_iters", "online_iters"), _DEFAULT_ITERS[key]):
        mine = _iters(params, name)
        out.append(mine / default if mine is not None and default else 1.0)
    return out[0], out[1]


def _sizes(params: dict) -> dict[str, float | None]:
    """Iterations and sizes a run's configuration gives (the online batch falls back to the spin-up's)."""
    def num(name):
        v = params.get(name)
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None
    return {"spin_iters": num("spinup_iters"), "online_iters": num("online_iters"), "width": num("width"),
            "depth": num("depth"), "spin_batch": num("batch_size"),
            "batch": num("online_batch_size") or num("batch_size"), "ode_steps": num("steps")}


def spec_point(spec, store: str = "") -> Point:
    """The cost model's view of a run not yet made (its iterations from ``spec.config()``)."""
    config = spec.config()
    params = config.get("params", {})
    n, m = _dims(spec.model, spec.model_params)
    steps = int(spec.n_steps or config.get("n_steps") or 0)
    return Point(store, spec.filter, n, m, spec.n_particles, steps,
                 *_scales(params, spec.model, spec.model_params, spec.filter, spec.n_particles, spec.n_steps),
                 str(params.get("field") or ""), _reference(config), **_sizes(params))


def _train_seconds(rec: dict, n_sec: int) -> tuple[float, float]:
    """Spin-up training seconds and mean online training seconds per step from the record's step
    info (nan where the steps do not time their training; 0 for a filter that trains nothing)."""
    steps = (rec.get("info") or {}).get("steps") or []
    if len(steps) != n_sec or not steps:
        return math.nan, math.nan
    train = [s.get("train_seconds") if isinstance(s, dict) else None for s in steps]
    if any(t is None for t in train):
        return (0.0, 0.0) if rec.get("filter") in BASELINES else (math.nan, math.nan)
    return float(train[0]), (float(np.mean(train[1:])) if len(train) > 1 else math.nan)


def _reference(config: dict) -> str:
    return str((config.get("reference") or {}).get("method") or "none")


def record_point(rec: dict, store: str = "") -> Point | None:
    """A finished record as a :class:`Point` (None where it has no step timings)."""
    spec, sec = rec.get("spec") or {}, rec.get("seconds")
    if rec.get("status") != "ok" or not sec or not rec.get("wall_seconds") or not spec.get("n_particles"):
        return None
    sec = np.asarray(sec, dtype=float)
    try:
        n, m = _dims(spec["model"], spec.get("model_params") or {})
    except Exception:  # noqa: BLE001 - a model this version cannot build: not a cost point
        return None
    config = rec.get("config") or {}
    params = config.get("params") or {}
    online = float(np.nanmean(sec[1:])) if len(sec) > 1 and np.isfinite(sec[1:]).any() else math.nan
    N, model_params = int(spec["n_particles"]), spec.get("model_params") or {}
    spin_train, online_train = _train_seconds(rec, len(sec))
    return Point(store, spec["filter"], n, m, N, len(sec),
                 *_scales(params, spec["model"], model_params, spec["filter"], N, spec.get("n_steps")),
                 str(params.get("field") or ""), _reference(config), spinup=float(sec[0]), online=online,
                 rest=max(float(rec["wall_seconds"]) - float(np.nansum(sec)), 1e-4), wall=float(rec["wall_seconds"]),
                 **_sizes(params), spin_train=spin_train, online_train=online_train)


def find_stores(folder: str | os.PathLike) -> list[Path]:
    """Every store (a folder with ``runs/*.json``) at or under ``folder``."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{str(folder)!r} is not a folder")
    found = {p.parent.parent for p in folder.rglob("runs/*.json")}
    return sorted(found)


def points(folders: Iterable[str | os.PathLike]) -> list[Point]:
    """The cost points of every finished record in the stores at or under ``folders``."""
    from .store import ResultStore

    out = []
    for folder in folders:
        for store in find_stores(folder):
            out += [p for rec in ResultStore(store).records() if (p := record_point(rec, str(store))) is not None]
    return out


def fit_law(xs: Sequence[dict[str, float]], ys: Sequence[float]) -> dict[str, Any]:
    """Least-squares power law ``log y = a + sum_t b_t x_t`` over the given log-features.

    Parameters
    ----------
    xs : sequence of dict
        Per point, the log of each candidate term (keys of :data:`TERMS`).
    ys : sequence of float
        The positive quantity to fit.

    Returns
    -------
    dict
        ``{"a": intercept, <term>: exponent, ..., "points": k, "sigma": residual sd in logs}``; a
        term is left out when its values span less than 1.5x or too few points remain to fit it.
    """
    ly = np.log(np.asarray(ys, dtype=float))
    terms = []
    for t in TERMS:
        col = np.array([x[t] for x in xs])
        if np.ptp(col) >= MIN_SPREAD:
            trial = terms + [t]
            A = np.column_stack([np.ones(len(xs))] + [[x[u] for x in xs] for u in trial])
            if len(xs) >= A.shape[1] + 1 and np.linalg.matrix_rank(A) == A.shape[1]:
                terms = trial
    A = np.column_stack([np.ones(len(xs))] + [[x[u] for x in xs] for u in terms])
    coef = np.linalg.lstsq(A, ly, rcond=None)[0]
    res = ly - A @ coef
    sigma = float(np.sqrt(res @ res / max(len(ly) - len(coef), 1))) if len(ly) > len(coef) else 0.0
    return {"a": float(coef[0]), **{t: float(c) for t, c in zip(terms, coef[1:])}, "points": len(ly), "sigma": sigma}


def _law(law: dict, x: dict[str, float]) -> float:
    return math.exp(law["a"] + sum(law.get(t, 0.0) * x[t] for t in TERMS))


def _grouped(pts: list[Point], value) -> tuple[list[dict], list[float]]:
    """One point per distinct configuration (the geometric mean of its runs), so that a store of 40
    seeds weighs as much as one of 3."""
    groups: dict[tuple, list[float]] = {}
    feats: dict[tuple, dict] = {}
    for p in pts:
        v = value(p)
        if v is None or not np.isfinite(v) or v <= 0:
            continue
        key = (p.store, p.kind, p.n, p.m, p.N, p.steps, p.spin_scale, p.online_scale, p.reference, p.spin_iters,
               p.online_iters, p.width, p.depth, p.spin_batch, p.batch, p.ode_steps)
        groups.setdefault(key, []).append(math.log(v))
        feats[key] = p.x()
    return [feats[k] for k in groups], [math.exp(float(np.mean(v))) for v in groups.values()]


def _fit_or_none(pts: list[Point], value) -> dict | None:
    xs, ys = _grouped(pts, value)
    return fit_law(xs, ys) if xs else None


@dataclasses.dataclass
class CostModel:
    """Fitted laws: ``laws[kind]["spinup" | "online"]`` per filter (``kind`` names a non-shared field:
    ``fmf[per-coordinate]``; a kind without records falls back to its filter, then to ``"*"``, all
    learned filters, or ``"*other"``), and ``rest[reference method]``: seconds per step outside the analyses."""

    laws: dict[str, dict[str, dict]]
    rest: dict[str, dict]
    runs: int = 0
    stores: list[str] = dataclasses.field(default_factory=list)
    made: str = ""

    def seconds(self, p: Point) -> float:
        """Predicted wall seconds of the run ``p`` (without its share of the reference).

        Where the laws split the analysis, it is the iterations times a gradient step plus the
        rest (a run at budget level 0 still transports its particles); otherwise the whole
        analysis scaled by the iterations over the defaults'."""
        pool = "*" if p.filter in LEARNED else "*other"
        laws = self.laws.get(p.kind) or self.laws.get(p.filter) or self.laws.get(pool) or {}
        spin, online = _analysis_seconds(laws, p, online=False), _analysis_seconds(laws, p, online=True)
        rest = self.rest.get(p.reference) or self.rest["*"]
        return spin + max(p.steps - 1, 0) * online + p.steps * _law(rest, p.x())

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "CostModel":
        return cls(**{f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d})


def _analysis_seconds(laws: dict, p: Point, *, online: bool) -> float:
    """One analysis of ``p``: the spin-up (``online=False``) or an online step, from the split laws
    where the kind has them (iterations x a gradient step + the rest), else the whole-analysis law."""
    rest_key, iter_key, whole_key = ("step_rest", "iter", "online") if online else ("spin_rest", "spin_iter", "spinup")
    x = p.x()
    if rest_key not in laws:
        return _law(laws[whole_key], x) * (p.online_scale if online else p.spin_scale) if whole_key in laws else 0.0
    iters = (p.online_iters if online else p.spin_iters) or 0.0
    return p.net * _law(laws[rest_key], x) + (iters * p.work(online) * _law(laws[iter_key], x) if iter_key in laws else 0.0)


PER_UNIT = {"spinup": lambda p: p.spinup / p.spin_scale, "online": lambda p: p.online / p.online_scale}
# the split laws, each on the points whose records time their training (per gradient step: those that take some)
SPLIT = {"spin_iter": lambda p: (p.spin_train / p.spin_iters / p.work(False)
                                 if p.split and p.spin_iters and p.spin_train > 0 else None),
         "spin_rest": lambda p: (p.spinup - p.spin_train) / p.net if p.split else None,
         "iter": lambda p: (p.online_train / p.online_iters / p.work(True)
                            if p.split and p.online_iters and p.online_train > 0 else None),
         "step_rest": lambda p: (p.online - p.online_train) / p.net if p.split else None}
LEARNED = ("otf", "krf", "fmf", "sif-ode", "sif-sde", "sbf")
BASELINES = ("enkf", "sir", "etkf", "letkf")


def fit(pts: list[Point]) -> CostModel:
    """Fit the per-filter laws and the rest-of-run laws (per reference method) on the points ``pts``."""
    if not pts:
        raise ValueError("no finished run records with step timings to fit the cost model on")
    laws: dict[str, dict[str, dict]] = {}
    groups = {("*",): [p for p in pts if p.filter in LEARNED], ("*other",): [p for p in pts if p.filter not in LEARNED]}
    for p in pts:
        groups.setdefault((p.filter,), []).append(p)
        if p.kind != p.filter:
            groups.setdefault((p.kind,), []).append(p)
    for (name,), mine in sorted(groups.items()):
        got = {k: law for k, f in PER_UNIT.items() if (law := _fit_or_none(mine, f)) is not None}
        got.update({k: law for k, f in SPLIT.items() if (law := _fit_or_none(mine, f)) is not None})
        if got:
            laws[name] = got
    per_step = lambda p: p.rest / max(p.steps, 1)  # noqa: E731
    rest = {"*": fit_law(*_grouped(pts, per_step))}
    for ref in sorted({p.reference for p in pts}):
        rest[ref] = fit_law(*_grouped([p for p in pts if p.reference == ref], per_step))
    return CostModel(laws, rest, runs=len(pts), stores=sorted({p.store for p in pts}),
                     made=datetime.date.today().isoformat())


def default_model() -> CostModel:
    """The shipped calibration (:data:`DEFAULT_PATH`)."""
    return CostModel.from_json(json.loads(DEFAULT_PATH.read_text()))


def estimate(profile: str, model: CostModel | None = None, *, workers: int = 2, **kw) -> dict[str, Any]:
    """Run count and core-hours of a profile's sweeps under ``model`` (default :func:`default_model`).

    Returns ``{"profile", "runs",
    "sweeps": {name: {"runs", "core_hours"}}, "core_hours", "hours_on_2_cores", ...}``; ``kw`` go to
    :func:`~genfilter.experiment.reproduce.plan` (seeds, filters, device).
    """
    from .reproduce import plan

    model = model or default_model()
    sweeps, specs = plan(profile, **kw)
    seen: dict[str, float] = {}
    per_sweep = {}
    for sw in sweeps:
        mine = [s for s in specs if s.tag.startswith(sw.name + ":")]
        run_s = 0.0
        for s in mine:
            key = json.dumps([dataclasses.replace(s, seed=0, tag="", save_particles=False).__dict__], default=str,
                             sort_keys=True)
            if key not in seen:
                seen[key] = model.seconds(spec_point(s))
            run_s += seen[key]
        groups = {(s.seed, s.n_steps, s.n_particles if sw.axis != "n_particles" else 0,
                   tuple(sorted(s.model_params.items()))) for s in mine}
        if sw.model.startswith("lorenz"):
            ref_s = len({s.seed for s in mine}) * (sw.n_steps or 50) * REFERENCE_SECONDS["sir"] * (
                (sw.reference_size or 1_000_000) / 1e6)
        else:
            blocks = [s.model_params.get("dim", 10) // 2 for s in mine] or [0]
            ref_s = len(groups) * (sw.n_steps or 20) * REFERENCE_SECONDS["block-sir"] * float(np.mean(blocks))
        per_sweep[sw.name] = {"runs": len(mine), "core_hours": (run_s + ref_s) / 3600}
    total = sum(v["core_hours"] for v in per_sweep.values())
    return {"profile": profile, "runs": len(specs), "sweeps": per_sweep, "core_hours": total,
            "hours_on_2_cores": total / 2, f"hours_on_{workers}_workers": total / workers}


def check(pts: list[Point]) -> list[dict[str, Any]]:
    """Held-out error per store: each store's runs predicted by a fit on the other stores' runs.

    Returns
    -------
    list of dict
        Per store ``{"store", "runs", "measured_s", "predicted_s", "error"}`` (error = predicted /
        measured - 1, on the store's total wall seconds).
    """
    stores = sorted({p.store for p in pts})
    if len(stores) < 2:
        raise ValueError("the held-out check needs records from at least two stores")
    out = []
    for store in stores:
        held = [p for p in pts if p.store == store]
        model = fit([p for p in pts if p.store != store])
        measured = sum(p.wall for p in held)
        predicted = sum(model.seconds(p) for p in held)
        out.append({"store": store, "runs": len(held), "measured_s": measured, "predicted_s": predicted,
                    "error": predicted / measured - 1.0})
    return out


def _rounded(o: Any) -> Any:
    if isinstance(o, float):
        return float(f"{o:.4g}")
    if isinstance(o, dict):
        return {k: _rounded(v) for k, v in o.items()}
    return [_rounded(v) for v in o] if isinstance(o, list) else o


def main(argv: Sequence[str] | None = None) -> int:
    """Fit on the stores under the given folders and write the calibration JSON."""
    ap = argparse.ArgumentParser(prog="python -m genfilter.experiment.costs", description=main.__doc__)
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--out", default=str(DEFAULT_PATH))
    args = ap.parse_args(argv)
    model = fit(points(args.dirs))
    cwd = Path.cwd()
    model.stores = [os.path.relpath(s, cwd) for s in model.stores]
    Path(args.out).write_text(json.dumps(_rounded(model.to_json()), indent=1) + "\n")
    print(f"wrote {args.out}: {model.runs} runs from {len(model.stores)} stores")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
