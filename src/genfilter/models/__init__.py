"""State-space models and their registry: ``gf.models.make(name, **params)``.

Adding a model: subclass :class:`StateSpaceModel` (or call :func:`from_functions`) and, to make
it reachable by name from the CLI, ``register("my-model", factory)``.
"""
from __future__ import annotations

from typing import Callable

from .gaussian import AdditiveGaussianObservation
from .base import FunctionModel, StateSpaceModel, from_functions, standard_normal
from .linear_gaussian import LinearGaussian
from .lorenz63 import Lorenz63, lorenz63, lorenz63_euler
from .lorenz96 import Lorenz96
from .quadratic import Quadratic

__all__ = ["StateSpaceModel", "FunctionModel", "from_functions", "standard_normal", "make", "register",
           "available", "check_params", "Quadratic", "Lorenz63", "Lorenz96", "LinearGaussian",
           "AdditiveGaussianObservation"]

_REGISTRY: dict[str, Callable[..., StateSpaceModel]] = {
    "quadratic": Quadratic,
    "lorenz63": lorenz63,
    "lorenz63-euler": lorenz63_euler,
    "linear-gaussian": LinearGaussian,
    "lorenz96": Lorenz96,
}


def register(name: str, factory: Callable[..., StateSpaceModel]) -> None:
    """Make ``factory(**params)`` reachable as ``make(name, **params)`` and from the CLI.

    Parameters
    ----------
    name : str
        The model's name (an existing name is replaced).
    factory : callable
        A :class:`StateSpaceModel` subclass or a function returning a model.
    """
    _REGISTRY[name] = factory


def available() -> list[str]:
    """The names of the registered models.

    Returns
    -------
    list of str
        Sorted.
    """
    return sorted(_REGISTRY)


def check_params(factory: Callable, params: dict, label: str) -> None:
    """Refuse parameters that ``factory`` does not take.

    Nothing is checked where the factory accepts ``**kwargs`` or has no signature.

    Parameters
    ----------
    factory : callable
        A model class or factory.
    params : dict
        The keyword arguments to be passed.
    label : str
        The model's name in the error message.

    Raises
    ------
    ValueError
        A parameter the factory does not take; the message lists those it does.
    """
    import inspect

    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):  # pragma: no cover - builtins
        return
    if any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values()):
        return
    unknown = sorted(set(params) - set(sig.parameters))
    if unknown:
        known = ", ".join(k for k in sig.parameters if k != "self") or "none"
        raise ValueError(f"model {label!r} has no parameter(s) {', '.join(unknown)}; its parameters: {known}")


def make(name: str, **params) -> StateSpaceModel:
    """Build a registered model.

    Parameters
    ----------
    name : str
        A name from :func:`available` (``quadratic``, ``lorenz63``, ``lorenz96``, ...).
    **params
        The model's parameters (see its class).

    Returns
    -------
    StateSpaceModel

    Raises
    ------
    ValueError
        An unknown name, an unknown parameter or a bad value.
    """
    if name not in _REGISTRY:
        raise ValueError(f"unknown model {name!r}; available: {', '.join(available())}")
    factory = _REGISTRY[name]
    check_params(factory, params, name)
    if name.startswith("lorenz63") and "dim" in params:
        raise ValueError(f"model {name!r} has the fixed dimension 3; it takes no 'dim'")
    try:
        return factory(**params)
    except TypeError as exc:  # unknown keyword
        raise ValueError(f"model {name!r}: {exc}") from None
