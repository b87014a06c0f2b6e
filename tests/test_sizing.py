"""The size rule of the learned filters (``sizing="auto"``): settings follow (n, m, N), and only
the settings the user did not give.

What these would catch: a rule that is not the identity at the size the defaults were measured
at (every shipped figure would move), one that overrides an explicit setting or a preset, a run
record that hashes the written instead of the applied settings, a filter used directly through
``assimilate`` that never applies the rule, and a rule that reads anything but the array sizes.
"""
from __future__ import annotations

import numpy as np
import pytest

import genfilter as gf
from genfilter.experiment.spec import RunSpec
from genfilter.filters.learned import pairs_per_input, sized_settings

LEARNED = ("fmf", "sif-ode", "sif-sde", "otf", "krf", "sbf")
INTERPOLANTS = ("fmf", "sif-ode", "sif-sde")


@pytest.mark.parametrize("name", LEARNED)
def test_identity_at_the_reference_size(name):
    flt = gf.filters.make(name)
    assert flt.configure(10, 5, 1000) == flt.nominal


@pytest.mark.parametrize("name", LEARNED)
def test_fewer_pairs_per_input_never_longer_or_wider(name):
    """Spin-up length and width are monotone in N at fixed (n, m), and in n at fixed N."""
    sizes = [flt_p for flt_p in (gf.filters.make(name).configure(3, 1, N) for N in (50, 100, 250, 1000, 10_000))]
    iters = [p.spinup_iters for p in sizes]
    widths = [p.width for p in sizes]
    assert iters == sorted(iters) and widths == sorted(widths)
    # the interpolants' per-coordinate field (next tests) has its own width rule: here the shared one
    shared = {"field": "shared"} if name in INTERPOLANTS else {}
    # OTF widens where the pairs are few for many inputs (test_otf_takes_tanh_...): its shared rule below that
    dims = (2, 10) if name == "otf" else (2, 10, 30, 60)
    by_dim = [gf.filters.make(name, **shared).configure(n, n // 2, 1000) for n in dims]
    assert [p.width for p in by_dim] == sorted((p.width for p in by_dim), reverse=True)
    written = gf.filters.make(name).nominal.width
    assert by_dim[-1].width == written                    # never narrower than written (n = 30 test)
    assert gf.filters.make(name).configure(1, 1, 10**6).width == 2 * written        # at most 2x
    # at N = 10^4 a larger problem keeps the capacity that N pays for: the pairs per input alone gave
    # n = 30 a width of 92 where 128 took a fifth off FMF's and SIF-ODE's error (quadratic, seed 0)
    assert {gf.filters.make(name).configure(n, n // 2, 10_000).width for n in (10, 30, 60)} == {2 * written}


@pytest.mark.parametrize("name", INTERPOLANTS)
def test_interpolants_use_per_coordinate_fields_where_pairs_are_few_for_many_inputs(name):
    """Per-coordinate fields where r < 1 and n + m > 15, with width x (n + m) / 15 within [1, 2]x;
    the shared field elsewhere (the reference size, Lorenz-63 at N = 100, N = 10^4). Catches a rule
    that switches the architecture at the sizes every shipped figure was measured at, or that a
    user's field (or width) does not override."""
    def at(n, N, **kw):
        return gf.filters.make(name, **kw).configure(n, n // 2, N)

    assert (at(30, 1000).field, at(30, 1000).width) == ("per-coordinate", 128)
    assert (at(12, 1000).field, at(12, 1000).width) == ("per-coordinate", 77)    # 18 inputs: 64 x 18 / 15
    assert at(30, 2000).field == "per-coordinate"                                  # r = 2/3
    for n, N in ((10, 1000), (2, 100), (40, 10_000), (30, 5000)):                  # r >= 1, or 15 inputs or fewer
        assert at(n, N).field == "shared", (n, N)
    assert gf.filters.make(name).configure(3, 1, 100).field == "shared"           # Lorenz-63
    given = at(30, 1000, field="shared")
    assert (given.field, given.width) == ("shared", 64)         # the shared field's own width at this size
    assert at(30, 1000, width=80).width == 80
    assert (at(10, 10_000, field="per-coordinate").width) == 128   # never narrower than the shared rule's
    assert at(30, 1000, sizing="fixed").field == "shared"


def test_otf_takes_tanh_where_pairs_are_few_for_many_inputs():
    """OTF's bounded activation, at the interpolants' per-coordinate width, follows the same regime as their
    per-coordinate fields (r < 1 and n + m > 15) and nowhere else; a user's act and sizing="fixed" win, and
    an act given alone takes that activation's widths.
    Catches a rule that moves OTF at the sizes its shipped figures were measured at (n = 10, N = 10^4 up to
    n = 40, Lorenz-63), one that overrides an explicit setting, or one that leaves a user's SiLU at tanh's widths."""
    def at(n, N, **kw):
        return gf.filters.make("otf", **kw).configure(n, n // 2, N).act

    assert at(30, 1000) == at(12, 1000) == at(30, 2000) == "tanh"
    widths = {n: gf.filters.make("otf").configure(n, n // 2, 1000) for n in (12, 30)}
    assert (widths[12].width, widths[12].critic_width) == (77, 77)
    assert (widths[30].width, widths[30].critic_width) == (128, 128)
    assert gf.filters.make("otf").configure(40, 20, 10_000).width == 128             # the width rule's, as before
    for n, N in ((10, 1000), (2, 100), (40, 10_000), (30, 5000)):
        assert at(n, N) == "silu", (n, N)
    assert gf.filters.make("otf").configure(3, 1, 100).act == "silu"             # Lorenz-63
    assert at(30, 1000, act="relu") == "relu" and at(30, 1000, sizing="fixed") == "silu"
    # an act given alone brings that activation's widths, not the tanh package's
    silu = gf.filters.make("otf", act="silu").configure(30, 15, 1000)
    assert (silu.act, silu.width, silu.critic_width) == ("silu", 64, 64)
    tanh = gf.filters.make("otf", act="tanh").configure(30, 15, 1000)
    assert (tanh.width, tanh.critic_width) == (128, 128)
    assert gf.filters.make("otf", act="silu", width=96).configure(30, 15, 1000).critic_width == 64
    assert gf.filters.make("fmf").configure(30, 15, 1000).act == "silu"          # the interpolants keep theirs


def test_otf_normalises_its_critic_where_inputs_are_many_and_pairs_are_not_few():
    """OTF's critic takes LayerNorm above 15 inputs where r >= 1 (n = 20 at N = 2000, n = 40 at N = 10^4), and
    not at 15 inputs or fewer (n = 10 at any N, Lorenz-63) nor where the pairs are few (tanh's regime); a
    user's setting and sizing="fixed" win. Catches a rule that moves OTF at the sizes whose figures were
    measured without it (n = 10, the bench; n = 30 at N = 10^3; Lorenz-63), or one that overrides the user."""
    def at(n, N, **kw):
        return gf.filters.make("otf", **kw).configure(n, n // 2, N).critic_layernorm

    for n, N in ((20, 2000), (30, 3000), (40, 10_000), (12, 1200)):
        assert at(n, N), (n, N)
    for n, N in ((10, 10_000), (10, 1000), (30, 1000), (20, 1999), (2, 10_000)):
        assert not at(n, N), (n, N)
    assert not gf.filters.make("otf").configure(3, 1, 10_000).critic_layernorm         # Lorenz-63
    assert not at(40, 10_000, critic_layernorm=False) and not at(40, 10_000, sizing="fixed")
    assert not gf.filters.make("otf").configure(40, 20, 10_000).layernorm            # the map stays plain


def test_otf_takes_a_committee_where_it_normalises_its_critic():
    """Two members where the inputs are many and the pairs are not few; one at n = 10 (the bench, the
    compare and the linear-Gaussian bench sizes), with few pairs and on Lorenz-63; a user's value and sizing="fixed" win.
    Catches the committee's doubled training switched on at the sizes measured without it."""
    def at(n, N, **kw):
        return gf.filters.make("otf", **kw).configure(n, n // 2, N).members

    assert at(20, 10_000) == 2 and at(40, 10_000) == 2 and at(20, 2000) == 2
    assert at(10, 1000) == 1 and at(10, 10_000) == 1 and at(30, 1000) == 1
    assert gf.filters.make("otf").configure(3, 1, 10_000).members == 1                   # Lorenz-63
    assert at(40, 10_000, members=1) == 1 and at(40, 10_000, sizing="fixed") == 1 and at(10, 1000, members=3) == 3


def test_a_later_setting_at_its_default_leaves_run_keys_unchanged():
    """``field`` was added after the committed result stores were made: at "shared" it is not part of
    the hashed config, so those stores' runs keep their keys; the per-coordinate field is. Catches a
    new setting that silently orphans every stored run of the interpolants."""
    shared = RunSpec("quadratic", "fmf", n_particles=1000, seed=0, model_params={"dim": 10}).config()
    assert "field" not in shared["params"]
    per = RunSpec("quadratic", "fmf", n_particles=1000, seed=0, model_params={"dim": 30}).config()
    assert per["params"]["field"] == "per-coordinate"
    forced = RunSpec("quadratic", "fmf", n_particles=1000, seed=0, model_params={"dim": 30},
                     filter_params={"field": "shared"})
    assert "field" not in forced.config()["params"] and forced.key() != RunSpec(
        "quadratic", "fmf", n_particles=1000, seed=0, model_params={"dim": 30}).key()


def test_small_ensembles_train_shorter_but_sbf_keeps_its_stages():
    assert gf.filters.make("fmf").configure(3, 1, 100).spinup_iters < 0.3 * 2000
    assert gf.filters.make("krf").configure(3, 1, 100).spinup_iters < 0.3 * 2000
    assert gf.filters.make("otf").configure(3, 1, 100).spinup_iters < 0.3 * 500
    assert gf.filters.make("sbf").configure(3, 1, 100).spinup_iters == 300      # widths only (see SBF)
    assert gf.filters.make("otf").configure(3, 1, 10_000).critic_width > 64       # both OTF networks
    # online passes per step as at N = 10^3: the batch shrinks with N, the budget's iterations stay
    assert gf.filters.make("fmf").configure(3, 1, 100).online_batch_size == 26
    assert gf.filters.make("fmf").configure(3, 1, 500).online_batch_size == 128
    assert gf.filters.make("fmf").configure(3, 1, 5000).online_batch_size == 0      # the written batch
    assert gf.filters.make("otf").configure(3, 1, 100).online_batch_size == 0       # OTF, KRF keep theirs
    assert gf.filters.make("krf").configure(3, 1, 100).online_batch_size == 0
    assert gf.filters.make("fmf", budget=4).configure(3, 1, 100).online_iters == 64


def test_interpolant_spinups_grow_with_the_inputs_where_the_pairs_allow():
    """At N = 10^4, n = 40 the written 2000 iterations left FMF's first analysis at the EnKF's (0.368
    against 0.374; 0.215 at 6000), while at n = 2 a spin-up grown with N alone was worse (first analysis
    0.115 -> 0.286). The interpolants' count is the written one x min(N / 10^3, (n + m) / 15) within
    [1, 4]; OTF (1500 outer iterations at n = 40 were worse than 500), KRF and SBF keep theirs. Catches
    the growth lost, grown with N alone (n = 2 and 10 would move), grown without pairs to support it
    (N = 10^3, n = 30: longer was worse), uncapped, or given to another filter."""
    for name in ("fmf", "sif-ode", "sif-sde"):
        flt = lambda **kw: gf.filters.make(name, **kw)
        assert flt().configure(40, 20, 10_000).spinup_iters == 8000          # 60 inputs: 4x
        assert flt().configure(20, 10, 10_000).spinup_iters == 4000          # 30 inputs: 2x
        assert flt().configure(20, 10, 1500).spinup_iters == 2792            # 1.5x = 3000, within the passes (r = 0.75)
        assert flt().configure(2, 1, 10_000).spinup_iters == 2000            # small problem: as written
        assert flt().configure(10, 5, 10**6).spinup_iters == 2000
        assert flt().configure(100, 50, 10**6).spinup_iters == 8000          # capped at 4x
        assert flt().configure(30, 15, 1000).spinup_iters == 1520            # N = 10^3: the passes rule only
        assert flt(spinup_iters=900).configure(40, 20, 10_000).spinup_iters == 900
    assert gf.filters.make("otf").configure(40, 20, 10_000).spinup_iters == 500
    assert gf.filters.make("krf").configure(40, 20, 10_000).spinup_iters == 2000
    assert gf.filters.make("sbf").configure(40, 20, 10_000).spinup_iters == 300


def test_otf_and_sbf_batches_grow_with_the_inputs():
    """OTF's max-min and SBF's IPF half-steps are noisy in the mini-batch: at N = 10^4, n = 20 OTF's
    first analysis was 0.269 with 256 pairs and 0.133 with 1024, SBF's 0.215 with 32 trajectories and
    0.138 with 128, while at n = 10 (the reference's inputs) 1024 pairs were worse over the cycle. OTF's
    batch is the written one x min(N / 10^3, (n + m) / 15) within [1, 4]. SBF's, whose trajectories are
    simulated afresh, is x max((n + m) / 15, sqrt(N / 10^3)) within [1, 4] at every N (n = 30, N = 10^3:
    0.713 against 0.752; n = 10, N = 10^4: 0.411 against 0.518 at 101 trajectories).
    Catches the growth lost, OTF's grown at the reference size or below N = 10^3, SBF's capped by the
    pairs or not grown with N, uncapped, a user's batch overridden, or given to the interpolants and KRF
    (whose spin-ups grow in length instead)."""
    for name, written in (("otf", 256), ("sbf", 32)):
        flt = lambda **kw: gf.filters.make(name, **kw)
        assert flt().configure(40, 20, 10_000).batch_size == 4 * written      # 60 inputs: 4x
        assert flt().configure(3, 1, 100).batch_size == min(written, 100)     # Lorenz-63's size
        assert flt().configure(100, 50, 10**6).batch_size == 4 * written      # capped
        assert flt(batch_size=48).configure(40, 20, 10_000).batch_size == 48
        assert flt().configure(40, 20, 10_000).online_batch_size == 0         # online follows the batch
    otf, sbf = gf.filters.make("otf"), gf.filters.make("sbf")
    assert otf.configure(20, 10, 10_000).batch_size == 2 * 256                 # 30 inputs: 2x
    assert otf.configure(10, 5, 10**6).batch_size == 256                       # reference inputs
    assert otf.configure(20, 10, 1500).batch_size == round(1.5 * 256)          # as far as the pairs allow
    assert otf.configure(30, 15, 1000).batch_size == 256                       # no pairs beyond 10^3
    assert sbf.configure(20, 10, 1000).batch_size == 2 * 32                    # the inputs alone
    assert sbf.configure(30, 15, 1000).batch_size == 3 * 32
    assert sbf.configure(10, 5, 1000).batch_size == 32                         # the reference size
    assert sbf.configure(10, 5, 10_000).batch_size == round(32 * 10 ** 0.5)    # sqrt(N / 10^3) = 3.16
    assert sbf.configure(20, 10, 10_000).batch_size == round(32 * 10 ** 0.5)   # the larger of the two
    assert sbf.configure(3, 1, 5000).batch_size == round(32 * 5 ** 0.5)
    assert sbf.configure(10, 5, 10**6).batch_size == 4 * 32                    # capped
    assert sbf.configure(30, 15, 60).batch_size == 60                          # never beyond N
    assert gf.filters.make("otf").configure(40, 20, 10_000).spinup_iters == 500   # within the passes
    for name in ("fmf", "sif-ode", "sif-sde", "krf"):
        assert gf.filters.make(name).configure(40, 20, 10_000).batch_size == gf.filters.make(name).nominal.batch_size


def test_online_rates_follow_n_for_sbf_and_the_budget_for_otf_and_krf():
    """SBF keeps its batch of trajectories, so its online rate falls as sqrt(N / 10^3) below 10^3; an
    OTF or KRF budget level above the written online iterations lowers the rate in proportion. A rate
    given by the user is kept; FMF's is untouched (catches a rule applied to every filter)."""
    written = gf.filters.make("sbf").nominal.online_lr
    assert gf.filters.make("sbf").configure(3, 1, 100).online_lr == pytest.approx(written * 0.1 ** 0.5)
    assert gf.filters.make("sbf").configure(3, 1, 5000).online_lr == written
    assert gf.filters.make("sbf", online_lr=2e-3).configure(3, 1, 100).online_lr == 2e-3
    assert gf.filters.make("fmf").configure(3, 1, 100).online_lr == gf.filters.make("fmf").nominal.online_lr
    otf_lr = gf.filters.make("otf").nominal.online_lr
    assert gf.filters.make("otf", budget=4).configure(10, 5, 1000).online_lr == otf_lr
    assert gf.filters.make("otf", budget=16).configure(10, 5, 1000).online_lr == pytest.approx(otf_lr / 4)
    assert gf.filters.make("otf", budget=16, online_lr=1e-3).configure(10, 5, 1000).online_lr == 1e-3
    krf_lr = gf.filters.make("krf").nominal.online_lr      # KRF follows the same level rule
    assert gf.filters.make("krf", budget=4).configure(10, 5, 10**4).online_lr == krf_lr
    assert gf.filters.make("krf", budget=1).configure(10, 5, 10**4).online_lr == krf_lr
    assert gf.filters.make("krf", budget=16).configure(10, 5, 10**4).online_lr == pytest.approx(krf_lr / 4)


def test_krf_holds_out_pairs_only_when_asked():
    """No learned filter's size rule turns on held-out early stopping (KRF's did below r = 1, which
    widened small-N Gaussian posteriors: test_krf); a hold-out the user gives is kept."""
    for name in ("otf", "krf", "fmf", "sif-ode", "sif-sde", "sbf"):
        for size in ((3, 1, 30), (3, 1, 100), (30, 15, 1000), (10, 5, 1000)):
            assert getattr(gf.filters.make(name).configure(*size), "holdout", 0.0) == 0.0, (name, size)
    assert gf.filters.make("krf", holdout=0.2).configure(3, 1, 100).holdout == 0.2
    assert gf.filters.make("fmf", holdout=0.3).configure(3, 1, 100).holdout == 0.3


def test_krf_smooths_its_pairs_only_where_they_are_fewest():
    """KRF's kernel smoothing of its pairs: 0.2 below half the reference's pairs per input (Lorenz-63
    N = 100, quadratic n = 10 at N = 250, n = 30 at N = 10^3), off from r = 0.5 on (Lorenz-63 N = 250,
    where it lost, and every bench size); a value the user gives is kept. Catches the threshold moved
    or inverted, or the rule overriding an explicit setting."""
    krf = lambda **kw: gf.filters.make("krf", **kw)
    for size in ((3, 1, 100), (10, 5, 250), (30, 15, 1000), (6, 3, 100)):
        assert krf().configure(*size).smoothing == 0.2, size
    for size in ((3, 1, 250), (10, 5, 1000), (10, 5, 10_000), (4, 2, 2000)):
        assert krf().configure(*size).smoothing == 0.0, size
    assert krf(smoothing=0.05).configure(3, 1, 100).smoothing == 0.05
    assert krf(smoothing=0.0).configure(3, 1, 100).smoothing == 0.0


def test_explicit_settings_presets_and_fixed_are_kept():
    assert gf.filters.make("fmf", width=50).configure(3, 1, 100).width == 50
    assert gf.filters.make("fmf", spinup_iters=900).configure(3, 1, 100).spinup_iters == 900
    assert gf.filters.make("fmf", sizing="fixed").configure(3, 1, 100) == gf.filters.make("fmf", sizing="fixed").nominal
    preset = gf.filters.make("fmf", preset="quadratic-N10000-L0")
    assert preset.configure(3, 1, 100) == preset.nominal
    # the budget level sets online_iters explicitly; the rule never touches the online settings
    assert gf.filters.make("fmf", budget=4).configure(3, 1, 100).online_iters == 64


def test_rules_see_what_was_given_and_older_four_argument_rules_still_apply():
    """``configure`` passes the user's settings to a rule that takes ``given``, and calls a user's rule
    written with the four sizes alone as before. Catches a rule that cannot tell a given setting from
    a default (the packages of OTF and the interpolants need it), and a change that breaks users' filters."""
    from genfilter.filters.otf import OTF
    seen = {}

    class Recording(OTF):
        @classmethod
        def size_rule(cls, base, dim_x, dim_y, n_particles, given=frozenset()):
            seen["given"] = given
            return super().size_rule(base, dim_x, dim_y, n_particles, given)

    class Older(OTF):
        @classmethod
        def size_rule(cls, base, dim_x, dim_y, n_particles):
            return {"width": 99, "critic_width": 98}

    Recording(width=70, budget=2).configure(30, 15, 1000)
    assert seen["given"] == {"width", "online_iters"}
    older = Older(critic_width=40).configure(3, 1, 100)
    assert (older.width, older.critic_width) == (99, 40)


def test_rule_reads_only_sizes_and_is_reapplied_from_the_written_settings():
    base = gf.filters.make("krf").nominal
    # only the sizes enter, and the dimensions only through n + m (the network's inputs)
    assert sized_settings(base, 3, 1, 100) == sized_settings(base, 2, 2, 100) != sized_settings(base, 3, 1, 200)
    assert pairs_per_input(10, 5, 1000) == pytest.approx(1.0)
    flt = gf.filters.make("krf")
    small = flt.configure(3, 1, 100)
    flt.configure(10, 5, 1000)                   # from the written defaults, not from `small`
    assert flt.params == flt.nominal and small != flt.nominal


def test_direct_assimilate_applies_the_rule():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(100, 3))
    y = x[:, 2:] + rng.normal(size=(100, 1))
    flt = gf.filters.make("fmf", spinup_iters=20, seed=0)   # explicit length: a fast test
    flt.assimilate(x, y, np.zeros(1))
    assert flt.params.online_batch_size == gf.filters.make("fmf").configure(3, 1, 100).online_batch_size == 26
    assert flt.params.spinup_iters == 20


def test_run_records_hash_the_applied_settings():
    small = RunSpec("lorenz63", "fmf", n_particles=100, seed=0)
    config = small.config()
    assert config["params"]["spinup_iters"] == gf.filters.make("fmf").configure(3, 1, 100).spinup_iters < 2000
    fixed = RunSpec("lorenz63", "fmf", n_particles=100, seed=0, filter_params={"sizing": "fixed"})
    assert fixed.config()["params"]["spinup_iters"] == 2000 and fixed.key() != small.key()


def test_bad_sizing_value_is_one_line_error():
    with pytest.raises(ValueError, match="sizing"):
        gf.filters.make("fmf", sizing="big")


def test_krf_online_steps_make_the_written_passes_below_10_3_pairs():
    """Below N = 10^3 KRF's batch is capped at N, so the written 64 online iterations would refit 100
    pairs 64 times a step; the rule keeps the passes of N = 10^3 (Lorenz-63, N = 250, seeds 0-4: 2.73
    against 3.98). Catches the rule lost, applied at N >= 10^3, or overriding a budget or a count given."""
    assert gf.filters.make("krf").configure(3, 1, 100).online_iters == 17
    assert gf.filters.make("krf").configure(3, 1, 250).online_iters == 17
    assert gf.filters.make("krf").configure(3, 1, 500).online_iters == 32
    assert gf.filters.make("krf").configure(3, 1, 1000).online_iters == 64
    assert gf.filters.make("krf").configure(10, 5, 10_000).online_iters == 64
    assert gf.filters.make("krf", online_iters=40).configure(3, 1, 100).online_iters == 40
    assert gf.filters.make("krf", budget=4).configure(3, 1, 100).online_iters == 64
    assert gf.filters.make("otf").configure(3, 1, 100).online_iters == gf.filters.make("otf").nominal.online_iters


def test_committed_result_records_keep_the_keys_their_specs_have_today():
    """Every run committed under ``benchmarks`` is found again by the command that made it: the
    key its stored spec hashes to today is its file name. Catches a default changed (or a setting added)
    without ``keyless_value``/``keyless_default``, which would silently orphan the stored runs and make
    the README's resume commands rerun them, and a default changed without rerunning the runs it affects."""
    import json
    from pathlib import Path

    files = sorted((Path(__file__).parents[1] / "benchmarks").glob("**/runs/*.json"))
    assert len(files) > 100
    wrong = []
    for f in files:
        spec = json.loads(f.read_text())["spec"]
        if RunSpec(**spec).key() != f.stem:
            wrong.append(f"{f.parent.parent.name}/{f.name} ({spec['filter']})")
    assert not wrong, f"{len(wrong)} stored run(s) would be orphaned: {wrong[:5]}"


def test_krf_smooths_y_where_pairs_are_few_and_fades_it_where_they_are_many():
    """KRF's ``y_smoothing``: the written 0.3 up to r = 10 pairs per input (Lorenz-63 N = 100, quadratic
    n = 10 at N = 10^4, linear-Gaussian n = 4 at N = 2000), h * 10 / r beyond (quadratic n = 2,
    N = 10^4, where 0.3 doubled the first analysis's error). The unsmoothed setting keeps the key of the
    runs stored before the option existed; the new default does not take it. Catches the fade lost or
    inverted, the knee moved, the explicit value overridden, or the default made keyless (which would
    reuse the unsmoothed runs as if they were smoothed)."""
    krf = lambda **kw: gf.filters.make("krf", **kw)
    assert krf().configure(3, 1, 100).y_smoothing == 0.3
    assert krf().configure(10, 5, 10_000).y_smoothing == 0.3                 # r = 10 exactly
    assert krf().configure(4, 2, 2000).y_smoothing == 0.3
    assert krf().configure(2, 1, 10_000).y_smoothing == pytest.approx(0.3 * 10 / 50, abs=1e-3)
    assert krf().configure(3, 1, 5000).y_smoothing < krf().configure(3, 1, 1000).y_smoothing
    assert krf(y_smoothing=0.5).configure(2, 1, 10_000).y_smoothing == 0.5
    spec = lambda **fp: RunSpec("lorenz63", "krf", n_particles=100, seed=0, filter_params=fp).config()["params"]
    assert "y_smoothing" not in spec(y_smoothing=0.0) and spec()["y_smoothing"] == 0.3
