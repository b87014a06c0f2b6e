"""Filtering a series of observations (:func:`assimilate`) and a scored benchmark run (:func:`run`).

``run`` = simulate a truth and its observations, :func:`assimilate` them, score every analysis
against the reference. Random streams are split from one ``seed``: truth and
observations, the ensemble's forecast noise, the reference and the floor draws each get their own
generator, so changing the filter never changes the truth it is scored on, and ``assimilate`` on
the observations that ``run`` simulated gives the same ensembles. The filter keeps its own seed.

Every output of the model's functions is checked at every step (shape, type, finiteness), so a
wrong user model fails with its function and step named instead of broadcasting silently.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ._validate import check_array, check_int, first_partial_row
from .errors import DivergenceError
from .filters.base import Filter
from .metrics import aa_sw2, analysis_crossings, mode_weight_error, spread, time_average
from .models.base import (StateSpaceModel, checked_log_likelihood, checked_observe, checked_transition,
                           model_output)

__all__ = ["RunResult", "AssimilationResult", "run", "assimilate", "simulate_observations", "streams"]

KEEP = ("all", "moments", "last")


# -- checked calls of a model's functions (the helpers live with the model protocol) ------------------
_transition, _observe = checked_transition, checked_observe


def streams(seed: int) -> dict[str, np.random.Generator]:
    """The independent random streams of a run with ``seed``."""
    ss = np.random.SeedSequence(seed).spawn(4)
    return dict(zip(("truth", "ensemble", "floor", "spare"), (np.random.default_rng(s) for s in ss)))


def simulate_observations(model: StateSpaceModel, n_steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The truth (n_steps+1, n) and observations (n_steps, m) that ``run`` uses for ``seed``."""
    return model.simulate_truth(n_steps, streams(seed)["truth"])


# -- assimilating a given series ----------------------------------------------------------------------
@dataclass
class AssimilationResult:
    """The filter's ensembles for a series of observations; index 0 is the initial time.

    ``particles`` (T+1, N, n) with ``keep="all"`` (else None); ``last`` (N, n) always; ``mean`` and
    ``std`` (T+1, n) the ensemble mean and per-coordinate spread; ``forecasts`` (T, N, n) on request;
    ``assimilated`` (T,) False where the observation row was missing (NaN: forecast only);
    ``seconds`` (T,) wall seconds of each analysis (NaN where none); ``info`` the filter's
    diagnostics per step; ``spread`` and ``spread_forecast`` (T,) the root mean ensemble variance
    of each analysis and forecast; ``rmse`` and ``rmse_forecast`` (T,) of the analysis and forecast
    means against ``truth`` when one was given; ``weights`` the last ensemble's weights (a particle
    filter that has not resampled) or None. :meth:`statistics` gives their time averages.
    """

    observations: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    seconds: np.ndarray
    assimilated: np.ndarray
    last: np.ndarray
    particles: np.ndarray | None = None
    forecasts: np.ndarray | None = None
    info: list = field(default_factory=list)
    rmse: np.ndarray | None = None
    rmse_forecast: np.ndarray | None = None
    spread: np.ndarray | None = None
    spread_forecast: np.ndarray | None = None
    weights: np.ndarray | None = None
    filter: str = ""
    model: str = ""
    reference: Any = None
    error: np.ndarray | None = None   # aa-SW2 per step when reference=True

    @property
    def n_steps(self) -> int:
        return len(self.observations)

    def statistics(self, burn_in: int = 0) -> dict[str, dict]:
        """Time averages after ``burn_in`` steps (:func:`genfilter.metrics.time_average`, with an
        autocorrelation-corrected 95 % interval) of ``rmse.a``, ``rmse.f``, ``spread.a``, ``spread.f``
        (the RMSEs where a truth was given), as the data-assimilation literature reports them."""
        series = {"rmse.a": self.rmse, "rmse.f": self.rmse_forecast, "spread.a": self.spread,
                  "spread.f": self.spread_forecast}
        return {k: time_average(v, burn_in).as_dict() for k, v in series.items() if v is not None}


