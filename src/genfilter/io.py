"""Your own data in and out: observation series read from files, ensembles written to them.

Observation files are a table of time x observed components: CSV (a header names the
components; a ``time`` or ``t`` column becomes the time coordinate), ``.npy`` ((T, m) or (T,))
or NetCDF (a variable ``observations`` over (time, component), the only data variable, or
1-D variables over one time dimension, one per component). A missing step is a row with every
component empty or NaN; a partly missing row is an error, since a model says how to observe all
of its components, not a subset. Every error is one line naming the file (and, for CSV, the line
and column).

Ensemble files (NetCDF through xarray; ``.npz`` where xarray is absent) hold one ``time``
dimension of length T+1: index 0 is the initial ensemble, before the first observation, at a time
one interval before it (0 when the file has no time column)::

    from genfilter.io import read_observations, write_ensembles
    from genfilter.models.loading import load_model
    model = load_model("examples/own_data/model.py:Pendulum", {"dt": 0.1})
    series = read_observations("examples/own_data/observations.csv", model.dim_y)
    res = gf.assimilate(model, gf.filters.make("enkf"), series.values, n_particles=500)
    write_ensembles(res, series, "out/ensembles.nc", config={...})
"""
from __future__ import annotations

import csv
import json
import math
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ._validate import first_partial_row

__all__ = ["ObservationSeries", "read_observations", "read_initial_ensemble", "ensemble_times", "to_dataset",
           "write_ensembles", "json_ready"]

_MISSING = {"", "nan", "na", "n/a", "null", "none", "-"}
_TIME_NAMES = ("time", "t")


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


def _increasing(path, t: np.ndarray, name: str) -> None:
    """A time coordinate (numbers or datetimes) that is defined everywhere and strictly increasing, as the CSV
    reader requires of its time column; else one line naming the index."""
    where = f"time coordinate {name!r}"
    if t.dtype.kind not in "iufM":
        _fail(path, where, f"holds {t.dtype} values, not numbers or dates")
    bad = np.isnat(t) if t.dtype.kind == "M" else ~np.isfinite(t)
    if bad.any():
        _fail(path, f"{where}, index {int(np.argmax(bad))}", "the time is missing or not finite")
    if len(t) > 1:
        down = np.diff(t) <= (np.timedelta64(0) if t.dtype.kind == "M" else 0)
        if down.any():
            i = int(np.argmax(down)) + 1
            _fail(path, f"{where}, index {i}", f"time {t[i]} is not after the previous one, {t[i - 1]}; "
                                                "times must increase")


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
            _increasing(path, t, time_name)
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

    from ._version import __version__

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


def json_ready(v: Any) -> Any:
    """A strict-JSON copy of ``v``: numpy values as Python ones, NaN and inf as None, tuples as lists, other
    objects as their str (shared by the ensemble files, the assimilation records and the tuning studies)."""
    import numpy as np

    if isinstance(v, dict):
        return {str(k): json_ready(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_ready(x) for x in v]
    if isinstance(v, np.ndarray):
        return json_ready(v.tolist())
    if isinstance(v, np.generic):
        return json_ready(v.item())
    if isinstance(v, float) and not math.isfinite(v):
        return None            # strict JSON has no NaN
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)
