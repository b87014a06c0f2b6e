"""Lorenz-96 and declared Gaussian observations: the model's numerics, its observation options, and the
``y = h(x) + N(0, R)`` declarations that the Kalman filters read."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import genfilter as gf
from genfilter.models.lorenz96 import lorenz96_rhs


def test_rk4_converges_at_fourth_order_to_a_high_accuracy_integration(rng):
    """Over one interval of 0.05, halving the RK4 step divides the error by about 16 (order 4; a wrong
    stage weight drops the order to 2 or 3, a ratio of 4 or 8), and 4 substeps are within 1e-4."""
    x0 = 8.0 + rng.standard_normal((3, 12))
    ref = np.array([solve_ivp(lambda t, v: lorenz96_rhs(v[None])[0], (0, 0.05), x0[i], rtol=1e-13,
                              atol=1e-13).y[:, -1] for i in range(3)])
    errors = [np.max(np.abs(gf.models.make("lorenz96", dim=12, dt=0.05 / k, substeps=k).propagate(x0) - ref))
              for k in (1, 2, 4)]
    assert 12 < errors[0] / errors[1] < 20 and 12 < errors[1] / errors[2] < 20
    assert errors[2] < 1e-4


def test_advection_conserves_energy_and_the_attractor_has_the_known_climate(rng):
    """d/dt |x|^2 / 2 = -|x|^2 + F sum(x): the quadratic term carries no energy (a sign or index slip in
    it breaks the identity); at F = 8 a coordinate's long-run mean is about 2.3 and its std 3.6."""
    x = 5.0 * rng.standard_normal((50, 40))
    energy_rate = np.sum(x * lorenz96_rhs(x, 8.0), axis=1)
    assert np.allclose(energy_rate, -np.sum(x * x, axis=1) + 8.0 * x.sum(axis=1), rtol=1e-12, atol=1e-9)
    m = gf.models.make("lorenz96")
    traj, obs = m.simulate_truth(3000, rng)
    clim = traj[500:]
    assert 2.0 < clim.mean() < 2.7 and 3.3 < clim.std() < 3.9
    assert obs.shape == (3000, 40) and 0.8 < np.std(obs - traj[1:]) < 1.2   # unit observation noise


def test_observation_options_and_positions():
    every_third = gf.models.make("lorenz96", dim=12, observed=3, obs_std=0.5)
    assert every_third.dim_y == 4
    st = every_third.structure()
    assert st.gaussian and st.located and st.period == 12
    assert np.allclose(st.obs_positions, [0, 3, 6, 9]) and np.allclose(np.diag(st.obs_cov), 0.25)
    listed = gf.models.make("lorenz96", dim=12, observed=[1, 5], obs_map="abs")
    x = -np.arange(12.0)[None, :]
    assert np.allclose(listed.h(x), [[1.0, 5.0]])
    assert listed.mode_coordinates == (1, 5)            # |x| leaves each observed sign undetermined
    # the distance wraps around the ring: coordinate 11 is next to observation 0
    assert gf.models.make("lorenz96", dim=12).structure().distances()[11, 0] == 1.0


def test_map_every_applies_the_map_to_every_kth_observation_only():
    """``map_every=2`` with ``|x|``: the even observations lose their sign, the odd ones keep it, and only
    the mapped coordinates are marked as bimodal (a map applied to all, or to the wrong half, fails)."""
    m = gf.models.make("lorenz96", dim=8, obs_map="abs", map_every=2)
    x = -np.arange(8.0)[None, :] - 1.0
    assert np.allclose(m.h(x), [[1.0, -2.0, 3.0, -4.0, 5.0, -6.0, 7.0, -8.0]])
    assert m.mode_coordinates == (0, 2, 4, 6)
    assert m.config()["map_every"] == 2 and "map_every" not in gf.models.make("lorenz96", dim=8).config()
    with pytest.raises(ValueError, match="map_every"):
        gf.models.make("lorenz96", dim=8, obs_map="abs", map_every=0)


@pytest.mark.parametrize("kw, match", [({"dim": 3}, "dim"), ({"observed": "half"}, "observed"),
                                       ({"observed": [0, 0]}, "distinct"), ({"obs_map": "cube"}, "obs_map"),
                                       ({"state_std": -1.0}, "state_std"), ({"obs_std": 0.0}, "obs_std"),
                                       ({"obs_cov": np.ones((40, 40))}, "positive definite")])
def test_bad_lorenz96_parameters_are_refused_by_name(kw, match):
    with pytest.raises(ValueError, match=match):
        gf.models.make("lorenz96", **kw)


def _linear_declared(obs_cov):
    H = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, -1.0]])
    return H, gf.models.from_functions(
        dim_x=3, dim_y=2, sample_initial=lambda n, rng: rng.standard_normal((n, 3)),
        transition=lambda x, rng: 0.9 * x + 0.1 * rng.standard_normal(x.shape), h=lambda x: x @ H.T,
        obs_cov=obs_cov, state_positions=[0, 1, 2], obs_positions=[0.5, 2])


def test_from_functions_derives_observe_and_the_exact_likelihood_from_h_and_R(rng):
    """With ``h`` and ``obs_cov`` the model's observations have covariance R around h(x) and its
    log-likelihood is the Gaussian one (a missing factor 1/2 or a transposed factor would show)."""
    R = np.array([[1.0, 0.6], [0.6, 2.0]])
    H, model = _linear_declared(R)
    x = np.zeros((200_000, 3)) + 1.0
    y = model.observe(x, rng)
    assert np.allclose(np.cov((y - x @ H.T).T), R, atol=0.03)
    y_obs = np.array([0.3, -1.2])
    xs = rng.standard_normal((5, 3))
    r = y_obs - xs @ H.T
    expected = -0.5 * np.einsum("ij,jk,ik->i", r, np.linalg.inv(R), r)
    assert np.allclose(model.log_likelihood(y_obs, xs), expected)
    assert model.structure().gaussian and np.allclose(model.structure().obs_cov, R)


def test_from_functions_refuses_contradicting_or_incomplete_declarations():
    kw = dict(dim_x=2, dim_y=1, sample_initial=lambda n, rng: np.zeros((n, 2)), transition=lambda x, rng: x)
    with pytest.raises(ValueError, match="need h"):
        gf.models.from_functions(**kw, obs_std=1.0)
    with pytest.raises(ValueError, match="derived"):
        gf.models.from_functions(**kw, h=lambda x: x[:, :1], obs_std=1.0, observe=lambda x, rng: x[:, :1])
    with pytest.raises(ValueError, match="both state_positions and obs_positions"):
        gf.models.from_functions(**kw, h=lambda x: x[:, :1], obs_std=1.0, state_positions=[0, 1])
    with pytest.raises(ValueError, match="observe must be a callable"):
        gf.models.from_functions(**kw)


def test_lorenz63_all_observed_keeps_the_paper_keys_unchanged():
    """The new options are keyed only away from the paper's set-up, so stored Lorenz-63 runs keep their keys."""
    paper = gf.models.make("lorenz63").config()
    assert "observed" not in paper and "initial_mean" not in paper
    std = gf.models.make("lorenz63", observed="all", state_std=0.0, initial_mean=[1.509, -1.531, 25.46])
    assert std.dim_y == 3 and std.config()["observed"] == [0, 1, 2] and std.mode_coordinates is None
