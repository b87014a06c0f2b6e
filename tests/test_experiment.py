"""Sweeps as data, aggregation, executors (process pool, Dask), records as a DataFrame and the
reproduction of §IV on a tiny profile."""
from __future__ import annotations

import json
import math
import shutil

import pytest

from genfilter.experiment import aggregate as agg
from genfilter.experiment import reproduce as rep
from genfilter.experiment import sweep as sweepmod
from genfilter.experiment.driver import run_specs
from genfilter.experiment.load import load
from genfilter.experiment.spec import RunSpec
from genfilter.experiment.store import ResultStore
from genfilter.experiment.sweep import PAPER_SWEEPS, load_sweep


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GENFILTER_CACHE", str(tmp_path / "cache"))


# -- sweeps as data ------------------------------------------------------------------------------------
@pytest.mark.parametrize("profile", ["quick", "paper"])
def test_the_shipped_sweeps_declare_the_papers_grids(profile):
    """Catches a sweep that drops a value, a filter or a seed, or mixes up its axis."""
    want = {"dim": [2, 6, 10, 16, 20, 30, 40], "particles": [1000, 5000, 10000, 20000, 50000],
            "budget": [0, 1, 4, 16], "l63-particles": [100, 250, 500, 1000, 5000]}
    for name in PAPER_SWEEPS:
        sw = load_sweep(name, profile)
        specs = sw.specs()
        n_filters = len([f for f in sw.filters if f not in ("enkf", "sir")]) if sw.axis == "budget" else len(sw.filters)
        assert len(specs) == len(sw.values) * n_filters * sw.seeds
        assert len({s.key() for s in specs}) == len(specs)             # every run distinct
        assert sorted({sw.x_of(s) for s in specs}) == sorted(sw.values)
        assert {s.seed for s in specs} == set(range(sw.seeds))
        if profile == "paper":
            assert sw.values == want[name] and sw.seeds == 20
            if name in ("dim", "budget"):
                assert sw.n_particles == 10_000
    l63 = load_sweep("l63-particles", profile).specs()
    assert {s.model for s in l63} == {"lorenz63"} and all(s.n_steps == (50 if profile == "paper" else 25) for s in l63)


