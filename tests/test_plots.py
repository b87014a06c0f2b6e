"""The paper's figures from tiny hand-made runs and rows (no filter is trained): each writes a PNG
and a PDF beside it, and the figure holds what a reader relies on (labelled axes, one line per
filter in its palette colour, the floor, the truth, the marked slice, the ringed zero-budget point).
Figures are inspected through ``return_figure=True``."""
import warnings

import numpy as np
import pytest
from matplotlib.colors import to_hex
from matplotlib.image import imread

import genfilter as gf
from genfilter import plots
from genfilter.cycle import RunResult
from genfilter.reference import Reference

T, N = 5, 30


def _result(name, rng, n=4, N=N, T=T, model="quadratic", truth=None, reference=None):
    particles = rng.standard_normal((T + 1, N, n)) + np.arange(T + 1)[:, None, None] * 0.3
    truth = rng.standard_normal((T + 1, n)) if truth is None else truth
    if reference is None:
        q = np.sort(rng.standard_normal((T, 20, n)), axis=1)
        reference = Reference(method="sir", size=10, quantiles=q, samples=rng.standard_normal((T, 10, n)),
                              means=q.mean(axis=1), covs=np.tile(np.eye(n), (T, 1, 1)), ess=np.full(T, 10.0))
    return RunResult(filter=name, model=model, n_particles=N, seed=0, error=rng.uniform(0.1, 1, T),
                     floor=np.full(T, 0.05), seconds=np.full(T, 0.01), rmse=np.ones(T), spread=np.ones(T),
                     truth=truth, observations=truth[1:, ::2] ** 2, particles=particles, reference=reference)


@pytest.fixture
def results(rng):
    first = _result("enkf", rng)
    out = {"enkf": first}
    for name in ("otf",):
        out[name] = _result(name, rng, truth=first.truth, reference=first.reference)
    return out


def _files_ok(png):
    """PNG and PDF with the same stem, real images (not blank), non-trivial sizes."""
    pdf = png.with_suffix(".pdf")
    assert png.suffix == ".png" and png.exists() and pdf.exists()
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and pdf.read_bytes()[:5] == b"%PDF-"
    assert png.stat().st_size > 5000 and pdf.stat().st_size > 1500
    assert imread(png)[..., :3].std() > 0.01


def _gid(ax, gid):
    return [a for a in ax.get_children() if a.get_gid() == gid]


def test_palette_has_every_registered_filter_in_distinct_colours():
    """One colour per filter (catches a missing name, or two filters sharing a colour)."""
    names = ["enkf", "sir", "etkf", "letkf", "otf", "krf", "fmf", "sif-ode", "sif-sde", "sbf"]
    assert list(plots.PALETTE) == names and sorted(names) == sorted(gf.filters.available())
    assert len(set(plots.PALETTE.values())) == len(names)
    assert plots.filter_color("otf") == plots.PALETTE["otf"]
    assert plots.filter_color("my-filter") == plots.filter_color("my-filter")   # stable for unknown names


def test_density_over_time_keeps_its_plain_form(results, tmp_path):
    """Without ``mark``: 2 rows (x_2, x_4) x (reference + 2 filters), the truth dashed on every
    panel, no marker, columns titled reference first (catches a changed default layout)."""
    png, fig = plots.density_over_time(results, tmp_path / "density.png", return_figure=True)
    _files_ok(png)
    axes = np.array(fig.axes).reshape(2, 3)
    assert [ax.get_title() for ax in axes[0]] == ["reference", "enkf", "otf"]
    assert [ax.get_ylabel() for ax in axes[:, 0]] == ["$x_{2}$", "$x_{4}$"]
    assert axes[-1, 0].get_xlabel() == "analysis step"
    for ax in axes.ravel():
        assert len(_gid(ax, "truth")) == 1 and not _gid(ax, "mark")


