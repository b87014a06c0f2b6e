"""The run loop, reproducibility, bad input, the result store and the command line."""
import json

import numpy as np
import pytest

import genfilter as gf
from genfilter.cli import main
from genfilter.experiment.driver import run_specs
from genfilter.cycle import simulate_observations
from genfilter.experiment.spec import RunSpec, execute
from genfilter.experiment.store import ResultStore, config_hash
from genfilter.metrics import aa_sw2, rmse
from genfilter.filters.base import FilterParams


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GENFILTER_CACHE", str(tmp_path / "cache"))


def test_run_result_values_are_the_scores_of_its_own_particles():
    """Every per-step figure of a run is recomputed from its particles, truth and reference: catches
    an error scored against the wrong step's reference, a floor of the wrong size, an RMSE against
    the forecast instead of the analysis, or observations that are not those of the truth."""
    model = gf.models.make("quadratic", dim=4)
    res = gf.run(model, gf.filters.make("enkf"), n_particles=300, n_steps=5, seed=1, reference_size=5000)
    ref = res.reference
    assert res.particles.shape == (6, 300, 4) and res.truth.shape == (6, 4) and res.observations.shape == (5, 2)
    for t in range(5):
        xa = res.particles[t + 1]
        assert res.error[t] == pytest.approx(aa_sw2(xa, ref.quantiles[t]), rel=1e-12)
        assert res.rmse[t] == pytest.approx(rmse(xa, res.truth[t + 1]), rel=1e-12)
        # the floor is the error of N exact reference draws: a few times below the EnKF's on this model
        floors = [aa_sw2(ref.draw(t, 300, np.random.default_rng(k)), ref.quantiles[t]) for k in range(20)]
        assert abs(res.floor[t] - np.mean(floors)) < 4 * np.std(floors) + 1e-9
    # y_t = (x1^2, x3^2) + sqrt(0.1) W: residuals of the truth's observations have the noise's size
    resid = res.observations - res.truth[1:, 0::2] ** 2
    assert 0.1 < resid.std() < 0.6
    assert np.all(res.seconds > 0)
    rec = res.to_record()
    json.dumps(rec)
    assert rec["n_steps"] == 5 and rec["summary"]["error"] == pytest.approx(res.error.mean())
    assert rec["summary"]["paper_ratio"] == pytest.approx(np.mean(res.paper_error) / np.mean(res.paper_floor))


def test_assimilate_gives_the_ensembles_of_run_and_handles_missing_steps():
    """gf.assimilate on the observations gf.run simulated reproduces its ensembles bit for bit; a
    NaN row is a forecast-only step; a partly missing row is refused."""
    model = gf.models.make("linear-gaussian", dim=2, obs_dim=1)
    res = gf.run(model, gf.filters.make("enkf", seed=3), n_particles=400, n_steps=6, seed=3)
    out = gf.assimilate(model, gf.filters.make("enkf", seed=3), res.observations, n_particles=400, seed=3,
                        truth=res.truth)
    np.testing.assert_array_equal(out.particles, res.particles)
    np.testing.assert_allclose(out.rmse, res.rmse)
    obs = res.observations.copy()
    obs[2] = np.nan
    gap = gf.assimilate(model, gf.filters.make("enkf", seed=3), obs, n_particles=400, seed=3, keep="moments",
                        forecasts=True)
    assert gap.particles is None and list(gap.assimilated) == [True, True, False, True, True, True]
    np.testing.assert_array_equal(gap.mean[3], gap.forecasts[2].mean(0))  # no analysis at the gap
    assert np.isnan(gap.seconds[2]) and gap.info[2] == {"missing": True}
    with pytest.raises(ValueError, match="partly missing"):
        gf.assimilate(gf.models.make("linear-gaussian", dim=2, obs_dim=2), gf.filters.make("enkf"),
                      np.array([[0.0, np.nan]]), n_particles=10)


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
    import torch
    if torch.cuda.is_available():  # on a GPU machine CUDA must work, and a missing index must not
        assert gf.filters.make("fmf", device="cuda").device == "cuda"
        with pytest.raises(ValueError, match="cuda:99"):
            gf.filters.make("fmf", device="cuda:99")
    else:
        with pytest.raises(ValueError, match="no CUDA"):
            gf.filters.make("enkf", device="cuda")


