"""Shipped and tuned hyper-parameter presets.

A preset is a JSON file ``{"filters": {name: {"params": {...}, "expected": {...}, "source": "..."}}}``.
Shipped presets are the ``*.json`` files of this folder, written by ``genfilter tune preset``;
``preset`` is a shipped name or a path to a JSON file. ``expected`` records the scores a
preset reached when it was made (DAPPER's habit), so a user can see what to expect.
"""
from __future__ import annotations

import json
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

HERE = Path(__file__).resolve().parent

__all__ = ["load_preset", "preset_path", "read_preset", "write_preset_entry", "list_presets", "file_lock"]


def preset_path(preset: str) -> Path:
    """The file of ``preset``: itself when it names a JSON file (or any existing path), else the shipped one."""
    p = Path(preset)
    if p.suffix == ".json" or p.exists():
        return p
    return HERE / f"{preset}.json"


def read_preset(preset: str) -> dict[str, Any]:
    """The parsed JSON of ``preset``; ``ValueError`` when it is unknown or unreadable."""
    path = preset_path(preset)
    if not path.exists():
        shipped = sorted(q.stem for q in HERE.glob("*.json"))
        raise ValueError(f"unknown preset {preset!r}; shipped: {', '.join(shipped) or 'none'}, or give a JSON path")
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"preset {preset!r} ({path}) cannot be read: {exc}") from None
    _check_shape(data, f"preset {preset!r} ({path})")
    return data


_SHAPE = '{"filters": {NAME: {"params": {KEY: VALUE}, ...}}}'


def _kind(v: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(v), "a number")


def _check_shape(data: Any, what: str) -> None:
    """``ValueError`` (one line naming ``what`` and the expected shape) unless ``data`` is a preset."""
    if not isinstance(data, dict):
        raise ValueError(f"{what}: expected a JSON object {_SHAPE}, got {_kind(data)}")
    filters = data.get("filters", {})
    if not isinstance(filters, dict):
        raise ValueError(f"{what}: \"filters\" must be an object of filter entries {_SHAPE}, got {_kind(filters)}")
    for name, entry in filters.items():
        if not isinstance(entry, dict):
            raise ValueError(f"{what}: the entry of filter {name!r} must be an object with \"params\" {_SHAPE}, "
                             f"got {_kind(entry)}")
        if not isinstance(entry.get("params", {}), dict):
            raise ValueError(f"{what}: \"params\" of filter {name!r} must be an object of settings {_SHAPE}, "
                             f"got {_kind(entry['params'])}")


def load_preset(name: str, preset: str, params_cls) -> Any:
    """The validated ``params_cls`` record of filter ``name`` in ``preset``."""
    data = read_preset(preset).get("filters", {})
    if name not in data:
        raise ValueError(f"preset {preset!r} has no entry for filter {name!r} (has: {', '.join(sorted(data))})")
    return params_cls.from_overrides(data[name].get("params", {}))


@contextmanager
def file_lock(path: str | Path) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (through the sibling file ``PATH.lock``) for a read-modify-write
    that other processes may do at the same time (tuners of other filters, checks of other levels).
    The lock file stays: removing it would let a waiting process lock a file that a new one no longer sees."""
    import fcntl

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(path.suffix + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def write_preset_entry(path: str | Path, name: str, params: dict, expected: dict, source: str) -> None:
    """Add or replace one filter's entry in a preset file, atomically."""
    import os

    path = Path(path)
    with file_lock(path):
        data = json.loads(path.read_text()) if path.exists() else {"filters": {}}
        data.setdefault("filters", {})[name] = {"params": params, "expected": expected, "source": source}
        tmp = path.with_suffix(f"{path.suffix}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
        tmp.replace(path)


def list_presets() -> dict[str, dict[str, Any]]:
    """Every shipped preset: name -> its filters' entries."""
    import re

    def natural(p: Path) -> list:
        return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.stem)]

    return {p.stem: json.loads(p.read_text()).get("filters", {}) for p in sorted(HERE.glob("*.json"), key=natural)}
