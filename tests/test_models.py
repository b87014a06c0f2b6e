"""Models: exact parameters (DESIGN §4), vectorisation, generators, Lorenz-63 integration."""
import math

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

import genfilter as gf
from genfilter.models.lorenz63 import lorenz_rhs


def test_quadratic_parameters_match_the_paper_code():
    m = gf.models.make("quadratic", dim=6)
    a, c = 0.9 * 0.99, math.sqrt(1 - 0.81)
    assert (m.dim_x, m.dim_y) == (6, 3)
    np.testing.assert_allclose(m.F, np.kron(np.eye(3), [[a, -c], [c, a]]))
    assert m.state_std**2 == pytest.approx(0.1) and m.obs_std**2 == pytest.approx(0.1)
    x = np.arange(12.0).reshape(2, 6)
    np.testing.assert_allclose(m.h(x), x[:, 0::2] ** 2)


def test_quadratic_transition_is_F_plus_noise(rng):
    """The einsum block product equals F @ x, and the noise has variance sigma^2 (catches a
    transposed block or a variance/std mix-up)."""
    m = gf.models.make("quadratic", dim=4)
    x = rng.standard_normal((50_000, 4))
    out = m.transition(x, np.random.default_rng(1))
    noise = out - x @ m.F.T
    assert np.abs(noise.mean(0)).max() < 0.01
    np.testing.assert_allclose(noise.var(0), 0.1, rtol=0.03)


@pytest.mark.parametrize("dim", [3, 0, -2, 2.5])
def test_quadratic_rejects_odd_or_bad_dimension(dim):
    with pytest.raises(ValueError, match="even"):
        gf.models.make("quadratic", dim=dim)


def test_unknown_model_and_parameter():
    with pytest.raises(ValueError, match="unknown model"):
        gf.models.make("lorenz96")
    with pytest.raises(ValueError, match="lorenz63"):
        gf.models.make("lorenz63", dim=4)


def test_rk4_interval_matches_high_accuracy_scipy(rng):
    """10 RK4 substeps of 0.01 agree with an rtol 1e-12 integration to 1e-4 over one interval."""
    m = gf.models.make("lorenz63")
    x0 = np.array([[1.0, 1.0, 1.0], [-5.0, 7.0, 25.0], [10.0, -3.0, 30.0]])
    ours = m.propagate(x0)
    for i, x in enumerate(x0):
        sol = solve_ivp(lambda t, z: lorenz_rhs(z[None, :])[0], (0, 0.1), x, rtol=1e-12, atol=1e-12, method="DOP853")
        assert np.abs(ours[i] - sol.y[:, -1]).max() < 1e-4


def test_lorenz_trajectory_stays_bounded(rng):
    m = gf.models.make("lorenz63")
    x = m.sample_initial(200, rng)
    for _ in range(300):
        x = m.transition(x, rng)
    assert np.all(np.isfinite(x)) and np.abs(x).max() < 100


def test_lorenz_euler_setup():
    m = gf.models.make("lorenz63-euler")
    assert (m.scheme, m.substeps, m.n_steps, m.name) == ("euler", 1, 499, "lorenz63-euler")
    x = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(m.propagate(x), x + 0.01 * lorenz_rhs(x))
    truth0 = np.array([m.sample_truth_initial(np.random.default_rng(s)) for s in range(2000)])
    assert abs(truth0.mean() - 5.0) < 0.1 and abs(truth0.std() - 1.0) < 0.05


def test_lorenz_truth_is_noiseless(rng):
    m = gf.models.make("lorenz63")
    x = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(m.transition_truth(x, rng), m.propagate(x))


def test_models_accept_torch_generators():
    m = gf.models.make("linear-gaussian", dim=3, obs_dim=2)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    np.testing.assert_array_equal(m.sample_initial(5, g1), m.sample_initial(5, g2))


def test_from_functions_builds_a_usable_model(rng):
    model = gf.models.from_functions(
        dim_x=1, dim_y=1, sample_initial=lambda n, r: r.standard_normal((n, 1)),
        transition=lambda x, r: 0.5 * x + r.standard_normal(x.shape),
        observe=lambda x, r: x + r.standard_normal(x.shape),
        log_likelihood=lambda y, x: -0.5 * np.sum((y[None, :] - x) ** 2, axis=1), n_steps=3)
    res = gf.run(model, gf.filters.make("sir"), n_particles=500, seed=1)
    assert res.error.shape == (3,) and np.all(np.isfinite(res.error))


def test_kalman_recursion_matches_a_brute_force_gaussian_update():
    """One Kalman step equals conditioning the joint Gaussian of (X, Y) directly."""
    m = gf.models.make("linear-gaussian", dim=3, obs_dim=2)
    y = np.array([[0.3, -0.2]])
    mean, cov = m.kalman(y)
    P = m.A @ (m.initial_std**2 * np.eye(3)) @ m.A.T + m.state_std**2 * np.eye(3)
    S = m.H @ P @ m.H.T + m.obs_std**2 * np.eye(2)
    np.testing.assert_allclose(mean[0], P @ m.H.T @ np.linalg.solve(S, y[0]), atol=1e-12)
    np.testing.assert_allclose(cov[0], P - P @ m.H.T @ np.linalg.solve(S, m.H @ P), atol=1e-12)