def test_store_resumes_and_keeps_failures(tmp_path):
    store = ResultStore(tmp_path)
    spec = RunSpec(model="quadratic", filter="enkf", n_particles=100, n_steps=2, model_params={"dim": 2},
                   reference_size=2000)
    key = spec.key()
    assert not store.has(key)
    recs = run_specs([spec], store)
    assert recs[0]["status"] == "ok" and store.has(key) and len(list(store.records())) == 1
    assert run_specs([spec], store)[0]["skipped"]
    bad = RunSpec(model="quadratic", filter="enkf", model_params={"dim": 3})
    rec = execute(bad)
    assert rec["status"] == "failed" and "even" in rec["reason"]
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
    """bench: per filter and N the online/spin-up seconds, errors under both protocols, EnKF ratios,
    each the mean over the runs it lists (catches a summary that mixes sizes, filters or priors)."""
    path = tmp_path / "bench.json"
    assert main(["bench", "--filters", "sir", "--sizes", "200", "--dim", "2", "--steps", "3", "--seeds", "2",
                 "--json", str(path)]) == 0
    rep = json.loads(path.read_text())
    rows = {r["filter"]: r for r in rep["summary"]}
    assert set(rows) == {"enkf", "sir"}  # the EnKF is always run as the timing baseline
    for name, r in rows.items():
        runs = [x for x in rep["runs"] if x["filter"] == name]
        assert r["status"] == "ok" and r["N"] == 200 and r["seeds"] == 2 == len(runs)
        for key in ("error", "floor", "online_seconds", "spinup_seconds", "paper_error", "paper_floor"):
            assert r[key] == pytest.approx(np.mean([x["summary"][key] for x in runs]))
        assert r["paper_ratio"] == pytest.approx(np.mean([x["summary"]["paper_ratio"] for x in runs]))
        assert r["ratio"] == pytest.approx(r["error"] / r["floor"])
    assert rows["enkf"]["online_vs_enkf"] == pytest.approx(1.0)
    assert rows["sir"]["online_vs_enkf"] == pytest.approx(rows["sir"]["online_seconds"] / rows["enkf"]["online_seconds"])
    assert rep["machine"]["threads"] >= 1 and rep["config"]["dim"] == 2
    assert "analysis_ratio" not in rows["sir"]
    assert main(["bench", "--filters", "sir", "--sizes", "200", "--dim", "2", "--steps", "3", "--analysis-only",
                 "--json", str(path)]) == 0
    rep = json.loads(path.read_text())
    rows = {r["filter"]: r for r in rep["summary"]}
    alone = [x for x in rep["runs"] if x["filter"] == "sir" and x["spec"]["prior"] == "reference"]
    assert len(alone) == 1 and rows["sir"]["analysis_ratio"] == pytest.approx(alone[0]["summary"]["paper_ratio"])



def test_cli_bench_dims_reports_each_dimension_and_the_cost_slope(tmp_path, capsys):
    """bench --dims: one summary row per (filter, n, N), each the mean of that dimension's runs only,
    a log-log slope of online s/step against n that matches the rows, and the figure beside the JSON
    (catches rows that pool the dimensions, or a slope taken from the wrong figure)."""
    path = tmp_path / "b.json"
    assert main(["bench", "--filters", "sir", "--sizes", "200", "--dims", "2,4", "--steps", "3",
                 "--json", str(path)]) == 0
    rep = json.loads(path.read_text())
    assert rep["config"]["dims"] == [2, 4]
    rows = {(r["filter"], r["dim"]): r for r in rep["summary"]}
    assert set(rows) == {(f, d) for f in ("enkf", "sir") for d in (2, 4)}
    for (name, d), r in rows.items():
        runs = [x for x in rep["runs"] if x["filter"] == name and x["spec"]["model_params"]["dim"] == d]
        assert len(runs) == 1 and r["error"] == pytest.approx(runs[0]["summary"]["error"])
    for s in rep["scaling"]:
        a, b = rows[(s["filter"], 2)]["online_seconds"], rows[(s["filter"], 4)]["online_seconds"]
        assert s["vs_dim"]["200"] == pytest.approx(np.log(b / a) / np.log(2.0))
    assert (tmp_path / "b-dims-N200.png").stat().st_size > 0
    out = capsys.readouterr().out
    assert "n=2, N=200" in out and "n=4, N=200" in out and "slope" in out


