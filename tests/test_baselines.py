"""EnKF and SIR against the exact Kalman filter (the resampling schemes: test_resampling.py)."""
import numpy as np
import pytest

import genfilter as gf

from helpers import kalman_run


@pytest.fixture(scope="module")
def lg_model():
    return gf.models.make("linear-gaussian", dim=4, obs_dim=2)


def _kalman_check(name, model, n=20_000, steps=10, **kw):
    rng = np.random.default_rng(7)
    truth, obs = model.simulate_truth(steps, rng)
    means, covs = model.kalman(obs)
    flt = gf.filters.make(name, seed=3, **kw)
    x = model.sample_initial(n, rng)
    out = []
    for t in range(steps):
        x = model.transition(x, rng)
        x = flt.assimilate(x, model.observe(x, rng), obs[t], model.log_likelihood)
        out.append((x.mean(0), np.cov(x.T), means[t], covs[t]))
    return out


@pytest.mark.parametrize("name,mc_factor", [("enkf", 1.0), ("sir", 3.0)])
def test_mean_and_covariance_match_kalman(lg_model, name, mc_factor):
    """Posterior mean within 5 Monte-Carlo standard errors and covariance within 10% (relative to
    the variance scale) at every step; SIR's resampling noise gets a wider MC factor. A wrong gain
    (C_xy C_yy^-1 transposed, missing perturbation) or wrong weights fails at the first steps."""
    n = 20_000
    for mean, cov, km, kc in _kalman_check(name, lg_model, n=n):
        se = np.sqrt(np.diag(kc) / n) * mc_factor
        assert np.all(np.abs(mean - km) < 5 * se + 1e-12), (mean, km)
        scale = np.sqrt(np.outer(np.diag(kc), np.diag(kc)))
        assert np.abs(cov - kc).max() / scale.max() < 0.1 * max(1.0, mc_factor / 2)


@pytest.mark.parametrize("name", ["enkf", "sir"])
def test_aa_sw2_within_twice_the_floor(lg_model, name):
    """aa-SW2 to the exact Gaussian posterior stays within 2x the sampling floor on average."""
    err, floor, _, _ = kalman_run(gf.filters.make(name, seed=1), lg_model, 20_000, 10, seed=2)
    assert err.mean() < 2.0 * floor.mean(), (err, floor)


def test_enkf_fails_a_bimodal_posterior():
    """The Gaussian ansatz cannot represent two modes: far above the floor (motivates the paper)."""
    from genfilter.problems import BimodalProblem
    from helpers import static_error

    err, floor, xa = static_error(gf.filters.make("enkf"), BimodalProblem(), 4000)
    assert err > 5 * floor


def test_sir_needs_a_likelihood():
    flt = gf.filters.make("sir")
    with pytest.raises(ValueError, match="log_likelihood"):
        flt.assimilate(np.zeros((5, 1)), np.zeros((5, 1)), np.zeros(1))


def test_unknown_scheme_and_degenerate_weights():
    with pytest.raises(ValueError, match="resampling"):
        gf.filters.make("sir", resampling="magic")
    flt = gf.filters.make("sir")
    with pytest.raises(ValueError, match="zero likelihood"):
        flt.assimilate(np.zeros((5, 1)), np.zeros((5, 1)), np.zeros(1), lambda y, x: np.full(5, -np.inf))


def test_enkf_gives_the_kalman_answer_beyond_the_forecast_range():
    """An observation far in the forecast's tail puts the exact posterior (here the Kalman one: prior
    N(0, 1), y = x + N(0, 1), y_obs = 60, posterior N(30, ½)) some 25 forecast std beyond the forecast's
    range. The EnKF must return that answer, not a DivergenceError: its update is not a transport onto
    the forecast's support, so it has no per-particle range check (on the quadratic model at N = 10⁴
    that check stopped EnKF runs whose tail particles the linear update moved further out). A learned
    filter's map landing there is still stopped. Catches the range check applied to the EnKF, or
    dropped for every filter."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal((4000, 1))
    y = x + rng.standard_normal((4000, 1))
    xa = gf.filters.make("enkf", seed=0).assimilate(x, y, np.array([60.0]))
    assert xa.mean() == pytest.approx(30.0, abs=1.0) and xa.var() == pytest.approx(0.5, rel=0.1)
    assert xa.min() > x.max() + 20 * x.std()
    with pytest.raises(gf.filters.DivergenceError, match="beyond the forecast range"):
        gf.filters.base.divergence_check(x, xa, 10.0, "a learned filter")
    assert gf.filters.get_class("enkf").range_checked is False
    assert all(gf.filters.get_class(n).range_checked for n in ("otf", "krf", "fmf", "sif-ode", "sif-sde", "sbf"))
