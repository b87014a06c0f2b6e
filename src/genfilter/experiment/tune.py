"""The paper's two-stage tuning (§IV-A) on Optuna, and the presets it writes.

Stage 1 searches the spin-up (architecture and training, the filter's ``search_space["stage1"]``)
and scores a trial by the mean aa-SW2 of the first ``stage1_steps`` analysis steps, averaged over
fixed seeds: every trial sees the same truths and references (common random numbers). Stage 2
fixes the stage-1 incumbent and searches the online optimiser (``search_space["stage2"]``) at one
budget level, scoring the full cycle; each trial is warm-started from its seed's own stage-1 spin-up
(:func:`genfilter.filters.learned.reuse_spinups`: trained once per seed and process, restored
bit-identically), so a stage-2 trial costs only its online steps and its score is exactly what a
plain run of the resulting preset gives for that seed.

Studies live in any Optuna RDB storage (a SQLite file by default), so several ``genfilter tune``
processes, on one machine or many, share a study, and a stopped study resumes: trials already
finished are kept, trials of a killed process are failed by the heartbeat and not counted.
The first trial of every study is the filter's defaults, so an incumbent is never worse than the
defaults on the tuning seeds. A trial that raises (divergence, non-finite loss, failed
inversion, invalid combination) is stored as failed with its reason.
"""
from __future__ import annotations

import dataclasses
import datetime
import math
import multiprocessing as mp
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import GenfilterError
from ..params import Dim
from ..io import json_ready

__all__ = ["TuneSetup", "search_space", "study_name", "open_study", "optimize", "incumbent", "write_preset",
           "report", "DEFAULT_STORAGE", "SAMPLERS"]

DEFAULT_STORAGE = "sqlite:///tuning/studies.db"
SAMPLERS = ("gp", "tpe", "random")
CAUGHT = (GenfilterError, ValueError, FloatingPointError)   # a trial that raises these is failed, not fatal


def search_space(name: str, stage: int, overrides: dict[str, str] | None = None) -> dict[str, Dim]:
    """The search space of filter ``name`` at ``stage`` (1 or 2), with ``overrides`` (name ->
    ``"log:1e-4:1e-2"``, ... or ``"off"`` to drop a dimension) applied and checked."""
    from .. import filters

    cls = filters.get_class(name)
    space = dict(getattr(cls, "search_space", {}).get(f"stage{stage}", {}))
    if not space and not overrides:
        raise ValueError(f"filter {name!r} has no stage-{stage} search space (only learned filters are tuned)")
    fields = {f.name for f in dataclasses.fields(cls.Params)}
    for key, text in (overrides or {}).items():
        if key not in fields:
            raise ValueError(f"search-space override {key!r}: filter {name!r} has no such parameter; "
                             f"known: {', '.join(sorted(fields))}")
        if text == "off":
            space.pop(key, None)
        else:
            space[key] = Dim.parse(text)
    for key, dim in space.items():        # each bound must itself be a valid setting
        for probe in (dim.choices if dim.kind == "choice" else (dim.lo, dim.hi)):
            value = int(probe) if dim.kind in ("int", "int-log") else probe
            try:
                cls.Params.from_overrides({key: value})
            except ValueError as exc:
                if "is invalid" in str(exc) and repr(key) in str(exc):
                    raise ValueError(f"search space of {name!r}: {key} = {dim.describe()} leaves the "
                                     f"parameter's allowed range ({exc})") from None
    return space