def test_density_mark_adds_the_slice_row(results, tmp_path):
    """``mark=3``: a third row with each column's histogram of x_4 at analysis step 3, i.e.
    particles[3] and reference.quantiles[2] (catches an off-by-one between the step and the arrays'
    indices: index 0 of particles is the initial ensemble, of the reference the first analysis);
    the reference outline on every filter's slice; the truth's value at step 3 dashed; a vertical
    marker at step 3 on every density panel (catches a marker on one panel only or a missing one)."""
    mark = 3
    png, fig = plots.density_over_time(results, tmp_path / "marked.png", mark=mark, return_figure=True)
    _files_ok(png)
    axes = np.array(fig.axes).reshape(3, 3)
    for ax in axes[:2].ravel():
        (line,) = _gid(ax, "mark")
        assert np.allclose(line.get_xdata(), mark)
    ref = next(iter(results.values())).reference
    truth = next(iter(results.values())).truth
    clouds = {"reference": ref.quantiles[mark - 1, :, 3], **{k: r.particles[mark, :, 3] for k, r in results.items()}}
    for ax, (name, values) in zip(axes[2], clouds.items()):
        (hist,) = _gid(ax, "slice")
        heights, edges = hist.get_data()[:2]
        np.testing.assert_allclose(heights, np.histogram(values, bins=edges, density=True)[0])
        assert len(_gid(ax, "reference-outline")) == (name != "reference")
        (t,) = _gid(ax, "truth")
        assert np.allclose(t.get_xdata(), truth[mark, 3])
        assert ax.get_xlabel() == "$x_{4}$ at step 3"
    assert axes[2, 0].get_ylabel() == "density"
    # one vertical range in the slice row, so the densities compare
    assert len({ax.get_ylim() for ax in axes[2]}) == 1


def test_density_refuses_bad_mark_and_missing_particles(results, tmp_path):
    with pytest.raises(ValueError, match="mark"):
        plots.density_over_time(results, tmp_path / "x.png", mark=T + 1)
    with pytest.raises(ValueError, match="mark"):
        plots.density_over_time(results, tmp_path / "x.png", mark=0)
    results["otf"].particles = None
    with pytest.raises(ValueError, match="no particles"):
        plots.density_over_time(results, tmp_path / "x.png")


def test_lorenz_density_rows_per_n_with_particle_paths(rng, tmp_path):
    """Rows N = 10 and 20, columns reference + 2 filters; each filter panel carries exactly
    ``n_paths`` trajectories, the particles picked evenly by index (0 and N-1 included), and the
    truth dashed; the reference panel no paths (catches paths drawn from the wrong coordinate or
    the wrong particles, a dropped truth, or rows in the wrong order)."""
    by_n = {}
    for size in (20, 10):
        first = _result("otf", rng, n=3, N=size, model="lorenz63")
        by_n[size] = {"otf": first, "fmf": _result("fmf", rng, n=3, N=size, truth=first.truth,
                                                   reference=first.reference, model="lorenz63")}
    png, fig = plots.lorenz_density(by_n, tmp_path / "l63.png", coord=0, n_paths=4, return_figure=True)
    _files_ok(png)
    axes = np.array(fig.axes).reshape(2, 3)
    assert [ax.get_title() for ax in axes[0]] == ["reference", "otf", "fmf"]
    assert [ax.get_ylabel() for ax in axes[:, 0]] == ["N = 10\n$x_{1}$", "N = 20\n$x_{1}$"]
    for r, size in enumerate((10, 20)):
        assert not _gid(axes[r, 0], "path")
        for c, name in ((1, "otf"), (2, "fmf")):
            paths = _gid(axes[r, c], "path")
            want = by_n[size][name].particles[1:, np.linspace(0, size - 1, 4).round().astype(int), 0]
            np.testing.assert_allclose(np.array([p.get_ydata() for p in paths]).T, want)
        for ax in axes[r]:
            (truth,) = _gid(ax, "truth")
            np.testing.assert_allclose(truth.get_ydata(), by_n[size]["otf"].truth[1:, 0])
    assert {ax.get_ylim() for ax in axes.ravel()}.__len__() == 1   # one vertical range