def test_a_sweep_file_of_ones_own_and_bad_names(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('name = "mine"\nmodel = "linear-gaussian"\naxis = "dim"\nfilters = ["enkf"]\n'
                    '[profiles.quick]\nvalues = [2, 4]\nn_particles = 100\nn_steps = 3\nseeds = 2\n')
    sw = load_sweep(str(path), "quick")
    assert [s.model_params["dim"] for s in sw.specs()] == [2, 2, 4, 4]
    with pytest.raises(ValueError, match="unknown sweep"):
        load_sweep("nope")
    with pytest.raises(ValueError, match="no profile"):
        load_sweep(str(path), "paper")
    with pytest.raises(ValueError, match="unknown filter"):
        load_sweep("dim", filters=["kalman"])


# -- aggregation ---------------------------------------------------------------------------------------
def _rec(filt, x, err, floor=0.1, status="ok"):
    return {"filter": filt, "status": status, "x": x, "reason": "boom",
            "summary": {"error": err, "floor": floor, "ratio": err / floor, "online_seconds": 0.5}}


def test_aggregation_gives_mean_and_standard_error_per_filter_and_point():
    recs = [_rec("fmf", 10, 0.3), _rec("fmf", 10, 0.5), _rec("fmf", 10, 0.4), _rec("fmf", 20, 0.6),
            _rec("enkf", 10, 0.9), _rec("fmf", 20, 9.9, status="failed")]
    rows = {(r["filter"], r["x"]): r for r in agg.aggregate(recs, lambda r: r["x"])}
    r = rows[("fmf", 10)]
    assert r["error"] == pytest.approx(0.4) and r["error_sem"] == pytest.approx(0.1 / math.sqrt(3))
    assert r["seeds"] == 3 and r["failed"] == 0
    r = rows[("fmf", 20)]
    assert r["error"] == pytest.approx(0.6) and r["error_sem"] is None and r["failed"] == 1 and r["reason"] == "boom"
    assert list(rows)[0][0] == "enkf"          # the paper's order
    md = agg.markdown_table(list(rows.values()), "x", columns=("error",))
    assert "| fmf | 0.4 ± 0.058 | 0.6 (1 failed) |" in md and "*floor*" in md


# -- executors and the DataFrame -----------------------------------------------------------------------
_TIMING = ("seconds", "wall_seconds", "environment", "summary", "info", "skipped")


def _numbers(rec):
    out = {k: v for k, v in rec.items() if k not in _TIMING}
    out["summary"] = {k: v for k, v in rec["summary"].items() if "seconds" not in k}
    return out


def _tiny_specs():
    base = dict(model="quadratic", n_particles=200, n_steps=3, model_params={"dim": 2}, reference_size=2000)
    return [RunSpec(filter="enkf", seed=0, **base), RunSpec(filter="sir", seed=1, **base),
            RunSpec(filter="fmf", seed=0, filter_params={"spinup_iters": 30, "online_iters": 4}, **base)]


def test_process_pool_and_dask_records_equal_the_in_process_ones(tmp_path):
    """Same seeds on the CPU: the executor must not change a single number (catches a worker that
    reseeds, uses another reference or loses a parameter)."""
    pytest.importorskip("dask.distributed")
    local = run_specs(_tiny_specs(), ResultStore(tmp_path / "a"))
    pooled = run_specs(_tiny_specs(), ResultStore(tmp_path / "b"), workers=2)
    dask = run_specs(_tiny_specs(), ResultStore(tmp_path / "c"), workers=2, executor="dask")
    for a, b, c in zip(local, pooled, dask):
        assert a["status"] == b["status"] == c["status"] == "ok"
        assert _numbers(a) == _numbers(b) == _numbers(c)
    assert len(list(ResultStore(tmp_path / "c").records())) == 3   # written by the client


def test_load_gives_one_row_per_run_with_step_arrays(tmp_path):
    pytest.importorskip("pandas")
    run_specs(_tiny_specs()[:2], ResultStore(tmp_path))
    (tmp_path / "runs" / "junk.json").write_text("{")
    df = load(tmp_path)
    assert len(df) == 2 and set(df["filter"]) == {"enkf", "sir"}
    assert df["error_steps"].iloc[0].shape == (3,)
    assert df["error"].iloc[0] == pytest.approx(df["error_steps"].iloc[0].mean())
    assert df["model.dim"].tolist() == [2, 2] and df.attrs["problems"][0][0].endswith("junk.json")


# -- reproduce on a tiny profile ------------------------------------------------------------------------
TINY = {
    "dim": 'axis = "dim"\nmodel = "quadratic"\n[profiles.tiny]\nvalues = [2, 4]\nn_particles = 150\n',
    "particles": 'axis = "n_particles"\nmodel = "quadratic"\nmodel_params = { dim = 2 }\nlog_x = true\n'
                 '[profiles.tiny]\nvalues = [100, 200]\n',
    "budget": 'axis = "budget"\nmodel = "quadratic"\nmodel_params = { dim = 2 }\nx_measure = "online_seconds"\n'
              'log_x = true\n[profiles.tiny]\nvalues = [0, 1]\nn_particles = 100\n',
    "l63-particles": 'axis = "n_particles"\nmodel = "lorenz63"\nlog_x = true\n[profiles.tiny]\nvalues = [100, 200]\n'
                     'reference_size = 5000\n',
}


def test_reproduce_makes_every_figure_table_and_results_md_and_resumes(tmp_path, monkeypatch):
    sweeps = tmp_path / "sweeps"
    sweeps.mkdir()
    for name, body in TINY.items():
        filters = '["fmf"]' if name == "budget" else '["enkf", "sir", "fmf"]'
        (sweeps / f"{name}.toml").write_text(f'name = "{name}"\nfilters = {filters}\n{body}n_steps = 3\nseeds = 2\n')
    (sweeps / "profiles.toml").write_text('[tiny]\n[tiny.filter_params]\nfmf = { spinup_iters = 20, online_iters = 2 }\n')
    monkeypatch.setattr(sweepmod, "SWEEP_DIR", sweeps)
    monkeypatch.setattr(rep, "DENSITY", {"tiny": {"particles": [100], "l63-particles": [100, 200]}})
    out = tmp_path / "out"
    path = rep.reproduce("tiny", out, workers=1)
    text = path.read_text()
    for name in PAPER_SWEEPS:
        assert (out / "figures" / f"{name}.png").exists() and (out / "figures" / f"{name}.pdf").exists()
        assert (out / "tables" / f"{name}.csv").exists() and f"![{name}]" in text
    assert (out / "figures" / "density-quad.png").exists() and (out / "figures" / "density-l63.png").exists()
    assert "## Claims of the paper, checked" in text and "mode switches / step" in text
    n_runs = len(list((out / "runs").glob("*.json")))
    assert n_runs == 2 * 3 * 2 + 2 * 3 * 2 + 2 * 1 * 2 + 2 * 3 * 2
    again = rep.reproduce("tiny", out, workers=1)   # resumes: nothing to run
    assert again == path and len(list((out / "runs").glob("*.json"))) == n_runs
    from genfilter.experiment import costs

    est = costs.estimate("tiny")
    assert est["runs"] == n_runs and est["core_hours"] > 0
    # the same runs stored one sweep per folder (as `genfilter sweep NAME --out DIR/NAME` writes them)
    # report alike with --report-only --from DIR; catches a report that reads only DIR/runs
    split = tmp_path / "split"
    for f in (out / "runs").glob("*.json"):
        tag = json.loads(f.read_text()).get("tag", "")
        dest = split / tag.split(":")[0] / "runs"
        dest.mkdir(parents=True, exist_ok=True)
        shutil.copy(f, dest / f.name)
    for f in (out / "runs").glob("*.particles.npz"):
        key = f.name.split(".")[0]
        shutil.copy(f, next(split.glob(f"*/runs/{key}.json")).parent / f.name)
    from genfilter.cli import main

    assert main(["reproduce", "--profile", "tiny", "--report-only", "--from", str(split), "--out",
                 str(tmp_path / "report")]) == 0
    report = (tmp_path / "report" / "RESULTS.md").read_text()
    assert "Partial report" not in report and f"{n_runs} runs ({n_runs} ok" in report
    assert report.split("## Claims")[1] == text.split("## Claims")[1]


def test_cli_sweep_and_reproduce_dry_run(tmp_path, capsys):
    from genfilter.cli import main

    path = tmp_path / "mine.toml"
    path.write_text('name = "mine"\nmodel = "quadratic"\naxis = "n_particles"\nlog_x = true\nfilters = ["enkf", "sir"]\n'
                    'model_params = { dim = 2 }\n[profiles.quick]\nvalues = [100, 300]\nn_steps = 3\nseeds = 2\n'
                    'reference_size = 2000\n')
    out = tmp_path / "sw"
    assert main(["sweep", str(path), "--out", str(out)]) == 0
    table = (out / "table.md").read_text()
    assert "| enkf |" in table and "n_particles = 300" in table and (out / "mine.png").exists()
    assert len(list((out / "runs").glob("*.json"))) == 8
    assert main(["reproduce", "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "profile quick:" in text and "profile paper: 3200 runs" in text


def test_mode_weight_claim_judges_otf_and_krf_against_every_other_generative_filter():
    """The Lorenz-63 claim "OTF and KRF resolve both modes most consistently" is judged on the
    mode-weight error at the smallest N, beyond two standard errors of each difference. It would
    catch the ranking reversed (largest first), the claim judged on aa-SW2, a verdict drawn from
    differences inside the noise, or a claim made from records that have no mode-weight error."""
    from genfilter.experiment.reproduce import check_claims

    def rows(weights, sem=0.005):
        return {"l63-particles": [{"filter": f, "n_particles": 100, "seeds": 5, "error": 3.0, "error_sem": 0.1,
                                   "switching": math.nan,
                                   **({"mode_weight_error": w, "mode_weight_error_sem": sem} if w is not None else {})}
                                  for f, w in weights.items()]}

    def verdict(weights, **kw):
        hits = [c for c in check_claims(rows(weights, **kw)) if "resolve both modes" in c[0]]
        return hits[0][1] if hits else None

    assert verdict({"otf": 0.03, "krf": 0.02, "fmf": 0.08, "sif-ode": 0.06}) == "supported"
    assert verdict({"otf": 0.03, "krf": 0.15, "fmf": 0.08, "sif-ode": 0.06}) == "contradicted"
    assert verdict({"otf": 0.20, "krf": 0.15, "fmf": 0.08, "sif-ode": 0.06}) == "contradicted"
    # the same means, but each difference inside two standard errors
    assert verdict({"otf": 0.03, "krf": 0.02, "fmf": 0.08, "sif-ode": 0.06}, sem=0.05) == "not resolved at 5 seeds"
    assert verdict({"otf": None, "krf": None, "fmf": None}) is None


def test_claims_count_only_differences_beyond_two_standard_errors():
    """The budget claim on OTF: its level-0 / top-level ratio must clear 1.6 by two standard errors
    of the ratio to be supported, and fall short of it by as much to be contradicted; a single seed
    (no standard error) never decides. Catches a verdict read off the means alone: the paper-size
    budget store has OTF at 0.425 ± 0.046 -> 0.307 ± 0.035, 1.38x, which the means alone call
    'not 2x'."""
    from genfilter.experiment.reproduce import check_claims

    def verdict(e0, s0, e16, s16, seeds=5):
        rows = [{"filter": "otf", "budget": 0, "seeds": seeds, "error": e0, "error_sem": s0},
                {"filter": "otf", "budget": 16, "seeds": seeds, "error": e16, "error_sem": s16}]
        return [c for c in check_claims({"budget": rows}) if c[0].startswith("OTF's error")][0][1]

    assert verdict(0.425, 0.046, 0.307, 0.035) == "not resolved at 5 seeds"
    assert verdict(0.60, 0.005, 0.30, 0.005) == "supported"
    assert verdict(0.40, 0.005, 0.35, 0.005) == "contradicted"
    assert verdict(0.60, None, 0.30, None, seeds=1) == "not resolved at 1 seed"


def test_a_sweep_on_its_own_keeps_the_ensembles_the_reports_density_figures_read():
    """`genfilter sweep l63-particles` marks the same runs as `reproduce` to keep their ensembles (seed
    0 at the density sizes), so a report made with --report-only from sweeps run one by one has its
    density figures. Catches the marking done in `reproduce` only, or on every seed."""
    sw = load_sweep("l63-particles", "quick", seeds=2)
    marked = rep.density_marked(sw, sw.specs())
    kept = sorted({(s.n_particles, s.seed) for s in marked if s.save_particles})
    assert kept == [(n, 0) for n in rep.DENSITY["quick"]["l63-particles"]]
    planned = {s.key(): s.save_particles for s in rep.plan("quick", seeds=2)[1] if s.tag.startswith("l63-particles:")}
    assert planned == {s.key(): s.save_particles for s in marked}
