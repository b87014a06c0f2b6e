"""Sweeps as data (paper Fig. sw2_*): one TOML file per sweep under ``sweeps/``, each with the
profiles it runs at (``paper``: the paper's sizes; ``quick``: minutes on a laptop).

A sweep file names the model (and fixed model parameters), the ``axis`` that varies — a model
parameter such as ``dim``, ``n_particles`` or the online ``budget`` level — the filters, and per
profile the ``values`` of the axis, ``n_particles``, ``n_steps``, ``seeds`` and optionally
``reference_size``, ``filter_params`` and ``preset`` (tuned settings for the filters it has, applied
under ``filter_params``; ``{budget}`` in its name is the run's budget level). ``sweeps/profiles.toml`` holds settings that every
sweep of a profile shares. Every (value, filter, seed) is one independent run with its own
truth and its own spin-up (the filter's seed is the run's seed).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from .._validate import check_int
from .spec import RunSpec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["Sweep", "load_sweep", "available_sweeps", "profile_settings", "SWEEP_DIR", "PAPER_SWEEPS"]

SWEEP_DIR = Path(__file__).resolve().parent / "sweeps"
PAPER_SWEEPS = ("dim", "particles", "budget", "l63-particles")
_AXES_OF_RUN = ("n_particles", "budget")


def _read(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"sweep file {path}: {exc}") from None


# the keys a sweep file may hold, at the top and in each [profiles.NAME]; profiles.toml's per profile
_TOP_KEYS = {"name", "title", "model", "model_params", "axis", "x_label", "x_measure", "log_x", "filters",
             "profiles"}
_PROFILE_KEYS = {"values", "n_particles", "n_steps", "seeds", "reference_size", "filter_params", "preset"}
_SHARED_KEYS = {"description", "filter_params"}
_X_MEASURES = ("online_seconds",)


def _bad(path, why: str):
    raise ValueError(f"sweep file {path}: {why}")


def _known(path, where: str, table: dict, known: set) -> None:
    """Refuse a key not in ``known``: a typo (``n_step``) would otherwise be ignored silently."""
    bad = sorted(set(table) - known)
    if bad:
        _bad(path, f"unknown key(s) {', '.join(map(repr, bad))} in {where}; valid: {', '.join(sorted(known))}")


def _integer(path, where: str, v, lo: int) -> int:
    """``v`` as an int >= ``lo``; a float only where it is integral (200.0), never truncated (200.5)."""
    try:
        return check_int(v, where, lo=lo)
    except ValueError as exc:
        _bad(path, str(exc))


def _table(path, where: str, v) -> dict:
    if not isinstance(v, dict):
        _bad(path, f"{where} must be a table, got {v!r}")
    return v


def _filter_params(path, where: str, table) -> dict[str, dict]:
    """``{filter: {key: value}}`` with every filter name known (its keys are checked when the runs are built)."""
    from .. import filters as gff

    for name, params in _table(path, where, table).items():
        if name not in gff.available():
            _bad(path, f"{where}: unknown filter {name!r}; available: {', '.join(gff.available())}")
        _table(path, f"{where}.{name}", params)
    return table


def _check_file(path, data: dict) -> None:
    """Every key and value of a sweep file, before any run: the command line's rules."""
    _known(path, "the file", data, _TOP_KEYS)
    for key in ("name", "model", "axis", "filters", "profiles"):
        if key not in data:
            _bad(path, f"missing key {key!r}")
    for key in ("name", "model", "axis", "title", "x_label", "x_measure"):
        if key in data and not (isinstance(data[key], str) and data[key].strip()):
            _bad(path, f"{key} must be a non-empty string, got {data[key]!r}")
    if "x_measure" in data and data["x_measure"] not in _X_MEASURES:
        _bad(path, f"x_measure {data['x_measure']!r} is not a measured figure; valid: {', '.join(_X_MEASURES)}")
    if "log_x" in data and not isinstance(data["log_x"], bool):
        _bad(path, f"log_x must be true or false, got {data['log_x']!r}")
    _table(path, "model_params", data.get("model_params", {}))
    filters = data["filters"]
    if not isinstance(filters, list) or not filters or not all(isinstance(f, str) for f in filters):
        _bad(path, f"filters must be a non-empty list of filter names, got {filters!r}")
    _distinct(path, "filters", filters)
    for name, prof in _table(path, "profiles", data["profiles"]).items():
        _known(path, f"[profiles.{name}]", _table(path, f"[profiles.{name}]", prof), _PROFILE_KEYS)


