"""Outputs are never lost or overwritten, bad files are one line, odd runs are marked. Each test names the
failure it guards against."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import genfilter as gf
from genfilter.cli import main
from genfilter.experiment.driver import run_specs
from genfilter.experiment.spec import RunSpec
from genfilter.experiment.store import ResultStore


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GENFILTER_CACHE", str(tmp_path / "cache"))


def _spec(**kw) -> RunSpec:
    return RunSpec(**{"model": "quadratic", "filter": "enkf", "n_particles": 50, "n_steps": 2,
                      "model_params": {"dim": 2}, "reference_size": 2000, **kw})


_RUN = ["run", "--model", "quadratic", "--dim", "2", "--filter", "enkf", "-N", "50", "--steps", "2",
        "--reference-size", "2000"]


def _one_error_line(capsys) -> str:
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("genfilter: error: "), err
    return err[0]


# -- the store is checked before any work; a failed write keeps the result ------------------------------
def test_an_unwritable_runs_folder_is_refused_before_any_run(tmp_path, capsys, monkeypatch):
    """``--out`` was probed, ``runs/`` was not: a ``runs`` that is a file (or read-only) gave a 22-line
    FileExistsError traceback after the whole run. Now one line before the reference is computed."""
    monkeypatch.setattr(gf.reference, "compute", lambda *a, **k: pytest.fail("reference computed"))
    out = tmp_path / "o"
    out.mkdir()
    (out / "runs").write_text("")
    assert main([*_RUN, "--out", str(out)]) == 2
    line = _one_error_line(capsys)
    assert str(out / "runs") in line and "not a writable folder" in line, line
    with pytest.raises(ValueError, match="not a writable folder"):
        run_specs([_spec()], ResultStore(out))


def test_a_write_that_fails_after_the_run_keeps_the_result_and_says_where(tmp_path, capsys, monkeypatch):
    """A record write that fails once the run is done (disk full, permissions changed) raised a
    PermissionError traceback and lost the finished result. Now the record comes back with its summary
    and ``unsaved`` naming the file; the command prints the table, one line why, and exits 1."""
    def refuse(self, record):
        raise PermissionError(13, "Permission denied", str(self.path(record["hash"])))

    monkeypatch.setattr(ResultStore, "write", refuse)
    (rec,) = run_specs([_spec()], ResultStore(tmp_path / "api"))
    assert rec["status"] == "ok" and np.isfinite(rec["summary"]["error"])
    assert rec["unsaved"].startswith(str(tmp_path / "api" / "runs")) and "Permission denied" in rec["unsaved"]
    out = tmp_path / "o"
    assert main([*_RUN, "--out", str(out)]) == 1
    cap = capsys.readouterr()
    assert "enkf" in cap.out and "Traceback" not in cap.err
    assert "could not store the run enkf N=50 seed 0" in cap.err and "Permission denied" in cap.err
    assert json.loads((out / "run.json").read_text())[0]["status"] == "ok"


# -- assimilate never overwrites ---------------------------------------------------------------------
def test_a_second_assimilate_into_one_folder_is_refused_unless_overwrite(tmp_path, capsys):
    """A second ``genfilter assimilate`` into the same ``--out`` replaced the first run's ensembles,
    record and figure without a word. Now it is refused, naming what is there, and nothing is touched;
    ``--overwrite`` replaces them."""
    obs = tmp_path / "obs.csv"
    obs.write_text("y1\n0.1\n0.2\n0.3\n")
    out = tmp_path / "o"
    cmd = ["assimilate", "--model", "quadratic", "--model-param", "dim=2", "--observations", str(obs),
           "--filter", "enkf", "--out", str(out)]
    assert main([*cmd, "-N", "50"]) == 0
    first = (out / "assimilate.json").read_bytes()
    capsys.readouterr()
    assert main([*cmd, "-N", "60"]) == 2
    line = _one_error_line(capsys)
    assert "already holds an assimilation (assimilate.json" in line and "--overwrite" in line, line
    assert (out / "assimilate.json").read_bytes() == first
    assert main([*cmd, "-N", "60", "--overwrite"]) == 0
    assert json.loads((out / "assimilate.json").read_text())["config"]["n_particles"] == 60


# -- observation time axes must increase, in every format -------------------------------------------
@pytest.mark.parametrize("times,match", [
    ([0.5, 0.3, 0.1, 0.2], r"time coordinate 'time', index 1: time 0.3 is not after the previous one, 0.5"),
    ([1.0, 2.0, 2.0, 3.0], r"index 2: time 2.0 is not after the previous one, 2.0"),
    ([1.0, np.nan, 3.0, 4.0], r"index 1: the time is missing"),
    (np.array(["2024-01-02", "2024-01-01", "2024-01-03", "2024-01-04"], dtype="datetime64[ns]"), r"index 1: time"),
])
def test_a_netcdf_time_axis_that_does_not_increase_is_refused(tmp_path, times, match):
    """A NetCDF whose time axis went down (0.5, 0.3, 0.1, 0.2) was accepted, and the stored ensembles' time
    axis became that; the CSV reader refuses it. Now every format refuses it, naming the index."""
    xr = pytest.importorskip("xarray")
    path = tmp_path / "obs.nc"
    xr.Dataset({"observations": (("time", "observed"), np.zeros((4, 1)))}, coords={"time": times}).to_netcdf(path)
    with pytest.raises(ValueError, match=match) as exc:
        gf.io.read_observations(path, 1)
    assert str(path) in str(exc.value)
    good = tmp_path / "good.nc"
    xr.Dataset({"observations": (("time", "observed"), np.zeros((3, 1)))}, coords={"time": [0.1, 0.2, 0.4]}).to_netcdf(good)
    assert list(gf.io.read_observations(good, 1).time) == [0.1, 0.2, 0.4]


# -- preset files of the wrong shape -----------------------------------------------------------------
@pytest.mark.parametrize("data,match", [
    ([1, 2], "expected a JSON object .*, got a list"),
    ({"filters": {"otf": 5}}, "the entry of filter 'otf' must be an object .*, got a number"),
    ({"filters": ["otf"]}, '"filters" must be an object'),
    ({"filters": {"otf": {"params": [1]}}}, '"params" of filter \'otf\' must be an object'),
])
@pytest.mark.parametrize("filt", ["enkf", "otf"])
def test_a_preset_file_of_the_wrong_shape_is_one_line_naming_it(tmp_path, capsys, monkeypatch, data, match, filt):
    """A preset that is a JSON list, or ``{"filters": {"otf": 5}}``, ended in an AttributeError traceback
    ('list' object has no attribute 'get'). Now one line names the file and the shape expected."""
    monkeypatch.setattr(gf.reference, "compute", lambda *a, **k: pytest.fail("reference computed"))
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    assert main([*_RUN[:6], filt, *_RUN[7:], "--preset", str(path), "--out", str(tmp_path / "o")]) == 2
    line = _one_error_line(capsys)
    import re
    assert str(path) in line and re.search(match, line), line
    with pytest.raises(ValueError, match=match):
        gf.filters.make("otf", preset=str(path))


# -- command-line options that were silently ignored or miscounted ------------------------------------
def test_scheduler_without_dask_is_refused(tmp_path, capsys):
    """``--scheduler tcp://...`` without ``--executor dask`` ran locally without a word."""
    assert main([*_RUN, "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "o")]) == 2
    assert "--scheduler applies to --executor dask only" in _one_error_line(capsys)
    assert not (tmp_path / "o").exists()
    with pytest.raises(ValueError, match="--executor dask only"):
        run_specs([_spec()], None, scheduler="tcp://127.0.0.1:1")


@pytest.mark.parametrize("make", [False, True])
def test_report_only_on_a_folder_without_runs_says_so_and_creates_nothing(tmp_path, capsys, make):
    """``reproduce --report-only`` on a missing or empty folder printed "no path specified" and left
    empty tables and figure folders behind."""
    out = tmp_path / "r"
    if make:
        (out / "runs").mkdir(parents=True)
    assert main(["reproduce", "--report-only", "--out", str(out)]) == 2
    line = _one_error_line(capsys)
    assert "no stored runs" in line and ("empty" if make else "no such folder") in line, line
    assert sorted(p.name for p in tmp_path.rglob("*")) == (["r", "runs"] if make else [])


def test_budget_help_says_which_levels_and_why_any_integer():
    """``--budget 3`` ran while the help listed the levels 0, 1, 4, 16 only; the level scales the online
    iterations linearly, so every integer is a budget, and the help now says so."""
    from genfilter.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command").choices
    for cmd in ("run", "compare", "assimilate", "bench"):
        (act,) = [a for a in sub[cmd]._actions if a.dest == "budget"]
        assert "any integer >= 0" in act.help and "0, 1, 4, 16" in act.help, (cmd, act.help)


def test_the_tuning_counter_counts_a_resumed_study_as_the_loop_does():
    """A resumed study with a killed trial (failed by the heartbeat, not counted by the loop) printed
    "4/4 done" with one trial still to run, and paced the ETA by the trials of earlier sessions."""
    optuna = pytest.importorskip("optuna")
    from optuna.trial import TrialState, create_trial

    from genfilter.experiment.tune import _announce

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    study = optuna.create_study()
    dist = {"x": optuna.distributions.FloatDistribution(0, 1)}
    for value in (0.3, 0.2):
        study.add_trial(create_trial(params={"x": value}, distributions=dist, value=value))
    study.add_trial(create_trial(params={"x": 0.5}, distributions=dist, state=TrialState.FAIL))   # killed
    initial = frozenset(t.number for t in study.trials)
    seen = set(initial)
    study.add_trial(create_trial(params={"x": 0.1}, distributions=dist, value=0.1))
    msgs: list[str] = []
    _announce(study, seen, msgs.append, 4, __import__("time").perf_counter() - 60.0, initial=initial)
    assert len(msgs) == 1 and "3/4 done" in msgs[0] and "ETA 1.0 min" in msgs[0], msgs


# -- two processes on one store do not compute the same run -------------------------------------------
def _lock(store: ResultStore, key: str, pid: int) -> Path:
    import socket

    store.runs.mkdir(parents=True, exist_ok=True)
    path = store.runs / f"{key}.lock"
    path.write_text(f"{pid} {socket.gethostname()}\n")
    return path


def test_a_run_another_process_is_computing_is_waited_for_not_computed_twice(tmp_path, monkeypatch):
    """Two sweeps on one ``--out`` both computed every run (each saw no record yet). Now a run holds
    ``runs/<hash>.lock`` while it is computed: the second process waits and takes the first's record."""
    import shutil
    import subprocess
    import sys
    import threading

    from genfilter.experiment import driver

    first = ResultStore(tmp_path / "a")
    (done,) = run_specs([_spec()], first)
    store = ResultStore(tmp_path / "b")
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])   # a live process
    try:
        lock = _lock(store, done["hash"], other.pid)
        monkeypatch.setattr(driver, "LOCK_POLL", 0.02)
        monkeypatch.setattr(driver, "execute", lambda *a, **k: pytest.fail("computed a run another process holds"))
        got: list = []
        waiter = threading.Thread(target=lambda: got.extend(run_specs([_spec()], store)))
        waiter.start()
        __import__("time").sleep(0.5)
        assert waiter.is_alive() and not got          # waiting, not computing
        shutil.copy(first.path(done["hash"]), store.path(done["hash"]))   # the other process stores it
        lock.unlink()
        waiter.join(timeout=30)
    finally:
        other.kill()
        other.wait()
    (rec,) = got
    assert rec["waited"] and rec["skipped"] and rec["summary"] == done["summary"]