@dataclass(frozen=True)
class TuneSetup:
    """What one study tunes and how trials are scored."""

    filter: str
    stage: int = 1
    budget: int | None = None           # stage 2: the level (online_iters = level x the filter's per-level count)
    model: str = "quadratic"
    model_params: dict = field(default_factory=lambda: {"dim": 10})
    n_particles: int = 10_000
    n_steps: int = 20                   # stage 2: the full cycle
    stage1_steps: int = 1               # stage 1: first analysis step(s)
    seeds: tuple[int, ...] = (1000, 1001)
    base: dict = field(default_factory=dict)      # fixed settings under the searched ones
    space: dict = field(default_factory=dict)     # search-space overrides (name -> text)
    reference_size: int | None = None
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.stage not in (1, 2):
            raise ValueError(f"stage must be 1 or 2, got {self.stage!r}")
        if self.stage == 2 and self.budget is None:
            raise ValueError("stage 2 tunes one budget level: give budget (1, 4 or 16)")
        if self.stage == 2 and self.budget == 0:
            raise ValueError("budget level 0 has no online training to tune: its preset is the stage-1 incumbent")
        if not self.seeds:
            raise ValueError("give at least one tuning seed")

    @property
    def steps(self) -> int:
        return self.stage1_steps if self.stage == 1 else self.n_steps

    @property
    def level(self) -> int:
        """The budget level the study's preset is for (stage 1 makes the level-0 preset)."""
        return self.budget if self.stage == 2 else 0

    def dims(self) -> dict[str, Dim]:
        return search_space(self.filter, self.stage, self.space)


def study_name(setup: TuneSetup) -> str:
    """``fmf/quadratic-dim10-N10000/stage1`` or ``.../stage2-L4``: filter, problem, stage."""
    problem = "-".join([setup.model] + [f"{k}{v}" for k, v in sorted(setup.model_params.items())]
                       + [f"N{setup.n_particles}"])
    stage = "stage1" if setup.stage == 1 else f"stage2-L{setup.budget}"
    return f"{setup.filter}/{problem}/{stage}"


def _quiet() -> None:
    """Optuna's heartbeat and matplotlib plots are marked experimental; say so once, in the docs."""
    import warnings

    import optuna

    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    optuna.logging.set_verbosity(optuna.logging.ERROR)   # failed trials are reported by reason, not traceback


def _storage(url: str):
    import optuna

    _quiet()
    if "://" not in url:
        raise ValueError(f"storage must be an Optuna RDB URL such as sqlite:///tuning/studies.db or "
                         f"postgresql://user@host/db, got {url!r}")
    if url.startswith("sqlite:///"):
        Path(url[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)
    try:
        return optuna.storages.RDBStorage(url, heartbeat_interval=60, grace_period=300,
                                          engine_kwargs={"connect_args": {"timeout": 60}} if url.startswith("sqlite")
                                          else None)
    except Exception as exc:  # noqa: BLE001 - a bad URL or a missing driver: one line
        raise ValueError(f"cannot open tuning storage {url!r}: {type(exc).__name__}: {exc}".splitlines()[0]) from None


def _sampler(kind: str, seed: int, n_startup: int):
    import optuna

    if kind == "gp":
        return optuna.samplers.GPSampler(seed=seed, n_startup_trials=n_startup, warn_independent_sampling=False)
    if kind == "tpe":
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=n_startup)
    if kind == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    raise ValueError(f"sampler must be one of {', '.join(SAMPLERS)}, got {kind!r}")


def open_study(setup: TuneSetup, storage: str = DEFAULT_STORAGE, *, sampler: str = "gp", n_startup: int = 4,
               create: bool = True, worker: int = 0):
    """The study of ``setup`` in ``storage`` (created on first use, with the defaults enqueued).

    The sampler's seed is the study's name, the number of trials it already holds and ``worker``:
    a resumed study or a second worker never repeats the random start-up points of another."""
    import optuna

    store = _storage(storage)
    name = study_name(setup)
    if not create:
        try:
            return optuna.load_study(study_name=name, storage=store)
        except KeyError:
            raise ValueError(f"no study {name!r} in {storage}; run the tuning first") from None
    study = optuna.create_study(study_name=name, storage=store, direction="minimize", load_if_exists=True)
    held = len(study.get_trials(deepcopy=False))
    study.sampler = _sampler(sampler, seed=(zlib.crc32(name.encode()) + 7919 * held + 104729 * worker) % 2**32,
                             n_startup=n_startup)
    if not held:
        study.set_user_attr("setup", json_ready(dataclasses.asdict(setup)))
        study.set_user_attr("space", {k: d.as_dict() for k, d in setup.dims().items()})
        study.enqueue_trial(_defaults_in_space(setup), user_attrs={"defaults": True}, skip_if_exists=True)
    return study