def _sweep_rows():
    rows = []
    for name, base in (("enkf", 1.0), ("otf", 0.3), ("sbf", 0.5)):
        for x in (2, 6, 10):
            rows.append({"filter": name, "dim": x, "error": base * (1 + x / 10), "error_sem": 0.02,
                         "floor": 0.01 * x + {"enkf": 0.0, "otf": 0.002, "sbf": 0.004}[name], "seeds": 3})
    return rows


def test_sweep_figure_one_line_per_filter_and_the_mean_floor(tmp_path):
    """One errorbar line per filter in its palette colour through its (x, error) points sorted by
    x, with y error bars; the floor dashed black at the mean floor of the rows at each x (catches a
    floor taken from one filter's rows, a missing floor, or lines per row instead of per filter)."""
    rows = _sweep_rows()[::-1]   # unsorted input
    png, fig = plots.sweep_figure(rows, tmp_path / "dim.png", x="dim", xlabel="state dimension n",
                                  return_figure=True)
    _files_ok(png)
    (ax,) = fig.axes
    assert ax.get_xlabel() == "state dimension n" and ax.get_ylabel().startswith("aa-SW2")
    assert ax.get_yscale() == "log" and ax.get_xscale() == "linear"
    lines = {line.get_gid(): line for line in ax.get_lines() if str(line.get_gid()).startswith("filter:")}
    assert sorted(lines) == ["filter:enkf", "filter:otf", "filter:sbf"]
    for name, base in (("enkf", 1.0), ("otf", 0.3), ("sbf", 0.5)):
        line = lines[f"filter:{name}"]
        assert to_hex(line.get_color()) == plots.PALETTE[name]
        np.testing.assert_allclose(line.get_xdata(), [2, 6, 10])
        np.testing.assert_allclose(line.get_ydata(), base * (1 + np.array([2, 6, 10]) / 10))
    assert sum(c.has_yerr for c in ax.containers) == 3
    (floor,) = _gid(ax, "floor")
    assert floor.get_linestyle() == "--" and to_hex(floor.get_color()) == "#000000"
    np.testing.assert_allclose(floor.get_xdata(), [2, 6, 10])
    np.testing.assert_allclose(floor.get_ydata(), 0.01 * np.array([2, 6, 10]) + 0.002)
    assert "sampling floor" in [t.get_text() for t in ax.get_legend().get_texts()]
    assert not _gid(ax, "ring")


def test_a_sweep_at_one_size_is_drawn_as_a_ranking(tmp_path):
    """A study at a single x (Lorenz-63 at N = 100 only): the filters ranked by error, best on top,
    each a dot with horizontal error bars in its colour, the mean floor a dashed vertical line, and the
    size in the title. Lines through one point stacked every marker under the legend (catches that
    form, a ranking in another order, or a floor from one filter's row)."""
    rows = [{"filter": name, "n_particles": 100, "error": err, "error_sem": 0.1, "floor": fl, "seeds": 40}
            for name, err, fl in (("enkf", 5.0, 1.5), ("otf", 3.3, 1.6), ("krf", 3.9, 1.55))]
    png, fig = plots.sweep_figure(rows, tmp_path / "one.png", x="n_particles", xlabel="ensemble size N",
                                  logx=True, return_figure=True)
    _files_ok(png)
    (ax,) = fig.axes
    assert [t.get_text() for t in ax.get_yticklabels()] == ["otf", "krf", "enkf"]
    assert ax.yaxis_inverted() and ax.get_xlabel().startswith("aa-SW2")
    otf = _gid(ax, "filter:otf")[0]
    assert to_hex(otf.get_color()) == plots.PALETTE["otf"]
    np.testing.assert_allclose([otf.get_xdata()[0], otf.get_ydata()[0]], [3.3, 0])
    assert sum(c.has_xerr for c in ax.containers) == 3
    (floor,) = _gid(ax, "floor")
    np.testing.assert_allclose(floor.get_xdata(), [1.55, 1.55])
    assert "ensemble size N = 100" in ax.get_title() and "40 seed" in ax.get_title()


