"""Loading a user's model: a built-in name, ``package.module:Class`` or ``path/to/file.py:Class``.

Also what the front ends read off a model: :func:`state_names` and :func:`observed_coordinates`.
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .base import StateSpaceModel

__all__ = ["load_model", "state_names", "observed_coordinates"]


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
    from . import check_params, make

    params = dict(params or {})
    spec = str(spec).strip()
    if ":" not in spec:
        if spec.endswith(".py"):
            raise ValueError(f"--model {spec!r}: name the class too, as {spec}:ClassName")
        try:
            return make(spec, **params)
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
    from .linear_gaussian import LinearGaussian
    from .lorenz63 import Lorenz63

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
