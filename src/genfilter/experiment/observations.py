"""Your own data in and out: observation files, user models, ensemble files, record and figure.

What ``genfilter assimilate`` is made of, usable from Python too::

    from genfilter.experiment.observations import load_model, read_observations, write_ensembles
    model = load_model("examples/own_data/model.py:Pendulum", {"dt": 0.1})
    series = read_observations("examples/own_data/observations.csv", model.dim_y)
    res = gf.assimilate(model, gf.filters.make("enkf"), series.values, n_particles=500)
    write_ensembles(res, series, "out/ensembles.nc", config={...})

Observation files are a table of time x observed components: CSV (a header names the
components; a ``time`` or ``t`` column becomes the time coordinate), ``.npy`` ((T, m) or (T,))
or NetCDF (a variable ``observations`` over (time, component), the only data variable, or
1-D variables over one time dimension, one per component). A missing step is a row with every
component empty or NaN; a partly missing row is an error, since a model says how to observe all
of its components, not a subset. Every error is one line naming the file (and, for CSV, the line
and column).

Ensemble files (NetCDF through xarray; ``.npz`` where xarray is absent) hold one ``time``
dimension of length T+1: index 0 is the initial ensemble, before the first observation, at a time
one interval before it (0 when the file has no time column). Matplotlib is imported only inside
:func:`density_figure`.
"""
from __future__ import annotations

import csv
import importlib
import importlib.util
import json
import math
import os
import sys
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .._validate import first_partial_row
from ..models import check_params
from ..models.base import StateSpaceModel
from .store import json_ready

__all__ = ["ObservationSeries", "parse_param_value", "parse_params", "load_model", "read_observations",
           "read_initial_ensemble", "observed_coordinates", "state_names", "to_dataset", "write_ensembles",
           "write_record", "density_figure", "ensemble_times"]

_MISSING = {"", "nan", "na", "n/a", "null", "none", "-"}
_TIME_NAMES = ("time", "t")


# -- model parameters and models ---------------------------------------------------------------------
def parse_param_value(text: str) -> Any:
    """``--model-param`` values: int, float, bool, JSON list/dict/null where they look like one,
    else the string itself (``"1"`` -> 1, ``"0.5"`` -> 0.5, ``"true"`` -> True, ``"[1, 2]"`` -> [1, 2])."""
    s = text.strip()
    low = s.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    try:
        return int(s)
    except ValueError:
        pass
    try:
        value = float(s)
        return value
    except ValueError:
        pass
    if s[:1] in "[{\"":
        try:
            return json.loads(s)
        except json.JSONDecodeError:
            pass
    return text