def _defaults_in_space(setup: TuneSetup) -> dict[str, Any]:
    """The filter's defaults (under ``base``) as a run at the setup's size and level resolves them (a
    learned filter's size rule: at N = 10^4 its widths double; OTF's online rate follows the level),
    clipped into the space: the first trial of a study. Written values would pin what the rule
    changes, and the trial would not be the defaults."""
    from .. import filters, models

    dims = setup.dims()
    kw = dict(setup.base)
    if setup.budget is not None:     # stage 2: the level's own online settings (OTF's rate follows the level)
        kw = {k: v for k, v in kw.items() if k not in dims and k != "online_iters"}
        kw["budget"] = setup.budget
    flt = filters.make(setup.filter, **kw)
    if hasattr(flt, "configure"):
        model = models.make(setup.model, **setup.model_params)
        flt.configure(model.dim_x, model.dim_y, setup.n_particles)
    params = flt.params.as_dict()
    out = {}
    for key, dim in dims.items():
        v = params[key]
        if key == "online_batch_size" and v == 0:     # 0 means "as the spin-up"
            v = params["batch_size"]
        if dim.kind == "choice":
            out[key] = v if v in dim.choices else dim.choices[0]
        else:
            v = min(max(v, dim.lo), dim.hi)
            out[key] = int(round(v)) if dim.kind in ("int", "int-log") else float(v)
    return out


# -- scoring ------------------------------------------------------------------------------------------
class Scorer:
    """Scores settings on the setup's seeds; holds the truths' references and (stage 2) the spin-ups."""

    def __init__(self, setup: TuneSetup) -> None:
        self.setup = setup
        self.references: dict[int, Any] = {}
        self.spinups: dict = {}

    def _reference(self, model, seed: int):
        if seed not in self.references:
            from .. import reference as refmod
            from ..cycle import simulate_observations

            _, obs = simulate_observations(model, self.setup.steps, seed)
            self.references[seed] = refmod.compute(model, obs, size=self.setup.reference_size, seed=seed)
        return self.references[seed]

    def make(self, settings: dict[str, Any]):
        from .. import filters, models

        s = self.setup
        model = models.make(s.model, **s.model_params)
        kw = {**s.base, **settings}
        if s.budget is not None:
            kw.pop("online_iters", None)
            kw["budget"] = s.budget
        return model, (lambda seed: filters.make(s.filter, device=s.device, seed=seed, **kw))

    def score(self, settings: dict[str, Any], report: Callable[[int, float], None] | None = None) -> dict[str, Any]:
        """Mean aa-SW2 over the seeds (and per seed, paper protocol, error/floor, timings)."""
        from ..filters.learned import reuse_spinups
        from ..cycle import run

        s = self.setup
        model, build = self.make(settings)
        rows = []
        for k, seed in enumerate(s.seeds):
            flt = build(seed)
            with reuse_spinups(self.spinups):
                res = run(model, flt, n_particles=s.n_particles, n_steps=s.steps, seed=seed,
                          reference=self._reference(model, seed), keep_particles=False)
            rows.append(res.summary())
            if report:
                report(k, rows[-1]["error"])
        mean = lambda key: float(np.mean([r[key] for r in rows]))  # noqa: E731
        return {"score": mean("error"), "ratio": mean("ratio"), "paper_error": mean("paper_error"),
                "paper_ratio": mean("paper_ratio"), "online_seconds": mean("online_seconds"),
                "spinup_seconds": mean("spinup_seconds"), "per_seed": [r["error"] for r in rows],
                "params": json_ready(build(0).params.as_dict())}


def _objective(setup: TuneSetup, scorer: Scorer):
    import optuna

    dims = setup.dims()

    def objective(trial: "optuna.Trial") -> float:
        settings = {k: d.suggest(trial, k) for k, d in dims.items()}
        t0 = time.perf_counter()
        try:
            out = scorer.score(settings)
        except CAUGHT as exc:
            reason = f"{type(exc).__name__}: {exc}".splitlines()[0]
            trial.set_user_attr("failed", reason)
            raise
        for key, value in out.items():
            trial.set_user_attr(key, value)
        trial.set_user_attr("wall_seconds", time.perf_counter() - t0)
        return out["score"]

    return objective


