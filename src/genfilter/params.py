"""Validated, keyword-only hyper-parameter records.

Every filter declares its hyper-parameters as a frozen dataclass deriving from :class:`Params`,
each field made with :func:`param`, which records the allowed range or choices. Construction
validates every value, so a bad override fails at ``gf.filters.make`` with a ``ValueError`` that
names the parameter and what is allowed, never deep inside training.

Here too is the one parser of the command line's ``key=value`` options (``--set``, ``--model-param``,
``tune --space``): :func:`parse_pairs` splits them (a missing ``=``, an empty key or a repeated key
is refused), :func:`parse_value` types a value against a :class:`Params` field and
:func:`parse_scalar` reads an untyped one. Booleans are ``true``/``false`` or ``1``/``0``, in any case.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

__all__ = ["Params", "param", "like", "parse_bool", "parse_pairs", "parse_scalar", "parse_params", "parse_value",
           "parse_settings", "Dim", "log_range", "linear_range", "int_range", "choice"]


_NO_VALUE = object()


def param(default: Any, *, lo: float | None = None, hi: float | None = None,
          choices: Sequence[Any] | None = None, doc: str = "", keyless_default: bool = False,
          keyless_value: Any = _NO_VALUE) -> Any:
    """A dataclass field with its validation rule: numeric range ``[lo, hi]`` or ``choices``.

    ``keyless_default``: a setting added after result stores were made; at its default (the
    behaviour of before) :meth:`Params.keyed` leaves it out, so the runs of those stores keep their keys.
    ``keyless_value``: the same for a setting whose default has since changed: left out of the key while
    it holds this value (the behaviour of the stored runs), kept in it at any other, the new default
    included, so that runs at the new default never take the old runs' keys.
    """
    keyless = default if keyless_default else keyless_value
    md = {"lo": lo, "hi": hi, "choices": choices, "doc": doc}
    if keyless is not _NO_VALUE:
        md["keyless_value"] = keyless
    return dataclasses.field(default=default, metadata=md)


def like(cls: type, name: str, default: Any, *, doc: str | None = None) -> Any:
    """A field with the validation rule (and doc) of ``cls.name`` and a new ``default``: how a
    subclass retunes an inherited hyper-parameter without restating its range."""
    md = {f.name: f for f in dataclasses.fields(cls)}[name].metadata
    return param(default, lo=md.get("lo"), hi=md.get("hi"), choices=md.get("choices"),
                 doc=md.get("doc", "") if doc is None else doc, keyless_value=md.get("keyless_value", _NO_VALUE))


def _allowed(f: dataclasses.Field) -> str:
    md = f.metadata
    if md.get("choices") is not None:
        return "one of " + ", ".join(repr(c) for c in md["choices"])
    lo, hi = md.get("lo"), md.get("hi")
    kind = "an integer" if isinstance(f.default, bool) is False and isinstance(f.default, int) else "a number"
    if isinstance(f.default, bool):
        return "true or false"
    if lo is not None and hi is not None:
        return f"{kind} in [{lo}, {hi}]"
    if lo is not None:
        return f"{kind} >= {lo}"
    if hi is not None:
        return f"{kind} <= {hi}"
    return kind


@dataclasses.dataclass(frozen=True, kw_only=True)
class Params:
    """Base of every hyper-parameter record; validates all fields after construction."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            object.__setattr__(self, f.name, self._check(f, value))

    @classmethod
    def _check(cls, f: dataclasses.Field, value: Any) -> Any:
        md, default = f.metadata, f.default
        bad = ValueError(f"{cls._owner()}: parameter {f.name!r} = {value!r} is invalid; "
                         f"allowed: {_allowed(f)}")
        if md.get("choices") is not None:
            if value not in md["choices"]:
                raise bad
            return value
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise bad
            return value
        if isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value):
                raise bad
            value = int(value)
        elif isinstance(default, float):
            infinite_ok = md.get("hi") == math.inf and value == math.inf     # e.g. an unbounded radius
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not (math.isfinite(value) or infinite_ok):
                raise bad
            value = float(value)
        lo, hi = md.get("lo"), md.get("hi")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise bad
        return value

    @classmethod
    def _owner(cls) -> str:
        return getattr(cls, "owner", cls.__name__)

    @classmethod
    def from_overrides(cls, overrides: Mapping[str, Any], base: "Params | None" = None) -> "Params":
        """Build from ``base`` (or the defaults) with ``overrides``; unknown names raise ``ValueError``."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"{cls._owner()}: unknown parameter(s) {', '.join(map(repr, unknown))}; "
                             f"known: {', '.join(sorted(names))}")
        start = dataclasses.asdict(base) if base is not None else {}
        start.update(overrides)
        return cls(**start)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def keyed(self) -> dict[str, Any]:
        """:meth:`as_dict` without the settings that hold their ``keyless_value`` (see :func:`param`): what
        a run's key hashes, so that a setting added later does not change the keys of the runs made before it."""
        out = self.as_dict()
        for f in dataclasses.fields(self):
            if "keyless_value" in f.metadata and out[f.name] == f.metadata["keyless_value"]:
                del out[f.name]
        return out

    def replace(self, **changes: Any) -> "Params":
        return type(self).from_overrides(changes, base=self)

    @classmethod
    def describe(cls) -> list[tuple[str, Any, str, str]]:
        """(name, default, allowed, doc) for every parameter: used by ``genfilter`` help output."""
        return [(f.name, f.default, _allowed(f), f.metadata.get("doc", ""))
                for f in dataclasses.fields(cls)]


