"""``genfilter assimilate``: your own observations in, ensembles out (files, models, errors)."""
import json

import numpy as np
import pytest

import genfilter as gf
from genfilter.cli import main
from genfilter.io import ensemble_times, read_observations, write_ensembles
from genfilter.models.loading import load_model, observed_coordinates, state_names
from genfilter.params import parse_params, parse_scalar
from genfilter.plots import density_figure

xr = pytest.importorskip("xarray")

CSV = """\
time,y_a,y_b
0.5,0.3,-0.1
1.0,0.1,0.4
1.5,,
2.0,-0.2,0.2
2.5,NaN,nan
3.0,0.5,0.0
"""

MODEL_FILE = '''
import numpy as np
import genfilter as gf


class Drift(gf.models.StateSpaceModel):
    """x_t = a x_{t-1} + noise, y = x + noise: each observation sees one coordinate."""
    name, dim_y = "drift", 2
    observed_coordinates = (0, None)

    def __init__(self, a: float = 0.9, dim: int = 2, label: str = "none", taps=(1.0,)):
        self.a, self.dim_x, self.label, self.taps = a, dim, label, list(taps)

    def config(self):
        return {"name": self.name, "a": self.a, "dim": self.dim_x, "label": self.label, "taps": self.taps}

    def sample_initial(self, n, rng):
        return rng.standard_normal((n, self.dim_x))

    def transition(self, x, rng):
        return self.a * x + 0.3 * rng.standard_normal(x.shape)

    def observe(self, x, rng):
        return x[:, :2] + 0.2 * rng.standard_normal((len(x), 2))


class NotAModel:
    pass


class Exploding(Drift):
    """Its transition returns NaN from the third step on: a failed run, not bad input."""
    calls = 0

    def transition(self, x, rng):
        Exploding.calls += 1
        return x * np.nan if Exploding.calls >= 3 else super().transition(x, rng)
'''


@pytest.fixture
def csv_file(tmp_path):
    path = tmp_path / "obs.csv"
    path.write_text(CSV)
    return path


@pytest.fixture
def model_file(tmp_path):
    path = tmp_path / "mymodel.py"
    path.write_text(MODEL_FILE)
    return path


