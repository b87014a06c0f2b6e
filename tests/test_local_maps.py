"""Local maps for KRF (a sparse triangular map) and OTF (local map and a critic summed over neighbourhoods),
``local=True``: the same neighbourhood tables as the interpolants' local fields (test_local_fields.py)."""
import numpy as np
import pytest
import torch

import genfilter as gf
from genfilter.nn.monotone import LocalMonotoneMap
from genfilter.structure import Structure


def _ring_model(n=12, every=3):
    """Lorenz-96 on a ring of n, observations at 0, every, 2 every, ... (the positions are declared)."""
    return gf.models.make("lorenz96", dim=n, observed=every, obs_std=1.0)


def _forecast(model, N=60, seed=0):
    rng = np.random.default_rng(seed)
    x = 2.0 + rng.standard_normal((N, model.dim_x))
    y = model.observe(x, rng)
    return x, y


def _moved_by_one_observation(name, radius, **settings):
    """Which coordinates of a local filter's analysis change when the observation at position 6 moves by 2
    (the same forecast, seed and draws in both analyses)."""
    model = _ring_model()
    x, y = _forecast(model)
    y_obs = y.mean(axis=0)
    y_moved = y_obs.copy()
    y_moved[2] += 2.0
    out = []
    for obs in (y_obs, y_moved):
        flt = gf.filters.make(name, seed=0, local=True, radius=radius, decorrelate=False, **settings)
        flt.declare(model.structure())
        out.append(flt.assimilate(x, y, obs, model.log_likelihood))
    return np.abs(out[1] - out[0]).max(axis=0) > 1e-9


def test_a_sparse_triangular_map_reads_earlier_neighbours_and_near_observations_only():
    """The Jacobian of S_k: in x, nonzero exactly at k and at the neighbours j < k within the radius (on the
    ring, 11 and 10 come before 0 in no row, and are before 11's other neighbours in row 11's); in y,
    nonzero exactly at the observations within the radius. A gather from the wrong columns, a mask that
    let a later coordinate in (the map would no longer be triangular, so not invertible coordinate by
    coordinate), or padding that read a real observation would each change the pattern."""
    torch.manual_seed(0)
    n, st = 12, _ring_model().structure()
    net = LocalMonotoneMap(*st.neighbourhoods(2.0), 4, width=16, head_width=4).double()
    for p in net.parameters():              # the trunk's output layer starts at zero: give it weights
        torch.nn.init.normal_(p, std=0.3)
    x, y = torch.randn(1, n, dtype=torch.float64), torch.randn(1, 4, dtype=torch.float64)
    jx, jy = torch.autograd.functional.jacobian(lambda a, b: net(a, b)[0][0], (x, y))
    jx, jy = jx[:, 0].abs() > 0, jy[:, 0].abs() > 0
    ring = lambda k, j: min((k - j) % n, (j - k) % n)
    assert jx.tolist() == [[j == k or (j < k and ring(k, j) <= 2) for j in range(n)] for k in range(n)]
    obs_pos = [0, 3, 6, 9]
    assert jy.tolist() == [[ring(k, p) <= 2 for p in obs_pos] for k in range(n)]


def test_one_observation_moves_krf_only_from_its_neighbourhood_on_along_the_order():
    """A sparse triangular analysis solves coordinate k from y within the radius and from the analysis of
    its earlier neighbours: moving the observation at 6 leaves coordinates 0-3 exactly as they were (none
    reads it, nor reads a coordinate that does), moves 4-8 directly and 9-11 through the chain. With
    radius n/2 every coordinate reads every observation."""
    moved = {radius: _moved_by_one_observation("krf", radius, spinup_iters=30) for radius in (2.0, 6.0)}
    assert moved[2.0].tolist() == [k >= 4 for k in range(12)]
    assert moved[6.0].all()


def test_one_observation_moves_local_otf_only_within_the_radius():
    """OTF's local analysis is one evaluation of a map whose coordinate k reads its neighbourhood: moving
    the observation at 6 moves exactly the coordinates within 2 of it (with radius n/2, all of them)."""
    moved = {radius: _moved_by_one_observation("otf", radius, spinup_iters=20) for radius in (2.0, 6.0)}
    assert moved[2.0].tolist() == [abs(k - 6) <= 2 for k in range(12)]
    assert moved[6.0].all()


