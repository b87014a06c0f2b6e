"""The one driver behind ``compare``, ``bench`` (and sweeps): a list of :class:`RunSpec` in, one
record per run out, each written to the store the moment its run ends.

1. every spec is built and resolved first, so a bad value fails before any expensive work;
2. runs already stored (``status == "ok"`` under the same hash) are skipped, and a run that another
   process is computing on the same store (its lock, :meth:`ResultStore.lock`) is waited for;
3. runs sharing a truth (model, its parameters, seed, steps, reference size) share one reference,
   computed once in this process (and cached on disk);
4. the rest run in this process (``workers=1``) or in a pool of processes with one PyTorch thread
   each; a failed run is a record with its reason, and Ctrl-C loses only the runs in flight.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from .spec import RunSpec, execute
from .store import ResultStore, config_hash

__all__ = ["run_specs", "Event", "prepare"]

LOCK_POLL = 1.0   # seconds between looks at a run that another process is computing


@dataclass
class Event:
    """A progress event: ``kind`` is "reference", "start", "step", "queued", "done" or "skipped"; the
    counts are those at the time of the event."""

    kind: str
    spec: RunSpec | None = None
    record: dict | None = None
    done: int = 0
    failed: int = 0
    total: int = 0
    running: int = 0
    step: int = 0
    n_steps: int = 0
    elapsed: float = 0.0


@dataclass
class _Planned:
    spec: RunSpec
    key: str
    group: tuple
    model: Any


def prepare(specs: Sequence[RunSpec]) -> list[_Planned]:
    """Build and resolve every spec (``ValueError`` on the first bad one, naming it)."""
    from .. import reference as refmod
    from ..cycle import check_memory

    out = []
    for spec in specs:
        if not isinstance(spec, RunSpec):
            raise ValueError(f"expected RunSpec objects, got {type(spec).__name__}")
        model, flt = spec.build()
        n_steps = spec.n_steps if spec.n_steps is not None else model.n_steps
        if not spec.long_run:   # a long run keeps moments only and needs no reference
            check_memory(model, spec.n_particles, n_steps, False, refmod.resolved_size(model, spec.reference_size))
        why = flt.cannot_run(model.structure())
        if why:
            raise ValueError(f"filter {flt.name!r} cannot run on model {model.name!r}: it {why}")
        out.append(_Planned(spec, config_hash(spec.config(model, flt)), spec.reference_group(model), model))
    return out


def _reference(plan: _Planned, memo: dict, emit: Callable):
    """The shared reference of ``plan``'s group, computed once (progress as "reference" events)."""
    from .. import reference as refmod
    from ..cycle import check_memory, simulate_observations

    if plan.spec.long_run:
        return None
    if plan.group not in memo:
        spec, model = plan.spec, plan.model
        n_steps = spec.n_steps if spec.n_steps is not None else model.n_steps
        check_memory(model, spec.n_particles, n_steps, False, refmod.resolved_size(model, spec.reference_size))
        method = refmod.method_for(model)
        units = len(model.block_models() or []) if method == "block-sir" else (n_steps if method == "sir" else 1)
        emit("reference", spec, step=0, n_steps=units)
        _, obs = simulate_observations(model, n_steps, spec.seed)
        memo[plan.group] = refmod.compute(model, obs, size=spec.reference_size, seed=spec.seed,
                                          progress=lambda k: emit("reference", spec, step=k, n_steps=units))
        emit("reference", spec, step=units, n_steps=units)
    return memo[plan.group]


def _stored(store: ResultStore, plan: _Planned) -> bool:
    """Whether ``plan``'s run is stored, with its ensembles where a figure wants them."""
    return store.has(plan.key) and not (plan.spec.save_particles and not store.particles_path(plan.key).exists())