def test_a_lock_left_by_a_dead_process_is_reclaimed(tmp_path):
    """A sweep killed mid-run leaves its lock: the next one (on this host) sees the pid is gone and runs it."""
    import subprocess
    import sys

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    store = ResultStore(tmp_path)
    (probe,) = run_specs([_spec()], ResultStore(tmp_path / "probe"))
    lock = _lock(store, probe["hash"], dead.pid)
    (rec,) = run_specs([_spec()], store)
    assert rec["status"] == "ok" and not rec.get("skipped") and store.has(rec["hash"])
    assert not lock.exists() and not list(store.runs.glob("*.lock"))


# -- warnings on the command line: one line each, repeats counted ---------------------------------------


class _Noisy(gf.filters.Filter):
    """An EnKF-free identity analysis that warns twice at every step, as a learned filter extrapolating
    and a model overflowing would."""

    name = "noisy"
    Params = gf.params.Params

    def _analysis(self, x, y, y_obs, log_likelihood):
        import warnings

        warnings.warn(f"filter 'noisy', analysis step {self.step}: the observation lies far out",
                      gf.filters.ExtrapolationWarning, stacklevel=2)
        np.log(np.zeros(1) - 1.0)   # numpy's RuntimeWarning: invalid value
        return x


def _no_source_lines(err: str) -> None:
    assert "warnings.warn(" not in err and "np.log(" not in err and ".py:" not in err, err