# -- key=value options: --set, --model-param, tune --space (one parser for all) ---------------------
TRUE_WORDS = ("true", "1")
FALSE_WORDS = ("false", "0")


def parse_bool(text: str) -> bool:
    """``true`` or ``1`` -> True, ``false`` or ``0`` -> False (case-insensitive, outer spaces ignored).

    Raises
    ------
    ValueError
        Any other word (yes/no/on/off included).
    """
    low = str(text).strip().lower()
    if low in TRUE_WORDS or low in FALSE_WORDS:
        return low in TRUE_WORDS
    raise ValueError(f"cannot read {text!r} as a boolean; write true or false (or 1 or 0)")


def parse_pairs(items: Sequence[str] | None, what: str = "--set") -> dict[str, str]:
    """Split ``key=value`` strings at their first ``=``: ``["a=1", "b=x=y"]`` -> ``{"a": "1", "b": "x=y"}``.

    Keys lose their outer spaces; values are kept as written.

    Raises
    ------
    ValueError
        One line naming ``what`` and the item: a missing ``=``, an empty key, or a key given twice.
    """
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, text = str(item).partition("=")
        key = key.strip()
        if not sep:
            raise ValueError(f"{what} expects key=value, got {item!r}")
        if not key:
            raise ValueError(f"{what} {item!r}: the key before '=' is empty")
        if key in out:
            raise ValueError(f"{what}: key {key!r} is given twice")
        out[key] = text
    return out


def parse_scalar(text: str) -> Any:
    """An untyped value: bool (true/false), None (none/null), int, float, a JSON list, dict or string
    where it looks like one, else the text itself.

    ``"1"`` -> 1, ``"0.5"`` -> 0.5, ``"True"`` -> True, ``"[1, 2]"`` -> [1, 2], ``"rk4"`` -> "rk4". The
    digits 1 and 0 stay integers here; they read as booleans only where the target is a boolean
    (:func:`parse_value`).
    """
    s = str(text).strip()
    low = s.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    for conv in (int, float):
        try:
            return conv(s)
        except ValueError:
            pass
    if s[:1] in "[{\"":
        try:
            return json.loads(s)
        except json.JSONDecodeError:
            pass
    return text


def parse_params(items: Sequence[str] | None, what: str = "--model-param") -> dict[str, Any]:
    """``["dt=0.1", "names=[1,2]"]`` -> ``{"dt": 0.1, "names": [1, 2]}``, each value by :func:`parse_scalar`.

    Raises
    ------
    ValueError
        As :func:`parse_pairs`, and for a key that is not a Python identifier.
    """
    out: dict[str, Any] = {}
    for key, text in parse_pairs(items, what).items():
        if not key.isidentifier():
            raise ValueError(f"{what} {key}={text}: {key!r} is not a parameter name")
        out[key] = parse_scalar(text)
    return out


def parse_settings(cls: type[Params], items: Sequence[str] | None, what: str = "--set") -> dict[str, Any]:
    """``key=value`` strings (repeated ``--set`` options) -> a dict typed against ``cls`` by :func:`parse_value`.

    Raises
    ------
    ValueError
        As :func:`parse_pairs`, for a key ``cls`` does not have, or a value of the wrong type.
    """
    return {key: parse_value(cls, key, text) for key, text in parse_pairs(items, what).items()}