def parse_params(items: Sequence[str] | None, what: str = "--model-param") -> dict[str, Any]:
    """``["dt=0.1", "names=[1,2]"]`` -> ``{"dt": 0.1, "names": [1, 2]}``; bad or repeated keys raise."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"{what} expects key=value, got {item!r}")
        if not key.isidentifier():
            raise ValueError(f"{what} {item!r}: {key!r} is not a parameter name")
        if key in out:
            raise ValueError(f"{what}: {key!r} is given twice")
        out[key] = parse_param_value(text)
    return out


def _import_file(path: Path):
    """Import a Python file as a module (its folder on sys.path while it runs, for its own imports)."""
    if not path.is_file():
        raise ValueError(f"model file {str(path)!r} does not exist" if not path.exists()
                         else f"model file {str(path)!r} is not a file")
    # one module per file and version: a file edited since (a notebook) is imported afresh
    name = f"genfilter_user_model_{abs(hash((str(path.resolve()), path.stat().st_mtime_ns))):x}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ValueError(f"cannot import {str(path)!r} as Python (give a .py file)")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod    # dataclasses, pickling and worker processes look the module up
    folder = str(path.resolve().parent)
    sys.path.insert(0, folder)
    try:
        spec.loader.exec_module(mod)
    except Exception as exc:   # noqa: BLE001 - the user's file: one line, its reason
        del sys.modules[name]
        raise ValueError(f"importing model file {str(path)!r} failed: {type(exc).__name__}: {exc}") from exc
    finally:
        if folder in sys.path:
            sys.path.remove(folder)
    return mod


def _import_module(name: str):
    """Import ``package.module``; where it is not found, also look in the current folder (as
    ``python -m`` would). Every failure is one ``ValueError``."""
    def attempt():
        try:
            return importlib.import_module(name), None
        except ModuleNotFoundError as exc:
            if exc.name is not None and (name == exc.name or name.startswith(exc.name + ".")):
                return None, exc             # the module itself is not there
            raise ValueError(f"importing module {name!r} failed: {exc}") from exc
        except Exception as exc:   # noqa: BLE001 - the user's module: one line, its reason
            raise ValueError(f"importing module {name!r} failed: {type(exc).__name__}: {exc}") from exc

    mod, missing = attempt()
    cwd = os.getcwd()
    if mod is None and cwd not in sys.path and "" not in sys.path:
        sys.path.insert(0, cwd)
        try:
            mod, _ = attempt()
        finally:
            sys.path.remove(cwd)
    if mod is None:
        raise ValueError(f"cannot import module {name!r} ({missing}); give package.module:Class with the package "
                         "importable, or path/to/file.py:Class")
    return mod


def load_model(spec: str, params: Mapping[str, Any] | None = None) -> StateSpaceModel:
    """A model instance from a built-in name (``"quadratic"``), ``"package.module:Class"`` or
    ``"path/to/file.py:Class"``, built with ``params`` as keyword arguments.

    ``Class`` may also be a function returning a :class:`StateSpaceModel`. Raises ``ValueError``
    (one line) for a missing file or module, a missing name, something that is not a
    StateSpaceModel, or constructor arguments it does not take.
    """
    from .. import models

    params = dict(params or {})
    spec = str(spec).strip()
    if ":" not in spec:
        if spec.endswith(".py"):
            raise ValueError(f"--model {spec!r}: name the class too, as {spec}:ClassName")
        try:
            return models.make(spec, **params)
        except ValueError as exc:
            if str(exc).startswith("unknown model"):
                raise ValueError(f"{exc}; or give package.module:Class or path/to/file.py:Class") from None
            raise
    where, _, attr = spec.rpartition(":")
    if not where or not attr.isidentifier():
        raise ValueError(f"--model {spec!r}: expected package.module:Class or path/to/file.py:Class")
    is_path = where.endswith(".py") or "/" in where or os.sep in where
    mod = _import_file(Path(where)) if is_path else _import_module(where)
    if not hasattr(mod, attr):
        found = sorted(k for k, v in vars(mod).items() if isinstance(v, type) and issubclass(v, StateSpaceModel)
                       and v is not StateSpaceModel and getattr(v, "__module__", None) == mod.__name__)
        hint = f"; StateSpaceModel classes there: {', '.join(found)}" if found else ""
        raise ValueError(f"{where!r} has no {attr!r}{hint}")
    obj = getattr(mod, attr)
    if isinstance(obj, type) and not issubclass(obj, StateSpaceModel):
        raise ValueError(f"{spec!r} is the class {obj.__name__}, not a genfilter StateSpaceModel subclass "
                         "(subclass genfilter.models.StateSpaceModel)")
    if not callable(obj):
        raise ValueError(f"{spec!r} is a {type(obj).__name__}, not a StateSpaceModel class")
    check_params(obj, params, spec)
    try:
        model = obj(**params)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"model {spec!r}: {type(exc).__name__}: {exc}") from None
    if not isinstance(model, StateSpaceModel):
        raise ValueError(f"{spec!r} returned a {type(model).__name__}, not a genfilter StateSpaceModel")
    for key in ("dim_x", "dim_y"):
        v = getattr(model, key, None)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"model {spec!r}: {key} must be an integer >= 1, got {v!r}")
    return model


def state_names(model: StateSpaceModel) -> list[str]:
    """``model.state_names`` where it names each coordinate, else x1..xn."""
    names = getattr(model, "state_names", None)
    if names is not None and len(names) == model.dim_x and len(set(map(str, names))) == model.dim_x:
        return [str(s) for s in names]
    return [f"x{k + 1}" for k in range(model.dim_x)]


def observed_coordinates(model: StateSpaceModel) -> list[int | None] | None:
    """For each observed component, the state coordinate it measures directly (``y_j = x_k +
    noise``), or None; None overall where nothing is known.

    A model says so with ``observed_coordinates`` (one int or None per component); for the
    built-in models it is read off their observation map (Lorenz-63: x3; linear-Gaussian: the rows
    of ``H`` that select one coordinate with coefficient 1; quadratic: none, it sees squares).
    """
    from ..models.linear_gaussian import LinearGaussian
    from ..models.lorenz63 import Lorenz63

    declared = getattr(model, "observed_coordinates", None)
    if declared is not None:
        try:
            declared = list(declared)
        except TypeError:
            declared = [declared]
        ok = len(declared) == model.dim_y and all(
            c is None or (isinstance(c, (int, np.integer)) and not isinstance(c, bool) and 0 <= c < model.dim_x)
            for c in declared)
        if not ok:
            raise ValueError(f"model {model.name!r}: observed_coordinates must give, for each of its {model.dim_y} "
                             f"observed component(s), a state index in 0..{model.dim_x - 1} or None; "
                             f"got {declared!r}")
        return [None if c is None else int(c) for c in declared]
    def own(cls) -> bool:   # the built-in observation map, not a subclass's own
        return isinstance(model, cls) and type(model).h is cls.h and type(model).observe is cls.observe

    if own(Lorenz63):
        return [2]
    if own(LinearGaussian):
        out: list[int | None] = []
        for row in model.H:
            nz = np.flatnonzero(row)
            out.append(int(nz[0]) if len(nz) == 1 and row[nz[0]] == 1.0 else None)
        return out if any(c is not None for c in out) else None
    return None


# -- reading observations ------------------------------------------------------------------------------
@dataclass
class ObservationSeries:
    """A series of observations read from a file: ``values`` (T, m) float64, a missing step a row of
    NaN; ``names`` of the m components; ``time`` (T,) numbers or datetime64 (1..T when the file
    has none); ``time_name`` the column or coordinate it came from (None: 1..T)."""

    values: np.ndarray
    names: list[str]
    time: np.ndarray
    time_name: str | None = None
    source: str = ""
    lines: list[int] = field(default_factory=list)     # CSV: the file line of each row
    header_line: int | None = None                     # CSV: the header's line (None: no header)
    columns: list[int] = field(default_factory=list)   # CSV: the file column (from 1) of each component

    @property
    def missing(self) -> np.ndarray:
        return np.isnan(self.values).all(axis=1)

    @property
    def n_steps(self) -> int:
        return len(self.values)


def _fail(path, where: str, why: str):
    raise ValueError(f"{path}: {where}{': ' if where else ''}{why}")


def _cell_number(cell: str) -> float | None:
    """A CSV cell as a float (NaN for a missing one), or None when it is not a number."""
    s = cell.strip()
    if s.lower() in _MISSING:
        return math.nan
    try:
        return float(s)
    except ValueError:
        return None


def _times(cells: list[tuple[int, str]], path, column: int, name: str) -> np.ndarray:
    """A time column: numbers (ints where integral) or ISO dates/times; present and increasing."""
    nums = [_cell_number(c) for _, c in cells]
    if all(v is not None and math.isfinite(v) for v in nums):
        t = np.asarray(nums, dtype=np.float64)
        if np.all(t == np.round(t)) and np.abs(t).max(initial=0) < 2**31 - 1:
            t = t.astype(np.int32)
    else:
        numbers = any(v is not None for v in nums if v is None or not math.isnan(v))
        stamps = []
        for (line, cell), v in zip(cells, nums):
            where = f"line {line}, column {column} ({name!r})"
            if v is not None and math.isnan(v):
                _fail(path, where, "the time is empty")
            if numbers:
                if v is None or not math.isfinite(v):
                    _fail(path, where, f"the time {cell.strip()!r} is not a finite number")
            try:
                stamps.append(np.datetime64(cell.strip()))
            except ValueError:
                _fail(path, where, f"the time {cell.strip()!r} is not a number or ISO date/time")
        t = np.array(stamps)
    if len(t) > 1:
        d = np.diff(t)
        down = d <= (np.timedelta64(0) if t.dtype.kind == "M" else 0)
        if down.any():
            i = int(np.argmax(down)) + 1
            _fail(path, f"line {cells[i][0]}, column {column} ({name!r})",
                  f"time {cells[i][1].strip()} is not after the previous row's {cells[i - 1][1].strip()}; "
                  "times must increase")
    return t


def _read_csv(path: Path) -> ObservationSeries:
    with open(path, newline="", encoding="utf-8-sig") as fh:
        text = fh.read()
    lines = text.splitlines()
    first = next((ln for ln in lines if ln.strip() and not ln.lstrip().startswith("#")), None)
    if first is None:
        _fail(path, "", "no data (the file is empty)")
    delim = "," if "," in first else "\t" if "\t" in first else ";" if ";" in first else ","
    rows: list[tuple[int, list[str]]] = []
    reader = csv.reader(lines, delimiter=delim)
    for cells in reader:
        line_no = reader.line_num            # a quoted cell may span lines: the record's last line
        if cells and cells[0].lstrip().startswith("#"):
            continue
        rows.append((line_no, cells))
    # the header: the first row with no number in it and some text (a row of empty or NaN cells is data)
    head_line, head = next((r for r in rows if r[1]), (0, []))
    values_of = [_cell_number(c) for c in head]
    is_header = (all(v is None or math.isnan(v) for v in values_of)
                 and any(v is None for v in values_of))
    if is_header:
        names = [c.strip() for c in head]
        for j, n in enumerate(names, start=1):
            if not n:
                _fail(path, f"line {head_line}, column {j}", "the header names no component here")
        dup = next((n for n in names if names.count(n) > 1), None)
        if dup is not None:
            _fail(path, f"line {head_line}", f"the header names {dup!r} twice")
        body = [r for r in rows if r[0] > head_line]
    else:
        names = [f"y{j + 1}" for j in range(len(head))]
        body = rows
    width = len(names)
    # blank lines: skipped, except in a one-column file, where they are missing values (trailing
    # blank lines excepted)
    while body and not body[-1][1]:
        body.pop()
    data: list[tuple[int, list[str]]] = []
    for line, cells in body:
        if not cells:
            if width == 1:
                data.append((line, [""]))
            continue
        if len(cells) != width:
            where = (f"line {line}, column {width + 1}" if len(cells) > width
                     else f"line {line}, column {len(cells) + 1} ({names[len(cells)]!r})")
            what = "an extra cell" if len(cells) > width else "a missing cell"
            first_row = f"the header (line {head_line})" if is_header else f"the first row (line {head_line})"
            _fail(path, where, f"{what}: the row has {len(cells)} cells, {first_row} has {width}")
        data.append((line, cells))
    if not data:
        _fail(path, "", "no data rows" + (" below the header" if is_header else ""))
    tcol = next((j for j, n in enumerate(names) if is_header and n.lower() in _TIME_NAMES), None)
    time_name = names[tcol] if tcol is not None else None
    if tcol is not None:
        t = _times([(line, cells[tcol]) for line, cells in data], path, tcol + 1, time_name)
    else:
        t = np.arange(1, len(data) + 1, dtype=np.int32)
    cols = [j for j in range(width) if j != tcol]
    if not cols:
        _fail(path, f"line {head_line}", "no observation columns (only a time column)")
    values = np.empty((len(data), len(cols)))
    for i, (line, cells) in enumerate(data):
        for jj, j in enumerate(cols):
            v = _cell_number(cells[j])
            if v is None:
                _fail(path, f"line {line}, column {j + 1} ({names[j]!r})", f"cannot read {cells[j].strip()!r} as a number")
            if math.isinf(v):
                _fail(path, f"line {line}, column {j + 1} ({names[j]!r})", f"{cells[j].strip()!r} is not a finite number")
            values[i, jj] = v
    series = ObservationSeries(values=values, names=[names[j] for j in cols], time=t, time_name=time_name,
                               source=str(path), lines=[line for line, _ in data],
                               header_line=head_line if is_header else None, columns=[j + 1 for j in cols])
    bad = first_partial_row(values)
    if bad is not None:
        i, jj = bad
        _fail(path, f"line {data[i][0]}, column {cols[jj] + 1} ({names[cols[jj]]!r})",
              "missing while other components of the row are not; a step without data has every component "
              "empty or NaN (the model observes all of its components together)")
    return series


def _partial_rows(path, values: np.ndarray, names: list[str]) -> None:
    bad = first_partial_row(values)
    if bad is not None:
        i, j = bad
        _fail(path, f"row {i} (step {i + 1}), component {j} ({names[j]!r})",
              "NaN while other components of the row are not; a step without data is a row of NaN")
    if np.isinf(values).any():
        i, j = np.argwhere(np.isinf(values))[0]
        _fail(path, f"row {i} (step {i + 1}), component {j} ({names[j]!r})", "inf is not an observation")


def _read_npy(path: Path) -> ObservationSeries:
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as exc:   # noqa: BLE001 - a bad file: one line
        _fail(path, "", f"cannot read as .npy: {exc}")
    if isinstance(arr, np.lib.npyio.NpzFile):   # pragma: no cover - .npy named, .npz content
        _fail(path, "", "is an .npz archive; save the (T, m) array with np.save")
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool) or np.iscomplexobj(arr):
        _fail(path, "", f"holds {arr.dtype} values, not real numbers")
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        _fail(path, "", f"must hold a (T, m) array (time x observed components), got shape {arr.shape}")
    if len(arr) == 0:
        _fail(path, "", "no rows (time steps)")
    values = arr.astype(np.float64)
    names = [f"y{j + 1}" for j in range(values.shape[1])]
    _partial_rows(path, values, names)
    return ObservationSeries(values=values, names=names, time=np.arange(1, len(values) + 1, dtype=np.int32),
                             source=str(path))


def _read_netcdf(path: Path) -> ObservationSeries:
    try:
        import xarray as xr
    except ImportError:
        _fail(path, "", "reading NetCDF needs xarray (pip install xarray), or give a CSV or .npy file")
    try:
        ds = xr.open_dataset(path)
    except Exception as exc:   # noqa: BLE001
        _fail(path, "", f"cannot open as NetCDF: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
    with ds:
        if "observations" in ds.data_vars:
            var = ds["observations"]
        elif len(ds.data_vars) == 1:
            var = ds[next(iter(ds.data_vars))]
        else:
            one_d = [v for v in ds.data_vars.values() if v.ndim == 1]
            dims = {v.dims for v in one_d}
            if not one_d or len(dims) != 1 or len(one_d) != len(ds.data_vars):
                _fail(path, "", f"holds the variables {', '.join(map(str, ds.data_vars))}; name the one with the "
                                "observations 'observations' (time, component), or keep only 1-D variables over "
                                "one time dimension, one per component")
            var = xr.concat([v for v in one_d], dim="observed").assign_coords(
                observed=[str(v.name) for v in one_d]).transpose(one_d[0].dims[0], "observed")
        if var.ndim == 1:
            var = var.expand_dims(observed=[str(var.name)], axis=1)
        if var.ndim != 2:
            _fail(path, "", f"variable {var.name!r} has dims {var.dims}; observations are (time, component)")
        tdim = next((d for d in var.dims if str(d).lower() in _TIME_NAMES), var.dims[0])
        cdim = next(d for d in var.dims if d != tdim)
        var = var.transpose(tdim, cdim)
        if "step" in var.coords and var.sizes[tdim] > 0 and int(var["step"].values[0]) == 0:
            var = var.isel({tdim: slice(1, None)})      # a genfilter ensemble file: drop the initial time
        if not (np.issubdtype(var.dtype, np.number)) or np.iscomplexobj(var.values):
            _fail(path, "", f"variable {var.name!r} holds {var.dtype} values, not real numbers")
        values = np.asarray(var.values, dtype=np.float64)
        if len(values) == 0:
            _fail(path, "", f"variable {var.name!r} has no time steps")
        names = ([str(c) for c in var[cdim].values] if cdim in var.coords
                 else [f"{var.name}_{j}" for j in range(values.shape[1])])
        if tdim in var.coords:
            t = np.asarray(var[tdim].values)
            time_name = str(tdim)
            if t.dtype.kind == "f" and np.all(t == np.round(t)) and np.abs(t).max(initial=0) < 2**31 - 1:
                t = t.astype(np.int32)
        else:
            t, time_name = np.arange(1, len(values) + 1, dtype=np.int32), None
    _partial_rows(path, values, names)
    return ObservationSeries(values=values, names=names, time=t, time_name=time_name, source=str(path))


def read_observations(path, dim_y: int | None = None, *, model_name: str | None = None) -> ObservationSeries:
    """Read a series of observations (time x observed components) from CSV, ``.npy`` or NetCDF.

    ``dim_y``: the width the model observes; another width raises ``ValueError`` naming the file
    and the expected width. Every error is one line naming the file (CSV: line and column).
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"observations file {str(path)!r} does not exist")
    if path.is_dir():
        raise ValueError(f"observations file {str(path)!r} is a folder")
    suffix = path.suffix.lower()
    if suffix in (".csv", ".tsv", ".txt"):
        series = _read_csv(path)
    elif suffix == ".npy":
        series = _read_npy(path)
    elif suffix in (".nc", ".nc4", ".netcdf", ".cdf"):
        series = _read_netcdf(path)
    else:
        raise ValueError(f"{path}: unknown observation file type {suffix or '(none)'!r}; give .csv, .npy or .nc")
    if dim_y is not None and series.values.shape[1] != dim_y:
        m = series.values.shape[1]
        cols = ", ".join(series.names[:6]) + (", ..." if m > 6 else "")
        who = f"model {model_name!r}" if model_name else "the model"
        where, besides = "", ""
        if series.lines:           # a CSV: its header line (or first row) and the first extra column
            where = f"line {series.header_line or series.lines[0]}: "
            besides = f" besides the time column {series.time_name!r}" if series.time_name else ""
            if m > dim_y:
                besides += f"; column {series.columns[dim_y]} ({series.names[dim_y]!r}) is the first extra one"
        raise ValueError(f"{path}: {where}{m} observation column(s) ({cols}), but {who} observes dim_y = {dim_y} "
                         f"component(s): expected {dim_y} column(s){besides}")
    if series.missing.all():
        raise ValueError(f"{path}: every row is missing (no observation to assimilate)")
    return series