def test_a_runs_warnings_are_one_line_each_and_counted(registered, tmp_path, capsys):
    """ExtrapolationWarning and numpy RuntimeWarning printed Python's two-line form (file:line, then the
    source line) at every step. Now each is one line with its count, kept in the run record too."""
    registered("noisy", _Noisy)
    out = tmp_path / "o"
    assert main([*_RUN[:6], "noisy", *_RUN[7:], "--steps", "3", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    _no_source_lines(err)
    lines = [ln for ln in err.splitlines() if ln.startswith("genfilter: warning:")]
    assert len(lines) == 2, lines
    assert "ExtrapolationWarning: filter 'noisy', analysis step 1" in lines[0] and "(3 times)" in lines[0]
    assert "RuntimeWarning: invalid value" in lines[1] and "(3 times)" in lines[1]
    (rec,) = [json.loads(p.read_text()) for p in (out / "runs").glob("*.json")]
    assert [(w["category"], w["count"]) for w in rec["warnings"]] == [("ExtrapolationWarning", 3),
                                                                      ("RuntimeWarning", 3)]


def test_warnings_outside_the_driver_are_one_line_and_their_repeats_counted(registered, tmp_path, capsys):
    """The same in ``assimilate``, which runs the cycle itself: the first of each warning is one line, and
    one line at the end says how many times it came."""
    registered("noisy", _Noisy)
    obs = tmp_path / "obs.csv"
    obs.write_text("y1\n0.1\n0.2\n0.3\n0.4\n")
    assert main(["assimilate", "--model", "quadratic", "--model-param", "dim=2", "--observations", str(obs),
                 "--filter", "noisy", "-N", "30", "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    _no_source_lines(err)
    lines = [ln for ln in err.splitlines() if ln.startswith("genfilter: warning:")]
    assert len(lines) == 4, lines
    assert lines[0].startswith("genfilter: warning: ExtrapolationWarning: filter 'noisy', analysis step 1")
    assert "the ExtrapolationWarning above came 4 times" in lines[2] and "RuntimeWarning above came 4" in lines[3]


# -- a run that has left the posterior is flagged below the divergence bound -----------------------------
class _Away(gf.filters.Filter):
    """Each analysis pushed two ensemble spreads up: below the divergence bound for 3 steps, yet its mean
    leaves the posterior's range (seen: fmf with lr = 1, grad_clip = 0, constant schedule, warmup_frac = 0
    on quadratic n = 2, N = 100: aa-SW2 4.7, 9.7, 13.9, 24x the floor, stored "ok" with no mark)."""

    name = "away"
    Params = gf.params.Params

    def _analysis(self, x, y, y_obs, log_likelihood):
        return x + 2.0 * x.std(0)


def test_a_run_that_left_the_posterior_is_flagged_recorded_printed_and_marked(registered, tmp_path, capsys):
    registered("away", _Away)
    model = gf.models.make("quadratic", dim=2)
    with pytest.warns(gf.errors.PosteriorWarning, match="outside the reference posterior's range"):
        res = gf.run(model, gf.filters.make("away"), n_particles=100, n_steps=3, reference_size=2000)
    assert res.flags and res.flags[0].startswith("outside: analysis step")
    sound = gf.run(model, gf.filters.make("enkf"), n_particles=100, n_steps=3, reference_size=2000)
    assert sound.flags == []
    out = tmp_path / "o"
    assert main(["compare", "--model", "quadratic", "--dim", "2", "--filters", "away,enkf", "-N", "100",
                 "--steps", "3", "--reference-size", "2000", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "PosteriorWarning: filter 'away', analysis step" in cap.err and "away (off posterior)" in cap.out
    recs = {r["filter"]: r for r in (json.loads(p.read_text()) for p in (out / "runs").glob("*.json"))}
    assert recs["away"]["flags"] and "flags" not in recs["enkf"]
    from genfilter.experiment.aggregate import aggregate, markdown_table

    rows = aggregate(list(recs.values()), lambda r: 100, x_name="n_particles")
    assert {r["filter"]: r["off_posterior"] for r in rows} == {"away": 1, "enkf": 0}
    assert "(1 off posterior)" in markdown_table(rows, "n_particles").split("| away |")[1].splitlines()[0]


def test_an_error_rising_several_fold_is_flagged():
    """The second sign: aa-SW2 rising step after step to 2.5x where it began and 30x the floor (here
    0.70, 1.05, 2.39, 4.63: 6.6-fold, 44x the floor at step 4; sound filters' committed runs reach 10-27x
    in rising stretches, which must not be flagged)."""
    import warnings

    class _Creep(_Away):
        name = "creep"

        def _analysis(self, x, y, y_obs, log_likelihood):
            return x + 0.8 * (self.step - 1) * x.std(0)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = gf.run(gf.models.make("quadratic", dim=2), _Creep(), n_particles=100, n_steps=4, reference_size=2000)
    (grew,) = [f for f in res.flags if f.startswith("growing: ")]
    assert "analysis step 4: aa-SW2 grew" in grew and "over steps 1-4" in grew, grew
    assert sum(issubclass(w.category, gf.errors.PosteriorWarning) for w in caught) == len(res.flags) == 2