@pytest.mark.parametrize("name", ["krf", "otf", "sbf"])
def test_a_local_map_meets_a_narrow_gaussian_posterior_at_n100(name):
    """Eight independent coordinates on a ring, each observed with noise 0.1 (posterior std a tenth of the
    prior's), N = 100, the declared gain tapered to the neighbourhood: every analysis mean within 0.6
    posterior std of Kalman's and every std within [0.5, 1.6]x. Measured on four draws: KRF 0.25-0.53 and
    0.57-1.26x, OTF 0.22-0.43 and 0.81-1.15x (the EnKF 0.18-0.21 and 0.87-1.17x: the local maps add their
    fit's noise; SBF, at a short spin-up to keep the test quick, 0.17-0.23 and 0.81-1.11x). Without the affine
    start KRF misses the mean by 0.72-1.50, OTF's stds are 1.9-2.7x and SBF's 1.6-3.8x."""
    n, noise, N = 8, 0.1, 100
    rng = np.random.default_rng(4)
    x = rng.standard_normal((N, n))
    y = x + noise * rng.standard_normal((N, n))
    y_obs = rng.standard_normal(n) + noise * rng.standard_normal(n)
    gain = 1.0 / (1.0 + noise ** 2)
    mean, std = gain * y_obs, np.sqrt(1.0 - gain)
    pos = np.arange(n, dtype=float)
    structure = Structure(h=lambda a: a, obs_cov=noise ** 2 * np.eye(n), state_positions=pos, obs_positions=pos,
                          period=float(n))
    quick = {"spinup_iters": 60, "spinup_stages": 2, "steps": 10} if name == "sbf" else {}
    flt = gf.filters.make(name, seed=0, local=True, radius=2.0, decorrelate=True, gain="declared", **quick)
    flt.declare(structure)
    xa = flt.assimilate(x, y, y_obs, lambda a, b: -0.5 * np.sum((b - a) ** 2, axis=1) / noise ** 2)
    assert np.max(np.abs(xa.mean(axis=0) - mean)) < 0.6 * std, (xa.mean(axis=0), mean)
    ratio = xa.std(axis=0, ddof=1) / std
    assert np.all((ratio > 0.5) & (ratio < 1.6)), ratio


@pytest.mark.parametrize("name, bad", [("krf", {"affine": True}), ("otf", {"gradient_map": True}), ("sbf", {"affine": True})])
def test_a_local_map_refuses_the_dense_options_and_needs_positions(name, bad):
    with pytest.raises(ValueError, match="local=True cannot take"):
        gf.filters.make(name, local=True, **bad)
    flt = gf.filters.make(name, local=True, spinup_iters=5)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((40, 2))
    with pytest.raises(ValueError, match="declares state_positions"):
        flt.assimilate(x, x + rng.standard_normal((40, 2)), np.zeros(2), lambda a, b: -np.sum((a - b) ** 2, 1))


def test_a_local_fields_divergence_is_the_trace_of_its_jacobian():
    """SBF's local drifts need ∇·f exactly: one tangent at each row's own column must give the trace of the
    full (n x n) Jacobian (a tangent at the wrong column, e.g. the row's first neighbour, would not)."""
    from genfilter.nn import LocalField, LocalNet

    torch.manual_seed(1)
    n = 10
    field = LocalField(LocalNet(*_ring_model(n, 2).structure().neighbourhoods(2.0), 5, 1, width=12, time_dim=4)).double()
    for p in field.parameters():
        torch.nn.init.normal_(p, std=0.3)
    x, y = torch.randn(3, n, dtype=torch.float64), torch.randn(3, 5, dtype=torch.float64)
    value, div = field.value_and_divergence(x, y, torch.tensor(0.4))
    assert torch.allclose(value, field(x, y, torch.tensor(0.4)))
    for b in range(3):
        jac = torch.autograd.functional.jacobian(lambda a: field(a[None], y[b:b + 1], torch.tensor(0.4))[0], x[b])
        assert torch.allclose(div[b], torch.trace(jac)), (div[b], torch.trace(jac))


def test_one_observation_moves_a_one_step_local_sbf_only_within_the_radius():
    """One Euler-Maruyama step of local drifts: moving the observation at 6 moves exactly the coordinates
    within 2 of it (the noise is the same draw in both analyses). More steps spread an observation's
    reach by the radius per step, as any local dynamics does."""
    moved = _moved_by_one_observation("sbf", 2.0, steps=1, spinup_iters=10, spinup_stages=1)
    assert moved.tolist() == [abs(k - 6) <= 2 for k in range(12)]


def test_local_policies_keep_the_written_trajectory_batch_and_width():
    """Local inputs do not grow with n: the size rule must not grow a local SBF's batch or width for n = 40
    (a 4x batch made each spin-up step of Lorenz-96 at N = 100 about 10^5 rows), while a global one's grows."""
    from genfilter.filters.sbf import SBF

    local = SBF.size_rule(SBF.Params(local=True), 40, 40, 1000, given=frozenset({"local"}))
    dense = SBF.size_rule(SBF.Params(), 40, 40, 1000)
    assert "batch_size" not in local and "width" not in local
    assert dense["batch_size"] > SBF.Params().batch_size
