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
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ._validate import check_array, check_int, first_partial_row
from .errors import DivergenceError, PosteriorWarning
from .filters.base import Filter
from .metrics import aa_sw2, analysis_crossings, mode_weight_error, spread, time_average
from .models.base import (StateSpaceModel, checked_log_likelihood, checked_observe, checked_transition,
                           model_output)

__all__ = ["RunResult", "AssimilationResult", "run", "assimilate", "simulate_observations", "streams"]

KEEP = ("all", "moments", "last")


# -- checked calls of a model's functions (the helpers live with the model protocol) ------------------
_transition, _observe = checked_transition, checked_observe


def streams(seed: int) -> dict[str, np.random.Generator]:
    """The independent random streams of a run with ``seed``.

    Parameters
    ----------
    seed : int

    Returns
    -------
    dict of str to numpy.random.Generator
        ``truth`` (truth and observations), ``ensemble`` (initial ensemble and forecast noise),
        ``floor`` (the floor's reference draws) and ``spare``.
    """
    ss = np.random.SeedSequence(seed).spawn(4)
    return dict(zip(("truth", "ensemble", "floor", "spare"), (np.random.default_rng(s) for s in ss)))


def simulate_observations(model: StateSpaceModel, n_steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The truth and observations that :func:`run` scores on for ``seed``.

    Parameters
    ----------
    model : StateSpaceModel
    n_steps, seed : int

    Returns
    -------
    truth : numpy.ndarray
        Shape (n_steps+1, n).
    observations : numpy.ndarray
        Shape (n_steps, m).
    """
    return model.simulate_truth(n_steps, streams(seed)["truth"])


# -- assimilating a given series ----------------------------------------------------------------------
@dataclass
class AssimilationResult:
    """What :func:`assimilate` returns: the filter's ensembles for a series of T observations.

    Index 0 of the (T+1)-long arrays is the initial time; :meth:`statistics` gives the time averages.
    """

    observations: np.ndarray
    """(T, m) the observations, NaN rows for steps without data."""
    mean: np.ndarray
    """(T+1, n) the ensemble mean."""
    std: np.ndarray
    """(T+1, n) the per-coordinate ensemble spread."""
    seconds: np.ndarray
    """(T,) wall seconds of each analysis (NaN where none)."""
    assimilated: np.ndarray
    """(T,) False where the observation row was missing (forecast only)."""
    last: np.ndarray
    """(N, n) the last ensemble."""
    particles: np.ndarray | None = None
    """(T+1, N, n) every ensemble with ``keep="all"``, else None."""
    forecasts: np.ndarray | None = None
    """(T, N, n) the forecast ensembles, on request."""
    info: list = field(default_factory=list)
    """The filter's diagnostics, one dict per step."""
    rmse: np.ndarray | None = None
    """(T,) RMSE of the analysis mean against the truth, when one was given."""
    rmse_forecast: np.ndarray | None = None
    """(T,) RMSE of the forecast mean, when a truth was given."""
    spread: np.ndarray | None = None
    """(T,) root mean ensemble variance of each analysis."""
    spread_forecast: np.ndarray | None = None
    """(T,) the same of each forecast."""
    weights: np.ndarray | None = None
    """The last ensemble's weights (a particle filter that has not resampled), or None."""
    filter: str = ""
    """The filter's name."""
    model: str = ""
    """The model's name."""
    reference: Any = None
    """The reference posterior with ``reference=True``, else None."""
    error: np.ndarray | None = None
    """(T,) aa-SW2 of each analysis against the reference, with ``reference=True``."""

    @property
    def n_steps(self) -> int:
        """The number T of observation times."""
        return len(self.observations)

    def statistics(self, burn_in: int = 0) -> dict[str, dict]:
        """Time averages of the analysis and forecast RMSE and spread, as the data-assimilation
        literature reports them.

        Parameters
        ----------
        burn_in : int
            Steps left out at the start.

        Returns
        -------
        dict of str to dict
            ``rmse.a``, ``rmse.f`` (where a truth was given), ``spread.a``, ``spread.f``, each the
            :meth:`~genfilter.metrics.TimeAverage.as_dict` of :func:`~genfilter.metrics.time_average`
            (mean and autocorrelation-corrected 95 % interval).
        """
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
    """Filter a given series of observations with ``flt`` (reset first): no truth needed.

    Parameters
    ----------
    model, flt : StateSpaceModel, Filter
    observations : array_like
        Shape (T, m); a row of NaN is a step without data (forecast only).
    n_particles, seed, x0 : int, int, array_like
        Ensemble size and seed (the same ensembles as :func:`run` on the observations it simulated);
        ``x0`` an initial ensemble (N, n) instead of draws of the model's initial law.
    keep, forecasts : {"all", "moments", "last"}, bool
        Keep every ensemble, mean and std per step only, or the last; also keep the forecasts.
    truth, reference, reference_size, progress : optional
        A truth (T+1, n) adds the RMSE per step; ``reference=True`` computes the reference posterior
        (every row present, a likelihood) and adds aa-SW2; ``progress(step, n_steps)`` after each analysis.

    Returns
    -------
    AssimilationResult

    Raises
    ------
    ValueError, genfilter.errors.GenfilterError
        A bad argument or a model and filter that cannot run together; a wrong model output or a failed filter.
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
    """What :func:`run` returns: the per-step figures of one scored run of T analysis steps.

    Index 0 of ``particles`` and ``truth`` is the initial time.
    """

    filter: str
    """The filter's name."""
    model: str
    """The model's name."""
    n_particles: int
    """The ensemble size N."""
    seed: int
    """The run's seed."""
    error: np.ndarray
    """(T,) aa-SW2 of each analysis against the reference (NaN without one)."""
    floor: np.ndarray
    """(T,) the sampling floor at this N."""
    seconds: np.ndarray
    """(T,) wall seconds of each analysis step (the first includes the spin-up)."""
    rmse: np.ndarray
    """(T,) RMSE of the analysis mean against the truth."""
    spread: np.ndarray
    """(T,) the ensemble spread."""
    truth: np.ndarray
    """(T+1, n) the true states."""
    observations: np.ndarray
    """(T, m) the observations."""
    particles: np.ndarray | None = None
    """(T+1, N, n) every ensemble, with ``keep_particles=True``."""
    reference: Any = None
    """The :class:`~genfilter.reference.Reference` scored against, or None."""
    info: dict = field(default_factory=dict)
    """The filter, model, device, prior, the reference's method and size, the filter's per-step diagnostics."""
    paper_error: np.ndarray | None = None
    """(T,) aa-SW2 under the paper code's protocol (2000 reference draws as the reference)."""
    paper_floor: np.ndarray | None = None
    """(T,) the floor under the paper code's protocol."""
    crossings: np.ndarray | None = None
    """(T,) :func:`~genfilter.metrics.analysis_crossings`, where the model names mode coordinates."""
    mode_weight_error: np.ndarray | None = None
    """(T,) :func:`~genfilter.metrics.mode_weight_error`, where the model has modes and a reference."""
    flags: list = field(default_factory=list)
    """Why the run looks to have left the posterior below the divergence bound (see :func:`run`)."""

    @property
    def spinup_seconds(self) -> float:
        """Seconds of the first analysis step, which trains the learned filters from scratch."""
        return float(self.seconds[0])

    @property
    def online_seconds(self) -> float:
        """Mean seconds of the warm-started analysis steps (steps 2..T)."""
        return float(np.mean(self.seconds[1:])) if len(self.seconds) > 1 else float("nan")

    def summary(self) -> dict[str, Any]:
        """The scalar figures of the run: per-step figures averaged over the steps.

        Returns
        -------
        dict
            JSON-ready: identity, error, floor, their ratio, RMSE, spread, seconds (and the paper
            protocol's figures and the mode-weight error where computed).
        """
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
        """The run as a JSON-ready record: everything but the particles and the reference.

        Returns
        -------
        dict
            Identity, ``summary`` (the scalars of :meth:`summary`), the per-step arrays as lists, ``info``.
        """
        summ = self.summary()
        rec = {k: summ[k] for k in ("filter", "model", "n_particles", "seed", "n_steps")}
        rec["summary"] = {k: v for k, v in summ.items() if k not in rec}
        for k in ("error", "floor", "seconds", "rmse", "spread", "truth", "observations", "paper_error",
                  "paper_floor", "crossings", "mode_weight_error"):
            v = getattr(self, k)
            if v is not None:
                rec[k] = np.asarray(v).tolist()
        rec["info"] = self.info
        if self.flags:
            rec["flags"] = list(self.flags)
        return rec


PAPER_REFERENCE_DRAWS = 2000
POSTERIOR_GROWTH = 2.5   # an error rising two steps or more in a row to this multiple of where it began,
POSTERIOR_FLOORS = 30.0  # and to this multiple of the floor, has left the posterior (sound filters' committed runs
#                          reach 10-27x in rising stretches: Lorenz-63 at N = 100, the quadratic model at N = 10^4)


def run(model: StateSpaceModel, flt: Filter, n_particles: int = 1000, n_steps: int | None = None,
        seed: int = 0, *, reference: Any = True, reference_size: int | None = None, cache: bool = True,
        keep_particles: bool = True, progress: Callable[[int, int], None] | None = None,
        prior: str = "filter") -> RunResult:
    """Simulate a truth and its observations, filter them with ``flt`` (reset first) and score every
    analysis against the reference posterior ([Metric, reference and floor](../../guide/metric.md)).

    Parameters
    ----------
    model, flt : StateSpaceModel, Filter
    n_particles, n_steps, seed : int
        Ensemble size N, analysis steps (None: the model's default) and the seed of every stream.
    reference, reference_size, cache : bool or Reference, int, bool
        True computes the reference (of ``reference_size``, None: the model's default; ``cache``: on
        disk); a precomputed one is used as is; False scores nothing (error and floor NaN).
    keep_particles, progress : bool, callable
        Keep every ensemble in ``particles``; ``progress(step, n_steps)`` after each analysis.
    prior : {"filter", "reference"}
        ``"reference"`` draws each forecast from the reference's previous analysis: it scores the
        analysis map alone ([Other diagnostics](../../guide/metric.md#other-diagnostics)).

    Returns
    -------
    RunResult
        With ``flags`` (and a :class:`~genfilter.errors.PosteriorWarning`) where a scored run left the
        posterior below the divergence bound (:data:`POSTERIOR_GROWTH`, :data:`POSTERIOR_FLOORS`).

    Raises
    ------
    ValueError, genfilter.errors.GenfilterError
        A bad argument, a run too large for memory; a wrong model output, a failed or diverged filter.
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
            off_posterior(t, xa, w)
            ref_draws = reference.draw(t, PAPER_REFERENCE_DRAWS, paper_rng)
            perr[t] = aa_sw2(xa, ref_draws, x_weights=w)
            pflo[t] = aa_sw2(reference.draw(t, n_particles, paper_rng), ref_draws)

    flags: list[str] = []
    rise = [0]     # the step where the current run of rising errors began

    def flag(kind: str, message: str) -> None:
        if not any(f.startswith(kind) for f in flags):
            flags.append(f"{kind}: {message}")
            warnings.warn(f"{flt.where()}, {message}", PosteriorWarning, stacklevel=2)

    def off_posterior(t, xa, w):
        q = reference.quantiles[t]
        mean = np.average(xa, axis=0, weights=w)
        lo, hi = q.min(axis=0), q.max(axis=0)
        out = np.flatnonzero((mean < lo) | (mean > hi))
        if out.size:
            j = int(out[0])
            flag("outside", f"analysis step {t + 1}: the ensemble mean lies outside the reference posterior's "
                            f"range in {out.size} coordinate(s) (x{j + 1}: {mean[j]:.3g}, range [{lo[j]:.3g}, "
                            f"{hi[j]:.3g}]): the run has left the posterior")
        if t == 0 or not err[t] > err[t - 1]:
            rise[0] = t
        elif t - rise[0] >= 2 and err[t] >= max(POSTERIOR_GROWTH * err[rise[0]], POSTERIOR_FLOORS * flo[t]):
            s0 = rise[0]
            flag("growing", f"analysis step {t + 1}: aa-SW2 grew {err[t] / err[s0]:.2g}-fold over steps "
                            f"{s0 + 1}-{t + 1} ({err[s0]:.3g} to {err[t]:.3g}, {err[t] / flo[t]:.3g}x the floor): "
                            "the run is leaving the posterior")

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
                     crossings=crossings, mode_weight_error=weights_err, flags=flags)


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
    """Refuse up front a run whose arrays cannot fit in memory (instead of failing deep inside).

    Raises
    ------
    ValueError
        The estimate exceeds 80 % of the memory available.
    """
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
