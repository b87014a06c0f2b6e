"""``genfilter benchmark`` and the configuration files: long runs through the one driver (records,
resume), the table beside the published scores, and bad configurations refused in one line."""
import json

import numpy as np
import pytest

import genfilter as gf
from genfilter.cli import main
from genfilter.experiment.configs import available_configs, benchmark_specs, benchmark_table, load_config


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GENFILTER_CACHE", str(tmp_path / "cache"))


def test_shipped_configurations_hold_the_published_set_ups():
    """The two configurations carry the settings the field publishes (a changed obs noise, interval
    or burn-in would silently change what the published score is compared with)."""
    assert {"l63-sakov2012", "l96-sakov2008"} <= set(available_configs())
    l63 = load_config("l63-sakov2012")
    model = gf.models.make(l63.model, **l63.model_params)
    assert model.dim_x == 3 and model.dim_y == 3 and l63.burn_in_cycles == 64
    assert np.allclose(model.structure().obs_cov, 2.0 * np.eye(3))
    l96 = load_config("l96-sakov2008")
    m96 = gf.models.make(l96.model, **l96.model_params)
    assert m96.dim_x == 40 and m96.dim_y == 40 and l96.burn_in_cycles == 400
    assert {(p.filter, p.N, p.rmse_a) for p in l96.published} == {("enkf", 40, 0.22), ("etkf", 24, 0.18),
                                                                   ("letkf", 7, 0.22)}
    # with no filters and sizes: the published entries, each at its own settings
    specs = benchmark_specs(l96, seeds=(0, 1))
    assert len(specs) == 6 and all(s.long_run and s.burn_in == 400 and s.n_steps == 1000 for s in specs)
    assert {s.filter: s.filter_params["inflation"] for s in specs} == {"enkf": 1.06, "etkf": 1.013, "letkf": 1.04}


def test_the_nonlinear_observation_configuration_runs_its_configured_filters_at_n100():
    """``l96-abs`` has no published scores: with no filters named, its baselines run at N = 100 (an empty
    spec list, the learned filters it also configures, or another configuration's sizes would fail)."""
    cfg = load_config("l96-abs")
    assert not cfg.published
    model = gf.models.make(cfg.model, **cfg.model_params)
    assert model.dim_x == 40 and model.mode_coordinates == tuple(range(0, 40, 2))
    specs = benchmark_specs(cfg, seeds=(0,))
    assert {s.filter for s in specs} == {"enkf", "etkf", "letkf", "sir"}
    assert all(s.n_particles == 100 and s.long_run for s in specs)


def test_benchmark_command_writes_the_table_beside_the_published_score_and_resumes(tmp_path, capsys):
    """A short etkf run at the published settings: records with the time averages, a table with no
    published value beside it (a 40-cycle average is not the published 1000-cycle one), a figure; a rerun
    computes nothing."""
    out = tmp_path / "b"
    argv = ["benchmark", "l96-sakov2008", "--filters", "etkf", "-N", "24", "--cycles", "40", "--seed", "0",
            "--out", str(out)]
    assert main(argv) == 0
    md = (out / "table.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| etkf | 24"))
    assert "rotation=True" in row and row.rstrip().endswith("| – | – |")   # published settings, shorter run
    (rec,) = [json.loads(p.read_text()) for p in (out / "runs").glob("*.json")]
    assert rec["status"] == "ok" and rec["burn_in"] == 16 and len(rec["rmse"]) == 40
    assert rec["summary"]["rmse_a"] == pytest.approx(np.mean(rec["rmse"][16:]), rel=1e-9)
    assert 0.05 < rec["summary"]["rmse_a"] < 1.0                # tracking, far below climatology (3.6)
    assert (out / "l96-sakov2008.png").stat().st_size > 0 and (out / "table.csv").exists()
    capsys.readouterr()
    assert main(argv) == 0
    assert "already stored" in capsys.readouterr().err


