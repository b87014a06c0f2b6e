"""Local learned fields (``field="local"``): each coordinate's field reads only the state and the
observations within ``radius`` of it, through neighbourhood tables built from the declared positions."""
import numpy as np
import pytest
import torch

import genfilter as gf
from genfilter.nn import LocalNet
from genfilter.structure import Structure, neighbourhood_table


def test_neighbourhood_tables_wrap_around_the_ring_in_one_relative_order():
    """On a ring of 8 every row lists its neighbours from the farthest left to the farthest right, so a
    shared network reads column c as the same relative place everywhere (a table sorted by index would
    put coordinate 7 first in row 0 but last in row 6, and break the sharing); rows shorter than the
    widest are padded with -1."""
    pos = np.arange(8.0)
    table = neighbourhood_table(pos, pos, 2.0, period=8.0)
    assert table.tolist()[0] == [6, 7, 0, 1, 2] and table.tolist()[7] == [5, 6, 7, 0, 1]
    line = neighbourhood_table(pos, pos, 1.0, period=None)        # no wrap: the ends have one neighbour
    assert line.tolist()[0] == [0, 1, -1] and line.tolist()[4] == [3, 4, 5]
    st = Structure(state_positions=pos, obs_positions=np.array([0.0, 4.0]), period=8.0)
    x_table, y_table = st.neighbourhoods(1.5)
    assert y_table.tolist()[3] == [1] and y_table.tolist()[7] == [0] and y_table.tolist()[2] == [-1]   # none near 2
    with pytest.raises(ValueError, match="positions"):
        Structure().neighbourhoods(1.0)


def test_a_local_field_row_depends_only_on_its_neighbourhood():
    """Perturbing the state or an observation outside coordinate k's radius leaves row k unchanged and
    changes the rows within it (a gather that read the wrong columns, or padding that pointed at a real
    observation, would fail one of the two)."""
    torch.manual_seed(0)
    n = 12
    st = gf.models.make("lorenz96", dim=n, observed=2).structure()     # observations at 0, 2, ..., 10
    net = LocalNet(*st.neighbourhoods(2.0), 6, 1, width=16, time_dim=4)
    for p in net.parameters():          # the output layer starts at zero: give it weights
        torch.nn.init.normal_(p, std=0.3)
    x, y = torch.randn(5, n), torch.randn(5, 6)
    base = net(x, y, torch.full((5,), 0.3))[..., 0]
    x2 = x.clone()
    x2[:, 6] += 1.0
    moved = (net(x2, y, torch.full((5,), 0.3))[..., 0] - base).abs().amax(0) > 0
    assert moved.tolist() == [abs(((k - 6 + 6) % 12) - 6) <= 2 for k in range(n)]
    y2 = y.clone()
    y2[:, 0] += 1.0                     # the observation at position 0
    moved = (net(x, y2, torch.full((5,), 0.3))[..., 0] - base).abs().amax(0) > 0
    assert moved.tolist() == [min(k, n - k) <= 2 for k in range(n)]


def test_one_observation_moves_only_the_coordinates_within_the_radius():
    """FMF with a local field and one Euler step: two analyses of the same forecast at observations that
    differ in one component differ only within the radius of that observation (the field of a farther
    coordinate never sees it); with radius = n/2 every coordinate sees every observation."""
    model = gf.models.make("lorenz96", dim=12, observed=3, obs_std=1.0)    # observations at 0, 3, 6, 9
    rng = np.random.default_rng(0)
    x = 2.0 + rng.standard_normal((60, 12))
    y = model.observe(x, rng)
    y_obs = y.mean(axis=0)
    y_moved = y_obs.copy()
    y_moved[2] += 2.0                                                     # the observation at 6
    moved = {}
    for radius in (2.0, 6.0):
        out = []
        for obs in (y_obs, y_moved):
            flt = gf.filters.make("fmf", seed=0, field="local", radius=radius, steps=1, ode_solver="euler", ode_tol=0.0,
                                  spinup_iters=30, decorrelate=False)
            flt.declare(model.structure())
            out.append(flt.assimilate(x, y, obs, model.log_likelihood))
        moved[radius] = np.abs(out[1] - out[0]).max(axis=0) > 1e-9
    assert moved[2.0].tolist() == [abs(k - 6) <= 2 for k in range(12)]
    assert moved[6.0].all()


