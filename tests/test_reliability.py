"""No silent wrong results, nothing lost, every bad input one clear line, early. Each test names the failure it guards against."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import genfilter as gf
from genfilter.cli import main
from genfilter.errors import DivergenceError, ModelOutputError
from genfilter.experiment.driver import run_specs
from genfilter.cycle import simulate_observations
from genfilter.experiment.spec import RunSpec
from genfilter.experiment.store import ResultStore
from genfilter.params import Params


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GENFILTER_CACHE", str(tmp_path / "cache"))


def _user_model(transition=None, observe=None, loglik=True, noise=0.1):
    def trans(x, rng):
        return 0.9 * x + noise * rng.standard_normal(x.shape)

    def obs(x, rng):
        return x[:, :1] + 0.3 * rng.standard_normal((len(x), 1))

    kw = dict(dim_x=2, dim_y=1, sample_initial=lambda n, rng: rng.standard_normal((n, 2)),
              transition=transition or trans, observe=observe or obs, n_steps=4, name="mine",
              transition_truth=lambda x, rng: 0.9 * x)
    if loglik:
        kw["log_likelihood"] = lambda y, x: -0.5 * ((y[0] - x[:, 0]) / 0.3) ** 2
    return gf.models.from_functions(**kw)


# -- 1. every model output checked, named --------------------------------------------------------------
@pytest.mark.parametrize("bad,where", [
    (dict(transition=lambda x, rng: x[:, :1]), "transition at step 1"),
    (dict(observe=lambda x, rng: np.zeros((len(x), 3))), "observe at step 1"),
    (dict(transition=lambda x, rng: x * np.nan), "transition"),
    (dict(transition=lambda x, rng: x + 0j), "complex"),
])
def test_a_wrong_model_output_fails_naming_the_function_and_step(bad, where):
    model = _user_model(**bad)
    with pytest.raises(ModelOutputError, match=where):
        gf.run(model, gf.filters.make("enkf"), n_particles=50, n_steps=3, reference=False)


def test_a_wrong_log_likelihood_shape_is_named():
    model = _user_model()
    model._ll = lambda y, x: np.zeros((len(x), 2))
    with pytest.raises(ModelOutputError, match="log_likelihood"):
        gf.run(model, gf.filters.make("sir"), n_particles=50, n_steps=2, reference=False)


def test_nan_dynamics_in_the_reference_name_the_transition_not_the_likelihood():
    calls = {"n": 0}

    def trans(x, rng):  # fine for the truth's one-row calls, NaN for the reference's clouds
        calls["n"] += 1
        return x * (np.nan if len(x) > 100 else 0.9)

    model = _user_model(transition=trans)
    model._trans_truth = None
    with pytest.raises(ModelOutputError, match="transition.*SIR reference"):
        gf.reference.compute(model, np.zeros((3, 1)), size=1000, cache=False)


# -- 2. the reference cache never reuses another model's reference --------------------------------------
def test_reference_cache_follows_the_model_dynamics_not_only_its_name():
    obs = np.array([[0.5], [0.1], [-0.3]])
    a = gf.reference.compute(_user_model(noise=0.1), obs, size=5000, seed=0)
    b = gf.reference.compute(_user_model(noise=2.0), obs, size=5000, seed=0)  # same name, dims, observations
    assert b.covs[-1][1, 1] > 5 * a.covs[-1][1, 1]   # a stale cache hit would return a's reference
    c = gf.reference.compute(_user_model(noise=0.1), obs, size=5000, seed=0)
    np.testing.assert_array_equal(a.quantiles, c.quantiles)  # and the same model still hits its cache


# -- 3. the record hash covers the reference size ---------------------------------------------------------
def test_a_run_with_another_reference_size_is_another_record(tmp_path):
    base = dict(model="quadratic", filter="enkf", n_particles=100, n_steps=2, model_params={"dim": 2})
    assert RunSpec(**base).key() != RunSpec(**base, reference_size=2000).key()
    assert RunSpec(**base).key() == RunSpec(**base, device="cpu", tag="other").key()  # not hashed
    store = ResultStore(tmp_path)
    run_specs([RunSpec(**base, reference_size=2000), RunSpec(**base, reference_size=3000)], store)
    assert len(list(store.records())) == 2
    assert RunSpec(**base, filter_params={"inflation": 1.1}).key() != RunSpec(**base).key()


# -- 4. a diverged filter is a failed run ------------------------------------------------------------------
class _Blowup(gf.filters.Filter):
    """Finite but meaningless: the whole ensemble sent 10^6 forecast spreads away at step 3."""

    name = "blowup"
    Params = Params

    def _analysis(self, x, y, y_obs, log_likelihood):
        return x * 1e6 if self.step == 3 else x


def test_a_finite_blow_up_is_a_divergence_error_and_a_failed_record(registered, tmp_path):
    registered("blowup", _Blowup)
    spec = RunSpec(model="quadratic", filter="blowup", n_particles=100, n_steps=5, model_params={"dim": 2},
                   reference_size=2000)
    rec = run_specs([spec], ResultStore(tmp_path))[0]
    assert rec["status"] == "failed" and rec["error_type"] == "DivergenceError"
    assert "analysis step 3" in rec["reason"] and rec["failed_step"] == 3
    stored = json.loads((tmp_path / "runs" / f"{spec.key()}.json").read_text())
    assert stored["status"] == "failed" and "traceback" in stored


class _Drift(gf.filters.Filter):
    """Each analysis inside its forecast's range, but the ensemble drifts away step by step (seen:
    fmf with lr = 1, grad_clip = 0, constant schedule: aa-SW2 15 against a floor of 0.12, stored "ok")."""

    name = "drift"
    Params = Params

    def _analysis(self, x, y, y_obs, log_likelihood):
        return x + 5.0 * x.std(0)


def test_a_gradual_drift_is_caught_against_the_reference_spread(registered):
    registered("drift", _Drift)
    model = gf.models.make("quadratic", dim=2)
    with pytest.raises(DivergenceError, match="reference posterior's spread"):
        gf.run(model, gf.filters.make("drift"), n_particles=200, n_steps=20, reference_size=2000)
    res = gf.run(model, _Drift(), n_particles=200, n_steps=3, reference=False)   # unscored: no reference bound
    assert res.particles.shape == (4, 200, 2)


def test_divergence_bound_does_not_fire_on_sound_filters():
    """EnKF and SIR over a whole quadratic and Lorenz-63 cycle never trip the default bound."""
    for model, n in ((gf.models.make("quadratic", dim=4), 1000), (gf.models.make("lorenz63"), 100)):
        for name in ("enkf", "sir"):
            gf.run(model, gf.filters.make(name), n_particles=n, reference=False)
    with pytest.raises(DivergenceError, match="forecast range"):
        gf.filters.base.divergence_check(np.zeros((10, 1)) + np.arange(10)[:, None], np.full((10, 1), 1e3), 10.0, "x")


# -- 5, 10, 11. bad input: one line, exit 2, before the reference ----------------------------------------
@pytest.mark.parametrize("argv,match", [
    (["run", "--filter", "enkf", "--steps", "0"], "--steps"),
    (["run", "--filter", "enkf", "--steps", "-3"], "--steps"),
    (["run", "--filter", "enkf", "--reference-size", "0"], "--reference-size"),
    (["run", "--filter", "enkf", "--threads", "0"], "--threads"),
    (["run", "--filter", "enkf", "--threads", "-1"], "--threads"),
    (["run", "--filter", "enkf", "--seed", "-1"], "--seed"),
    (["compare", "--filters", ","], "no filter"),
    (["run", "--filter", "fmf", "--set", "widht=3"], "valid keys: "),
    (["run", "--filter", "fmf", "--set", "width=1"], "width"),
    (["run", "--filter", "sir", "--model", "lorenz63", "--dim", "5"], "fixed dimension"),
    (["run", "--filter", "enkf", "--dim", "1000000000"], "GiB of memory"),
    (["run", "--filter", "enkf", "--model", "nope"], "unknown model"),
])
def test_bad_cli_input_is_one_line_and_exit_2_before_any_reference(argv, match, capsys, monkeypatch, tmp_path):
    """Also catches a refused command leaving its empty default output folder (results/run-...) behind."""
    monkeypatch.setattr(gf.reference, "compute", lambda *a, **k: pytest.fail("reference computed"))
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("genfilter: error:") and match in err[0], err
    assert list(tmp_path.iterdir()) == [], "a refused command left folders behind"


def test_bad_out_and_device_fail_before_the_reference(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(gf.reference, "compute", lambda *a, **k: pytest.fail("reference computed"))
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert main(["run", "--filter", "enkf", "--out", str(afile)]) == 2
    assert "is a file" in capsys.readouterr().err
    import torch
    if not torch.cuda.is_available():
        assert main(["run", "--filter", "fmf", "--device", "cuda", "--out", str(tmp_path / "o")]) == 2
        assert "no CUDA" in capsys.readouterr().err
    if os.geteuid() != 0:  # root may write anywhere
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        assert main(["run", "--filter", "enkf", "--out", str(ro / "x")]) == 2
        assert "not writable" in capsys.readouterr().err


def test_python_api_rejects_bad_values_in_one_clear_message():
    model = gf.models.make("quadratic", dim=2)
    with pytest.raises(ValueError, match="seed must be an integer"):
        gf.run(model, gf.filters.make("enkf"), n_particles=10, seed=1.5)
    with pytest.raises(ValueError, match="n_steps"):
        gf.models.make("quadratic", dim=2, n_steps=-1)
    with pytest.raises(ValueError, match="state_std"):
        gf.models.make("quadratic", dim=2, state_std=float("nan"))
    with pytest.raises(ValueError, match="sigma"):
        gf.models.make("lorenz63", sigma=float("nan"))
    with pytest.raises(ValueError, match="has no online budget"):
        gf.filters.make("enkf", budget=4)
    with pytest.raises(ValueError, match="budget"):
        gf.filters.make("fmf", budget=True)


def test_set_options_parse_typed_against_the_filter_and_name_what_is_wrong():
    """``parse_settings`` (the tune command's and the examples' ``--set``): each value typed as its parameter,
    a missing '=' or an unknown key refused by name. Catches values left as strings (an int compared with a
    str later) and a typo passed on silently."""
    from genfilter.params import parse_settings

    cls = gf.filters.get_class("sbf").Params
    assert parse_settings(cls, ["members=2", "g=0.5", "confine=false", "kernel=regression"]) == \
        {"members": 2, "g": 0.5, "confine": False, "kernel": "regression"}
    with pytest.raises(ValueError, match="expects key=value"):
        parse_settings(cls, ["members"])
    with pytest.raises(ValueError, match="unknown parameter 'memebrs'"):
        parse_settings(cls, ["memebrs=2"])


def test_enkf_with_a_constant_observation_is_not_a_linalg_error():
    """A component of y that does not vary over the ensemble (C_yy singular) gets no weight."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal((200, 2))
    y = np.column_stack([x[:, 0] + 0.1 * rng.standard_normal(200), np.ones(200)])
    xa = gf.filters.make("enkf", ridge=0.0).assimilate(x, y, [1.0, 5.0])
    assert np.all(np.isfinite(xa)) and abs(xa[:, 0].mean() - 1.0) < 0.2