def _remaining(study, n_trials: int, running: bool = False) -> int:
    """Trials still to run; ``running`` also counts the trials other workers are running now."""
    from optuna.trial import TrialState

    def counted(t) -> bool:   # a failure of the settings counts; an interrupted or killed trial does not
        return t.state in (TrialState.COMPLETE, TrialState.PRUNED) or (
            t.state == TrialState.FAIL and "failed" in t.user_attrs) or (running and t.state == TrialState.RUNNING)

    return max(0, n_trials - sum(counted(t) for t in study.get_trials(deepcopy=False)))


def _worker(setup: TuneSetup, storage: str, sampler: str, n_trials: int, threads: int, worker: int) -> None:
    from .._torch import set_threads

    set_threads(threads)
    study = open_study(setup, storage, sampler=sampler, worker=worker)
    scorer = Scorer(setup)
    objective = _objective(setup, scorer)
    while _remaining(study, n_trials, running=True) > 0:
        study.optimize(objective, n_trials=1, catch=CAUGHT)


def optimize(setup: TuneSetup, n_trials: int, *, storage: str = DEFAULT_STORAGE, sampler: str = "gp",
             workers: int = 1, threads: int = 1, progress: Callable[[str], None] | None = None):
    """Run ``setup``'s study until it holds ``n_trials`` finished trials (resuming a stopped one).

    ``workers`` > 1 runs that many processes on the shared storage. Returns the study.
    """
    study = open_study(setup, storage, sampler=sampler)
    _fail_stale(study)
    todo = _remaining(study, n_trials)
    if progress:
        progress(f"{study.study_name}: {n_trials - todo} of {n_trials} trials done, {todo} to run")
    if todo == 0:
        return study
    seen = {t.number for t in study.get_trials(deepcopy=False) if t.state.is_finished()}
    initial, start = frozenset(seen), time.perf_counter()
    if workers <= 1:
        objective = _objective(setup, Scorer(setup))
        from .._torch import set_threads

        set_threads(threads)
        while _remaining(study, n_trials) > 0:
            study.optimize(objective, n_trials=1, catch=CAUGHT)
            _announce(study, seen, progress, n_trials, start, initial)
        return study
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_worker, args=(setup, storage, sampler, n_trials, threads, k + 1))
             for k in range(workers)]
    for p in procs:
        p.start()
    try:
        while any(p.is_alive() for p in procs):
            time.sleep(2.0)
            _announce(study, seen, progress, n_trials, start, initial)
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join()
    _announce(study, seen, progress, n_trials, start, initial)
    bad = [p.exitcode for p in procs if p.exitcode not in (0, None)]
    if bad and _remaining(study, n_trials) > 0:
        raise RuntimeError(f"tuning worker(s) exited with code(s) {bad}")
    return study


def _announce(study, seen: set, progress, n_trials: int, start: float, initial: frozenset = frozenset()) -> None:
    """Report each newly finished trial; ``initial``: the trials finished before this session (resumed)."""
    if not progress:
        return
    trials = study.get_trials(deepcopy=False)
    finished = [t for t in trials if t.state.is_finished()]
    for t in finished:
        if t.number in seen:
            continue
        seen.add(t.number)
        best = _best_value(study)
        if t.values:
            what = f"aa-SW2 {t.value:.4f} (error/floor {t.user_attrs.get('ratio', float('nan')):.2f})"
        else:
            what = f"{t.state.name.lower()}: {t.user_attrs.get('failed', t.system_attrs.get('fail_reason', ''))}"
        todo = _remaining(study, n_trials)     # counts as the loop does: a killed trial is not done
        ran = sum(x.number not in initial for x in finished)   # this session's trials pace the ETA
        eta = (time.perf_counter() - start) / max(1, ran) * todo
        progress(f"trial {t.number} {what}; best {best:.4f}; {n_trials - todo}/{n_trials} done, ETA {eta / 60:.1f} min")


def _best_value(study) -> float:
    try:
        return float(study.best_value)
    except ValueError:
        return float("nan")


def _fail_stale(study) -> None:
    """Trials left RUNNING by a process that died are failed once their heartbeat is stale."""
    import optuna

    try:
        optuna.storages.fail_stale_trials(study)
    except Exception:  # noqa: BLE001 - storages without heartbeat support
        pass