def run_specs(specs: Sequence[RunSpec], store: ResultStore | None = None, *, workers: int = 1,
              threads: int | None = None, keep: bool = False, executor: str = "local",
              scheduler: str | None = None, progress: Callable[[Event], None] | None = None) -> list[dict[str, Any]]:
    """Run ``specs`` and return their records in spec order; runs that share a truth share one
    reference, and those already in ``store`` come back with ``"skipped": True``.

    Parameters
    ----------
    specs, store : sequence of RunSpec, ResultStore
        The runs; where records are read from and written to (None: nothing is stored).
    workers, threads : int
        Worker processes; PyTorch threads of an in-process run (each worker uses ``threads or 1``).
    keep, progress : bool, callable
        Add each new run's :class:`~genfilter.RunResult` under ``"result"`` (in memory, not stored);
        called with an :class:`Event` as runs start, step and finish.
    executor, scheduler : str
        ``"local"`` (this process or a pool) or ``"dask"`` (the cluster at ``scheduler``, or a new one).

    Returns
    -------
    list of dict
        A record that could not be written keeps its result and says why under ``"unsaved"``.

    Raises
    ------
    ValueError
        A spec that cannot be built (named), a filter that cannot run on its model, a bad option.
    """
    from .._validate import check_int

    workers = check_int(workers, "workers", lo=1)
    if scheduler and executor != "dask":
        raise ValueError("--scheduler applies to --executor dask only")
    plans = prepare(specs)
    if store is not None:
        store.check_writable()
    records: dict[int, dict] = {}
    todo: list[int] = []
    first: dict[str, int] = {}      # a run listed twice (same hash) is computed once: its copies follow it
    copies: dict[int, int] = {}
    for i, plan in enumerate(plans):
        if plan.key in first:
            copies[i] = first[plan.key]
            continue
        first[plan.key] = i
        rec = store.get(plan.key) if store is not None and _stored(store, plan) else None
        if rec is not None:   # one run may serve several sweeps (same hash): label it by this spec
            records[i] = {**rec, "skipped": True, "tag": plan.spec.tag}
        else:
            todo.append(i)
    total, t0 = len(plans) - len(copies), time.perf_counter()
    counts = {"done": len(records), "failed": 0, "running": 0}

    def emit(kind, spec=None, record=None, **kw):
        if progress:
            progress(Event(kind, spec, record, counts["done"], counts["failed"], total, counts["running"],
                           elapsed=time.perf_counter() - t0, **kw))

    for i in records:
        emit("skipped", plans[i].spec, records[i])
    memo: dict = {}

    def finish(i: int, rec: dict) -> None:
        plan = plans[i]
        rec = {**rec, "hash": plan.key, "tag": plan.spec.tag}
        result = rec.pop("result", None)
        particles = rec.pop("particles", None)
        if store is not None:
            try:
                if particles is not None:
                    store.write_particles(plan.key, particles, rec.get("truth"))
                store.write(rec)
            except OSError as exc:   # the result stays in memory, and says where it could not go
                rec["unsaved"] = f"{store.path(plan.key)}: {exc.strerror or exc}"
        counts["done"] += 1
        counts["failed"] += rec["status"] != "ok"
        if result is not None:
            rec["result"] = result
        records[i] = rec
        if plan.key in held:
            store.unlock(plan.key)
            held.discard(plan.key)
        emit("done", plan.spec, rec)

    def compute(todo: list[int]) -> None:
        """Run the plans ``todo`` in this process or a pool, each record written as it ends."""
        if executor == "local" and (workers == 1 or len(todo) <= 1):
            from .._torch import set_threads

            if threads is not None:
                set_threads(threads)
            for i in todo:
                plan = plans[i]
                ref = _reference(plan, memo, emit)
                counts["running"] = 1
                emit("start", plan.spec)
                rec = execute(plan.spec, keep=keep, reference=ref,
                              progress=lambda k, T, s=plan.spec: emit("step", s, step=k, n_steps=T))
                counts["running"] = 0
                finish(i, rec)
        else:
            from .executors import make_pool

            pool = make_pool(executor, min(workers, max(1, len(todo))), threads, scheduler) if todo else None
            pending: dict = {}
            n_workers = min(workers, max(1, len(todo)))

            def collect(fut) -> None:
                i = pending.pop(fut)
                counts["running"] = min(n_workers, len(pending))
                try:
                    rec = fut.result()
                except Exception as exc:  # noqa: BLE001 - a worker that died is a failed run
                    spec = plans[i].spec
                    rec = {"status": "failed", "filter": spec.filter, "seed": spec.seed, "n_particles": spec.n_particles,
                           "reason": f"worker failed: {type(exc).__name__}: {exc}".splitlines()[0]}
                finish(i, rec)

            try:
                for i in sorted(todo, key=lambda i: str(plans[i].group)):   # one reference at a time, in the parent
                    ref = _reference(plans[i], memo, emit)
                    pending[pool.submit(plans[i].spec, ref, keep)] = i
                    counts["running"] = min(n_workers, len(pending))
                    emit("queued", plans[i].spec)
                    for fut in [f for f in pending if f.done()]:          # write what finished meanwhile
                        collect(fut)
                for fut in (pool.completed(list(pending)) if pending else ()):
                    collect(fut)
            except BaseException:
                if pool is not None:
                    pool.close(cancel=True)
                raise
            if pool is not None:
                pool.close()

    held: set[str] = set()      # the run locks this call holds (runs/<hash>.lock)

    def claim(ids: list[int]) -> list[int]:
        """Of ``ids``, those this process now computes; a run another process stored meanwhile is taken
        from the store, and one whose lock another live process holds is left for later."""
        mine = []
        for i in ids:
            key = plans[i].key
            if _stored(store, plans[i]):   # the other process stored it: use its record
                records[i] = {**store.get(key), "skipped": True, "waited": True, "tag": plans[i].spec.tag}
                counts["done"] += 1
                emit("skipped", plans[i].spec, records[i])
            elif store.lock(key):
                held.add(key)
                mine.append(i)
        return mine

    if store is None:
        compute(todo)
    else:
        try:
            busy = todo
            while busy:
                mine = claim(busy)
                busy = [i for i in busy if i not in records and i not in mine]
                compute(mine)
                if busy and not mine:
                    time.sleep(LOCK_POLL)
        finally:
            for key in held:
                store.unlock(key)
    for i, j in copies.items():
        records[i] = {**records[j], "tag": plans[i].spec.tag}
    return [records[i] for i in range(len(plans))]