def parse_value(cls: type[Params], name: str, text: str) -> Any:
    """Convert the string ``text`` (from ``--set name=text``) to the type of ``cls.name``.

    A named choice is taken as written; a boolean reads :func:`parse_bool`'s words; an integer
    accepts an integral float (``1e3``).

    Raises
    ------
    ValueError
        An unknown ``name``, or a ``text`` that is not of the parameter's type.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if name not in fields:
        raise ValueError(f"{cls._owner()}: unknown parameter {name!r}; known: {', '.join(sorted(fields))}")
    default = fields[name].default
    choices = fields[name].metadata.get("choices") or ()
    if text in choices:      # a named choice beside true/false ("auto")
        return text
    try:
        if isinstance(default, bool) or any(isinstance(c, bool) for c in choices):
            return parse_bool(text)
        if isinstance(default, int):
            return int(float(text)) if float(text) == int(float(text)) else float(text)
        if isinstance(default, float):
            return float(text)
    except ValueError:
        kind = _allowed(fields[name]) if choices else type(default).__name__
        raise ValueError(f"{cls._owner()}: parameter {name!r}: cannot read {text!r} as {kind}") from None
    return text


# -- search spaces (the tuning procedure's data, declared beside each filter's Params) -------------
KINDS = ("log", "linear", "int", "int-log", "choice")


@dataclass(frozen=True)
class Dim:
    """One searched hyper-parameter: ``kind`` is "log" or "linear" (floats in [lo, hi]), "int" or
    "int-log" (integers in [lo, hi]) or "choice" (one of ``choices``)."""

    kind: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple = ()

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"search-space kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.kind == "choice":
            if not self.choices:
                raise ValueError("a 'choice' dimension needs at least one choice")
        elif self.lo is None or self.hi is None or not self.lo <= self.hi or \
                (self.kind in ("log", "int-log") and self.lo <= 0):
            raise ValueError(f"a {self.kind!r} dimension needs 0 < lo <= hi (log) or lo <= hi, "
                             f"got lo={self.lo!r}, hi={self.hi!r}")

    def suggest(self, trial: Any, name: str) -> Any:
        """Draw this dimension from an Optuna ``trial`` (duck-typed: no import of Optuna here)."""
        if self.kind == "choice":
            return trial.suggest_categorical(name, list(self.choices))
        if self.kind in ("int", "int-log"):
            return trial.suggest_int(name, int(self.lo), int(self.hi), log=self.kind == "int-log")
        return trial.suggest_float(name, float(self.lo), float(self.hi), log=self.kind == "log")

    def describe(self) -> str:
        if self.kind == "choice":
            return "choice:" + ",".join(str(c) for c in self.choices)
        return f"{self.kind}:{self.lo:g}:{self.hi:g}"

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "lo": self.lo, "hi": self.hi, "choices": list(self.choices)}

    @classmethod
    def parse(cls, text: str) -> "Dim":
        """``log:1e-4:1e-2``, ``int:1:4``, ``int-log:32:512``, ``linear:0:0.3`` or ``choice:a,b,c``."""
        kind, _, rest = text.partition(":")
        try:
            if kind == "choice":
                return cls("choice", choices=tuple(parse_scalar(c) for c in rest.split(",") if c != ""))
            lo, hi = rest.split(":")
            return cls(kind, float(lo), float(hi))
        except ValueError as exc:
            raise ValueError(f"cannot read search-space dimension {text!r} ({exc}); write e.g. log:1e-4:1e-2, "
                             "int:1:4, int-log:32:512, linear:0:0.3 or choice:0,0.001,0.01") from None


def log_range(lo: float, hi: float) -> Dim:
    """A float searched on a log scale in [lo, hi] (0 < lo)."""
    return Dim("log", lo, hi)


def linear_range(lo: float, hi: float) -> Dim:
    """A float searched uniformly in [lo, hi]."""
    return Dim("linear", lo, hi)


def int_range(lo: int, hi: int, *, log: bool = False) -> Dim:
    """An integer searched in [lo, hi], on a log scale with ``log=True``."""
    return Dim("int-log" if log else "int", lo, hi)


def choice(*options: Any) -> Dim:
    """One of ``options``."""
    return Dim("choice", choices=tuple(options))