# -- results ------------------------------------------------------------------------------------------
def incumbent(study) -> dict[str, Any]:
    """The study's result: its confirmed trial (stage 1, :func:`confirm_stage1`) or else its best
    finished trial, with settings, scores and resolved parameters."""
    confirmed = study.user_attrs.get("confirmed")
    if confirmed:
        t = study.trials[confirmed["trial"]]
        return {"number": t.number, "value": t.value, "settings": dict(t.params), **t.user_attrs,
                "full_cycle": confirmed["expected"]}
    try:
        best = study.best_trial
    except ValueError:
        raise ValueError(f"study {study.study_name!r} has no finished trial yet") from None
    return {"number": best.number, "value": best.value, "settings": dict(best.params), **best.user_attrs}


def confirm_stage1(setup: TuneSetup, storage: str = DEFAULT_STORAGE, *, top: int = 3,
                   progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Score the ``top`` stage-1 trials, and the defaults' trial, over the full cycle with their spin-up
    frozen (budget level 0) and keep the best that finishes as the stage-1 result: a spin-up chosen
    by its first analysis can still diverge later when nothing refines it (seen for SIF-ODE and KRF
    at N = 10^4), and the level-0 preset is then never worse than the defaults on the tuning seeds.
    Stored in the study (``confirmed``), so it runs once per set of trials."""
    from optuna.trial import TrialState

    s1 = dataclasses.replace(setup, stage=1, budget=None)
    study = open_study(s1, storage, create=False)
    done = sorted((t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE),
                  key=lambda t: t.value)
    if not done:
        raise ValueError(f"study {study.study_name!r} has no finished trial yet")
    held = len(study.get_trials(deepcopy=False))
    old = study.user_attrs.get("confirmed")
    if old and old.get("trials_held") == held:
        return old
    tried, best = [], None
    candidates = done[:top] + [t for t in done[top:] if t.user_attrs.get("defaults")]   # the defaults always
    for t in candidates:
        full = dataclasses.replace(s1, stage1_steps=s1.n_steps, base={**t.user_attrs["params"], "online_iters": 0},
                                   space={})
        try:
            out = Scorer(full).score({})
        except CAUGHT as exc:
            reason = f"{type(exc).__name__}: {exc}".splitlines()[0]
            tried.append({"trial": t.number, "failed": reason})
            if progress:
                progress(f"stage-1 trial {t.number} frozen over {s1.n_steps} steps: {reason[:160]}")
            continue
        exp = {k: out[k] for k in ("score", "ratio", "paper_error", "paper_ratio", "online_seconds")}
        tried.append({"trial": t.number, **exp})
        if progress:
            progress(f"stage-1 trial {t.number} frozen over {s1.n_steps} steps: aa-SW2 {exp['score']:.4f}")
        if best is None or exp["score"] < best[1]["score"]:
            best = (t.number, exp)
    if best is None:
        raise ValueError(f"{study.study_name}: none of the best {top} stage-1 trials finishes {s1.n_steps} steps "
                         f"with its spin-up frozen ({tried})")
    confirmed = {"trial": best[0], "expected": best[1], "tried": tried, "trials_held": held}
    study.set_user_attr("confirmed", confirmed)
    return confirmed


def stage1_incumbent(setup: TuneSetup, storage: str = DEFAULT_STORAGE) -> dict[str, Any]:
    """Resolved parameters of the stage-1 incumbent of ``setup``'s filter and problem."""
    s1 = dataclasses.replace(setup, stage=1, budget=None, base={})
    return incumbent(open_study(s1, storage, create=False))["params"]


def preset_file(setup: TuneSetup, name: str | None = None, out_dir: Path | None = None) -> Path:
    """Where ``setup``'s preset entry goes: ``{model}-N{N}-L{level}.json`` among the shipped presets by default."""
    from ..presets import HERE

    return Path(out_dir or HERE) / f"{name or f'{setup.model}-N{setup.n_particles}-L{setup.level}'}.json"


def write_preset(setup: TuneSetup, storage: str = DEFAULT_STORAGE, *, name: str | None = None,
                 out_dir: Path | None = None, expected: dict | None = None) -> Path:
    """Write the incumbent of ``setup``'s study as the filter's entry of preset ``name``
    (default ``{model}-N{N}-L{level}``) with its space, trials, seeds, score and date."""
    from ..presets import write_preset_entry

    study = open_study(setup, storage, create=False)
    best = incumbent(study)
    path = preset_file(setup, name, out_dir)
    params = dict(best["params"])
    params.pop("online_iters", None) if setup.stage == 2 else params.update(online_iters=0)
    finished = [t for t in study.get_trials(deepcopy=False) if t.state.is_finished()]
    exp = expected or best.get("full_cycle") or {
        k: best.get(k) for k in ("score", "ratio", "paper_error", "paper_ratio", "online_seconds")}
    source = {"study": study.study_name, "storage": storage, "trial": best["number"], "trials": len(finished),
              "seeds": list(setup.seeds), "n_particles": setup.n_particles, "steps": setup.steps,
              "model": setup.model, "model_params": setup.model_params, "budget": setup.level,
              "space": study.user_attrs.get("space", {}), "date": datetime.date.today().isoformat()}
    write_preset_entry(path, setup.filter, params, {**exp, "seeds": list(setup.seeds)}, source)
    return path


def report(setup: TuneSetup, storage: str = DEFAULT_STORAGE, out_dir: Path | None = None,
           top: int = 5) -> tuple[list[dict], list[Path]]:
    """The ``top`` best trials and, in ``out_dir``, Optuna's history and importance plots (PNG)."""
    from optuna.trial import TrialState

    study = open_study(setup, storage, create=False)
    done = sorted((t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE),
                  key=lambda t: t.value)
    rows = [{"trial": t.number, "score": t.value, "ratio": t.user_attrs.get("ratio"),
             "online_seconds": t.user_attrs.get("online_seconds"), **t.params} for t in done[:top]]
    failed = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.FAIL]
    rows += [{"trial": t.number, "score": math.nan, "failed": t.user_attrs.get("failed", "")} for t in failed]
    paths: list[Path] = []
    if out_dir is not None and done:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from optuna.visualization import matplotlib as ovm

        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        stem = study.study_name.replace("/", "_")
        plots = [("history", ovm.plot_optimization_history)]
        if len(done) >= 3 and len(done[0].params) > 1:
            plots.append(("importance", ovm.plot_param_importances))
        for what, fn in plots:
            try:
                ax = fn(study)
            except Exception:  # noqa: BLE001 - importance needs enough varied trials
                continue
            fig = ax.figure if hasattr(ax, "figure") else ax
            fig.set_size_inches(7, 4)
            fig.tight_layout()
            p = out_dir / f"{stem}_{what}.png"
            fig.savefig(p, dpi=120)
            plt.close(fig)
            paths.append(p)
    return rows, paths


