"""Models: exact parameters (the paper's), vectorisation, generators, Lorenz-63 integration."""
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
        gf.models.make("lorenz97")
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


def test_from_functions_builds_a_model_that_filters_like_kalman(tmp_path, monkeypatch):
    """A 1-D linear-Gaussian model from plain functions (x' = x/2 + V, y = x + W): the model calls
    the given functions with the given generator; a 2000-particle SIR run on it keeps every
    analysis mean within 6 standard errors sqrt(P/N) (measured up to 2.5) of a hand-written Kalman
    filter on the run's own observations, its reference (SIR, 2·10⁵ particles) within 0.02 of the
    Kalman mean and variance, and its mean error within 2× the sampling floor (measured 1.2×). Catches a model that ignores a function or its
    generator, observations that are not the ones assimilated, or a broken reference."""
    monkeypatch.setenv("GENFILTER_CACHE", str(tmp_path))
    trans = lambda x, r: 0.5 * x + r.standard_normal(x.shape)
    model = gf.models.from_functions(
        dim_x=1, dim_y=1, sample_initial=lambda n, r: r.standard_normal((n, 1)), transition=trans,
        observe=lambda x, r: x + r.standard_normal(x.shape),
        log_likelihood=lambda y, x: -0.5 * np.sum((y[None, :] - x) ** 2, axis=1), n_steps=3)
    x = np.linspace(-1.0, 1.0, 7)[:, None]
    np.testing.assert_array_equal(model.transition(x, np.random.default_rng(4)), trans(x, np.random.default_rng(4)))
    np.testing.assert_array_equal(model.log_likelihood(np.array([0.5]), x)[:, None], -0.5 * (0.5 - x) ** 2)
    n = 2000
    res = gf.run(model, gf.filters.make("sir", seed=2), n_particles=n, seed=1, reference_size=200_000)
    assert res.error.shape == res.observations.shape[:1] == (3,) and res.particles.shape == (4, n, 1)
    m, p = 0.0, 1.0
    for t, y in enumerate(res.observations[:, 0]):
        m, p = 0.5 * m, 0.25 * p + 1.0          # predict
        k = p / (p + 1.0)
        m, p = m + k * (y - m), (1 - k) * p      # update
        assert abs(res.particles[t + 1].mean() - m) < 6 * np.sqrt(p / n), (t, res.particles[t + 1].mean(), m)
        assert abs(res.reference.means[t, 0] - m) < 0.02 and abs(res.reference.covs[t, 0, 0] - p) < 0.02, t
    assert res.error.mean() < 2.0 * res.floor.mean(), (res.error, res.floor)


def test_kalman_recursion_matches_a_brute_force_gaussian_update():
    """One Kalman step equals conditioning the joint Gaussian of (X, Y) directly."""
    m = gf.models.make("linear-gaussian", dim=3, obs_dim=2)
    y = np.array([[0.3, -0.2]])
    mean, cov = m.kalman(y)
    P = m.A @ (m.initial_std**2 * np.eye(3)) @ m.A.T + m.state_std**2 * np.eye(3)
    S = m.H @ P @ m.H.T + m.obs_std**2 * np.eye(2)
    np.testing.assert_allclose(mean[0], P @ m.H.T @ np.linalg.solve(S, y[0]), atol=1e-12)
    np.testing.assert_allclose(cov[0], P - P @ m.H.T @ np.linalg.solve(S, m.H @ P), atol=1e-12)
