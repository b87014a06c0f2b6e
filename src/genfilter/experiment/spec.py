"""A run as data: :class:`RunSpec` is the full configuration of one run, and :func:`execute`
turns it into a JSON-ready record (its figures, or the reason it failed).

A record is identified by the hash of :meth:`RunSpec.config`, the *resolved* configuration:
the model's full parameters, the filter's full hyper-parameters (preset and overrides applied),
N, steps, seed, prior and the reference's method and size. Version, device and threads are
stored beside it but not hashed: a CPU and a GPU run of one spec are the same run.
"""
from __future__ import annotations

import functools
import os
import platform
import time
import traceback
import warnings
from dataclasses import asdict, dataclass, field
from typing import Any

from .._validate import check_int
from .store import config_hash

__all__ = ["RunSpec", "execute"]


@dataclass(frozen=True)
class RunSpec:
    """The full configuration of one run, by registered names; :func:`execute` runs it.

    Parameters
    ----------
    model, filter : str
        Registered names of a model and a filter.
    n_particles, n_steps, seed : int
        Ensemble size N (>= 2), analysis steps (None: the model's default) and seed.
    model_params, filter_params : dict
        Keyword arguments of the model and hyper-parameter overrides of the filter.
    preset, budget, device : str, int, str
        A hyper-parameter preset, an online budget level (learned filters), the filter's device.
    reference_size, prior : int, str
        The reference's size (None: the model's default); ``prior`` as in :func:`genfilter.run`.
    tag, save_particles : str, bool
        A free label; store the ensembles beside the record (neither is hashed).
    burn_in : int, optional
        A long run scored against the truth alone, averaged after ``burn_in`` cycles (None: scored).

    Raises
    ------
    ValueError
        A bad N, seed, step count, prior or burn-in.
    """

    model: str
    filter: str
    n_particles: int = 1000
    n_steps: int | None = None
    seed: int = 0
    model_params: dict = field(default_factory=dict)
    filter_params: dict = field(default_factory=dict)
    preset: str | None = None
    budget: int | None = None
    device: str = "cpu"
    reference_size: int | None = None
    prior: str = "filter"
    tag: str = ""
    save_particles: bool = False
    burn_in: int | None = None

    def __post_init__(self) -> None:
        check_int(self.n_particles, "n_particles (-N)", lo=2)
        check_int(self.seed, "seed", lo=0)
        if self.n_steps is not None:
            check_int(self.n_steps, "n_steps (--steps)", lo=1)
        if self.prior not in ("filter", "reference"):
            raise ValueError(f"prior must be 'filter' or 'reference', got {self.prior!r}")
        if self.burn_in is not None:
            check_int(self.burn_in, "burn_in", lo=0)
            if self.prior != "filter":
                raise ValueError("a long run (burn_in) has no reference to draw a prior from")

    @property
    def long_run(self) -> bool:
        """True for a run scored against the truth alone (no reference posterior)."""
        return self.burn_in is not None

    def build(self):
        """Make the model and the filter this spec describes (cheap: no training, no reference).

        Returns
        -------
        model : genfilter.models.StateSpaceModel
        flt : genfilter.filters.Filter
            Configured for the model's dimensions and N.
        """
        from .. import filters, models

        model = models.make(self.model, **self.model_params)
        kw = dict(self.filter_params)
        if self.budget is not None and filters.get_class(self.filter).has_budget:
            kw["budget"] = self.budget
        flt = filters.make(self.filter, device=self.device, seed=self.seed, preset=self.preset, **kw)
        flt.configure(model.dim_x, model.dim_y, self.n_particles)  # the hashed config holds the sized settings
        return model, flt

    def config(self, model=None, flt=None) -> dict[str, Any]:
        """Everything that changes the run's numbers, resolved: the configuration its hash keys.

        Parameters
        ----------
        model, flt : optional
            The spec's model and filter, when already built (else :meth:`build` is called).

        Returns
        -------
        dict
            JSON-ready: the model's config, the filter's keyed hyper-parameters, N, steps, seed,
            prior and the reference's method and size (or the burn-in of a long run).
        """
        from .. import reference as refmod

        if model is None or flt is None:
            model, flt = self.build()
        out = {"model": model.config(), "filter": flt.name, "params": flt.params.keyed(),
               "n_particles": int(self.n_particles),
               "n_steps": int(self.n_steps if self.n_steps is not None else model.n_steps),
               "seed": int(self.seed), "prior": self.prior}
        if self.long_run:
            out.update(reference=None, burn_in=int(self.burn_in))
        else:
            out["reference"] = {"method": refmod.method_for(model),
                                "size": refmod.resolved_size(model, self.reference_size)}
        return out

    def key(self) -> str:
        """The hash of :meth:`config`, under which the store files the record.

        Returns
        -------
        str
        """
        return config_hash(self.config())

    def reference_group(self, model=None) -> tuple:
        """The group of runs that share one truth and one reference.

        Parameters
        ----------
        model : genfilter.models.StateSpaceModel, optional
            The spec's model, when already built.

        Returns
        -------
        tuple
            Hashable; equal for specs whose truth and reference are the same.
        """
        import json

        from .. import reference as refmod

        if model is None:
            model = self.build()[0]
        n_steps = self.n_steps if self.n_steps is not None else model.n_steps
        if self.long_run:
            return (json.dumps(model.config(), sort_keys=True, default=str), "truth only", self.seed, n_steps)
        return (json.dumps(model.config(), sort_keys=True, default=str), refmod.fingerprint(model), self.seed,
                n_steps, refmod.resolved_size(model, self.reference_size))


