"""The run loop, reproducibility, bad input, the result store and the command line."""
import json

import numpy as np
import pytest

import genfilter as gf
from genfilter.cli import main
from genfilter.experiment.run import simulate_observations
from genfilter.experiment.spec import RunSpec, execute
from genfilter.experiment.store import ResultStore, config_hash
from genfilter.params import Params


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GENFILTER_CACHE", str(tmp_path / "cache"))


def test_run_result_shapes():
    model = gf.models.make("quadratic", dim=4)
    res = gf.run(model, gf.filters.make("enkf"), n_particles=300, n_steps=5, seed=1, reference_size=5000)
    assert res.error.shape == res.floor.shape == res.seconds.shape == (5,)
    assert res.particles.shape == (6, 300, 4) and res.truth.shape == (6, 4) and res.observations.shape == (5, 2)
    assert np.all(res.error > 0) and np.all(res.floor > 0) and np.all(res.seconds >= 0)
    rec = res.to_record()
    json.dumps(rec)
    assert rec["n_steps"] == 5


def test_same_seed_is_bit_identical_and_another_seed_differs():
    model = gf.models.make("quadratic", dim=2)
    runs = [gf.run(model, gf.filters.make("sir", seed=s), n_particles=200, n_steps=4, seed=s, reference_size=3000)
            for s in (5, 5, 6)]
    np.testing.assert_array_equal(runs[0].particles, runs[1].particles)
    np.testing.assert_array_equal(runs[0].error, runs[1].error)
    assert not np.array_equal(runs[0].truth, runs[2].truth)


def test_the_truth_does_not_depend_on_the_filter():
    model = gf.models.make("quadratic", dim=2)
    a = gf.run(model, gf.filters.make("sir"), n_particles=100, n_steps=3, seed=2, reference=False)
    b = gf.run(model, gf.filters.make("enkf"), n_particles=100, n_steps=3, seed=2, reference=False)
    np.testing.assert_array_equal(a.observations, b.observations)
    assert np.all(np.isnan(a.error))


@pytest.mark.parametrize("kwargs,match", [({"n_particles": 1}, "n_particles"), ({"n_steps": 0}, "n_steps"),
                                          ({"n_particles": 2.5}, "n_particles")])
