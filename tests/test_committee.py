"""Tests of the committee (``members = K > 1``) that every learned filter has: K copies of the filter,
trained alike on the same pairs from their own seeds, each carrying a fresh random 1/K of the particles."""
from __future__ import annotations

import numpy as np
import pytest

import genfilter as gf
from genfilter.filters.learned import MEMBER_SEED_STRIDE
from genfilter.problems import GaussianProblem

LEARNED = ("fmf", "sif-ode", "sif-sde", "otf", "krf", "sbf")
# the smallest training that still gives each member distinct networks (SBF: one IPF stage of it)
TINY = dict(spinup_iters=5, online_iters=2)
EXTRA = {"sbf": dict(spinup_stages=1)}


@pytest.mark.parametrize("name", LEARNED)
def test_each_particle_is_carried_by_exactly_one_member_in_a_fresh_split(name):
    """``members=2`` on a static Gaussian problem, two steps: every analysis particle is the output of the
    filter alone from seed s or of the filter alone from seed s + MEMBER_SEED_STRIDE, half each, in a
    new split at each step. Catches members that share a seed or
    networks (one output for all), rows left untransported, a split that is not redrawn, and a committee
    that keys as one filter (its records would be taken for the single filter's)."""
    prob = GaussianProblem(gamma=0.5, y_obs=1.0)
    x, y = prob.sample(300, np.random.default_rng(3))
    cfg = {**TINY, **EXTRA.get(name, {}), "decorrelate": False}
    committee = gf.filters.make(name, seed=0, members=2, **cfg)
    alone = [gf.filters.make(name, seed=s, **cfg) for s in (0, MEMBER_SEED_STRIDE)]
    picks = []
    for _ in range(2):
        xa = committee.assimilate(x, y, np.array([prob.y_obs]))
        outs = [f.assimilate(x, y, np.array([prob.y_obs])) for f in alone]
        assert not np.allclose(outs[0], outs[1])
        first, second = (np.all(xa == o, axis=1) for o in outs)
        assert np.all(first ^ second)
        assert abs(first.mean() - 0.5) < 0.02
        picks.append(first)
        assert committee.info["members"] == 2
    assert not np.array_equal(*picks)
    assert committee.params.keyed()["members"] == 2 and "members" not in gf.filters.make(name).params.keyed()


def test_members_keep_the_resolved_settings_and_what_the_user_gave():
    """A member runs at its filter's settings as the size rule resolved them, not re-sized (SBF's batch
    follows n + m: at n = 16, m = 8 the rule gives 51 trajectories, a member re-sized from those would get
    82), and it knows which settings the user gave: a decorrelated SBF committee runs every bridge at
    DECORRELATED_G unless g is given (a member built from the resolved settings alone would take g as given
    and run at 1)."""
    from genfilter.filters.sbf import DECORRELATED_G

    rng = np.random.default_rng(0)
    x = rng.standard_normal((400, 16))
    y = x[:, :8] + 0.5 * rng.standard_normal((400, 8))
    tiny = dict(width=16, spinup_iters=2, online_iters=1, spinup_stages=1, members=2)
    flt = gf.filters.make("sbf", seed=0, decorrelate=True, **tiny)
    flt.assimilate(x, y, y[0])
    member = flt.others[0]
    assert flt.params.batch_size != flt.nominal.batch_size
    assert member.params == flt.params.replace(members=1)
    assert flt.bridge.g == member.bridge.g == DECORRELATED_G
    given = gf.filters.make("sbf", seed=0, decorrelate=True, g=0.7, **tiny)
    given.assimilate(x, y, y[0])
    assert given.bridge.g == given.others[0].bridge.g == 0.7


def test_reset_forgets_the_members():
    """``reset()`` restarts the committee too: the same seed then gives the same analysis bit for bit.
    Catches members kept (warm) across a reset, whose second run would differ from the first."""
    prob = GaussianProblem(gamma=0.5, y_obs=1.0)
    x, y = prob.sample(200, np.random.default_rng(1))
    flt = gf.filters.make("fmf", seed=2, members=3, **TINY)
    first = [flt.assimilate(x, y, np.array([1.0])) for _ in range(2)]
    flt.reset()
    again = [flt.assimilate(x, y, np.array([1.0])) for _ in range(2)]
    assert len(flt.others) == 2
    for a, b in zip(first, again):
        assert np.array_equal(a, b)
