"""The result store: one JSON record per finished run, named by the hash of its configuration.

Records are written atomically (temporary file + rename), so an interrupted sweep leaves only
complete records and resumes by skipping configurations already stored. A failed run is a
record too (``"status": "failed"`` with its reason), never a hole.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Iterator

__all__ = ["config_hash", "ResultStore"]


def config_hash(config: dict[str, Any]) -> str:
    """A short stable hash of a JSON-serialisable configuration."""
    text = json.dumps(config, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class ResultStore:
    """A folder of run records ``<folder>/runs/<hash>.json``."""

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        self.runs = self.folder / "runs"

    def path(self, config: dict[str, Any]) -> Path:
        return self.runs / f"{config_hash(config)}.json"

    def has(self, config: dict[str, Any]) -> bool:
        """True if a successful record of this configuration exists (failed runs are retried)."""
        p = self.path(config)
        if not p.exists():
            return False
        try:
            return json.loads(p.read_text()).get("status") == "ok"
        except (OSError, ValueError):
            return False

    def write(self, config: dict[str, Any], record: dict[str, Any]) -> Path:
        self.runs.mkdir(parents=True, exist_ok=True)
        p = self.path(config)
        tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"config": config, **record}, indent=1, default=_jsonable))
        os.replace(tmp, p)
        return p

    def records(self, status: str | None = "ok") -> Iterator[dict[str, Any]]:
        if not self.runs.exists():
            return
        for p in sorted(self.runs.glob("*.json")):
            try:
                rec = json.loads(p.read_text())
            except (OSError, ValueError):
                continue
            if status is None or rec.get("status") == status:
                yield rec


def _jsonable(o: Any) -> Any:
    try:
        import numpy as np
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    return str(o)