def test_cli_bench_dims_with_one_dimension_still_reports_it(tmp_path):
    """bench --dims with a single n (a resumed or split sweep): the rows still carry ``dim`` and the
    per-n tables and figure are written (catches the summary dropping ``dim`` when the records hold
    one dimension, which made the command fail with KeyError after its runs had finished)."""
    path = tmp_path / "one.json"
    assert main(["bench", "--filters", "sir", "--sizes", "150", "--dims", "4", "--steps", "2",
                 "--json", str(path)]) == 0
    rep = json.loads(path.read_text())
    assert {(r["filter"], r["dim"]) for r in rep["summary"]} == {("enkf", 4), ("sir", 4)}
    assert (tmp_path / "one-dims-N150.png").stat().st_size > 0


def test_bench_dims_on_the_linear_gaussian_model_observe_half_the_state():
    """bench --dims on linear-gaussian: m = n/2 at each n unless --obs-dim is given (catches the
    model's default m = 2 kept at every n, which made n = 8 a different problem from the one measured)."""
    from genfilter.experiment.bench import bench_specs

    specs = bench_specs(["enkf"], [100], model="linear-gaussian", dims=[4, 8])
    assert sorted((s.model_params["dim"], s.model_params["obs_dim"]) for s in specs) == [(4, 2), (8, 4)]
    fixed = bench_specs(["enkf"], [100], model="linear-gaussian", model_params={"obs_dim": 3}, dims=[4, 8])
    assert {s.model_params["obs_dim"] for s in fixed} == {3}


def test_cli_bench_dims_needs_a_model_with_a_dimension(capsys):
    assert main(["bench", "--model", "lorenz63", "--dims", "2,4", "--filters", "enkf"]) == 2
    assert "--dims needs a model with a dimension" in capsys.readouterr().err


def test_cli_bench_runs_on_the_linear_gaussian_model(tmp_path):
    """bench --model linear-gaussian: the runs are on that model with its sizes (scored against the exact
    Kalman posterior), and the JSON says so; the EnKF there is near the floor (catches a bench that
    silently keeps the quadratic model, where the EnKF is several times the floor)."""
    path = tmp_path / "bench.json"
    assert main(["bench", "--model", "linear-gaussian", "--dim", "4", "--obs-dim", "2", "--filters", "enkf",
                 "--sizes", "500", "--steps", "3", "--json", str(path)]) == 0
    rep = json.loads(path.read_text())
    assert rep["config"]["model"] == "linear-gaussian" and rep["config"]["model_params"] == {"dim": 4, "obs_dim": 2}
    run = rep["runs"][0]
    assert run["model"] == "linear-gaussian" and run["spec"]["model_params"] == {"dim": 4, "obs_dim": 2}
    assert rep["summary"][0]["ratio"] < 2.0, rep["summary"][0]

class _Shift(gf.filters.Filter):
    """A deliberately wrong 'analysis' (x + 5) that records every forecast it is given."""

    name = "shift"
    Params = FilterParams   # divergence=0 below: this filter is wrong on purpose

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
        flt = _Shift(divergence=0)
        gf.run(model, flt, n_particles=2000, n_steps=4, seed=0, reference=ref, prior=prior)
        for t in range(1, 4):
            want = model.A @ ref.means[t - 1]
            off = np.abs(flt.seen[t].mean(0) - want).max()
            assert (off > 2.0) if expect_shift else (off < 0.1), (prior, t, off)
    with pytest.raises(ValueError, match="prior"):
        gf.run(model, _Shift(), n_particles=100, n_steps=2, reference=ref, prior="oracle")
    with pytest.raises(ValueError, match="joint sample"):
        gf.run(model, _Shift(), n_particles=10**5, n_steps=2, reference=ref, prior="reference")


def test_enkf_with_missing_steps_matches_kalman_with_those_updates_skipped():
    """Linear-Gaussian with two missing steps: a large EnKF ensemble tracks the exact Kalman filter
    that skips the same updates (catches a gap that still assimilates, or that skips the forecast)."""
    model = gf.models.make("linear-gaussian", dim=2, obs_dim=1)
    _, obs = simulate_observations(model, 8, 4)
    obs[[2, 5]] = np.nan
    means, covs = model.kalman(obs)
    full, _ = model.kalman(np.where(np.isnan(obs), 0.0, obs))
    out = gf.assimilate(model, gf.filters.make("enkf"), obs, n_particles=20_000, seed=4, keep="last")
    sd = np.sqrt(np.diag(covs[-1]))
    assert np.abs(out.mean[-1] - means[-1]).max() < 0.05 * sd.max() + 0.02
    np.testing.assert_allclose(np.cov(out.last.T), covs[-1], rtol=0.06, atol=0.01)
    assert np.abs(means[2] - full[2]).max() > 0.05   # the gap matters: assimilating a 0 would differ
