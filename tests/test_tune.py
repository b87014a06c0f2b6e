"""The two-stage tuning (experiment/tune.py): Optuna studies on SQLite, resume, presets, spin-up reuse.

Each test runs on a tiny quadratic problem (n = 2, N = 120, 2-3 steps, a few dozen iterations) so
a study of 3 trials takes seconds; what it would catch is said in each test.
"""
import json

import numpy as np
import pytest

pytest.importorskip("optuna")

from genfilter import filters, models  # noqa: E402
from genfilter.cli import main  # noqa: E402
from genfilter.experiment import tune as T  # noqa: E402
from genfilter.cycle import run  # noqa: E402
from genfilter.filters.learned import reuse_spinups  # noqa: E402

TINY = {"spinup_iters": 40, "width": 16, "depth": 1, "batch_size": 64, "steps": 3}


def setup_of(tmp_path, stage=1, budget=None, base=None, **kw):
    return T.TuneSetup(filter="fmf", stage=stage, budget=budget, model_params={"dim": 2}, n_particles=120,
                       n_steps=3, seeds=(5, 6), base=dict(TINY if base is None else base),
                       space={"spinup_iters": "off", "width": "int:8:16", "batch_size": "off", "steps": "off",
                              "depth": "off"} if stage == 1 else {}, **kw)


@pytest.fixture
def storage(tmp_path, monkeypatch):
    monkeypatch.setenv("GENFILTER_CACHE", str(tmp_path / "cache"))
    return f"sqlite:///{tmp_path / 'studies.db'}"


@pytest.mark.parametrize("name", ["otf", "krf", "fmf", "sif-ode", "sif-sde", "sbf"])
def test_every_learned_filter_declares_valid_search_spaces(name):
    """Catches a space naming a parameter the filter lacks, or a range outside the parameter's
    allowed values (a trial would then fail at make() instead of being searched)."""
    fields = {p[0] for p in filters.get_class(name).Params.describe()}
    for stage in (1, 2):
        space = T.search_space(name, stage)
        assert space and set(space) <= fields
    assert {"online_lr", "online_batch_size"} <= set(T.search_space(name, 2))


