"""One filtering run: truth, observations, forecast-analysis cycle, reference, errors (DESIGN §2).

Random streams are split from one ``seed``: truth and observations, the ensemble's forecast
noise, the reference and the floor draws each get their own generator, so changing the filter
never changes the truth it is scored on. The filter keeps its own seed.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..filters.base import Filter
from ..metrics import aa_sw2, rmse, spread
from ..models.base import StateSpaceModel

__all__ = ["RunResult", "run", "simulate_observations"]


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

    @property
    def spinup_seconds(self) -> float:
        return float(self.seconds[0])

    @property
    def online_seconds(self) -> float:
        """Mean seconds of the warm-started analysis steps (steps 2..T)."""
        return float(np.mean(self.seconds[1:])) if len(self.seconds) > 1 else float("nan")

    def summary(self) -> dict[str, Any]:
        """Scalar figures of the run (JSON-ready)."""
        return {"filter": self.filter, "model": self.model, "n_particles": self.n_particles, "seed": self.seed,
                "n_steps": len(self.error), "error": float(np.mean(self.error)),
                "floor": float(np.mean(self.floor)), "ratio": float(np.mean(self.error) / np.mean(self.floor)),
                "rmse": float(np.mean(self.rmse)), "spread": float(np.mean(self.spread)),
                "spinup_seconds": self.spinup_seconds, "online_seconds": self.online_seconds}

    def to_record(self) -> dict[str, Any]:
        """Everything but the particles and the reference, as JSON-ready lists."""
        rec = self.summary()
        rec.update({k: np.asarray(getattr(self, k)).tolist()
                    for k in ("error", "floor", "seconds", "rmse", "spread", "truth", "observations")})
        rec["info"] = self.info
        return rec


def _streams(seed: int) -> dict[str, np.random.Generator]:
    ss = np.random.SeedSequence(seed).spawn(4)
    return dict(zip(("truth", "ensemble", "floor", "spare"), (np.random.default_rng(s) for s in ss)))


def simulate_observations(model: StateSpaceModel, n_steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The truth (n_steps+1, n) and observations (n_steps, m) that ``run`` uses for ``seed``."""
    return model.simulate_truth(n_steps, _streams(seed)["truth"])


def run(model: StateSpaceModel, flt: Filter, n_particles: int = 1000, n_steps: int | None = None,
        seed: int = 0, *, reference: Any = True, reference_size: int | None = None, cache: bool = True,
        keep_particles: bool = True, progress: Callable[[int, int], None] | None = None,
        prior: str = "filter") -> RunResult:
    """Run ``flt`` on ``model`` for ``n_steps`` analysis steps and score it against the reference.

    ``reference``: True (compute or load from the cache), a precomputed
    :class:`genfilter.reference.Reference` for these observations, or False (no error/floor:
    NaN). ``progress(step, n_steps)`` is called after each analysis step. The filter is reset
    first, so a run always starts with a spin-up.

    ``prior="reference"`` is a diagnostic: every forecast starts from ``n_particles`` fresh joint
    draws of the *reference* analysis at the previous step (the initial law at the first), so the
    error measures the analysis map alone, without the compounding of the filter's own past errors
    through its forecast ensemble (``"filter"``, the default, is the ordinary cycle).
    """
    if not isinstance(model, StateSpaceModel):
        raise ValueError(f"model must be a genfilter StateSpaceModel, got {type(model).__name__}")
    if not isinstance(flt, Filter):
        raise ValueError(f"flt must be a genfilter Filter, got {type(flt).__name__}")
    if isinstance(n_particles, bool) or int(n_particles) != n_particles or n_particles < 2:
        raise ValueError(f"n_particles must be an integer >= 2, got {n_particles!r}")
    n_steps = model.n_steps if n_steps is None else n_steps
    if isinstance(n_steps, bool) or int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    n_particles, n_steps = int(n_particles), int(n_steps)
    if prior not in ("filter", "reference"):
        raise ValueError(f"prior must be 'filter' or 'reference', got {prior!r}")
    if prior == "reference" and not reference:
        raise ValueError("prior='reference' needs a reference (reference=False given)")
    if flt.requires_likelihood and not model.has_likelihood:
        raise ValueError(f"filter {flt.name!r} needs a model with log_likelihood; {model.name!r} has none")

    rngs = _streams(seed)
    truth, obs = model.simulate_truth(n_steps, rngs["truth"])
    if reference is True:
        from .. import reference as refmod  # noqa: F401
        reference = refmod.compute(model, obs, size=reference_size, seed=seed, cache=cache)
    elif reference is not False and reference is not None and reference.n_steps < n_steps:
        raise ValueError(f"reference covers {reference.n_steps} steps, the run needs {n_steps}")
    if prior == "reference" and n_particles > reference.samples.shape[1]:
        raise ValueError(f"prior='reference' draws the forecast from the reference's joint sample of "
                         f"{reference.samples.shape[1]} particles; n_particles = {n_particles} is larger")

    ll = model.log_likelihood if model.has_likelihood else None
    flt.reset()
    x = model.check_ensemble(model.sample_initial(n_particles, rngs["ensemble"]), "initial ensemble")
    particles = np.empty((n_steps + 1, n_particles, model.dim_x)) if keep_particles else None
    if keep_particles:
        particles[0] = x
    err, flo, sec, rm, sp = (np.full(n_steps, np.nan) for _ in range(5))
    for t in range(n_steps):
        if prior == "reference" and t > 0:
            x = reference.joint_draw(t - 1, n_particles, rngs["spare"])
        x = model.transition(x, rngs["ensemble"])
        y = model.observe(x, rngs["ensemble"])
        t0 = time.perf_counter()
        x = flt.assimilate(x, y, obs[t], ll)
        sec[t] = time.perf_counter() - t0
        rm[t], sp[t] = rmse(x, truth[t + 1]), spread(x)
        if reference:
            err[t] = aa_sw2(x, reference.quantiles[t])
            flo[t] = aa_sw2(reference.draw(t, n_particles, rngs["floor"]), reference.quantiles[t])
        if keep_particles:
            particles[t + 1] = x
        if progress:
            progress(t + 1, n_steps)
    return RunResult(filter=flt.name, model=model.name, n_particles=n_particles, seed=int(seed), error=err,
                     floor=flo, seconds=sec, rmse=rm, spread=sp, truth=truth, observations=obs,
                     particles=particles, reference=reference or None,
                     info={"filter": repr(flt), "model": model.config(), "device": getattr(flt, "device", "cpu"),
                           "prior": prior,
                           "reference": None if not reference else
                           {"method": reference.method, "size": reference.size}})
