"""The dry-run cost model: power laws fitted from stored run records, the held-out check, the CLI."""
from __future__ import annotations

import dataclasses
import math

import pytest

from genfilter.experiment import costs
from genfilter.experiment.spec import RunSpec
from genfilter.experiment.store import ResultStore

# the law the synthetic records follow: seconds = c * N^b * (n + m)^d
SPIN, ONLINE, REST = (1e-3, 0.5, 1.0), (2e-4, 0.8, 0.3), (1e-3, 0.2, 0.0)


def _law(c, b, d, N, nm):
    return c * N ** b * nm ** d


def _store(folder, sizes, dims, steps=5, seed=0):
    """A store of EnKF records on the quadratic model (m = n / 2) whose timings follow the laws above."""
    store = ResultStore(folder)
    for N in sizes:
        for dim in dims:
            spec = RunSpec(model="quadratic", filter="enkf", n_particles=N, n_steps=steps, seed=seed,
                           model_params={"dim": dim})
            nm = dim + dim // 2
            sec = [_law(*SPIN, N, nm)] + [_law(*ONLINE, N, nm)] * (steps - 1)
            wall = sum(sec) + steps * _law(*REST, N, nm)
            store.write({"status": "ok", "hash": spec.key(), "spec": dataclasses.asdict(spec), "config": spec.config(),
                         "filter": "enkf", "seconds": sec, "wall_seconds": wall, "summary": {}})
    return folder


def test_fit_recovers_a_known_power_law_and_drops_what_the_records_cannot_tell(tmp_path):
    """Exponents in N and n + m come back from noise-free records; a store at one n has no n + m term.
    Catches a fit in linear rather than log space, the terms swapped, or seeds over-weighting a point."""
    pts = costs.points([_store(tmp_path / "a", [100, 1000, 10_000], [2, 10, 40])])
    model = costs.fit(pts)
    for key, (c, b, d) in (("spinup", SPIN), ("online", ONLINE)):
        law = model.laws["enkf"][key]
        assert law["N"] == pytest.approx(b, abs=1e-6) and law["n+m"] == pytest.approx(d, abs=1e-6)
        assert math.exp(law["a"]) == pytest.approx(c, rel=1e-6)
    assert model.rest["block-sir"]["N"] == pytest.approx(REST[1], abs=1e-6)
    p = pts[0]
    assert model.seconds(p) == pytest.approx(p.wall, rel=1e-6)
    one_n = costs.fit(costs.points([_store(tmp_path / "b", [100, 1000, 10_000], [10])]))
    assert "n+m" not in one_n.laws["enkf"]["online"] and one_n.laws["enkf"]["online"]["N"] == pytest.approx(0.8)


def test_check_reports_each_stores_held_out_error(tmp_path, capsys):
    """--dry-run --check predicts each store from a fit on the others and prints its error: with two
    stores on one law, both within a few percent. Catches a store predicted by a fit that saw it."""
    from genfilter.cli import main

    a = _store(tmp_path / "small", [100, 1000], [2, 10, 40])
    b = _store(tmp_path / "large", [3000, 10_000], [2, 10, 40], seed=1)
    rows = costs.check(costs.points([tmp_path]))
    assert [r["store"] for r in rows] == [str(b), str(a)]
    assert all(abs(r["error"]) < 0.02 for r in rows)
    assert main(["reproduce", "--dry-run", "--check", "--profile", "quick", "--filters", "enkf",
                 "--calibrate", str(a), str(b)]) == 0
    out = capsys.readouterr().out
    assert "held-out check" in out and str(a) in out and str(b) in out and "2 of 2 stores within 30 %" in out


def test_calibrate_on_a_missing_or_empty_folder_is_one_error_line(tmp_path, capsys):
    from genfilter.cli import main

    assert main(["reproduce", "--dry-run", "--calibrate", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a folder" in err[0] and "nope" in err[0]
    assert main(["reproduce", "--dry-run", "--calibrate", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no finished run records" in err[0]


def test_the_shipped_calibration_covers_every_learned_filter():
    """The JSON in the package has both laws for each learned filter and the estimate uses it."""
    model = costs.default_model()
    for name in costs.LEARNED:
        assert {"spinup", "online"} <= set(model.laws[name])
    est = costs.estimate("quick", filters=["fmf", "enkf"])
    assert est["runs"] > 0 and est["core_hours"] > 0


def _split_store(folder, levels, N_values, seed=0, steps=4):
    """FMF records whose steps time their training: a gradient step costs ``STEP`` s per unit of
    network work (width² x depth x batch), and the rest of each analysis ``REST_PER`` s per unit of
    network size times N^0.5, so a budget level changes only the first part."""
    store = ResultStore(folder)
    for N in N_values:
        for level in levels:
            spec = RunSpec(model="quadratic", filter="fmf", n_particles=N, n_steps=steps, seed=seed,
                           model_params={"dim": 4}, filter_params={"online_iters": 8 * level})
            cfg = spec.config()
            p = cfg["params"]
            net = p["width"] ** 2 * p["depth"]
            work_spin = net * p["batch_size"]
            work_online = net * (p["online_batch_size"] or p["batch_size"])
            rest = REST_PER * net * N ** 0.5
            train = [p["spinup_iters"] * STEP * work_spin] + [p["online_iters"] * STEP * work_online] * (steps - 1)
            sec = [t + rest for t in train]
            info = {"steps": [{"train_seconds": t, "transport_seconds": rest} for t in train]}
            store.write({"status": "ok", "hash": spec.key(), "spec": dataclasses.asdict(spec), "config": cfg,
                         "filter": "fmf", "seconds": sec, "wall_seconds": sum(sec) + 0.5, "summary": {},
                         "info": info})
    return folder


STEP, REST_PER = 2e-9, 1e-7


def test_split_laws_price_the_iterations_apart_from_the_transport(tmp_path):
    """Records that time their training apart: fitted at budget levels 1 and 4, the model prices
    level 0 (no online iterations) at the transport alone and level 16 at 16x the iterations, and a
    smaller network by its work. Catches online seconds scaled as a whole by the iterations (level 0
    would then cost nothing online), or the network's size left out (a preset's width ignored)."""
    pts = costs.points([_split_store(tmp_path / "a", [1, 4], [1000, 4000])])
    model = costs.fit(pts)
    assert {"spin_iter", "spin_rest", "iter", "step_rest"} <= set(model.laws["fmf"])
    for level, width in ((0, None), (16, None), (4, 32)):
        fp = {"online_iters": 8 * level, **({"width": width} if width else {})}
        spec = RunSpec(model="quadratic", filter="fmf", n_particles=2000, n_steps=4, model_params={"dim": 4},
                       filter_params=fp)
        p = spec.config()["params"]
        net = p["width"] ** 2 * p["depth"]
        online = p["online_iters"] * STEP * net * (p["online_batch_size"] or p["batch_size"]) + REST_PER * net * 2000 ** 0.5
        spin = p["spinup_iters"] * STEP * net * p["batch_size"] + REST_PER * net * 2000 ** 0.5
        point = costs.spec_point(spec)
        rest = 4 * costs._law(model.rest["*"], point.x())
        assert model.seconds(point) == pytest.approx(spin + 3 * online + rest, rel=1e-6), (level, width)