def test_bad_space_override_preset_and_storage_are_one_line_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match="no such parameter"):
        T.search_space("fmf", 1, {"nope": "log:1:2"})
    with pytest.raises(ValueError, match="cannot read search-space dimension"):
        T.search_space("fmf", 1, {"lr": "log:abc"})
    with pytest.raises(ValueError, match="leaves the parameter's allowed range"):
        T.search_space("fmf", 1, {"lr": "log:1e-3:5"})
    with pytest.raises(ValueError, match="unknown preset"):
        filters.make("fmf", preset="no-such-preset")
    with pytest.raises(ValueError, match="storage must be an Optuna RDB URL"):
        T._storage("studies.db")
    assert main(["tune", "stage1", "--filter", "fmf", "--storage", "nowhere", "--trials", "1"]) == 2
    assert main(["tune", "stage1", "--filter", "fmf", "--space", "lr=log:0:1"]) == 2
    assert main(["run", "--filter", "fmf", "--preset", "no-such-preset"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("genfilter: error:") for line in err)


def test_spinup_reuse_is_bit_identical_to_training(storage):
    """A stage-2 trial restores its seed's spin-up instead of training it again. Catches state that
    the restore misses or that keeps the old online settings (SBF's bridge held its own copy of
    the parameters): the warm-started run must equal a run trained from scratch, bit for bit."""
    model = models.make("quadratic", dim=2)
    for name, base in (("fmf", TINY), ("sbf", {"spinup_iters": 20, "width": 16, "depth": 1, "steps": 5,
                                               "spinup_stages": 2, "online_iters": 8})):
        fresh = run(model, filters.make(name, seed=3, online_lr=3e-3, online_batch_size=32, **base), 120,
                    n_steps=3, seed=3, reference=False)
        cache: dict = {}
        with reuse_spinups(cache):
            run(model, filters.make(name, seed=3, online_lr=1e-5, **base), 120, n_steps=3, seed=3,
                reference=False)
            assert len(cache) == 1
            warm = run(model, filters.make(name, seed=3, online_lr=3e-3, online_batch_size=32, **base), 120,
                       n_steps=3, seed=3, reference=False)
        assert len(cache) == 1                                   # the second run trained no spin-up
        np.testing.assert_array_equal(warm.particles, fresh.particles)
        other = run(model, filters.make(name, seed=3, online_lr=1e-5, **base), 120, n_steps=3, seed=3,
                    reference=False)
        assert not np.array_equal(other.particles[-1], fresh.particles[-1])   # online settings do matter


def test_two_stages_resume_and_write_a_preset_that_reproduces_the_trial(storage, tmp_path, monkeypatch):
    """Stage 1 then stage 2 on SQLite, interrupted and resumed, then a preset. Catches: a resumed study
    repeating or losing trials or redrawing the same points, an interrupted trial counted as done,
    the defaults not being trial 0,
    and a preset whose plain run does not give the score its trial was given."""
    s1 = setup_of(tmp_path)
    calls = {"n": 0}
    real = T.Scorer.score

    def interrupted(self, settings, report=None):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(self, settings, report)

    monkeypatch.setattr(T.Scorer, "score", interrupted)
    with pytest.raises(KeyboardInterrupt):
        T.optimize(s1, 3, storage=storage, sampler="random")
    monkeypatch.setattr(T.Scorer, "score", real)
    study = T.open_study(s1, storage, create=False)
    before = {t.number: t.value for t in study.trials if t.value is not None}
    assert len(before) == 2
    assert study.trials[0].user_attrs.get("defaults") and study.trials[0].params["width"] == 16
    T.optimize(s1, 3, storage=storage, sampler="random")
    study = T.open_study(s1, storage, create=False)
    done = {t.number: t.value for t in study.trials if t.value is not None}
    assert len(done) == 3 and all(done[k] == v for k, v in before.items())     # none repeated or lost
    drawn = [tuple(sorted(t.params.items())) for t in study.trials if t.value is not None]
    assert len(set(drawn)) == len(drawn)      # the resumed sampler does not redraw an earlier point
    T.optimize(s1, 3, storage=storage, sampler="random")                        # nothing left to run
    assert len(T.open_study(s1, storage, create=False).trials) == len(study.trials)

    # level 0: the top stage-1 trials scored over the full cycle with the spin-up frozen; the best is kept
    conf = T.confirm_stage1(s1, storage, top=2)
    tried = {t["trial"] for t in conf["tried"]}
    assert len(tried) in (2, 3) and 0 in tried and conf["trial"] in tried    # the top 2 and the defaults
    assert conf["expected"]["score"] == min(t["score"] for t in conf["tried"] if "score" in t)
    assert T.incumbent(T.open_study(s1, storage, create=False))["number"] == conf["trial"]
    l0 = json.loads(T.write_preset(s1, storage, name="tiny-L0", out_dir=tmp_path).read_text())["filters"]["fmf"]
    assert l0["params"]["online_iters"] == 0 and l0["expected"]["score"] == conf["expected"]["score"]
    res0 = run(models.make("quadratic", dim=2), filters.make("fmf", preset=str(tmp_path / "tiny-L0.json"), seed=5),
               120, n_steps=3, seed=5)
    res1 = run(models.make("quadratic", dim=2), filters.make("fmf", preset=str(tmp_path / "tiny-L0.json"), seed=6),
               120, n_steps=3, seed=6)
    assert (np.mean(res0.error) + np.mean(res1.error)) / 2 == pytest.approx(conf["expected"]["score"], rel=1e-9)

    s2 = setup_of(tmp_path, stage=2, budget=1, base={**T.stage1_incumbent(s1, storage)})
    T.optimize(s2, 3, storage=storage, sampler="gp")
    best = T.incumbent(T.open_study(s2, storage, create=False))
    path = T.write_preset(s2, storage, name="tiny-L1", out_dir=tmp_path)
    entry = json.loads(path.read_text())["filters"]["fmf"]
    assert entry["source"]["trials"] == 3 and entry["source"]["budget"] == 1 and entry["expected"]["score"] == best["value"]
    assert entry["params"]["width"] == best["params"]["width"]
    flt = filters.make("fmf", preset=str(path), seed=5, budget=1)
    res = run(models.make("quadratic", dim=2), flt, 120, n_steps=3, seed=5)
    assert float(np.mean(res.error)) == pytest.approx(best["per_seed"][0], rel=1e-9)
    rows, plots = T.report(s2, storage, out_dir=tmp_path / "plots")
    assert rows[0]["score"] == best["value"] and any(p.name.endswith("history.png") for p in plots)
    # the check against the defaults reuses the runs it stored, and scores the preset as a plain run does
    kw = dict(seeds=(5,), model_params={"dim": 2}, n_particles=120, n_steps=3, store_dir=tmp_path / "check")
    (row,) = T.compare_preset("fmf", [str(path)], **kw)
    assert row["level"] == 1 and row["preset aa-SW2"] == pytest.approx(best["per_seed"][0], rel=1e-9)
    plain = run(models.make("quadratic", dim=2), filters.make("fmf", seed=5, budget=1), 120, n_steps=3, seed=5)
    assert row["default aa-SW2"] == pytest.approx(float(np.mean(plain.error)), rel=1e-9)
    assert len(list((tmp_path / "check" / "runs").glob("*.json"))) == 2
    assert T.compare_preset("fmf", [str(path)], **kw) == [row]
    # `tune preset` skips an entry that holds the incumbent, but not one of other settings under the same
    # study name and counts (a fresh study after the filter changed)
    from argparse import Namespace

    from genfilter.cli.tune import _preset_current

    args = Namespace(name="tiny-L1", out=str(tmp_path), storage=storage)
    assert _preset_current(s2, args)
    data = json.loads(path.read_text())
    data["filters"]["fmf"]["params"]["width"] += 1
    path.write_text(json.dumps(data))
    assert not _preset_current(s2, args)


def test_a_diverging_trial_is_failed_with_its_reason(storage, tmp_path):
    """Catches a diverged or non-finite trial being scored (as NaN or as a number) instead of failed."""
    s1 = setup_of(tmp_path, base={**TINY, "divergence": 1e-3}, )
    study = T.optimize(s1, 2, storage=storage, sampler="random")
    failed = [t for t in study.trials if t.state.name == "FAIL"]
    assert len(failed) == 2 and all("DivergenceError" in t.user_attrs["failed"] for t in failed)
    with pytest.raises(ValueError, match="no finished trial"):
        T.incumbent(study)


def test_a_sweep_uses_each_levels_preset_for_the_filters_it_has(tmp_path):
    """The budget sweep runs each level with that level's preset. Catches one preset used for every
    level, or a filter without an entry being refused instead of running on its defaults."""
    from genfilter.experiment.sweep import load_sweep
    from genfilter.presets import write_preset_entry

    for level, lr in ((0, 1e-3), (4, 2e-3)):
        write_preset_entry(tmp_path / f"p-L{level}.json", "fmf", {"lr": lr}, {"score": 0.1}, "test")
    toml = tmp_path / "b.toml"
    toml.write_text(f'name = "b"\nmodel = "quadratic"\nmodel_params = {{ dim = 2 }}\naxis = "budget"\n'
                    f'filters = ["fmf", "otf"]\n[profiles.quick]\nvalues = [0, 4]\nn_particles = 100\n'
                    f'n_steps = 2\nseeds = 1\npreset = "{tmp_path}/p-L{{budget}}.json"\n')
    specs = load_sweep(str(toml), "quick").specs()
    got = {(s.filter, s.budget): s.preset for s in specs}
    assert got[("fmf", 0)].endswith("p-L0.json") and got[("fmf", 4)].endswith("p-L4.json")
    assert got[("otf", 0)] is None and got[("otf", 4)] is None
    assert [s.build()[1].params.lr for s in specs if s.filter == "fmf"] == [1e-3, 2e-3]


def test_the_first_trial_is_the_defaults_as_a_run_resolves_them():
    """A study's first trial must be what an untuned run uses at the study's size and level: at
    N = 10^4 the size rule doubles OTF's widths (written: 64), and at level 16 OTF's online rate is
    the written one × 32 / 128. Catches a first trial that pins the written values, so that the
    presets are compared with a filter nobody runs."""
    run_params = filters.make("otf", budget=16)
    model = models.make("quadratic", dim=10)
    run_params = run_params.configure(model.dim_x, model.dim_y, 10_000)
    first = T._defaults_in_space(T.TuneSetup(filter="otf"))
    assert first["width"] == first["critic_width"] == run_params.width == 128
    stage2 = T._defaults_in_space(T.TuneSetup(filter="otf", stage=2, budget=16,
                                              base=filters.make("otf").params.as_dict()))
    assert stage2["online_lr"] == pytest.approx(run_params.online_lr) == pytest.approx(3e-4 * 32 / 128)


def test_paired_change_judges_the_preset_by_seed_differences():
    """A preset that loses on every seed by a little is 'worse' although its mean lies inside the
    defaults' seed spread (SBF's level-0 check: +4 % on each seed); one that wins on some seeds and
    loses on others by as much is 'no worse'. Catches an unpaired comparison or a sign error."""
    from genfilter.experiment.tune import paired_change

    default = [0.65, 0.48, 0.54, 0.47]
    steady = paired_change(default, [x + 0.025 for x in default])
    assert steady["verdict"] == "worse" and steady["change"] == pytest.approx(0.025 / np.mean(default))
    mixed = paired_change(default, [0.70, 0.43, 0.59, 0.42])
    assert mixed["verdict"] == "no worse" and abs(mixed["change"]) < 1e-9
    assert paired_change(default, [x - 0.05 for x in default])["verdict"] == "no worse"
    assert paired_change([0.5], [0.6])["change sem"] is None


def test_gate_replaces_a_preset_judged_worse_by_the_defaults_and_keeps_what_it_rejected(tmp_path, storage):
    """`tune check --gate`: an entry the check judged worse becomes the defaults (so `make` with the
    preset builds exactly the default filter), the defaults' check figures become its `expected`, and
    the rejected entry stays in its source, where `tune preset` still recognises the study's incumbent
    (a rerun of the tuning must not restore the rejected settings). A 'no worse' entry is untouched.
    Catches a gate that fires on the wrong verdict, drops the evidence, or is undone by a resume."""
    from argparse import Namespace

    from genfilter.cli.tune import _preset_current
    from genfilter.presets import read_preset

    s1 = setup_of(tmp_path)
    T.optimize(s1, 2, storage=storage, sampler="random")
    path = T.write_preset(s1, storage, name="tiny-L0", out_dir=tmp_path, expected={"score": 0.1})
    args = Namespace(name="tiny-L0", out=str(tmp_path), storage=storage)
    assert _preset_current(s1, args)
    tuned = read_preset(str(path))["filters"]["fmf"]
    row = {"filter": "fmf", "preset": str(path), "level": 0, "check seeds": [7, 8],
           "default aa-SW2": 0.5, "default e/f": 5.0, "default paper aa-SW2": 0.51, "default paper e/f": 3.0,
           "default online s": 0.2, "default per seed": [0.45, 0.55], "preset per seed": [0.5, 0.6]}
    row.update(T.paired_change(row["default per seed"], row["preset per seed"]))
    assert row["verdict"] == "worse"
    assert not T.gate_preset({**row, "verdict": "no worse"}) and read_preset(str(path))["filters"]["fmf"] == tuned
    assert T.gate_preset(row)
    gated = read_preset(str(path))["filters"]["fmf"]
    assert gated["params"] == {} and gated["expected"]["score"] == 0.5 and gated["expected"]["seeds"] == [7, 8]
    assert gated["source"]["gate"]["rejected"] == tuned and gated["source"]["budget"] == 0
    assert filters.make("fmf", preset=str(path)).params == filters.make("fmf").params
    assert filters.make("fmf", preset=str(path)).params != filters.make("fmf", preset=None, **{
        k: v for k, v in tuned["params"].items() if k in TINY}).params
    assert not T.gate_preset(row)          # already gated: nothing to do
    assert _preset_current(s1, args)       # the rejected incumbent is still the study's: no rewrite