# the pass-through is LearnedFilter's (SIF-ODE and SBF share it; SBF would cost 15 s here); KRF has its own part
@pytest.mark.parametrize("name", ["otf", "krf", "fmf", "sif-sde"])
def test_a_state_coordinate_without_spread_keeps_its_value_and_is_no_divergence(name):
    """A state coordinate that no particle varies (a fixed parameter carried in the state) has a
    point-mass prior, so its posterior is the same point. Before, the networks moved it by their
    untrained displacement (KRF over 0.5 units) and the range check, whose scale there is ~0,
    called every learned analysis diverged. The other coordinates must still be updated."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal((200, 3))
    x[:, 1] = 2.0
    y = x[:, [0, 2]] + 0.3 * rng.standard_normal((200, 2))
    flt = gf.filters.make(name, seed=0, spinup_iters=200, online_iters=4)
    for _ in range(2):   # the spin-up and one warm-started step
        xa = flt.assimilate(x, y, [1.5, -1.0])
    assert np.all(xa[:, 1] == 2.0)
    # the free coordinates' exact posterior: means 1.5 / 1.09 = 1.38 and -0.92, std 0.3 / √1.09 = 0.29
    # (KRF with the fixed coordinate in its likelihood gave x₁ a mean of 3.9 at 1000 spin-up iterations)
    np.testing.assert_allclose(xa[:, [0, 2]].mean(0), [1.376, -0.917], atol=0.3)
    np.testing.assert_allclose(xa[:, [0, 2]].std(0), 0.287, atol=0.12)


@pytest.mark.parametrize("name", ["otf", "krf", "fmf"])
def test_an_observation_coordinate_without_spread_is_ignored(name):
    """A simulated observation that every particle predicts alike tells the pairs nothing about x, so
    the analysis must not depend on its realised value. Before, the standardised observation was
    (y_obs - c) / 1: a value no training pair had, fed to the networks as a condition (an
    extrapolation that moved the whole ensemble)."""
    rng = np.random.default_rng(1)
    x = rng.standard_normal((200, 2))
    y = np.column_stack([x[:, 0] + 0.3 * rng.standard_normal(200), np.full(200, 3.0)])
    runs = [gf.filters.make(name, seed=0, spinup_iters=20).assimilate(x, y, [1.0, y_fixed])
            for y_fixed in (3.0, 40.0)]
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("name", ["otf", "krf", "fmf"])
def test_a_noise_free_observation_fixes_its_coordinate_at_the_observed_value(name):
    """y_0 = x_0 exactly (a noise-free observation), y_1 = x_1 + noise, x_2 unobserved: the posterior
    of x_0 is the point mass at y_obs[0]. Before, the networks gave it a std of 0.41 (OTF), 0.38 (FMF) and
    0.08 (KRF), its prior's being 2, since neither the decorrelation ("auto" does not decorrelate a joint whose
    covariance is singular) nor the networks' smoothing can represent a conditional without spread. The
    other coordinates must still be updated: x_1's exact posterior has mean -0.4 / 1.25 = -0.32 and std
    √0.2 = 0.45; x_2, independent of y, keeps its N(0, 1.5²)."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal((1000, 3)) * [2.0, 1.0, 1.5]
    y = np.column_stack([x[:, 0], x[:, 1] + 0.5 * rng.standard_normal(1000)])
    flt = gf.filters.make(name, seed=0, spinup_iters=500 if name == "krf" else 100, online_iters=4)  # KRF's x_1 needs it
    for _ in range(2):   # the spin-up and one warm-started step
        xa = flt.assimilate(x, y, [1.3, -0.4])
    np.testing.assert_allclose(xa[:, 0], 1.3, atol=1e-6)
    assert abs(xa[:, 1].mean() + 0.32) < 0.15 and 0.3 < xa[:, 1].std() < 0.65
    assert abs(xa[:, 2].mean()) < 0.3 and 1.1 < xa[:, 2].std() < 1.9