def _one_line_error(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("genfilter: error: "), err
    return err


def test_cli_round_trip_csv_to_netcdf(tmp_path, csv_file, capsys):
    """CSV in, NetCDF out, reopened with xarray: shapes, coordinates (the CSV's time column, the
    header's names, the initial time in front), the configuration as attributes, the missing
    rows (empty and NaN cells) recorded as not assimilated, and ensembles bit-identical to
    gf.assimilate with the same seed. Catches a CLI that re-seeds or reorders, drops or shifts a
    row, loses the missing mask, or writes a file xarray cannot read back."""
    out = tmp_path / "out"
    argv = ["assimilate", "--model", "linear-gaussian", "--model-param", "dim=2", "--model-param", "obs_dim=2",
            "--observations", str(csv_file), "--filter", "enkf", "-N", "40", "--seed", "3",
            "--set", "inflation=1.05", "--out", str(out)]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ensembles.nc" in err and "2 without data" in err
    ds = xr.open_dataset(out / "ensembles.nc")
    assert dict(ds.sizes) == {"time": 7, "particle": 40, "component": 2, "observed": 2}
    assert ds["particles"].dims == ("time", "particle", "component")
    np.testing.assert_allclose(ds["time"].values, [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    assert list(ds["step"].values) == list(range(7))
    assert list(ds["component"].values) == ["x1", "x2"] and list(ds["observed"].values) == ["y_a", "y_b"]
    assert ds["assimilated"].dtype == bool
    assert list(ds["assimilated"].values) == [False, True, True, False, True, False, True]
    assert np.isnan(ds["observations"].values[[0, 3, 5]]).all()
    assert ds["observations"].values[1].tolist() == [0.3, -0.1]
    assert np.isnan(ds["seconds"].values[[0, 3, 5]]).all() and (ds["seconds"].values[[1, 2, 4, 6]] > 0).all()
    a = ds.attrs
    assert a["model"] == "linear-gaussian" and a["filter"] == "enkf" and a["n_particles"] == 40 and a["seed"] == 3
    assert a["keep"] == "all" and a["n_missing"] == 2 and a["observations_file"] == str(csv_file)
    assert json.loads(a["filter_params"])["inflation"] == 1.05
    assert json.loads(a["model_params"]) == {"dim": 2, "obs_dim": 2}
    assert json.loads(a["config"])["filter"]["params"]["inflation"] == 1.05
    # the same numbers as the library call
    model = gf.models.make("linear-gaussian", dim=2, obs_dim=2)
    obs = np.genfromtxt(csv_file, delimiter=",", skip_header=1)[:, 1:]
    res = gf.assimilate(model, gf.filters.make("enkf", seed=3, inflation=1.05), obs, n_particles=40, seed=3)
    np.testing.assert_array_equal(ds["particles"].values, res.particles)
    np.testing.assert_array_equal(ds["mean"].values, res.mean)
    np.testing.assert_array_equal(ds["last"].values, res.last)
    ds.close()
    rec = json.loads((out / "assimilate.json").read_text())
    assert rec["status"] == "ok" and rec["config"]["n_particles"] == 40 and rec["config"]["seed"] == 3
    assert rec["config"]["filter"] == {"name": "enkf", "params": gf.filters.make("enkf", inflation=1.05).params.as_dict()}
    assert rec["config"]["observations"]["file"] == str(csv_file)
    assert rec["assimilated"] == [True, True, False, True, False, True]
    assert rec["seconds"][2] is None and rec["seconds"][0] > 0
    assert np.array_equal(rec["mean"], res.mean) and np.shape(rec["std"]) == (7, 2)
    assert (out / "density.png").stat().st_size > 0


def test_cli_model_from_a_file_and_from_a_module(tmp_path, csv_file, model_file, monkeypatch, capsys):
    """path/to/file.py:Class and package.module:Class both load the user's StateSpaceModel with
    --model-param values typed (float, int, string, JSON list); its state_names-less coordinates
    are x1..xn; and a wrong name, a non-model class or an unknown argument is one line, exit 2."""
    out = tmp_path / "a"
    argv = ["assimilate", "--model", f"{model_file}:Drift", "--model-param", "a=0.5", "--model-param", "dim=3",
            "--model-param", "label=river", "--model-param", "taps=[1, 2.5]", "--observations", str(csv_file),
            "--filter", "enkf", "-N", "30", "--keep", "moments", "--out", str(out)]
    assert main(argv) == 0
    with xr.open_dataset(out / "ensembles.nc") as ds:
        assert dict(ds.sizes) == {"time": 7, "particle": 30, "component": 3, "observed": 2}
        assert json.loads(ds.attrs["model_config"]) == {"name": "drift", "a": 0.5, "dim": 3, "label": "river",
                                                         "taps": [1, 2.5]}
    monkeypatch.syspath_prepend(str(tmp_path))
    argv[2] = "mymodel:Drift"
    argv[-1] = str(tmp_path / "b")
    assert main(argv) == 0
    with xr.open_dataset(tmp_path / "b" / "ensembles.nc") as ds:
        assert ds.attrs["model_spec"] == "mymodel:Drift" and ds.attrs["model"] == "drift"
    capsys.readouterr()
    base = ["assimilate", "--observations", str(csv_file), "--filter", "enkf", "-N", "10", "--out", str(tmp_path / "c")]
    assert "does not exist" in _one_line_error(capsys, base + ["--model", str(tmp_path / "nope.py") + ":Drift"])
    assert "not a genfilter StateSpaceModel" in _one_line_error(capsys, base + ["--model", f"{model_file}:NotAModel"])
    err = _one_line_error(capsys, base + ["--model", f"{model_file}:Missing"])
    assert "has no 'Missing'" in err and "Drift" in err
    err = _one_line_error(capsys, base + ["--model", f"{model_file}:Drift", "--model-param", "b=1"])
    assert "no parameter(s) b" in err and "a, dim" in err
    assert "cannot import module" in _one_line_error(capsys, base + ["--model", "no_such_pkg.mod:Drift"])
    assert "unknown model" in _one_line_error(capsys, base + ["--model", "pendulumx"])


@pytest.mark.parametrize("text, where, why", [
    ("time,y_a,y_b\n1,0.1,0.2\n2,0.3\n", "line 3, column 3 ('y_b')", "missing cell"),               # ragged
    ("time,y_a,y_b\n1,0.1,0.2\n2,0.3,0.1,9\n", "line 3, column 4", "extra cell"),                   # ragged
    ("# a comment\ntime,y_a,y_b\n1,0.1,0.2\n2,0.3,abc\n", "line 4, column 3 ('y_b')", "'abc'"),     # non-numeric
    ("# c\nt,y_a,y_b,y_c\n1,0.1,0.2,0.3\n", "line 2", "column 4 ('y_c') is the first extra"),      # wrong width
    ("y_a\n0.1\n", "line 1", "expected 2 column(s)"),                                                  # too narrow
    ("time,y_a,y_b\n1,0.1,\n", "line 2, column 3 ('y_b')", "other components"),                      # partly missing
    ("time,y_a,y_b\n1,0.1,0.2\n1,0.3,0.4\n", "line 3, column 1 ('time')", "times must increase"),    # time order
    ("time,y_a,y_b\n1,0.1,0.2\n,0.3,0.4\n", "line 3, column 1 ('time')", "time is empty"),
    ("time,y_a,y_b\n1,0.1,inf\n", "line 2, column 3 ('y_b')", "not a finite number"),
])
def test_bad_csv_files_are_one_line_naming_file_line_and_column(tmp_path, capsys, text, where, why):
    path = tmp_path / "bad obs.csv"
    path.write_text(text)
    err = _one_line_error(capsys, ["assimilate", "--model", "linear-gaussian", "--model-param", "obs_dim=2",
                                   "--observations", str(path), "--filter", "enkf", "--out", str(tmp_path / "o")])
    assert str(path) in err and where in err and why in err, err
    assert not (tmp_path / "o").exists()     # refused before any work


def test_bad_npy_and_netcdf_and_other_inputs(tmp_path, model_file, capsys):
    """Wrong width, non-numbers, unknown suffix, missing file, an ambiguous NetCDF, an --x0 that
    disagrees with -N, two filters, SIR on a model without likelihood: one line each, exit 2."""
    base = ["assimilate", "--model", "linear-gaussian", "--filter", "enkf", "--out", str(tmp_path / "o")]
    np.save(tmp_path / "wide.npy", np.zeros((4, 3)))
    err = _one_line_error(capsys, base + ["--observations", str(tmp_path / "wide.npy")])
    assert "wide.npy" in err and "expected 2 column(s)" in err
    np.save(tmp_path / "text.npy", np.array([["a", "b"]]))
    assert "not real numbers" in _one_line_error(capsys, base + ["--observations", str(tmp_path / "text.npy")])
    (tmp_path / "obs.xlsx").write_text("x")
    assert "give .csv, .npy or .nc" in _one_line_error(capsys, base + ["--observations", str(tmp_path / "obs.xlsx")])
    assert "does not exist" in _one_line_error(capsys, base + ["--observations", str(tmp_path / "none.csv")])
    xr.Dataset({"p": ("time", [1.0, 2.0]), "q": (("time", "k"), np.zeros((2, 2)))}).to_netcdf(tmp_path / "two.nc")
    assert "name the one with the observations" in _one_line_error(
        capsys, base + ["--observations", str(tmp_path / "two.nc")])
    np.save(tmp_path / "ok.npy", np.zeros((4, 2)))
    np.save(tmp_path / "x0.npy", np.zeros((10, 4)))
    err = _one_line_error(capsys, base + ["--observations", str(tmp_path / "ok.npy"), "--x0",
                                          str(tmp_path / "x0.npy"), "-N", "20"])
    assert "holds 10 particles but -N is 20" in err
    err = _one_line_error(capsys, base + ["--observations", str(tmp_path / "ok.npy"), "--filter", "enkf,sir"])
    assert "exactly one --filter" in err
    assert "needs a model with log_likelihood" in _one_line_error(
        capsys, base + ["--model", f"{model_file}:Drift", "--filter", "sir", "--observations", str(tmp_path / "ok.npy")])


def test_keep_moments_and_last_and_x0(tmp_path, capsys):
    """--keep moments / last store no particles but the same means, stds and last ensemble as
    --keep all (bit for bit); --x0 is the initial ensemble (time 0) and sets N."""
    model = gf.models.make("linear-gaussian", dim=2, obs_dim=1)
    obs = np.array([0.3, np.nan, -0.2, 0.1, 0.4])
    np.save(tmp_path / "y.npy", obs)
    x0 = np.random.default_rng(0).standard_normal((25, 2))
    np.save(tmp_path / "x0.npy", x0)
    sets = {}
    for keep in ("all", "moments", "last"):
        assert main(["assimilate", "--model", "linear-gaussian", "--model-param", "dim=2", "--model-param",
                     "obs_dim=1", "--observations", str(tmp_path / "y.npy"), "--filter", "enkf", "--x0",
                     str(tmp_path / "x0.npy"), "--keep", keep, "--out", str(tmp_path / keep)]) == 0
        sets[keep] = xr.open_dataset(tmp_path / keep / "ensembles.nc")
        assert sets[keep].attrs["keep"] == keep and sets[keep].sizes["particle"] == 25
    full = sets["all"]
    np.testing.assert_array_equal(full["particles"].values[0], x0)
    assert list(full["time"].values) == [0, 1, 2, 3, 4, 5]
    assert list(full["assimilated"].values) == [False, True, False, True, True, True]
    for keep in ("moments", "last"):
        assert "particles" not in sets[keep]
        for var in ("mean", "std", "last", "observations", "assimilated"):
            np.testing.assert_array_equal(sets[keep][var].values, full[var].values)
    res = gf.assimilate(model, gf.filters.make("enkf"), obs[:, None], x0=x0)
    np.testing.assert_array_equal(full["particles"].values, res.particles)
    for ds in sets.values():
        ds.close()


def test_readers_npy_netcdf_and_blank_lines(tmp_path):
    """.npy and NetCDF inputs read to the same series (NaN rows missing); a one-column CSV's
    blank line is a missing step; a genfilter ensemble file read back as observations drops its
    initial time; an ISO-date time column is kept as datetimes."""
    vals = np.array([[0.1, 0.2], [np.nan, np.nan], [0.3, -0.4]])
    np.save(tmp_path / "y.npy", vals)
    s = read_observations(tmp_path / "y.npy", 2)
    assert list(s.missing) == [False, True, False] and list(s.time) == [1, 2, 3] and s.names == ["y1", "y2"]
    xr.Dataset({"observations": (("t", "sensor"), vals)}, coords={"t": [10.0, 20.0, 30.0], "sensor": ["a", "b"]}
               ).to_netcdf(tmp_path / "y.nc")
    s = read_observations(tmp_path / "y.nc", 2)
    np.testing.assert_array_equal(s.values, vals)
    assert s.names == ["a", "b"] and list(s.time) == [10, 20, 30] and s.time_name == "t"
    xr.Dataset({"a": ("time", vals[:, 0]), "b": ("time", vals[:, 1])}).to_netcdf(tmp_path / "cols.nc")
    s = read_observations(tmp_path / "cols.nc", 2)
    np.testing.assert_array_equal(s.values, vals)
    assert s.names == ["a", "b"]
    (tmp_path / "one.csv").write_text("level\n1.5\n\n2.5\n\n")
    s = read_observations(tmp_path / "one.csv", 1)
    assert s.values[:, 0].tolist()[::2] == [1.5, 2.5] and list(s.missing) == [False, True, False]
    assert s.lines == [2, 3, 4]
    (tmp_path / "noheader.csv").write_text("1,2\n3,4\n")
    assert read_observations(tmp_path / "noheader.csv", 2).values.tolist() == [[1, 2], [3, 4]]
    (tmp_path / "dates.csv").write_text("t,y\n2024-01-01,1\n2024-01-02,2\n")
    s = read_observations(tmp_path / "dates.csv", 1)
    assert s.time.dtype.kind == "M" and str(ensemble_times(s)[0]) == "2023-12-31"
    # a genfilter output file as input: the observations without the initial time
    model = gf.models.make("linear-gaussian", dim=2, obs_dim=2)
    series = read_observations(tmp_path / "y.npy", 2)
    res = gf.assimilate(model, gf.filters.make("enkf"), series.values, n_particles=10, keep="last")
    write_ensembles(res, series, tmp_path / "ens.nc", config={"seed": 0})
    back = read_observations(tmp_path / "ens.nc", 2)
    np.testing.assert_array_equal(back.values, vals)
    assert list(back.time) == [1, 2, 3]


def test_without_xarray_the_ensembles_go_to_npz(tmp_path, monkeypatch):
    """Where xarray is missing the same arrays are written to .npz (and NetCDF input is refused
    in one line): catches a hard xarray dependency."""
    import sys

    model = gf.models.make("linear-gaussian", dim=2, obs_dim=1)
    np.save(tmp_path / "y.npy", np.array([0.1, np.nan, 0.3]))
    series = read_observations(tmp_path / "y.npy", 1)
    res = gf.assimilate(model, gf.filters.make("enkf"), series.values, n_particles=10)
    monkeypatch.setitem(sys.modules, "xarray", None)
    out = write_ensembles(res, series, tmp_path / "ens.nc", config={"seed": 0})
    assert out.suffix == ".npz"
    with np.load(out) as z:
        np.testing.assert_array_equal(z["particles"], res.particles)
        assert z["assimilated"].tolist() == [False, True, False, True] and z["time"].tolist() == [0, 1, 2, 3]
        assert json.loads(str(z["config"])) == {"seed": 0}
    (tmp_path / "y.nc").write_text("")
    with pytest.raises(ValueError, match="reading NetCDF needs xarray"):
        read_observations(tmp_path / "y.nc", 1)


def test_failed_run_is_a_record_and_exit_1(tmp_path, csv_file, model_file, capsys):
    """A model that breaks mid-run is a failed run (exit 1, a record saying why and where), not
    bad input and not a traceback."""
    out = tmp_path / "f"
    assert main(["assimilate", "--model", f"{model_file}:Exploding", "--observations", str(csv_file),
                 "--filter", "enkf", "-N", "10", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "enkf failed: ModelOutputError" in err and "transition at step 3" in err
    rec = json.loads((out / "assimilate.json").read_text())
    assert rec["status"] == "failed" and "NaN" in rec["reason"]


def test_param_values_models_and_observed_coordinates(tmp_path, model_file):
    pv = parse_scalar
    assert (pv("3"), pv("0.5"), pv("1e-3"), pv("true"), pv("False"), pv("[1, 2]"), pv("none"), pv("rk4")) == \
        (3, 0.5, 1e-3, True, False, [1, 2], None, "rk4")
    assert parse_params(["a=1", "b=x=y"]) == {"a": 1, "b": "x=y"}
    for bad, match in ((["a"], "key=value"), (["a=1", "a=2"], "twice"), (["1a=2"], "not a parameter name")):
        with pytest.raises(ValueError, match=match):
            parse_params(bad)
    m = load_model(f"{model_file}:Drift", {"dim": 3})
    assert isinstance(m, gf.models.StateSpaceModel) and m.dim_x == 3
    assert observed_coordinates(m) == [0, None] and state_names(m) == ["x1", "x2", "x3"]
    assert observed_coordinates(gf.models.make("lorenz63")) == [2]
    assert observed_coordinates(gf.models.make("linear-gaussian", dim=3, obs_dim=2)) == [0, 1]
    assert observed_coordinates(gf.models.make("quadratic", dim=4)) is None
    m.observed_coordinates = (5, None)
    with pytest.raises(ValueError, match="observed_coordinates"):
        observed_coordinates(m)
    with pytest.raises(ValueError, match="name the class too"):
        load_model(str(model_file))


def test_the_example_model_and_csv_load(tmp_path):
    """examples/own_data: the model file loads by path, the CSV matches its dim_y, with missing steps."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "examples" / "own_data"
    model = load_model(f"{root / 'model.py'}:Pendulum", {"dt": 0.1})
    series = read_observations(root / "observations.csv", model.dim_y, model_name=model.name)
    assert series.time_name == "time" and series.missing.sum() >= 2 and series.names == ["angle", "omega_sq"]
    res = gf.assimilate(model, gf.filters.make("sir"), series.values, n_particles=200, keep="moments")
    assert np.isfinite(res.mean).all() and list(res.assimilated) == list(~series.missing)
    png, fig = density_figure(res, series, tmp_path / "d.png", model=model, names=state_names(model),
                                    return_figure=True)
    assert png.stat().st_size > 0
    gids = {a.get_gid() for ax in fig.axes for a in ax.get_children()}
    assert {"band1", "mean", "observations", "missing"} <= gids
    # the angle sensor is drawn on the angle panel, the omega^2 sensor on its own row
    assert len(fig.axes) == 3 and fig.axes[2].get_ylabel().startswith("omega_sq")