def test_run_rejects_bad_sizes(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gf.run(gf.models.make("quadratic", dim=2), gf.filters.make("enkf"), **kwargs)


def test_assimilate_rejects_bad_input():
    flt = gf.filters.make("enkf")
    x, y = np.zeros((10, 2)), np.zeros((10, 1))
    with pytest.raises(ValueError, match="2-D"):
        flt.assimilate(np.zeros(10), y, [0.0])
    with pytest.raises(ValueError, match="rows"):
        flt.assimilate(x, np.zeros((9, 1)), [0.0])
    with pytest.raises(ValueError, match="y_observed"):
        flt.assimilate(x, y, [0.0, 1.0])
    with pytest.raises(ValueError, match="NaN"):
        flt.assimilate(np.full((10, 2), np.nan), y, [0.0])
    with pytest.raises(ValueError, match="NaN"):
        flt.assimilate(x, y, [np.inf])
    with pytest.raises(ValueError, match="at least 2"):
        flt.assimilate(np.zeros((1, 2)), np.zeros((1, 1)), [0.0])


def test_unknown_filter_parameter_and_value():
    with pytest.raises(ValueError, match="unknown filter"):
        gf.filters.make("kalman")
    with pytest.raises(ValueError, match="unknown parameter"):
        gf.filters.make("enkf", width=3)
    with pytest.raises(ValueError, match="inflation"):
        gf.filters.make("enkf", inflation=0.5)
    with pytest.raises(ValueError, match="seed"):
        gf.filters.make("enkf", seed=-1)
    with pytest.raises(ValueError, match="CUDA|cuda"):
        import torch
        if torch.cuda.is_available():
            raise ValueError("cuda present: nothing to check")
        gf.filters.make("enkf", device="cuda")


def test_store_resumes_and_keeps_failures(tmp_path):
    store = ResultStore(tmp_path)
    spec = RunSpec(model="quadratic", filter="enkf", n_particles=100, n_steps=2, model_params={"dim": 2},
                   reference_size=2000)
    assert not store.has(spec.config())
    store.write(spec.config(), execute(spec))
    assert store.has(spec.config()) and len(list(store.records())) == 1
    bad = RunSpec(model="quadratic", filter="enkf", model_params={"dim": 3})
    rec = execute(bad)
    assert rec["status"] == "failed" and "even" in rec["reason"]
    store.write(bad.config(), rec)
    assert not store.has(bad.config())  # failed runs are retried on resume
    assert len(list(store.records(status="failed"))) == 1
    assert config_hash({"a": 1, "b": 2}) == config_hash({"b": 2, "a": 1})


def test_cli_compare_writes_table_records_and_figures(tmp_path, capsys):
    out = tmp_path / "cmp"
    rc = main(["compare", "--filters", "enkf,sir", "-N", "200", "--steps", "4", "--out", str(out),
               "--reference-size", "4000"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "enkf" in printed and "sir" in printed and "error/floor" in printed
    rows = json.loads((out / "compare.json").read_text())
    assert {r["filter"] for r in rows} == {"enkf", "sir"}
    assert (out / "density.png").stat().st_size > 10_000 and (out / "error.png").exists()
    assert len(list((out / "runs").glob("*.json"))) == 2
    assert main(["plot", str(out)]) == 0


@pytest.mark.parametrize("argv,match", [
    (["compare", "--dim", "3", "--filters", "enkf"], "even"),
    (["run", "--filter", "nope"], "unknown filter"),
    (["compare", "-N", "1"], "-N"),
    (["compare", "--filters", "enkf", "--set", "nope=1"], "nope"),
    (["run", "--filter", "sir", "--model", "lorenz63", "--dim", "4"], "lorenz63"),
])
def test_cli_bad_input_exits_2_with_one_line(argv, match, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0] and err[0].startswith("genfilter: error:")


def test_cli_bench_writes_the_design_json(tmp_path):
    """bench: per filter and N the online/spin-up seconds, errors under both protocols, EnKF ratios."""
    path = tmp_path / "bench.json"
    assert main(["bench", "--filters", "sir", "--sizes", "200", "--dim", "2", "--steps", "3",
                 "--json", str(path)]) == 0
    rep = json.loads(path.read_text())
    rows = {r["filter"]: r for r in rep["summary"]}
    assert set(rows) == {"enkf", "sir"}  # the EnKF is always run as the timing baseline
    for r in rows.values():
        assert r["status"] == "ok" and r["N"] == 200
        for key in ("online_seconds", "spinup_seconds", "error", "floor", "paper_error", "paper_floor",
                    "paper_ratio", "online_vs_enkf"):
            assert np.isfinite(r[key])
    assert rows["enkf"]["online_vs_enkf"] == pytest.approx(1.0)
    assert rep["machine"]["threads"] >= 1 and rep["config"]["dim"] == 2
    assert "analysis_ratio" not in rows["sir"]
    assert main(["bench", "--filters", "sir", "--sizes", "200", "--dim", "2", "--steps", "3", "--analysis-only",
                 "--json", str(path)]) == 0
    rows = {r["filter"]: r for r in json.loads(path.read_text())["summary"]}
    assert rows["sir"]["analysis_ratio"] > 0 and np.isfinite(rows["enkf"]["analysis_ratio"])


class _Shift(gf.filters.Filter):
    """A deliberately wrong 'analysis' (x + 5) that records every forecast it is given."""

    name = "shift"
    Params = Params

    def _reset(self):
        self.seen = []

    def _analysis(self, x, y, y_obs, log_likelihood):
        self.seen.append(x.copy())
        return x + 5.0


def test_reference_prior_restarts_every_forecast_from_the_reference():
    """prior='reference' must forecast from reference draws, so a wrong analysis cannot leak into the
    next step (it would with the ordinary cycle); the forecast mean is then A · reference mean."""
    model = gf.models.make("linear-gaussian", dim=2, obs_dim=1)
    ref = gf.reference.compute(model, simulate_observations(model, 4, 0)[1], seed=0)
    for prior, expect_shift in (("filter", True), ("reference", False)):
        flt = _Shift()
        gf.run(model, flt, n_particles=2000, n_steps=4, seed=0, reference=ref, prior=prior)
        for t in range(1, 4):
            want = model.A @ ref.means[t - 1]
            off = np.abs(flt.seen[t].mean(0) - want).max()
            assert (off > 2.0) if expect_shift else (off < 0.1), (prior, t, off)
    with pytest.raises(ValueError, match="prior"):
        gf.run(model, _Shift(), n_particles=100, n_steps=2, reference=ref, prior="oracle")
    with pytest.raises(ValueError, match="joint sample"):
        gf.run(model, _Shift(), n_particles=10**5, n_steps=2, reference=ref, prior="reference")