def test_a_ranking_of_per_seed_rows_draws_their_standard_error(tmp_path):
    """Rows of one filter per seed (no aggregated s.e.): the dot is their mean and the bar their standard
    error, std / sqrt(seeds), as the title says (catches the std drawn under an "s.e." label)."""
    errs = {"otf": [3.0, 3.4, 3.8, 3.0], "enkf": [5.0, 5.2, 4.6, 5.0]}
    rows = [{"filter": name, "n_particles": 100, "error": e, "floor": 1.5, "seeds": 1}
            for name, es in errs.items() for e in es]
    _, fig = plots.sweep_figure(rows, tmp_path / "seeds.png", x="n_particles", xlabel="ensemble size N",
                                return_figure=True)
    (ax,) = fig.axes
    for container in ax.containers:
        name = container.lines[0].get_gid().split(":")[1]
        (segment,) = container.lines[2][0].get_segments()
        half = 0.5 * (segment[1][0] - segment[0][0])
        np.testing.assert_allclose(half, np.std(errs[name], ddof=1) / 2.0)
        np.testing.assert_allclose(container.lines[0].get_xdata()[0], np.mean(errs[name]))
    assert "s.e." in ax.get_title()


def test_sweep_ring_marks_the_budget_level_zero_rows(tmp_path):
    """Budget sweep: x is the measured seconds per step (never 0), and the ring goes around each
    filter's level-0 row (catches ringing x == 0, which rings nothing here, or ringing every point)."""
    rows = []
    for name, secs in (("otf", (0.02, 0.1, 0.5, 2.0)), ("krf", (0.01, 0.05, 0.3, 1.0))):
        for level, s in enumerate(secs):
            rows.append({"filter": name, "online_seconds": s, "level": level, "error": 0.5 - 0.05 * level,
                         "error_sem": None, "floor": 0.05, "seeds": 2})
    png, fig = plots.sweep_figure(rows, tmp_path / "budget.png", x="online_seconds", xlabel="online seconds per step",
                                  logx=True, ring_zero=True, return_figure=True)
    _files_ok(png)
    (ax,) = fig.axes
    assert ax.get_xscale() == "log"
    rings = _gid(ax, "ring")
    assert sorted((float(r.get_xdata()[0]), float(r.get_ydata()[0])) for r in rings) == [(0.01, 0.5), (0.02, 0.5)]
    assert all(r.get_markerfacecolor() == "none" for r in rings)
    # without levels, the x == 0 point is ringed (linear x)
    plain = [{"filter": "otf", "iters": i, "error": 0.4, "error_sem": 0.01, "floor": 0.05, "seeds": 2}
             for i in (0, 10, 100)]
    _, fig = plots.sweep_figure(plain, tmp_path / "iters.png", x="iters", xlabel="iterations", ring_zero=True,
                                return_figure=True)
    assert [float(r.get_xdata()[0]) for r in _gid(fig.axes[0], "ring")] == [0.0]


def test_sweep_log_x_skips_nonpositive_x_with_a_warning(tmp_path):
    """logx with an x of 0 (and a failed row with error None): those points are skipped with a
    warning, the rest drawn (catches a crash or a silent drop)."""
    rows = _sweep_rows() + [{"filter": "otf", "dim": 0, "error": 0.2, "error_sem": 0.01, "floor": 0.01, "seeds": 3},
                            {"filter": "sbf", "dim": 20, "error": None, "error_sem": None, "floor": 0.2, "seeds": 3}]
    with pytest.warns(UserWarning, match="skipped 2 point"):
        _, fig = plots.sweep_figure(rows, tmp_path / "logx.png", x="dim", xlabel="n", logx=True, return_figure=True)
    ax = fig.axes[0]
    (otf,) = [line for line in ax.get_lines() if line.get_gid() == "filter:otf"]
    np.testing.assert_allclose(otf.get_xdata(), [2, 6, 10])
    (floor,) = _gid(ax, "floor")   # the failed row's x still has its floor
    np.testing.assert_allclose(floor.get_xdata(), [2, 6, 10, 20])


