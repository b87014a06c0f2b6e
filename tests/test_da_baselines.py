"""The data-assimilation baselines at the field's level: the EnKF with a declared R, the square-root
ETKF, the local LETKF, the regularised particle filter, inflation in the cycle and the long-run
time averages, each against an exact answer."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

import genfilter as gf
from genfilter.filters import Filter
from genfilter.filters.base import FilterParams
from genfilter.filters.enkf import declared_gain
from genfilter.filters.localization import gaspari_cohn
from genfilter.filters.sir import kernel_bandwidth
from genfilter.structure import Structure


def _located_linear_gaussian(n=6, m=6, obs_std=0.7):
    """The built-in linear-Gaussian model (it declares h and R) with positions on a ring, for the LETKF."""
    model = gf.models.make("linear-gaussian", dim=n, obs_dim=m, obs_std=obs_std, n_steps=8)
    model.state_positions, model.obs_positions, model.period = np.arange(n, dtype=float), np.arange(m) % n * 1.0, float(n)
    return model


@pytest.mark.parametrize("name, kw, n_part", [("enkf", {}, 2000), ("etkf", {}, 2000), ("etkf", {"rotation": True}, 600),
                                              ("letkf", {"radius": float("inf")}, 2000)])
def test_kalman_baselines_track_the_exact_kalman_filter(name, kw, n_part):
    """Over an 8-step linear-Gaussian cycle at N = 2000 (600 with the N x N rotation) the analysis means stay within Monte-Carlo
    error of the Kalman means and the covariances within 12 % (a gain without R, a wrong square root or a
    taper that drops observations is off by tens of percent)."""
    model = _located_linear_gaussian()
    truth, obs = gf.cycle.simulate_observations(model, 8, seed=3)
    mean_k, cov_k = model.kalman(obs)
    out = gf.assimilate(model, gf.filters.make(name, seed=1, **kw), obs, n_particles=n_part, seed=3, keep="all")
    sd = np.sqrt(np.diagonal(cov_k, axis1=1, axis2=2))
    assert np.max(np.abs(out.mean[1:] - mean_k) / sd) < 0.2
    covs = np.array([np.cov(p.T) for p in out.particles[1:]])
    assert np.max(np.abs(covs - cov_k)) < 0.12 * np.max(np.abs(cov_k))


def test_declared_gain_exists_below_the_observation_count_and_its_two_forms_agree(rng):
    """With N = 20 particles and m = 40 observations C_yy of simulated observations is singular, but
    C_hh + R is not: the ensemble-space (Woodbury) form of the gain equals the direct m x m form."""
    x, H = rng.standard_normal((20, 10)), rng.standard_normal((40, 10))
    R = np.diag(rng.uniform(0.5, 2.0, 40))
    hx = x @ H.T
    ax, ah = x - x.mean(0), hx - hx.mean(0)
    direct = (ax.T @ ah / 19) @ np.linalg.inv(ah.T @ ah / 19 + R)
    assert np.allclose(declared_gain(x, hx, R), direct, atol=1e-10)
    flt = gf.filters.make("enkf")
    flt.declare(Structure(h=lambda v: v @ H.T, obs_cov=R))
    y = hx + rng.standard_normal((20, 40)) @ np.sqrt(R)
    xa = flt.assimilate(x, y, rng.standard_normal(40))
    assert flt.info["declared"] and np.all(np.isfinite(xa))


def test_etkf_mean_is_the_kalman_update_and_its_anomalies_the_square_root(rng):
    """The ETKF mean moves by exactly K (y - H mean) with the ensemble's own covariances, and its anomalies
    satisfy A_a^T A_a / (N - 1) = (I - K H) P_f; a rotation changes neither."""
    n, m, N = 5, 3, 30
    x = rng.standard_normal((N, n)) @ rng.standard_normal((n, n))
    H, R = rng.standard_normal((m, n)), np.diag([0.3, 1.0, 2.0])
    y_obs = rng.standard_normal(m)
    P = np.cov(x.T)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    analyses = {}
    for rotation in (False, True):
        flt = gf.filters.make("etkf", rotation=rotation, seed=4)
        flt.declare(Structure(h=lambda v: v @ H.T, obs_cov=R))
        xa = analyses[rotation] = flt.assimilate(x, x @ H.T, y_obs)
        assert np.allclose(xa.mean(0), x.mean(0) + K @ (y_obs - H @ x.mean(0)), atol=1e-10)
        assert np.allclose(np.cov(xa.T), (np.eye(n) - K @ H) @ P, atol=1e-10)
    assert not np.allclose(analyses[True], analyses[False])   # the members are mixed, the moments kept


def test_gaspari_cohn_known_values_and_compact_support():
    r = 2.5
    d = np.array([0.0, r, 2 * r, 3 * r])
    assert np.allclose(gaspari_cohn(d, r), [1.0, 5.0 / 24.0, 0.0, 0.0])
    fine = np.linspace(0, 2 * r, 2001)
    g = gaspari_cohn(fine, r)
    assert np.all(np.diff(g) <= 1e-12) and np.max(np.abs(np.diff(g))) < 0.01   # monotone and continuous
    assert np.allclose(gaspari_cohn(d, float("inf")), 1.0)


def test_letkf_with_one_observation_changes_only_coordinates_within_twice_the_radius(rng):
    """One observation at position 3 on a ring of 20: coordinates at distance >= 2 radius keep their forecast."""
    n, N, radius = 20, 15, 2.5
    x = rng.standard_normal((N, n))
    flt = gf.filters.make("letkf", radius=radius)
    flt.declare(Structure(h=lambda v: v[:, 3:4], obs_cov=np.eye(1) * 0.5, state_positions=np.arange(n),
                          obs_positions=[3.0], period=n))
    xa = flt.assimilate(x, x[:, 3:4], [2.0])
    dist = np.minimum(np.abs(np.arange(n) - 3), n - np.abs(np.arange(n) - 3))
    changed = np.any(np.abs(xa - x) > 1e-12, axis=0)
    assert np.array_equal(changed, dist < 2 * radius)


def test_the_particle_filter_resamples_only_below_the_ess_threshold(rng):
    """Above the threshold the particles come back unchanged and the weights are carried (and multiply with
    the next step's); below it the ensemble is resampled and the weights reset."""
    x = rng.standard_normal((400, 1))
    flt = gf.filters.make("sir", ess_threshold=0.5, seed=0)
    gentle = lambda y, v: -0.5 * (v[:, 0] - y[0]) ** 2 / 100.0     # noqa: E731 - nearly flat: ESS near N
    out = flt.assimilate(x, x, [0.5], gentle)
    assert np.array_equal(out, x) and not flt.info["resampled"] and flt.weights is not None
    w1 = flt.weights
    out2 = flt.assimilate(x, x, [0.5], gentle)
    assert np.allclose(flt.weights, w1**2 / np.sum(w1**2)) and np.array_equal(out2, x)
    sharp = lambda y, v: -0.5 * (v[:, 0] - y[0]) ** 2 / 0.01        # noqa: E731 - ESS far below N / 2
    flt.assimilate(x, x, [0.5], sharp)
    assert flt.info["resampled"] and flt.weights is None


def test_regularisation_adds_noise_of_the_scaled_ensemble_covariance(rng):
    """Equal weights, every step resampled: the output covariance is the input's times 1 + (jitter h_N)^2
    (the jitter is (jitter h_N)^2 C; without the factor or with the wrong bandwidth the ratio is off)."""
    N, jitter = 20_000, 2.0
    x = rng.standard_normal((N, 2)) @ np.array([[1.0, 0.0], [0.8, 0.6]])
    flt = gf.filters.make("sir", jitter=jitter, seed=2)
    out = flt.assimilate(x, x[:, :1], [0.0], lambda y, v: np.zeros(len(v)))
    expected = 1.0 + (jitter * kernel_bandwidth(2, N)) ** 2
    ratio = np.cov(out.T) / np.cov(x.T)
    assert np.allclose(ratio, expected, atol=0.05)


class _Recorder(Filter):
    """Returns its forecast unchanged and records what the cycle gave it."""

    name = "recorder"
    Params = FilterParams

    def _reset(self):
        self.seen = []

    def _analysis(self, x, y, y_obs, log_likelihood):
        self.seen.append((x.copy(), y.copy()))
        return x


def test_inflation_scales_the_forecast_before_its_observations_are_simulated():
    """With inflation rho the filter sees the forecast's anomalies times rho, and its simulated observations
    belong to that inflated forecast: y - H x has the noise covariance R (simulated before inflating, the
    residual would carry (rho - 1) H A as well)."""
    model = gf.models.make("linear-gaussian", dim=4, obs_dim=2, obs_std=0.1)
    _, obs = gf.cycle.simulate_observations(model, 1, seed=0)
    plain, inflated = _Recorder(), _Recorder(inflation=2.0)
    gf.assimilate(model, plain, obs, n_particles=4000, seed=5)
    gf.assimilate(model, inflated, obs, n_particles=4000, seed=5)
    (x1, _), (x2, y2) = plain.seen[0], inflated.seen[0]
    assert np.allclose(x2 - x2.mean(0), 2.0 * (x1 - x1.mean(0)))
    resid = y2 - x2 @ model.H.T
    assert np.allclose(np.std(resid, axis=0), 0.1, rtol=0.05)


def test_a_learned_filter_with_inflation_runs_and_keys_it():
    model = gf.models.make("quadratic", dim=2)
    flt = gf.filters.make("fmf", inflation=1.05, spinup_iters=30, online_iters=2, seed=0)
    res = gf.run(model, flt, n_particles=100, n_steps=2, seed=0, reference_size=2000, cache=False)
    assert np.all(np.isfinite(res.error))
    assert flt.params.keyed()["inflation"] == 1.05
    assert "inflation" not in gf.filters.make("fmf").params.keyed()     # keyless at 1: stored keys unchanged


def test_time_average_interval_covers_the_mean_of_an_autocorrelated_series_at_the_nominal_rate():
    """AR(1) with coefficient 0.9: the corrected 95 % interval covers the true mean in about 95 % of 300
    series; an uncorrected one (n instead of n_eff) would cover about 40 %."""
    rng = np.random.default_rng(7)
    phi, n, hits = 0.9, 2000, 0
    for _ in range(300):
        series = 3.0 + lfilter([1.0], [1.0, -phi], rng.standard_normal(n + 500))[500:]
        ta = gf.metrics.time_average(series)
        hits += abs(ta.mean - 3.0) <= ta.ci
        assert 0.8 < ta.autocorr < 0.95
    assert 0.89 <= hits / 300 <= 0.99
    with pytest.raises(ValueError, match="at least two"):
        gf.metrics.time_average([1.0, 2.0, 3.0], burn_in=2)