def _distinct(path, where: str, values: list) -> None:
    """A value named twice would run (and count) its runs twice: refused."""
    seen: list = []
    for v in values:
        if v in seen:
            _bad(path, f"{v!r} is named twice in {where}")
        seen.append(v)


def _check_profile(path, axis: str, profile: str, prof: dict) -> None:
    """The values of ``[profiles.PROFILE]``: a non-empty list of distinct values (integers on the
    ``n_particles`` and ``budget`` axes) and positive integer sizes."""
    where = f"[profiles.{profile}]"
    values = prof.get("values")
    if not isinstance(values, list) or not values:
        _bad(path, f"{where} needs a non-empty list of values for axis {axis!r}, got {values!r}")
    if axis in _AXES_OF_RUN:
        lo = 2 if axis == "n_particles" else 0
        values = prof["values"] = [_integer(path, f"{where} values ({axis})", v, lo) for v in values]
    _distinct(path, f"{where} values", values)
    for key, lo in (("n_particles", 2), ("n_steps", 1), ("seeds", 1), ("reference_size", 2)):
        if key in prof:
            prof[key] = _integer(path, f"{where} {key}", prof[key], lo)
    if "preset" in prof and not (isinstance(prof["preset"], str) and prof["preset"].strip()):
        _bad(path, f"{where} preset must be a preset name or file, got {prof['preset']!r}")
    _filter_params(path, f"{where} filter_params", prof.get("filter_params", {}))


def profile_settings(profile: str) -> dict[str, Any]:
    """The shared settings of ``profile`` (sweeps/profiles.toml)."""
    path = SWEEP_DIR / "profiles.toml"
    data = _read(path)
    if profile not in data:
        raise ValueError(f"unknown profile {profile!r}; choose from {', '.join(sorted(data))}")
    shared = _table(path, f"[{profile}]", data[profile])
    _known(path, f"[{profile}]", shared, _SHARED_KEYS)
    _filter_params(path, f"[{profile}] filter_params", shared.get("filter_params", {}))
    return shared


@dataclass
class Sweep:
    """One sweep at one profile: everything needed to make its run specs and its figure."""

    name: str
    profile: str
    model: str
    axis: str
    values: list
    filters: list[str]
    n_particles: int | None
    n_steps: int | None
    seeds: int
    seed_values: tuple[int, ...] = ()   # the seeds themselves where given (else seed_offset .. + seeds - 1)
    model_params: dict = field(default_factory=dict)
    filter_params: dict = field(default_factory=dict)
    reference_size: int | None = None
    title: str = ""
    x_label: str = ""
    x_measure: str | None = None
    log_x: bool = False
    preset: str | None = None     # tuned settings for the filters it has; "{budget}" is the run's level

    def specs(self, *, device: str = "cpu", seed_offset: int = 0) -> list[RunSpec]:
        """Every (value, filter, seed) as a :class:`RunSpec` tagged with this sweep's name."""
        from .. import filters as gff

        out = []
        for value in self.values:
            for name in self.filters:
                has_budget = gff.get_class(name).has_budget
                if self.axis == "budget" and not has_budget:
                    continue
                for s in self.seed_values or range(seed_offset, seed_offset + self.seeds):
                    mp = dict(self.model_params)
                    n = self.n_particles
                    budget = None
                    if self.axis == "n_particles":
                        n = int(value)
                    elif self.axis == "budget":
                        budget = int(value)
                    else:
                        mp[self.axis] = value
                    fp = dict(self.filter_params.get(name, {}))
                    if budget is not None:   # the level sets the online iterations
                        fp.pop("online_iters", None)
                    out.append(RunSpec(model=self.model, filter=name, n_particles=int(n or 1000),
                                       n_steps=self.n_steps, seed=s, model_params=mp,
                                       filter_params=fp, budget=budget, preset=self.preset_for(name, budget),
                                       device=device, reference_size=self.reference_size,
                                       tag=f"{self.name}:{self.axis}={value}"))
        return out

    def preset_for(self, name: str, budget: int | None) -> str | None:
        """The preset of this sweep for filter ``name`` at ``budget`` (None where the preset lacks it)."""
        if not self.preset:
            return None
        from ..presets import read_preset

        preset = self.preset.format(budget=0 if budget is None else budget)
        try:
            entries = read_preset(preset).get("filters", {})
        except ValueError:
            raise ValueError(f"sweep {self.name!r}, profile {self.profile!r}: {preset!r} is not a preset "
                             "(see genfilter presets)") from None
        return preset if name in entries else None

    def x_of(self, spec: RunSpec):
        """The axis value of one of this sweep's specs."""
        if self.axis == "n_particles":
            return spec.n_particles
        if self.axis == "budget":
            return spec.budget
        return spec.model_params[self.axis]