def test_a_local_field_needs_declared_positions():
    flt = gf.filters.make("fmf", field="local", spinup_iters=5)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((40, 2))
    with pytest.raises(ValueError, match="declares state_positions"):
        flt.assimilate(x, x + rng.standard_normal((40, 2)), np.zeros(2), lambda a, b: -np.sum((a - b) ** 2, 1))


def test_a_local_field_decorrelates_with_a_gain_tapered_to_its_radius():
    """u = x − K y of a coordinate holds only the observations its field reads: the gain is zero beyond
    the radius and untouched at distance 0 (an untapered sampled gain injected far observations' noise
    into every coordinate and diverged Lorenz-96 at N = 100 within 40 cycles)."""
    model = gf.models.make("lorenz96", dim=12)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((50, 12))
    y = model.observe(x, rng)
    flt = gf.filters.make("fmf", field="local", radius=4.0)
    flt.declare(model.structure())
    gain = flt.decorrelation_gain(x, y)
    full = gf.filters.make("fmf").decorrelation_gain(x, y)
    d = model.structure().distances()
    assert np.all(gain[d >= 4.0] == 0.0) and np.allclose(np.diag(gain), np.diag(full))
    wide = gf.filters.make("fmf", field="local", radius=4.0, gain_radius=1e9)   # an unbounded taper
    wide.declare(model.structure())
    assert np.allclose(wide.decorrelation_gain(x, y), full)                   # is the global gain


def test_ot_coupling_pairs_each_target_with_its_nearest_source_never_its_own_particle():
    """Sources that are a shuffled copy of the targets shifted slightly are put back in order (a wrong
    assignment would leave a large total cost), and a source drawn from the target's own particle is
    never chosen even where it is nearest (it would carry that particle's observation)."""
    from genfilter.nn import ot_assignment

    torch.manual_seed(0)
    targets = torch.randn(30, 3)
    perm = torch.randperm(30)
    sources = targets[perm] + 0.01
    order = ot_assignment(targets, sources, torch.arange(30), torch.arange(30) + 100)
    assert torch.equal(perm[order], torch.arange(30))
    own = ot_assignment(targets, targets.clone(), torch.arange(30), torch.arange(30))
    assert not torch.any(own == torch.arange(30))


def test_the_declared_gain_of_a_learned_filter_is_the_enkfs():
    """``gain="declared"`` decorrelates with C_xh (C_hh + R)^-1, the EnKF's default gain; a model that
    declares nothing is refused in one line."""
    from genfilter.filters.enkf import declared_gain

    model = gf.models.make("lorenz96", dim=8)
    rng = np.random.default_rng(0)
    x = 2.0 + rng.standard_normal((30, 8))
    y = model.observe(x, rng)
    flt = gf.filters.make("fmf", gain="declared")
    flt.declare(model.structure())
    st = model.structure()
    assert np.allclose(flt.decorrelation_gain(x, y), declared_gain(x, st.h(x), st.obs_cov))
    bare = gf.filters.make("fmf", gain="declared")
    bare.declare(None)
    with pytest.raises(ValueError, match="declares y = h"):
        bare.decorrelation_gain(x, y)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_a_local_field_with_ot_coupling_runs_on_cuda():
    """The neighbourhood tables are buffers and the assignment returns to the device: a local FMF with
    the OT coupling and the declared gain runs on CUDA (a table or index left on the CPU would raise)."""
    model = gf.models.make("lorenz96", dim=12)
    rng = np.random.default_rng(0)
    x = 2.0 + rng.standard_normal((64, 12))
    y = model.observe(x, rng)
    flt = gf.filters.make("fmf", device="cuda", field="local", coupling="ot", gain="declared",
                          decorrelate=True, spinup_iters=20)
    flt.declare(model.structure())
    xa = flt.assimilate(x, y, y[0], model.log_likelihood)
    assert xa.shape == x.shape and np.all(np.isfinite(xa))