def paired_change(default: list[float], preset: list[float]) -> dict[str, Any]:
    """The preset's relative change of aa-SW2 against the defaults, paired by seed (the seeds share
    truths, so the per-seed differences cancel most of the seed-to-seed spread), its standard error,
    and a verdict: ``worse`` where the change exceeds twice its standard error, else ``no worse``."""
    d, p = np.asarray(default, dtype=float), np.asarray(preset, dtype=float)
    base = float(d.mean())
    change = float((p - d).mean()) / base
    sem = float((p - d).std(ddof=1) / np.sqrt(len(d))) / base if len(d) > 1 else None
    worse = sem is not None and change > 2 * sem
    return {"change": change, "change sem": sem, "verdict": "worse" if worse else "no worse"}


# a run summary's figure, its column in a check row, and its key in a preset's ``expected``
CHECK_FIGURES = (("error", "aa-SW2", "score"), ("ratio", "e/f", "ratio"), ("paper_error", "paper aa-SW2", "paper_error"),
                 ("paper_ratio", "paper e/f", "paper_ratio"), ("online_seconds", "online s", "online_seconds"))


def compare_preset(name: str, presets: list[str], *, seeds, model: str = "quadratic", model_params: dict | None = None,
                   n_particles: int = 10_000, n_steps: int = 20, device: str = "cpu", store_dir: Path | None = None,
                   progress: Callable[[str], None] | None = None) -> list[dict]:
    """The filter's defaults against each preset (at the preset's level) on ``seeds``: mean aa-SW2,
    error/floor (ours and the paper code's protocol) and online seconds per step. Spin-ups are
    shared between levels (:func:`reuse_spinups`), so the defaults train once per seed. With
    ``store_dir`` every run is a record there as it finishes, and a rerun skips the stored ones."""
    from .. import models
    from .. import reference as refmod
    from ..filters.learned import reuse_spinups
    from ..presets import read_preset
    from ..cycle import simulate_observations
    from .spec import RunSpec, execute
    from .store import ResultStore

    store = ResultStore(Path(store_dir)) if store_dir is not None else None
    mdl = models.make(model, **(model_params or {}))
    refs: dict[int, Any] = {}
    spinups: dict = {}
    rows = []
    for preset in presets:
        entry = read_preset(preset).get("filters", {}).get(name)
        if entry is None:
            raise ValueError(f"preset {preset!r} has no entry for filter {name!r}")
        level = int(entry.get("source", {}).get("budget", 0))
        out: dict[str, list] = {"default": [], "preset": []}
        for seed in seeds:
            for which in ("default", "preset"):
                spec = RunSpec(model=model, filter=name, n_particles=n_particles, n_steps=n_steps, seed=seed,
                               model_params=dict(model_params or {}), budget=level, device=device,
                               preset=preset if which == "preset" else None, tag=f"check:{preset}:{which}")
                rec = store.get(spec.key()) if store is not None else None
                if rec is None or rec.get("status") != "ok":
                    if seed not in refs:
                        refs[seed] = refmod.compute(mdl, simulate_observations(mdl, n_steps, seed)[1], seed=seed)
                    with reuse_spinups(spinups):
                        rec = execute(spec, reference=refs[seed])
                    if rec["status"] != "ok":
                        raise ValueError(f"{name} {which} at level {level}, seed {seed} failed: {rec['reason']}")
                    if store is not None:
                        store.write(rec)
                out[which].append(rec["summary"])
                if progress:
                    progress(f"{name} {preset} seed {seed} {which}: aa-SW2 {rec['summary']['error']:.4f}")
        row: dict[str, Any] = {"filter": name, "preset": preset, "level": level, "seeds": len(seeds),
                               "check seeds": [int(s) for s in seeds]}
        for which, summaries in out.items():
            for key, short, _ in CHECK_FIGURES:
                vals = np.array([s[key] for s in summaries], dtype=float)
                row[f"{which} {short}"] = float(np.mean(vals))
                if key == "error" and len(vals) > 1:
                    row[f"{which} sem"] = float(vals.std(ddof=1) / np.sqrt(len(vals)))
            row[f"{which} per seed"] = [float(s["error"]) for s in summaries]
        row.update(paired_change(row["default per seed"], row["preset per seed"]))
        rows.append(row)
    return rows


