"""Filters and their registry: ``gf.filters.make(name, device=..., seed=..., **overrides)``.

Adding a filter is one new module with a :class:`Filter` (or :class:`LearnedFilter`) subclass
plus one line in ``_REGISTRY`` below (``"name": "module:Class"``), or, from user code,
``gf.filters.register("name", MyFilter)``. Modules are imported on first use, so the CLI starts
quickly and a filter's dependencies load only when it is made.
"""
from __future__ import annotations

import importlib
from typing import Any

from .._torch import resolve_device
from ..errors import DivergenceError, ExtrapolationWarning, InversionError, NonFiniteError
from .base import Filter, FilterParams

__all__ = ["Filter", "FilterParams", "NonFiniteError", "InversionError", "DivergenceError", "ExtrapolationWarning", "make", "register",
           "available", "get_class", "resolve_device"]

_REGISTRY: dict[str, Any] = {
    "enkf": "enkf:EnKF",
    "etkf": "etkf:ETKF",
    "letkf": "etkf:LETKF",
    "sir": "sir:SIR",
    "otf": "otf:OTF",
    "krf": "krf:KRF",
    "fmf": "interpolant:FMF",
    "sif-ode": "interpolant:SIFODE",
    "sif-sde": "interpolant:SIFSDE",
    "sbf": "sbf:SBF",
}


def register(name: str, cls: type[Filter]) -> None:
    """Make a filter class reachable as ``make(name, ...)`` (and by the CLI in the same process).

    Parameters
    ----------
    name : str
        The filter's name (an existing name is replaced).
    cls : type
        A :class:`Filter` subclass.

    Raises
    ------
    TypeError
        ``cls`` is not a :class:`Filter` subclass.
    """
    if not (isinstance(cls, type) and issubclass(cls, Filter)):
        raise TypeError("register() needs a Filter subclass")
    _REGISTRY[name] = cls


def _load(name: str) -> type[Filter] | None:
    entry = _REGISTRY[name]
    if isinstance(entry, str):
        module, cls = entry.split(":")
        try:
            mod = importlib.import_module(f"{__name__}.{module}")
        except ModuleNotFoundError as exc:
            if exc.name == f"{__name__}.{module}":
                return None  # not implemented yet in this build
            raise
        entry = _REGISTRY[name] = getattr(mod, cls)
    return entry


def available() -> list[str]:
    """The names of the filters that can be made.

    Returns
    -------
    list of str
        In the registry's order: the baselines, then the paper's filters, then registered ones.
    """
    return [n for n in _REGISTRY if _load(n) is not None]


def get_class(name: str) -> type[Filter]:
    """The class of a registered filter, imported on first use.

    Parameters
    ----------
    name : str
        A name from :func:`available`.

    Returns
    -------
    type
        The :class:`Filter` subclass.

    Raises
    ------
    ValueError
        An unknown name; the message lists the available ones.
    """
    if name not in _REGISTRY or _load(name) is None:
        raise ValueError(f"unknown filter {name!r}; available: {', '.join(available())}")
    return _load(name)


def make(name: str, *, device: str = "cpu", seed: int = 0, preset: str | None = None, **overrides: Any) -> Filter:
    """Build a filter by name.

    Parameters
    ----------
    name : str
        A name from :func:`available`.
    device : str
        ``"cpu"``, ``"cuda"``, ``"cuda:K"`` or ``"auto"``.
    seed : int
        Fixes every random draw of the filter.
    preset : str, optional
        A shipped preset's name or a JSON file of tuned hyper-parameters.
    **overrides
        Any hyper-parameter of the filter's ``Params``, by name (they win over the preset).

    Returns
    -------
    Filter

    Raises
    ------
    ValueError
        An unknown filter, preset, hyper-parameter or value; ``budget`` for a filter without one.
    """
    cls = get_class(name)
    if "budget" in overrides and not cls.has_budget:
        raise ValueError(f"filter {name!r} has no online budget (budget applies to learned filters only)")
    params = None
    if preset is not None:
        from ..presets import load_preset
        params = load_preset(name, preset, cls.Params)
    return cls(device=device, seed=seed, params=params, **overrides)