def test_a_setting_off_the_published_one_has_no_published_score_beside_it():
    cfg = load_config("l96-sakov2008")
    rec = {"status": "ok", "filter": "etkf", "n_particles": 24,
           "spec": {"filter_params": {"inflation": 1.05, "rotation": True}},
           "summary": {"rmse_a": 0.3, "rmse_a_ci": 0.01, "spread_a": 0.3, "rmse_f": 0.3, "online_seconds": 0.01}}
    (row,) = benchmark_table(cfg, [rec])
    assert row["published"] is None and row["rmse_a"] == 0.3 and row["diverged"] == 0
    published = {**rec, "spec": {"filter_params": {"inflation": 1.013, "rotation": True}, "n_steps": 1000}}
    (row,) = benchmark_table(cfg, [published])
    assert row["published"] == 0.18 and row["vs_published"] == pytest.approx(0.3 / 0.18)
    short = {**published, "spec": {**published["spec"], "n_steps": 300}}
    (row,) = benchmark_table(cfg, [short])
    assert row["published"] is None            # the published score is a 1000-cycle average


@pytest.mark.parametrize("text, words", [
    ('name = "x"\nmodel = { name = "lorenz63" }\ncycles = 10\ninterval = 0.1\nburn_in = 0.2\ncycle = 3\n',
     ["'cycle'", "valid:"]),
    ('name = "x"\nmodel = { name = "lorenz63" }\ncycles = 10\ninterval = 0.1\n', ["missing key 'burn_in'"]),
    ('name = "x"\nmodel = { name = "lorenz63" }\ncycles = 10\ninterval = 0.1\nburn_in = 5.0\n', ["burn-in"]),
    ('name = "x"\nmodel = { name = "lorenz63" }\ncycles = 10.5\ninterval = 0.1\nburn_in = 0.1\n', ["cycles"]),
    ('name = "x"\nmodel = { name = "lorenz63" }\ncycles = 10\ninterval = 0.1\nburn_in = 0.1\nbaselines = "enkf"\n',
     ["baselines"]),
])
def test_bad_configuration_files_are_one_line_naming_what_is_wrong(tmp_path, capsys, text, words):
    path = tmp_path / "cfg.toml"
    path.write_text(text)
    assert main(["benchmark", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and all(w in err for w in words)
    assert not (tmp_path / "o").exists()


def test_an_unknown_configuration_lists_the_shipped_ones(capsys):
    assert main(["benchmark", "l96-sakov2009"]) == 2
    assert "l96-sakov2008" in capsys.readouterr().err


def test_filters_that_need_declarations_are_refused_or_left_out_where_a_model_has_none(tmp_path, capsys):
    """The quadratic benchmark declares h and R but no positions: an explicitly named letkf is a
    one-line refusal before any work; '--filters all' leaves it out with a word and keeps the etkf;
    a purely simulation-based model keeps only the filters that need no declaration."""
    assert main(["run", "--model", "quadratic", "--dim", "2", "--filter", "letkf", "-N", "50", "--steps", "2",
                 "--out", str(tmp_path / "r")]) == 2
    assert "cannot run" in capsys.readouterr().err and not (tmp_path / "r").exists()
    from argparse import Namespace

    from genfilter.cli.common import _runnable
    from genfilter.experiment.spec import RunSpec

    specs = [RunSpec(model="quadratic", filter=f, n_particles=50, n_steps=1, model_params={"dim": 2})
             for f in gf.filters.available()]
    kept = _runnable(specs, Namespace(filters="all"))
    assert {s.filter for s in kept} == set(gf.filters.available()) - {"letkf"}
    assert "left out 'letkf'" in capsys.readouterr().err
    assert _runnable(specs, Namespace(filters="enkf,letkf")) == specs      # named: kept, the driver refuses
    blind = gf.models.from_functions(
        dim_x=1, dim_y=1, sample_initial=lambda n, rng: rng.standard_normal((n, 1)),
        transition=lambda x, t, rng: x, observe=lambda x, t, rng: x + rng.standard_normal(x.shape))
    assert gf.filters.get_class("etkf").cannot_run(blind.structure())
    assert gf.filters.get_class("enkf").cannot_run(blind.structure()) is None