def gate_preset(row: dict) -> bool:
    """Held-out gate: where a check ``row`` judged its preset ``worse`` than the defaults, replace the
    filter's entry of that preset by the defaults (empty ``params``), with the
    defaults' check figures as ``expected`` and the rejected entry and its verdict kept under
    ``source["gate"]``. A user of the preset then never gets settings measured worse than none.
    Returns True if the entry was replaced. The check seeds have chosen between the two, so the
    gated entry's figures are no longer a fresh-seed test."""
    from ..presets import preset_path, read_preset, write_preset_entry

    if row.get("verdict") != "worse":
        return False
    preset, name = row["preset"], row["filter"]
    entry = read_preset(preset).get("filters", {}).get(name)
    if entry is None:
        raise ValueError(f"preset {preset!r} has no entry for filter {name!r}")
    if "gate" in entry.get("source", {}):
        return False
    expected = {key: row[f"default {short}"] for _, short, key in CHECK_FIGURES} | {"seeds": row.get("check seeds")}
    src = entry.get("source", {})
    source = {k: src[k] for k in ("budget", "model", "model_params", "n_particles", "steps") if k in src}
    source.update(date=datetime.date.today().isoformat(),
                  gate={"verdict": row["verdict"], "change": row["change"], "change sem": row.get("change sem"),
                        "check seeds": row.get("check seeds"), "default per seed": row["default per seed"],
                        "preset per seed": row["preset per seed"], "rejected": entry})
    write_preset_entry(preset_path(preset), name, {}, expected, source)
    return True