def read_initial_ensemble(path, n_particles: int | None, dim_x: int) -> np.ndarray:
    """An initial ensemble (N, dim_x) from a ``.npy`` file; a (N,) array for dim_x = 1."""
    path = Path(path)
    if path.suffix.lower() != ".npy":
        raise ValueError(f"--x0 {str(path)!r}: give an .npy file holding an (N, {dim_x}) array")
    if not path.is_file():
        raise ValueError(f"--x0 file {str(path)!r} does not exist")
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as exc:   # noqa: BLE001
        raise ValueError(f"{path}: cannot read as .npy: {exc}") from None
    if not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
        raise ValueError(f"{path}: holds {arr.dtype} values, not real numbers")
    if arr.ndim == 1 and dim_x == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] != dim_x:
        raise ValueError(f"{path}: the initial ensemble must have shape (N, {dim_x}), got {arr.shape}")
    if len(arr) < 2:
        raise ValueError(f"{path}: the initial ensemble needs at least 2 particles, got {len(arr)}")
    if n_particles is not None and len(arr) != n_particles:
        raise ValueError(f"{path}: holds {len(arr)} particles but -N is {n_particles} (leave -N out to use them all)")
    if not np.isfinite(arr).all():
        raise ValueError(f"{path}: the initial ensemble contains NaN or inf")
    return arr.astype(np.float64)


