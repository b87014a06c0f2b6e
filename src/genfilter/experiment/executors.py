"""Where runs execute: this process, a local process pool, or a Dask cluster.

Each pool runs :func:`~genfilter.experiment.spec.execute` on a spec and hands the record back to
the driver, which writes it: workers need no shared disk. Pools set one PyTorch thread per worker
(workers x threads <= cores) unless told otherwise.
"""
from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Iterator

from .spec import execute

__all__ = ["LocalPool", "DaskPool", "make_pool", "EXECUTORS"]

EXECUTORS = ("local", "dask")


def _init_worker(threads: int, parent: int) -> None:
    from .._torch import set_threads

    set_threads(threads)
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()


def _exit_with_parent(parent: int, every: float = 1.0) -> None:
    """A worker whose parent died (killed, or gone before it could stop the worker) exits within
    ``every`` seconds, instead of running its task on for a record nobody will write."""
    while os.getppid() == parent:
        time.sleep(every)
    os._exit(1)


class LocalPool:
    """``workers`` spawned processes on this machine (spawn: no forked PyTorch state)."""

    def __init__(self, workers: int, threads: int = 1) -> None:
        cores = os.cpu_count() or 1
        if workers * threads > cores:
            threads = max(1, cores // workers)
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_init_worker, initargs=(threads, os.getpid()))
        self.threads = threads

    def submit(self, spec, reference, keep: bool):
        return self.pool.submit(execute, spec, threads=self.threads, keep=keep, reference=reference)

    def completed(self, futures) -> Iterator[Any]:
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            yield from done

    def close(self, cancel: bool = False) -> None:
        """Shut the pool down; ``cancel`` (an interrupt or SIGTERM) also stops the runs in progress, whose
        records are not written, so that no worker outlives the command (a rerun redoes those runs)."""
        if cancel:
            # the executor keeps its worker processes in ``_processes`` (pid -> Process, CPython 3.8-3.13);
            # shutdown() alone lets a running task finish first, possibly hours later, and drops the
            # executor's reference to that dict (not the dict). A worker started meanwhile is caught by
            # the next pass and, failing that, exits with this process (_exit_with_parent)
            processes = getattr(self.pool, "_processes", None) or {}
            self.pool.shutdown(wait=False, cancel_futures=True)
            for _ in range(3):
                workers = [proc for proc in list(processes.values()) if proc.is_alive()]
                if not workers:
                    break
                for proc in workers:
                    proc.terminate()
                for proc in workers:
                    proc.join(timeout=5)
            return
        self.pool.shutdown(wait=True)


class DaskPool:
    """A Dask distributed cluster: ``scheduler`` ``tcp://HOST:PORT`` of a running one (e.g. started by
    dask-jobqueue on SLURM/PBS), or None to start a ``LocalCluster`` of ``workers`` processes."""

    def __init__(self, workers: int, threads: int = 1, scheduler: str | None = None) -> None:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise ValueError("the dask executor needs dask and distributed: pip install 'genfilter[dask]' "
                             "(or bash setup.sh --dask)") from None
        self.cluster = None
        if scheduler:
            try:
                self.client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise ValueError(f"cannot reach the Dask scheduler {scheduler!r}: {exc}") from None
        else:
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None)
            self.client = Client(self.cluster)
        self.threads = threads
        self._scattered: dict[int, Any] = {}

    def submit(self, spec, reference, keep: bool):
        key = id(reference)
        if reference is not None and key not in self._scattered:   # one copy of each reference per cluster
            self._scattered[key] = self.client.scatter(reference, broadcast=False)
        ref = self._scattered.get(key, reference)
        return self.client.submit(execute, spec, threads=self.threads, keep=keep, reference=ref, pure=False)

    def completed(self, futures) -> Iterator[Any]:
        from dask.distributed import as_completed

        yield from as_completed(list(futures))

    def close(self, cancel: bool = False) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_pool(executor: str, workers: int, threads: int | None, scheduler: str | None):
    """Make the pool that runs specs: local processes (``"local"``) or a Dask cluster (``"dask"``).

    Parameters
    ----------
    executor : {"local", "dask"}
    workers : int
        Number of worker processes.
    threads : int or None
        PyTorch threads per worker (None: 1).
    scheduler : str or None
        A Dask scheduler address (``"dask"`` only; None starts a local cluster).

    Returns
    -------
    LocalPool or DaskPool

    Raises
    ------
    ValueError
        An unknown executor, a scheduler without ``"dask"``, Dask not installed or its scheduler
        out of reach.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    if executor == "dask":
        return DaskPool(workers, threads or 1, scheduler)
    if scheduler:
        raise ValueError("--scheduler applies to --executor dask only")
    return LocalPool(workers, threads or 1)