def available_sweeps() -> list[str]:
    """The names of the shipped sweeps (``genfilter sweep NAME``), sorted."""
    return sorted(p.stem for p in SWEEP_DIR.glob("*.toml") if p.stem != "profiles")


def load_sweep(name_or_path: str, profile: str = "quick", *, seeds: int | Sequence[int] | None = None,
               filters: list[str] | None = None) -> Sweep:
    """A shipped sweep by name (``dim``, ``particles``, ``budget``, ``l63-particles``) or a TOML
    file of the same form, at ``profile``; ``seeds`` (a count, or the seeds themselves) and ``filters``
    override the file's."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = SWEEP_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise ValueError(f"unknown sweep {name_or_path!r}; shipped: {', '.join(available_sweeps())}, "
                             "or give a .toml file")
    elif not path.exists():
        raise ValueError(f"sweep file {str(path)!r} does not exist")
    data = _read(path)
    _check_file(path, data)
    if profile not in data["profiles"]:
        raise ValueError(f"sweep {data['name']!r} has no profile {profile!r} (has {', '.join(data['profiles'])})")
    prof = dict(data["profiles"][profile])
    _check_profile(path, data["axis"], profile, prof)
    shared = profile_settings(profile) if (SWEEP_DIR / "profiles.toml").exists() else {}
    fparams = {k: dict(v) for k, v in shared.get("filter_params", {}).items()}
    for k, v in prof.get("filter_params", {}).items():
        fparams.setdefault(k, {}).update(v)
    names = list(filters) if filters else list(data["filters"])
    from .. import filters as gff

    for n in names:
        gff.get_class(n)
    if len(set(names)) != len(names):
        raise ValueError(f"a filter is named twice in {', '.join(names)}")
    if seeds is not None and not isinstance(seeds, int):
        values = tuple(check_int(v, "a seed", lo=0) for v in seeds)
        if not values or len(set(values)) != len(values):
            raise ValueError(f"seeds must be distinct and at least one, got {list(values)}")
    else:
        values = ()
    count = len(values) if values else check_int(prof.get("seeds", 1) if seeds is None else seeds, "seeds", lo=1)
    sweep = Sweep(name=data["name"], profile=profile, model=data["model"], axis=data["axis"],
                  values=list(prof["values"]), filters=names, n_particles=prof.get("n_particles"),
                  n_steps=prof.get("n_steps"), seeds=count,
                  seed_values=values,
                  model_params=dict(data.get("model_params", {})), filter_params=fparams,
                  reference_size=prof.get("reference_size"), title=data.get("title", data["name"]),
                  x_label=data.get("x_label", data["axis"]), x_measure=data.get("x_measure"),
                  log_x=bool(data.get("log_x", False)), preset=prof.get("preset"))
    if sweep.axis not in _AXES_OF_RUN and sweep.n_particles is None:
        raise ValueError(f"sweep {sweep.name!r}, profile {profile!r}: n_particles is needed")
    return sweep