# -- writing ---------------------------------------------------------------------------------------------
def ensemble_times(series: ObservationSeries) -> np.ndarray:
    """The T+1 times of the ensembles: the observations' times with the initial time in front,
    one interval (the first one) before the first observation; 0 when the file had no times."""
    t = series.time
    if len(t) >= 2:
        t0 = t[0] - (t[1] - t[0])
    elif t.dtype.kind == "M":
        t0 = np.datetime64("NaT")
    else:
        t0 = t[0] - 1
    return np.concatenate([np.asarray([t0], dtype=t.dtype), t])


def _arrays(res, series: ObservationSeries) -> dict[str, Any]:
    T = series.n_steps
    obs = np.full((T + 1, len(series.names)), np.nan)
    obs[1:] = series.values
    seconds = np.full(T + 1, np.nan)
    seconds[1:] = res.seconds
    assimilated = np.zeros(T + 1, bool)
    assimilated[1:] = res.assimilated
    return {"observations": obs, "seconds": seconds, "assimilated": assimilated}


def to_dataset(res, series: ObservationSeries, *, config: Mapping[str, Any] | None = None,
               names: Sequence[str] | None = None):
    """The ensembles of ``res`` (an :class:`AssimilationResult`) as an ``xarray.Dataset`` over
    ``time`` (T+1; index 0 the initial ensemble), ``particle`` and ``component`` (the state
    coordinates), with the observations over (time, observed) and the run's configuration as
    attributes (nested values as JSON strings)."""
    import xarray as xr

    from .._version import __version__

    n = res.mean.shape[1]
    names = list(names) if names is not None else [f"x{k + 1}" for k in range(n)]
    N = res.last.shape[0]
    extra = _arrays(res, series)
    coords = {"time": ensemble_times(series), "step": ("time", np.arange(series.n_steps + 1, dtype=np.int32)),
              "particle": np.arange(N, dtype=np.int32), "component": np.asarray(names, dtype=str),
              "observed": np.asarray(series.names, dtype=str)}
    dv: dict[str, Any] = {
        "mean": (("time", "component"), res.mean, {"long_name": "ensemble mean"}),
        "std": (("time", "component"), res.std, {"long_name": "ensemble standard deviation (ddof=1)"}),
        "last": (("particle", "component"), res.last, {"long_name": "the last analysis ensemble"}),
        "observations": (("time", "observed"), extra["observations"],
                         {"long_name": "observations (NaN: none; none at the initial time)"}),
        "assimilated": (("time",), extra["assimilated"],
                        {"long_name": "an observation was assimilated at this time (False: forecast only)"}),
        "seconds": (("time",), extra["seconds"], {"long_name": "wall seconds of the analysis", "units": "s"}),
    }
    if res.particles is not None:
        dv["particles"] = (("time", "particle", "component"), res.particles,
                           {"long_name": "ensemble (index 0 of time: the initial ensemble)"})
    if res.forecasts is not None:
        fc = np.full((series.n_steps + 1,) + res.forecasts.shape[1:], np.nan)
        fc[1:] = res.forecasts
        dv["forecasts"] = (("time", "particle", "component"), fc, {"long_name": "forecast ensemble"})
    ds = xr.Dataset({k: xr.Variable(d, v, attrs=a) for k, (d, v, a) in dv.items()}, coords=coords)
    ds["time"].attrs["long_name"] = (f"time (from {series.time_name!r}; index 0 the initial ensemble, one interval "
                                     "before the first observation)" if series.time_name else
                                     "time step (0: the initial ensemble, 1..T: the observation rows)")
    cfg = dict(config or {})
    attrs: dict[str, Any] = {}
    for k, v in cfg.items():       # one level flattened (model_params, filter_params, ...); deeper as JSON
        for k2, v2 in (v.items() if isinstance(v, dict) else [(None, v)]):
            attrs[k if k2 is None else f"{k}_{k2}"] = _attr(v2)
    attrs.update({"title": f"genfilter assimilate: {res.filter} on {res.model}", "genfilter_version": __version__,
                  "model": str(res.model), "filter": str(res.filter), "n_particles": int(N),
                  "n_steps": int(series.n_steps), "n_missing": int(series.missing.sum()),
                  "observations_file": series.source, "created": _time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                  "config": json.dumps(json_ready(cfg), sort_keys=True)})
    ds.attrs.update(attrs)
    return ds