@functools.lru_cache(maxsize=1)
def _cpu() -> dict[str, str]:
    """The processor's name (Linux: /proc/cpuinfo, else what the platform says) and the vector
    extensions PyTorch's and NumPy's kernels dispatch on; read once per process."""
    import numpy as np
    import torch

    name = ""
    try:
        with open("/proc/cpuinfo") as f:
            name = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "")
    except OSError:
        pass
    simd = getattr(getattr(np, "_core", None), "_multiarray_umath", None)
    found = {k for k, v in getattr(simd, "__cpu_features__", {}).items() if v}
    best = next((f for f in ("AVX512_SPR", "AVX512_ICL", "AVX512_SKX", "AVX512F", "AVX2", "SSE42") if f in found), "")
    return {"cpu": name or platform.processor() or platform.machine(),
            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(), "numpy_simd": best}


def environment(device: str, threads: int | None) -> dict[str, Any]:
    """Stored, not hashed: where and with what a record was made. The CPU's vector extensions are
    kept because they change floating-point rounding (PyTorch's and NumPy's kernels dispatch on
    them), which a chaotic model amplifies: the same key can then give another figure on another CPU."""
    import torch

    from .._version import __version__

    return {"version": __version__, "device": device, "threads": threads or torch.get_num_threads(),
            "torch": torch.__version__, "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "default"),
            "python": platform.python_version(), "host": platform.node(), **_cpu()}


def execute(spec: RunSpec, *, threads: int | None = None, keep: bool = False, reference: Any = True,
            progress=None) -> dict[str, Any]:
    """Run ``spec`` and describe it as a record; a failure is a record too, not an exception.

    KeyboardInterrupt is not caught: an interrupted run leaves no record.

    Parameters
    ----------
    spec : RunSpec
    threads : int, optional
        PyTorch threads for this run.
    keep : bool
        Also return the :class:`~genfilter.RunResult` under ``"result"`` (not JSON).
    reference : True or genfilter.reference.Reference
        True to compute (or load) the reference, or a precomputed one of this spec's truth.
    progress : callable, optional
        ``progress(step, n_steps)`` after each analysis.

    Returns
    -------
    dict
        ``{"status": "ok", ...figures}`` or ``{"status": "failed", "reason": ...}``, each with
        ``config`` (hashed), ``hash``, ``spec`` and ``environment``; ``warnings`` (see
        :func:`count_warnings`) where the run warned.
    """
    with warnings.catch_warnings(record=True) as caught:   # counted into the record, printed once by the caller
        warnings.filterwarnings("always", category=UserWarning)
        warnings.filterwarnings("always", category=RuntimeWarning)
        rec = _execute(spec, threads=threads, keep=keep, reference=reference, progress=progress)
    if caught:
        rec["warnings"] = count_warnings(caught)
    return rec


def count_warnings(caught: list) -> list[dict[str, Any]]:
    """Warnings grouped by category and place (a warning of every step is one entry), with the first
    message of each and how many times it came.

    Parameters
    ----------
    caught : list of warnings.WarningMessage

    Returns
    -------
    list of dict
        ``{"category", "message", "count"}`` in order of first appearance.
    """
    out: dict[tuple, dict[str, Any]] = {}
    for w in caught:
        key = (w.category.__name__, w.filename, w.lineno)
        if key in out:
            out[key]["count"] += 1
        else:
            out[key] = {"category": w.category.__name__, "message": str(w.message).splitlines()[0] if str(w.message)
                        else "", "count": 1}
    return list(out.values())


