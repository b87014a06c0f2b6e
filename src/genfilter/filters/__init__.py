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
from .base import Filter

__all__ = ["Filter", "NonFiniteError", "InversionError", "DivergenceError", "ExtrapolationWarning", "make", "register",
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
    """Make a filter class reachable as ``make(name, ...)``."""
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
    """Names of the filters that can be made, in the paper's order."""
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
    """Build a filter. ``preset`` loads shipped or tuned hyper-parameters (``genfilter.presets``);
    ``overrides`` set any hyper-parameter; unknown names or bad values raise ``ValueError``."""
    cls = get_class(name)
    if "budget" in overrides and not cls.has_budget:
        raise ValueError(f"filter {name!r} has no online budget (budget applies to learned filters only)")
    params = None
    if preset is not None:
        from ..presets import load_preset
        params = load_preset(name, preset, cls.Params)
    return cls(device=device, seed=seed, params=params, **overrides)