def _attr(v):
    """A NetCDF attribute value: numbers and strings as they are, bools as 0/1, None as "none",
    anything else as JSON."""
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (int, float, str, np.integer, np.floating)):
        return v
    if v is None:
        return "none"
    return json.dumps(json_ready(v), sort_keys=True)


def write_ensembles(res, series: ObservationSeries, path, *, config: Mapping[str, Any] | None = None,
                    names: Sequence[str] | None = None, engine: str | None = None) -> Path:
    """Write :func:`to_dataset` to ``path`` (.nc; xarray picks netCDF4, h5netcdf or scipy) and
    return it; where xarray is missing, the same arrays go to ``path`` with suffix ``.npz``."""
    path = Path(path)
    try:
        import xarray  # noqa: F401
    except ImportError:
        out = path.with_suffix(".npz")
        n = res.mean.shape[1]
        arrays = {"time": ensemble_times(series), "component": np.asarray(names or [f"x{k + 1}" for k in range(n)]),
                  "observed": np.asarray(series.names), "mean": res.mean, "std": res.std, "last": res.last,
                  **_arrays(res, series)}
        if res.particles is not None:
            arrays["particles"] = res.particles
        np.savez(out, **arrays, config=np.asarray(json.dumps(json_ready(dict(config or {})))))
        return out
    ds = to_dataset(res, series, config=config, names=names)
    ds.to_netcdf(path, engine=engine)   # bool variables are stored as int8 and read back as bool
    return path