@pytest.mark.parametrize("name", ["otf", "krf", "sif-sde"])
def test_a_conserved_combination_of_coordinates_stays_conserved(name):
    """x_2 = x_0 + x_1 in every particle (a linear conservation law: no coordinate lacks spread, one
    combination does), y = x_0 + noise. The posterior keeps x_2 - x_0 - x_1 = 0 in every particle; before,
    the networks broke it by a std of 0.004 (KRF) to 0.12 (SIF-SDE). The update itself must stand: x_0's exact
    posterior has mean 1.5 / 1.09 = 1.38 and std 0.29, and x_1, independent of y, keeps its N(0, 1)."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal((1000, 3))
    x[:, 2] = x[:, 0] + x[:, 1]
    y = x[:, :1] + 0.3 * rng.standard_normal((1000, 1))
    xa = gf.filters.make(name, seed=0, spinup_iters=200).assimilate(x, y, [1.5])
    np.testing.assert_allclose(xa[:, 2] - xa[:, 0] - xa[:, 1], 0.0, atol=1e-9)
    assert abs(xa[:, 0].mean() - 1.38) < 0.1 and 0.2 < xa[:, 0].std() < 0.45
    assert abs(xa[:, 1].mean()) < 0.15 and 0.75 < xa[:, 1].std() < 1.2


def test_an_observation_beyond_the_simulated_range_is_recorded_and_warned():
    """A realised observation outside the range of the simulated ones is where a learned map extrapolates
    (OTF's analysis mean was 3.44 where the exact one is 4.5: README). The filter says so: ``info`` records how
    far beyond the range it lies, in spreads of the simulated y, and more than half a spread warns, naming
    the filter and the step. Inside the range nothing warns."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal((300, 2))
    y = x[:, :1] + 0.3 * rng.standard_normal((300, 1))
    flt = gf.filters.make("fmf", seed=0, spinup_iters=20, online_iters=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        flt.assimilate(x, y, [0.5])
    assert flt.info["y_obs_beyond"] == 0.0
    far = y.max() + 2.0 * y.std()
    with pytest.warns(gf.filters.ExtrapolationWarning, match=r"filter 'fmf', analysis step 2: .* 2 spreads beyond"):
        flt.assimilate(x, y, [far])
    assert abs(flt.info["y_obs_beyond"] - 2.0) < 1e-3


def test_few_particles_for_many_observations_are_not_taken_as_noise_free():
    """With N <= m + 1 the in-sample regression of x on y is exact for every coordinate, so every
    residual vanishes; the noise-free rule above must not read that as a point-mass posterior (a first
    form of it collapsed all of N = 8, m = 10 to one point)."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal((8, 3))
    y = np.hstack([x, x]) @ rng.standard_normal((6, 10)) + 0.5 * rng.standard_normal((8, 10))
    xa = gf.filters.make("fmf", seed=0, spinup_iters=20).assimilate(x, y, y[0] + 0.1)
    assert np.all(xa.std(axis=0) > 0.05)


# -- 6, 7. every record written as its run ends; failed runs too; no phantom paths ----------------------
class _Interrupt(gf.filters.Filter):
    name = "interrupt"
    Params = Params

    def _analysis(self, x, y, y_obs, log_likelihood):
        raise KeyboardInterrupt


class _Boom(gf.filters.Filter):
    name = "boom"
    Params = Params

    def _analysis(self, x, y, y_obs, log_likelihood):
        raise gf.filters.NonFiniteError("boom: NaN at analysis step 1")


def test_an_interrupt_keeps_the_records_of_finished_runs(registered, tmp_path):
    registered("interrupt", _Interrupt)
    store = ResultStore(tmp_path)
    base = dict(model="quadratic", n_particles=100, n_steps=2, model_params={"dim": 2}, reference_size=2000)
    specs = [RunSpec(filter="enkf", **base), RunSpec(filter="sir", **base), RunSpec(filter="interrupt", **base)]
    with pytest.raises(KeyboardInterrupt):
        run_specs(specs, store)
    assert {r["filter"] for r in store.records()} == {"enkf", "sir"}


def test_a_failed_run_is_a_record_exit_1_and_no_phantom_paths(registered, tmp_path, capsys):
    registered("boom", _Boom)
    out = tmp_path / "o"
    assert main(["run", "--filter", "boom", "-N", "50", "--steps", "2", "--dim", "2", "--out", str(out),
                 "--reference-size", "2000"]) == 1
    err = capsys.readouterr().err
    recs = list(ResultStore(out).records(status="failed"))
    assert len(recs) == 1 and "NonFiniteError" in recs[0]["reason"]
    assert "density.png" not in err and "error.png" not in err and "boom failed" in err


# -- 8, 9. damaged files are reported and redone ---------------------------------------------------------
def test_a_truncated_reference_cache_entry_is_recomputed(tmp_path):
    model = gf.models.make("quadratic", dim=2)
    _, obs = simulate_observations(model, 3, 0)
    ref = gf.reference.compute(model, obs, size=2000)
    (entry,) = list((tmp_path / "cache" / "references").glob("*.npz"))
    entry.write_bytes(entry.read_bytes()[:100])
    again = gf.reference.compute(model, obs, size=2000)
    np.testing.assert_array_equal(ref.quantiles, again.quantiles)
    assert gf.reference.Reference.load(entry).n_steps == 3   # overwritten with a readable entry


def test_plot_and_resume_report_damaged_records_by_name(tmp_path, capsys):
    spec = RunSpec(model="quadratic", filter="enkf", n_particles=100, n_steps=2, model_params={"dim": 2},
                   reference_size=2000)
    store = ResultStore(tmp_path)
    run_specs([spec], store)
    (tmp_path / "runs" / "truncated.json").write_text('{"status": "ok", "filt')
    (tmp_path / "runs" / "foreign.json").write_text('{"hello": 1}')
    assert main(["plot", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "truncated.json" in err and "foreign.json" in err and (tmp_path / "errors-from-records.png").exists()
    good = tmp_path / "runs" / f"{spec.key()}.json"
    good.write_text(good.read_text()[:50])     # a record cut short is redone, exactly once
    rec = run_specs([spec], store)[0]
    assert not rec.get("skipped") and store.has(spec.key())


# -- fault injection: SIGINT and SIGKILL mid-sweep ---------------------------------------------------------
def _bench_cmd(out: Path):
    return [sys.executable, "-m", "genfilter.cli", "bench", "--filters", "sir", "--sizes", "300", "--dim", "2",
            "--steps", "8", "--seeds", "5", "--threads", "1", "--out", str(out), "--json", str(out / "b.json")]


def _records(out: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]


# SIGTERM takes SIGINT's path (cli.Terminated is a KeyboardInterrupt); its own test is the pool one below,
# which also kills a pooled command
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_a_sweep_killed_midway_keeps_each_finished_record_once_and_a_rerun_completes(tmp_path, sig):
    out = tmp_path / "sweep"
    env = {**os.environ, "GENFILTER_CACHE": str(tmp_path / "cache")}
    # a test run started in the background (`cmd &` without job control) ignores SIGINT, and so would
    # the child: give it the default disposition so that Python turns SIGINT into KeyboardInterrupt
    proc = subprocess.Popen(_bench_cmd(out), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while time.time() < deadline and len(list((out / "runs").glob("*.json"))) < 3:
        time.sleep(0.05)
    proc.send_signal(sig)
    proc.wait(timeout=60)
    before = _records(out)                              # every file parses: atomic writes
    assert 3 <= len(before) < 10, len(before)
    assert not list((out / "runs").glob(".*.tmp")) or sig == signal.SIGKILL
    subprocess.run(_bench_cmd(out), env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    after = _records(out)
    assert len(after) == 10 and len({r["hash"] for r in after}) == 10
    assert all(r["status"] == "ok" for r in after)
    kept = {r["hash"]: r["wall_seconds"] for r in before}
    assert all(r["wall_seconds"] == kept[r["hash"]] for r in after if r["hash"] in kept)  # not redone


def _spawned_workers(parent: int, tag: str | None = None) -> list[int]:
    """Pids of the multiprocessing workers (``spawn_main`` in their command line) whose parent is ``parent``
    and, given ``tag``, whose environment holds it (``parent = 1``, a tag: this test's orphans)."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            found = ppid == parent and b"spawn_main" in (stat.parent / "cmdline").read_bytes() and \
                (tag is None or tag.encode() in (stat.parent / "environ").read_bytes())
        except (OSError, ValueError, IndexError):
            continue
        if found:
            pids.append(int(stat.parent.name))
    return pids


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_a_stopped_command_leaves_no_pool_worker_running(tmp_path, sig):
    """Catches workers that outlive their command: before, SIGTERM killed only the parent and each worker
    finished its run (minutes to hours at paper sizes) for a record nobody writes. SIGTERM stops them
    through the pool (exit 143); after a SIGKILL, which no handler sees, each worker notices that its
    parent is gone and exits (once its imports are done: on a loaded machine, seconds)."""
    out = tmp_path / "cmp"
    env = {**os.environ, "GENFILTER_CACHE": str(tmp_path / "cache")}
    cmd = [sys.executable, "-m", "genfilter.cli", "compare", "--filters", "fmf,sif-ode", "--dim", "2", "-N", "1000",
           "--steps", "5", "--workers", "2", "--threads", "1", "--set", "spinup_iters=50000", "--out", str(out)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline, workers = time.time() + 120, []
    while time.time() < deadline and len(workers) < 2 and proc.poll() is None:
        time.sleep(0.2)
        workers = _spawned_workers(proc.pid)
    assert len(workers) == 2, "the two pool workers never started"
    time.sleep(3.0)                                     # both are inside their (long) spin-ups
    proc.send_signal(sig)
    assert proc.wait(timeout=30) == (143 if sig == signal.SIGTERM else -signal.SIGKILL)
    if sig == signal.SIGTERM:
        assert "terminated" in proc.stderr.read().decode()

    def survivors() -> list[int]:
        return sorted({w for w in workers if Path(f"/proc/{w}").exists()} | set(_spawned_workers(1, str(tmp_path))))

    deadline = time.time() + (10 if sig == signal.SIGTERM else 60)   # a loaded machine imports slowly
    while time.time() < deadline and survivors():
        time.sleep(0.1)
    alive = survivors()
    for w in alive:
        os.kill(w, signal.SIGKILL)
    assert not alive, f"workers {alive} outlived the stopped command"


# -- sweep files are checked as the command line is ------------------------------------------------------
_SWEEP = """name = "probe"
model = "quadratic"
model_params = {{ dim = 2 }}
axis = "n_particles"
filters = {filters}
[profiles.quick]
values = {values}
n_steps = 2
seeds = {seeds}
reference_size = 2000
{extra}"""


def _sweep_file(tmp_path, filters='["enkf"]', values="[50]", seeds="1", extra="", top=""):
    path = tmp_path / "probe.toml"
    path.write_text(top + _SWEEP.format(filters=filters, values=values, seeds=seeds, extra=extra))
    return path


@pytest.mark.parametrize("kw,match", [
    (dict(extra="n_step = 3\n"), r"unknown key\(s\) 'n_step' in \[profiles.quick\]; valid: .*n_steps"),
    (dict(top='titel = "x"\n'), r"unknown key\(s\) 'titel' in the file; valid: .*title"),
    (dict(seeds="0"), "seeds must be an integer >= 1, got 0"),
    (dict(seeds="-2"), "seeds must be an integer >= 1, got -2"),
    (dict(filters="[]"), "filters must be a non-empty list"),
    (dict(values="[]"), "non-empty list of values"),
    (dict(values="[200.5]"), r"values \(n_particles\) must be an integer >= 2, got 200.5"),
    (dict(extra="[profiles.quick.filter_params]\nfmff = { lr = 1e-3 }\n"), "unknown filter 'fmff'"),
    (dict(filters='["enkf", "enkf"]'), "'enkf' is named twice in filters"),
    (dict(values="[200, 200]"), r"200 is named twice in \[profiles.quick\] values"),
])
def test_a_bad_sweep_file_is_one_line_naming_the_key_before_any_run(kw, match, tmp_path, capsys, monkeypatch):
    """Catches what a sweep file let through silently: a misspelt key ignored (``n_step = 3`` ran the
    model's 20 steps), ``seeds = 0`` or ``filters = []`` giving exit 0 and an empty table,
    ``values = [200.5]`` truncated to N = 200, and a filter or value named twice counted twice; an empty
    ``values`` list stays refused, now naming the file."""
    monkeypatch.setattr(gf.reference, "compute", lambda *a, **k: pytest.fail("reference computed"))
    out = tmp_path / "o"
    assert main(["sweep", str(_sweep_file(tmp_path, **kw)), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("genfilter: error: sweep file ") and "probe.toml" in err[0], err
    import re
    assert re.search(match, err[0]), err[0]
    assert not out.exists()


def test_an_integral_float_is_an_ensemble_size_and_a_sweep_file_still_loads(tmp_path):
    """``values = [100.0]`` is exactly N = 100 (kept, as an int); the seeds of the API must be distinct too."""
    from genfilter.experiment.sweep import load_sweep

    sw = load_sweep(str(_sweep_file(tmp_path, values="[100.0, 200]")), "quick")
    assert [s.n_particles for s in sw.specs()] == [100, 200] and isinstance(sw.values[0], int)
    with pytest.raises(ValueError, match="distinct"):
        load_sweep(str(_sweep_file(tmp_path)), "quick", seeds=(3, 3))
    with pytest.raises(ValueError, match="seeds must be an integer >= 1"):
        load_sweep(str(_sweep_file(tmp_path)), "quick", seeds=0)


def test_aggregation_counts_each_distinct_run_once():
    """The same record listed twice (a spec named twice, or a run read back for two specs) is one seed.
    Before, two records listed four times gave seeds = 4 and a standard error of half the true one."""
    from genfilter.experiment.aggregate import aggregate

    recs = [{"filter": "enkf", "status": "ok", "hash": h, "summary": {"error": e, "floor": 0.1}}
            for h, e in (("a", 0.3), ("b", 0.5))]
    (row,) = aggregate(recs * 4, lambda r: 50, x_name="n_particles")
    (once,) = aggregate(recs, lambda r: 50, x_name="n_particles")
    assert row["seeds"] == 2 and row["error_sem"] == pytest.approx(once["error_sem"]) == pytest.approx(0.1)


def test_a_run_listed_twice_is_computed_once_and_returned_for_both(tmp_path, monkeypatch):
    """Two specs of one run (the same hash: a filter or value named twice through the API) ran twice,
    and both copies went into the tables. Now the driver computes it once and hands the record to each."""
    from genfilter.experiment import driver

    calls = []
    real = driver.execute
    monkeypatch.setattr(driver, "execute", lambda spec, **kw: calls.append(spec) or real(spec, **kw))
    spec = RunSpec(model="quadratic", filter="enkf", n_particles=50, n_steps=2, model_params={"dim": 2},
                   reference_size=2000)
    import dataclasses
    recs = run_specs([spec, dataclasses.replace(spec, tag="again")], ResultStore(tmp_path))
    assert len(calls) == 1 and len(recs) == 2
    assert recs[0]["hash"] == recs[1]["hash"] and recs[1]["tag"] == "again"
    assert recs[0]["summary"] == recs[1]["summary"]