def test_switching_figure_bars_and_truth_line(tmp_path):
    """Two panels, one bar per filter in palette order and colour with the given heights, the
    truth's switching as a dashed line on the first panel only (catches swapped panels, a
    missing truth line, or bars not matched to their filter)."""
    rows = [{"filter": "sif-ode", "switching": 0.3, "switching_sem": 0.02, "crossings": 0.4, "crossings_sem": 0.03,
             "truth_switching": 0.05},
            {"filter": "otf", "switching": 0.06, "switching_sem": None, "crossings": 0.01, "crossings_sem": 0.005,
             "truth_switching": 0.07}]
    png, fig = plots.switching_figure(rows, tmp_path / "switch.png", return_figure=True)
    _files_ok(png)
    a, b = fig.axes
    assert "switch" in a.get_ylabel() and "cross" in b.get_ylabel()
    for ax, key in ((a, "switching"), (b, "crossings")):
        bars = ax.patches
        assert [t.get_text() for t in ax.get_xticklabels()] == ["otf", "sif-ode"]
        np.testing.assert_allclose([p.get_height() for p in bars], [rows[1][key], rows[0][key]])
        assert [to_hex(p.get_facecolor()) for p in bars] == [plots.PALETTE["otf"], plots.PALETTE["sif-ode"]]
    (truth,) = _gid(a, "truth")
    assert truth.get_linestyle() == "--" and np.allclose(truth.get_ydata(), 0.06)
    assert not _gid(b, "truth")


def test_error_figures_still_draw(results, tmp_path):
    """error_over_time and the lead's two record figures: PNG + PDF, one line per filter, floor dashed
    (catches a regression while tidying them)."""
    png, fig = plots.error_over_time(results, tmp_path / "err.png", return_figure=True)
    _files_ok(png)
    ax = fig.axes[0]
    assert len([line for line in ax.get_lines() if str(line.get_gid()).startswith("filter:")]) == 2
    assert _gid(ax, "floor")[0].get_linestyle() == "--"
    records = [{"filter": k, "model": "quadratic", "n_particles": N, "error": list(r.error), "floor": list(r.floor)}
               for k, r in results.items()]
    # a .pdf path (or the plain default call) gives the PNG beside it and returns only its path
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        png = plots.records_error_over_time(records, tmp_path / "rec.pdf")
    assert png == tmp_path / "rec.png"
    _files_ok(png)
    # with mode-weight errors in the records, a second panel: one line per filter and the noise level dashed
    weighted = [dict(r, mode_weight_error=[0.02, 0.05, 0.04][:len(r["error"])]) for r in records]
    png, fig = plots.records_error_over_time(weighted, tmp_path / "modes.png", return_figure=True)
    _files_ok(png)
    assert len(fig.axes) == 2
    assert len([line for line in fig.axes[1].get_lines() if str(line.get_gid()).startswith("modes:")]) == 2
    (noise,) = _gid(fig.axes[1], "noise")
    assert noise.get_linestyle() == "--" and np.allclose(noise.get_ydata(), 0.4 / np.sqrt(N))
    twice = records + [dict(r, error=[e * 1.1 for e in r["error"]]) for r in records]
    png, fig = plots.records_error_plot(twice, tmp_path / "sub" / "recs.png", return_figure=True)
    _files_ok(png)
    assert len(fig.axes[0].containers) == 2 and len(_gid(fig.axes[0], "floor")) == 1


def test_budget_figure_floor_is_one_flat_line(tmp_path):
    """With x a measured cost (the budget sweep's online seconds) the floor is one horizontal line at the
    mean floor, not a zigzag through every filter's x (catches the floor following the points)."""
    rows = [{"filter": f, "x": x, "error": 0.5, "error_sem": 0.01, "floor": fl, "seeds": 2, "level": lv}
            for f, pts in (("otf", ((0.01, 0.10, 0), (0.5, 0.12, 4))), ("fmf", ((0.05, 0.11, 0), (2.0, 0.09, 16))))
            for x, fl, lv in pts]
    png, fig = plots.sweep_figure(rows, tmp_path / "b.png", x="x", xlabel="s", logx=True, ring_zero=True,
                                  floor_flat=True, return_figure=True)
    (floor,) = _gid(fig.axes[0], "floor")
    ys = np.asarray(floor.get_ydata(), float)
    np.testing.assert_allclose(ys, 0.105)