def _observation_rows(observations, dim_y: int) -> tuple[np.ndarray, np.ndarray]:
    """(T, m) float64 observations and the (T,) mask of rows present; a partly missing row raises."""
    obs = np.asarray(observations, dtype=np.float64)
    if obs.ndim == 1 and dim_y == 1:
        obs = obs[:, None]
    if obs.ndim != 2 or obs.shape[1] != dim_y:
        raise ValueError(f"observations must have shape (T, {dim_y}), got {obs.shape}")
    if len(obs) < 1:
        raise ValueError("observations must have at least one row (time step)")
    nan = np.isnan(obs)
    bad = first_partial_row(obs)
    if bad is not None:
        t = bad[0]
        raise ValueError(f"observation row {t} (step {t + 1}) is partly missing (NaN in some components); "
                         "a missing step is a row of NaN: this model does not declare how to observe a subset")
    if np.isinf(obs).any():
        raise ValueError("observations contain inf")
    return obs, ~nan.all(axis=1)


def _moments(x: np.ndarray, w: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Mean and per-coordinate std of an ensemble, weighted where the filter carries weights."""
    if w is None:
        return x.mean(0), x.std(0, ddof=1)
    mean = w @ x
    var = w @ (x - mean) ** 2 / max(1.0 - float(w @ w), 1e-12)
    return mean, np.sqrt(var)


def _cycle(model, flt, obs, present, x, rng, *, keep: str, keep_forecasts: bool, truth=None,
           restart: Callable[[int], np.ndarray] | None = None,
           after_step: Callable[[int, np.ndarray, np.ndarray], None] | None = None,
           progress: Callable[[int, int], None] | None = None) -> AssimilationResult:
    """The forecast-analysis cycle shared by :func:`assimilate` and :func:`run`.

    Each step: forecast, the filter's inflation (before the forecast's observations are
    simulated, so the pairs stay draws of one joint law), simulated observations, analysis.
    ``after_step(t, analysis, forecast)`` sees each step's two ensembles.
    """
    T, (N, n) = len(obs), x.shape
    ll = checked_log_likelihood(model) if model.has_likelihood else None
    particles = np.empty((T + 1, N, n)) if keep == "all" else None
    forecasts = np.empty((T, N, n)) if keep_forecasts else None
    mean, std = np.empty((T + 1, n)), np.empty((T + 1, n))
    sec, infos = np.full(T, np.nan), []
    rm, rm_f, sp, sp_f = (np.full(T, np.nan) for _ in range(4))
    if particles is not None:
        particles[0] = x
    mean[0], std[0] = _moments(x, flt.weights)
    for t in range(T):
        if restart is not None and t > 0:
            x = restart(t)
        x = _transition(model, x, rng, t + 1)
        x = xf = flt.inflate(x)
        if forecasts is not None:
            forecasts[t] = x
        mean_f, std_f = _moments(x, flt.weights)
        if present[t]:
            y = _observe(model, x, rng, t + 1)
            t0 = time.perf_counter()
            x = flt.assimilate(x, y, obs[t], ll)
            sec[t] = time.perf_counter() - t0
            infos.append(_plain(flt.info))
        else:
            infos.append({"missing": True})
        if particles is not None:
            particles[t + 1] = x
        mean[t + 1], std[t + 1] = _moments(x, flt.weights)
        sp[t], sp_f[t] = np.sqrt(np.mean(std[t + 1] ** 2)), np.sqrt(np.mean(std_f**2))
        if truth is not None:
            rm[t] = np.sqrt(np.mean((mean[t + 1] - truth[t + 1]) ** 2))
            rm_f[t] = np.sqrt(np.mean((mean_f - truth[t + 1]) ** 2))
        if after_step is not None:
            after_step(t, x, xf)
        if progress:
            progress(t + 1, T)
    scored = truth is not None
    return AssimilationResult(observations=obs, mean=mean, std=std, seconds=sec, assimilated=present.copy(),
                              last=x, particles=particles, forecasts=forecasts, info=infos,
                              rmse=rm if scored else None, rmse_forecast=rm_f if scored else None,
                              spread=sp, spread_forecast=sp_f, weights=flt.weights,
                              filter=flt.name, model=model.name)


def _plain(info: dict) -> dict:
    """The JSON-friendly scalars of a filter's ``info`` (arrays such as EnKF's gain are left out)."""
    out = {}
    for k, v in info.items():
        if isinstance(v, (bool, int, float, str)) or v is None:
            out[k] = v
        elif isinstance(v, np.generic):
            out[k] = v.item()
        elif isinstance(v, dict):
            out[k] = _plain(v)
    return out


def _check_common(model, flt, n_particles, seed) -> tuple[int, int]:
    if not isinstance(model, StateSpaceModel):
        raise ValueError(f"model must be a genfilter StateSpaceModel, got {type(model).__name__}")
    if not isinstance(flt, Filter):
        raise ValueError(f"flt must be a genfilter Filter, got {type(flt).__name__}")
    n_particles = check_int(n_particles, "n_particles", lo=2)
    seed = check_int(seed, "seed", lo=0)
    if flt.requires_likelihood and not model.has_likelihood:
        raise ValueError(f"filter {flt.name!r} needs a model with log_likelihood; {model.name!r} has none")
    flt.configure(model.dim_x, model.dim_y, n_particles)   # size-following settings, before any step
    flt.declare(model.structure())                          # h and R, positions: where the model declares them
    return n_particles, seed


def _initial(model, n_particles, rng, x0) -> np.ndarray:
    if x0 is None:
        return model_output(model.sample_initial(n_particles, rng), (n_particles, model.dim_x),
                            f"model {model.name!r}: sample_initial")
    return check_array(x0, model.dim_x, "x0 (initial ensemble)", rows=n_particles)


def assimilate(model: StateSpaceModel, flt: Filter, observations, n_particles: int = 1000, seed: int = 0, *,
               x0=None, keep: str = "all", forecasts: bool = False, truth=None, reference: Any = False,
               reference_size: int | None = None, progress: Callable[[int, int], None] | None = None
               ) -> AssimilationResult:
    """Filter a given series ``observations`` (T, m) with ``flt``: no truth needed.

    A row of NaN is a step without data (forecast only). ``x0`` is an initial ensemble (N, n), or
    None to draw ``n_particles`` from the model's initial law. ``keep``: "all" ensembles, only
    "moments" (mean and std per step: for long series) or the "last" ensemble. ``truth``
    (T+1, n) adds RMSE per step; ``reference=True`` computes the reference posterior of these
    observations (needs a likelihood; missing rows are not supported there) and adds aa-SW2 per
    step. For the same ``seed`` the ensembles equal those of :func:`run` on the observations it
    simulated. The filter is reset first.
    """
    if keep not in KEEP:
        raise ValueError(f"keep must be one of {', '.join(KEEP)}, got {keep!r}")
    if x0 is not None:
        n_particles = len(np.asarray(x0))
    n_particles, seed = _check_common(model, flt, n_particles, seed)
    obs, present = _observation_rows(observations, model.dim_y)
    if truth is not None:
        truth = check_array(truth, model.dim_x, "truth", rows=len(obs) + 1)
    ref = None
    if reference is True:
        if not present.all():
            raise ValueError("reference=True needs every observation row (the reference skips no step)")
        from . import reference as refmod

        ref = refmod.compute(model, obs, size=reference_size, seed=seed)
    elif reference not in (False, None):
        ref = reference
    rng = streams(seed)["ensemble"]
    flt.reset()
    x = _initial(model, n_particles, rng, x0)
    err = np.full(len(obs), np.nan)

    def score(t, xa, _xf):
        if ref is not None:
            err[t] = aa_sw2(xa, ref.quantiles[t], x_weights=flt.weights)

    res = _cycle(model, flt, obs, present, x, rng, keep=keep, keep_forecasts=forecasts, truth=truth,
                 after_step=score, progress=progress)
    if ref is not None:
        res.reference, res.error = ref, err
    return res


# -- a scored benchmark run ---------------------------------------------------------------------------
@dataclass
class RunResult:
    """Per-step figures of one run; index 0 of ``particles`` and ``truth`` is the initial time."""

    filter: str
    model: str
    n_particles: int
    seed: int
    error: np.ndarray            # (n_steps,) aa-SW2 of the analysis vs the reference
    floor: np.ndarray            # (n_steps,) sampling floor at this N
    seconds: np.ndarray          # (n_steps,) wall seconds of each analysis step
    rmse: np.ndarray             # (n_steps,) RMSE of the analysis mean vs the truth
    spread: np.ndarray           # (n_steps,) ensemble spread
    truth: np.ndarray            # (n_steps + 1, n)
    observations: np.ndarray     # (n_steps, m)
    particles: np.ndarray | None = None   # (n_steps + 1, N, n)
    reference: Any = None        # genfilter.reference.Reference
    info: dict = field(default_factory=dict)
    paper_error: np.ndarray | None = None   # (n_steps,) the paper code's protocol (see paper_protocol)
    paper_floor: np.ndarray | None = None
    crossings: np.ndarray | None = None      # (n_steps,) metrics.analysis_crossings, where the model has modes
    mode_weight_error: np.ndarray | None = None  # (n_steps,) metrics.mode_weight_error, modes and a reference

    @property
    def spinup_seconds(self) -> float:
        return float(self.seconds[0])

    @property
    def online_seconds(self) -> float:
        """Mean seconds of the warm-started analysis steps (steps 2..T)."""
        return float(np.mean(self.seconds[1:])) if len(self.seconds) > 1 else float("nan")

    def summary(self) -> dict[str, Any]:
        """Scalar figures of the run (JSON-ready)."""
        out = {"filter": self.filter, "model": self.model, "n_particles": self.n_particles, "seed": self.seed,
               "n_steps": len(self.error), "error": float(np.mean(self.error)),
               "floor": float(np.mean(self.floor)), "ratio": float(np.mean(self.error) / np.mean(self.floor)),
               "rmse": float(np.mean(self.rmse)), "spread": float(np.mean(self.spread)),
               "spinup_seconds": self.spinup_seconds, "online_seconds": self.online_seconds}
        if self.paper_error is not None:
            out.update(paper_error=float(np.mean(self.paper_error)), paper_floor=float(np.mean(self.paper_floor)),
                       paper_ratio=float(np.mean(self.paper_error) / np.mean(self.paper_floor)))
        if self.mode_weight_error is not None:
            out["mode_weight_error"] = float(np.mean(self.mode_weight_error))
        return out

    def to_record(self) -> dict[str, Any]:
        """Identity, ``summary`` (the scalars of :meth:`summary`) and the per-step arrays as lists;
        everything but the particles and the reference."""
        summ = self.summary()
        rec = {k: summ[k] for k in ("filter", "model", "n_particles", "seed", "n_steps")}
        rec["summary"] = {k: v for k, v in summ.items() if k not in rec}
        for k in ("error", "floor", "seconds", "rmse", "spread", "truth", "observations", "paper_error",
                  "paper_floor", "crossings", "mode_weight_error"):
            v = getattr(self, k)
            if v is not None:
                rec[k] = np.asarray(v).tolist()
        rec["info"] = self.info
        return rec


PAPER_REFERENCE_DRAWS = 2000


def run(model: StateSpaceModel, flt: Filter, n_particles: int = 1000, n_steps: int | None = None,
        seed: int = 0, *, reference: Any = True, reference_size: int | None = None, cache: bool = True,
        keep_particles: bool = True, progress: Callable[[int, int], None] | None = None,
        prior: str = "filter") -> RunResult:
    """Run ``flt`` on ``model`` for ``n_steps`` analysis steps and score it against the reference.

    ``reference``: True (compute or load from the cache), a precomputed
    :class:`genfilter.reference.Reference` for these observations, or False (no error/floor:
    NaN). ``progress(step, n_steps)`` is called after each analysis step. The filter is reset
    first, so a run always starts with a spin-up. Besides our protocol (aa-SW2 to the whole
    reference, floor of N reference draws) each step is also scored under the paper code's
    (``paper_error``/``paper_floor``: 2000 reference draws as the reference, N further draws).

    ``prior="reference"`` is a diagnostic: every forecast starts from ``n_particles`` fresh joint
    draws of the *reference* analysis at the previous step (the initial law at the first), so the
    error measures the analysis map alone, without the compounding of the filter's own past errors
    through its forecast ensemble (``"filter"``, the default, is the ordinary cycle).
    """
    n_particles, seed = _check_common(model, flt, n_particles, seed)
    n_steps = check_int(model.n_steps if n_steps is None else n_steps, "n_steps", lo=1)
    if prior not in ("filter", "reference"):
        raise ValueError(f"prior must be 'filter' or 'reference', got {prior!r}")
    if prior == "reference" and not reference:
        raise ValueError("prior='reference' needs a reference (reference=False given)")
    if reference is True:
        from . import reference as refmod

        refmod.check_size(model, reference_size)
        check_memory(model, n_particles, n_steps, keep_particles, refmod.resolved_size(model, reference_size))

    rngs = streams(seed)
    truth, obs = model.simulate_truth(n_steps, rngs["truth"])
    if reference is True:
        reference = refmod.compute(model, obs, size=reference_size, seed=seed, cache=cache)
    elif reference is not False and reference is not None and reference.n_steps < n_steps:
        raise ValueError(f"reference covers {reference.n_steps} steps, the run needs {n_steps}")
    if prior == "reference" and n_particles > reference.samples.shape[1]:
        raise ValueError(f"prior='reference' draws the forecast from the reference's joint sample of "
                         f"{reference.samples.shape[1]} particles; n_particles = {n_particles} is larger")
    scored = bool(reference)
    err, flo, sp, perr, pflo = (np.full(n_steps, np.nan) for _ in range(5))
    paper_rng = np.random.default_rng([seed, 98])

    bound = getattr(flt.params, "divergence", 10.0)
    coords = getattr(model, "mode_coordinates", None)
    crossings = np.full(n_steps, np.nan) if coords else None
    weights_err = np.full(n_steps, np.nan) if coords and scored else None

    def score(t, xa, xf):
        w = flt.weights
        sp[t] = spread(xa, w)
        if crossings is not None:
            crossings[t] = analysis_crossings(xf, xa, coords)
        if scored:
            err[t] = aa_sw2(xa, reference.quantiles[t], x_weights=w)
            if weights_err is not None:
                weights_err[t] = mode_weight_error(xa, reference.quantiles[t], coords)
            scale = float(np.mean(np.sqrt(np.maximum(np.diagonal(reference.covs[t]), 0.0))))
            if bound > 0 and err[t] > bound * scale > 0:
                raise DivergenceError(
                    f"{flt.where()}, analysis step {t + 1}: aa-SW2 {err[t]:.4g} is {err[t] / scale:.3g}x the reference "
                    f"posterior's spread ({scale:.3g}): the filter diverged (bound: divergence = {bound:g})")
            flo[t] = aa_sw2(reference.draw(t, n_particles, rngs["floor"]), reference.quantiles[t])
            ref_draws = reference.draw(t, PAPER_REFERENCE_DRAWS, paper_rng)
            perr[t] = aa_sw2(xa, ref_draws, x_weights=w)
            pflo[t] = aa_sw2(reference.draw(t, n_particles, paper_rng), ref_draws)

    def from_reference(t):
        return reference.joint_draw(t - 1, n_particles, rngs["spare"])

    restart = from_reference if prior == "reference" else None

    flt.reset()
    x = _initial(model, n_particles, rngs["ensemble"], None)
    res = _cycle(model, flt, obs, np.ones(n_steps, bool), x, rngs["ensemble"], keep="all" if keep_particles else "last",
                 keep_forecasts=False, truth=truth, restart=restart, after_step=score, progress=progress)
    return RunResult(filter=flt.name, model=model.name, n_particles=n_particles, seed=seed, error=err,
                     floor=flo, seconds=res.seconds, rmse=res.rmse, spread=sp, truth=truth, observations=obs,
                     particles=res.particles, reference=reference or None,
                     paper_error=perr if scored else None, paper_floor=pflo if scored else None,
                     info={"filter": repr(flt), "model": model.config(), "device": getattr(flt, "device", "cpu"),
                           "prior": prior, "steps": res.info,
                           "reference": None if not reference else
                           {"method": reference.method, "size": reference.size}},
                     crossings=crossings, mode_weight_error=weights_err)


def available_memory() -> float:
    """Bytes of memory available now (MemAvailable on Linux; +inf where unknown)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:  # pragma: no cover - not Linux
        pass
    return float("inf")


def check_memory(model, n_particles: int, n_steps: int, keep_particles: bool, reference_size: int) -> None:
    """Refuse up front a run whose arrays cannot fit in memory (instead of failing deep inside)."""
    n = model.dim_x
    need = 8.0 * n_particles * n * (4 + ((n_steps + 1) if keep_particles else 0))   # ensembles + temporaries
    need += 8.0 * n_steps * n * (10_000 + 4_000 + n)                                # reference summaries
    from . import reference as refmod

    method = refmod.method_for(model)
    cloud_dim = 2 if method == "block-sir" else n
    if method != "kalman":
        need += 8.0 * 4 * reference_size * cloud_dim                                 # the reference cloud
    avail = available_memory()
    if need > 0.8 * avail:
        raise ValueError(f"this run needs about {need / 2**30:.3g} GiB of memory (N = {n_particles}, n = {n}, "
                         f"{n_steps} steps, reference of {reference_size}), more than the "
                         f"{avail / 2**30:.1f} GiB available")