def write_record(res, series: ObservationSeries, path, *, config: Mapping[str, Any],
                 names: Sequence[str] | None = None, extra: Mapping[str, Any] | None = None) -> Path:
    """The JSON record of an assimilation: config, times, per-step seconds, the assimilated mask,
    means and stds (T+1 rows, the initial ensemble first) and the filter's per-step info
    (NaN written as null)."""
    n = res.mean.shape[1]
    rec = {"status": "ok", "config": dict(config), "n_steps": series.n_steps,
           "n_missing": int(series.missing.sum()),
           "time": ensemble_times(series), "components": list(names or [f"x{k + 1}" for k in range(n)]),
           "observed": list(series.names),
           "seconds": res.seconds, "assimilated": res.assimilated,
           "mean": res.mean, "std": res.std, "info": res.info, **dict(extra or {})}
    path = Path(path)
    path.write_text(json.dumps(json_ready(rec), indent=1))
    return path


# -- the figure ------------------------------------------------------------------------------------------
def density_figure(res, series: ObservationSeries, path, *, model: StateSpaceModel | None = None,
                   names: Sequence[str] | None = None, max_rows: int = 8, max_obs_rows: int = 4, bins: int = 60,
                   title: str | None = None, return_figure: bool = False):
    """Each state coordinate's ensemble density over time (a heat map; mean +/- 1 and 2 sd bands
    where no ensembles were kept), with the observations overlaid: on the state panel of the
    coordinate a component measures directly (:func:`observed_coordinates`), else on their own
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
