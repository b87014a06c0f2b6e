"""The result store: one JSON record per run, ``<folder>/runs/<hash>.json``, named by the hash of
the run's resolved configuration (:meth:`RunSpec.config`).

Records are written atomically (temporary file in the same folder, flushed, then renamed), so an
interrupted sweep leaves only complete records, and a second invocation skips the runs already
stored. A failed run is a record too (``"status": "failed"`` with its reason and traceback),
never a hole; it is redone on the next invocation. A file that is not a readable record of ours
(truncated, foreign) is reported by name and its run redone, never a traceback. While a run is
computed, ``runs/<hash>.lock`` (pid and host) tells another process on the same store to wait for it.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import time
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

from ..io import ObservationSeries, ensemble_times, json_ready

__all__ = ["config_hash", "ResultStore", "RECORD_SCHEMA", "write_record", "json_ready"]

RECORD_SCHEMA = 2
REQUIRED = ("status", "hash", "filter")


def config_hash(config: dict[str, Any]) -> str:
    """A short stable hash of a JSON-serialisable configuration."""
    text = json.dumps(config, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class ResultStore:
    """A folder of run records ``<folder>/runs/<hash>.json``, written atomically.

    ``problems`` lists ``(path, reason)`` for every unreadable or foreign file met while reading.

    Parameters
    ----------
    folder : str or os.PathLike
        The store's folder (created on the first write).
    """

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        self.runs = self.folder / "runs"
        self.problems: list[tuple[Path, str]] = []

    def path(self, key: str) -> Path:
        """The file of the record with hash ``key``.

        Parameters
        ----------
        key : str

        Returns
        -------
        pathlib.Path
        """
        return self.runs / f"{key}.json"

    def read(self, path: Path) -> dict[str, Any] | None:
        """Read one record file.

        Parameters
        ----------
        path : pathlib.Path

        Returns
        -------
        dict or None
            The record, or None (and an entry in ``problems``) if the file is not one of ours.
        """
        try:
            rec = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            self._problem(path, f"unreadable ({type(exc).__name__}: {str(exc)[:80]})")
            return None
        if not isinstance(rec, dict) or any(k not in rec for k in REQUIRED):
            self._problem(path, "not a genfilter run record (missing " +
                          ", ".join(k for k in REQUIRED if not isinstance(rec, dict) or k not in rec) + ")")
            return None
        return rec

    def _problem(self, path: Path, reason: str) -> None:
        if all(p != Path(path) for p, _ in self.problems):
            self.problems.append((Path(path), reason))

    def get(self, key: str) -> dict[str, Any] | None:
        """The record with hash ``key``.

        Parameters
        ----------
        key : str

        Returns
        -------
        dict or None
            None where there is none, or it cannot be read.
        """
        p = self.path(key)
        return self.read(p) if p.exists() else None

    def has(self, key: str) -> bool:
        """Whether a successful record with hash ``key`` exists (failed and damaged ones are redone).

        Parameters
        ----------
        key : str

        Returns
        -------
        bool
        """
        rec = self.get(key)
        return rec is not None and rec.get("status") == "ok" and rec.get("hash") == key

    def check_writable(self) -> None:
        """Create ``runs/`` if needed and prove it writable, before any work.

        Raises
        ------
        ValueError
            One line naming the folder and why it cannot be written.
        """
        try:
            self.runs.mkdir(parents=True, exist_ok=True)
            probe = self.runs / f".write-test-{os.getpid()}"
            probe.write_text("")
            probe.unlink()
        except OSError as exc:
            raise ValueError(f"the result store {str(self.runs)!r} is not a writable folder: "
                             f"{exc.strerror or exc}") from None

    def write(self, record: dict[str, Any]) -> Path:
        """Write a record atomically (a temporary file, flushed, then renamed).

        Parameters
        ----------
        record : dict
            A record that carries its ``hash``.

        Returns
        -------
        pathlib.Path
            Where it was written.
        """
        self.runs.mkdir(parents=True, exist_ok=True)
        p = self.path(record["hash"])
        tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
        text = json.dumps({"schema": RECORD_SCHEMA, **record}, indent=1, default=_jsonable, allow_nan=True)
        try:
            with open(tmp, "w") as fh:
                fh.write(text)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, p)
        except BaseException:
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
            raise
        return p

    def lock(self, key: str) -> bool:
        """Claim the run ``key`` for this process: ``runs/<key>.lock``, created exclusively, holds its pid
        and host; a lock left by a dead process of this host is reclaimed.

        Parameters
        ----------
        key : str

        Returns
        -------
        bool
            False where another live process holds the lock (it is computing that run).
        """
        path = self.runs / f"{key}.lock"
        for _ in range(3):
            try:
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                if not _stale(path):
                    return False
                with contextlib.suppress(OSError):
                    path.unlink()
                continue
            with os.fdopen(fd, "w") as fh:
                fh.write(f"{os.getpid()} {socket.gethostname()}\n")
            return True
        return False

    def unlock(self, key: str) -> None:
        """Release the lock of run ``key`` if this process holds it.

        Parameters
        ----------
        key : str
        """
        path = self.runs / f"{key}.lock"
        if _lock_owner(path) == (os.getpid(), socket.gethostname()):
            with contextlib.suppress(OSError):
                path.unlink()

    def particles_path(self, key: str) -> Path:
        """The file of the stored ensembles of the run with hash ``key``.

        Parameters
        ----------
        key : str

        Returns
        -------
        pathlib.Path
        """
        return self.runs / f"{key}.particles.npz"

    def write_particles(self, key: str, particles, truth=None) -> Path:
        """Store a run's ensembles beside its record (float32, compressed, atomic).

        Parameters
        ----------
        key : str
            The run's hash.
        particles : array_like
            Shape (T+1, N, n).
        truth : array_like, optional
            Shape (T+1, n).

        Returns
        -------
        pathlib.Path
        """
        import numpy as np

        self.runs.mkdir(parents=True, exist_ok=True)
        p = self.particles_path(key)
        tmp = p.with_name(f".{p.stem}.{os.getpid()}.tmp.npz")
        np.savez_compressed(tmp, particles=np.asarray(particles, dtype=np.float32),
                            truth=np.asarray(truth if truth is not None else [], dtype=np.float64))
        os.replace(tmp, p)
        return p

    def read_particles(self, key: str):
        """The stored ensembles of a run.

        Parameters
        ----------
        key : str
            The run's hash.

        Returns
        -------
        numpy.ndarray or None
            Shape (T+1, N, n), float64; None if absent or unreadable.
        """
        import numpy as np

        p = self.particles_path(key)
        try:
            with np.load(p) as d:
                return d["particles"].astype(np.float64)
        except Exception:  # noqa: BLE001 - absent or damaged: the run is redone when needed
            return None

    def records(self, status: str | None = "ok") -> Iterator[dict[str, Any]]:
        """Every readable record, in file-name order.

        Parameters
        ----------
        status : str or None
            Only records of this status (``"ok"``, ``"failed"``); None for all.

        Yields
        ------
        dict
        """
        if not self.runs.exists():
            return
        for p in sorted(self.runs.glob("*.json")):
            rec = self.read(p)
            if rec is not None and (status is None or rec.get("status") == status):
                yield rec


def _lock_owner(path: Path) -> tuple[int, str] | None:
    """(pid, host) written in a lock file; None where it is absent or unreadable."""
    try:
        pid, host = path.read_text().split()
        return int(pid), host
    except (OSError, ValueError):
        return None


def _stale(path: Path, grace: float = 30.0) -> bool:
    """Whether a lock's process is gone: a dead pid of this host, or an unreadable lock older than ``grace``
    seconds (one being written is fresh). A lock of another host is never stale here."""
    owner = _lock_owner(path)
    if owner is None:
        try:
            return time.time() - path.stat().st_mtime > grace
        except OSError:
            return True
    pid, host = owner
    if host != socket.gethostname():
        return False
    if pid == os.getpid():
        return True     # this process's own leftover (an interrupted earlier call)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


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