def _execute(spec: RunSpec, *, threads, keep, reference, progress) -> dict[str, Any]:
    from .._torch import set_threads
    from ..cycle import run

    if threads is not None:
        set_threads(threads)
    t0 = time.perf_counter()
    head: dict[str, Any] = {"spec": asdict(spec), "environment": environment(spec.device, threads)}
    try:
        model, flt = spec.build()
        config = spec.config(model, flt)
        head.update(config=config, hash=config_hash(config))
        if spec.long_run:
            rec = {**head, "status": "ok", **_long_run(spec, model, flt, progress),
                   "wall_seconds": time.perf_counter() - t0}
            return rec
        res = run(model, flt, n_particles=spec.n_particles, n_steps=spec.n_steps, seed=spec.seed,
                     reference=reference, reference_size=spec.reference_size, keep_particles=True,
                     prior=spec.prior, progress=progress)
    except Exception as exc:  # noqa: BLE001 - a failed run is a record with its reason
        step = getattr(locals().get("flt"), "step", None)
        return {**head, "status": "failed", "filter": spec.filter, "n_particles": spec.n_particles,
                "seed": spec.seed, "reason": f"{type(exc).__name__}: {exc}".splitlines()[0],
                "error_type": type(exc).__name__, "failed_step": step,
                "traceback": traceback.format_exc(limit=6), "wall_seconds": time.perf_counter() - t0}
    rec = {**head, "status": "ok", **res.to_record(), "wall_seconds": time.perf_counter() - t0}
    _trajectory_figures(rec, res, model)
    if spec.save_particles:
        rec["particles"] = res.particles.astype("float32")
    if keep:
        rec["result"] = res
    else:
        res.particles = None
    return rec


def _trajectory_figures(rec: dict, res, model) -> None:
    """Mode switching and analysis crossings per step (metrics.mode_switching, analysis_crossings), where the model
    says which coordinates' signs are its modes; beside the truth's own switching."""
    import numpy as np

    from .. import metrics

    coords = getattr(model, "mode_coordinates", None)
    if not coords or len(res.error) < 2 or not hasattr(metrics, "mode_switching"):
        return
    sw = metrics.mode_switching(res.particles, coords)
    cr = res.crossings if res.crossings is not None else metrics.path_crossings(res.particles, coords)
    tr = metrics.truth_switching(res.truth, coords)
    rec["switching_steps"], rec["crossings_steps"] = sw.tolist(), np.asarray(cr).tolist()
    rec["summary"].update(switching=float(np.mean(sw)), crossings=float(np.mean(cr)),
                          truth_switching=float(np.mean(tr)))


def _long_run(spec: RunSpec, model, flt, progress) -> dict[str, Any]:
    """A long run scored against its truth: per-cycle RMSE and spread of the analysis and forecast,
    their time averages after the burn-in (autocorrelation-corrected intervals), seconds per cycle.
    Only moments are kept, so 10^4 cycles hold no ensemble history."""
    import numpy as np

    from ..cycle import assimilate, simulate_observations

    n_steps = spec.n_steps if spec.n_steps is not None else model.n_steps
    if spec.burn_in >= n_steps - 1:
        raise ValueError(f"burn_in = {spec.burn_in} cycles leaves fewer than two of the {n_steps} cycles to average")
    truth, obs = simulate_observations(model, n_steps, spec.seed)
    res = assimilate(model, flt, obs, n_particles=spec.n_particles, seed=spec.seed, keep="moments", truth=truth,
                     progress=progress)
    stats = res.statistics(spec.burn_in)
    sec = res.seconds
    summary = {k.replace(".", "_"): v["mean"] for k, v in stats.items()}
    summary.update({f"{k.replace('.', '_')}_ci": v["ci"] for k, v in stats.items()},
                   rmse_a_n_eff=stats["rmse.a"]["n_eff"], spinup_seconds=float(sec[0]),
                   online_seconds=float(np.nanmean(sec[1:])) if len(sec) > 1 else float("nan"),
                   seconds_per_cycle=float(np.nanmean(sec)))
    return {"filter": flt.name, "model": model.name, "n_particles": spec.n_particles, "seed": spec.seed,
            "n_steps": n_steps, "burn_in": spec.burn_in, "summary": summary, "statistics": stats,
            "rmse": res.rmse.tolist(), "rmse_forecast": res.rmse_forecast.tolist(), "spread": res.spread.tolist(),
            "spread_forecast": res.spread_forecast.tolist(), "seconds": sec.tolist(),
            "info": {"filter": repr(flt), "model": model.config(), "device": getattr(flt, "device", "cpu")}}
