"""KRF: monotone triangular map (paper ``eq:KRF``) and the composed analysis map (``eq:KRFcomposed``).

Each test names in its docstring the mistake it would catch. Seeds are fixed; tolerances are
statistical (several standard errors at the sample sizes used) and were checked on other seeds.
Training budgets are the smallest that keep those margins, so the file runs in well under a
minute; the runs at the shipped budgets and at N = 10^4 are marked ``benchmark``.
"""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from helpers import kalman_run, small_linear_model, static_error

import genfilter as gf
from genfilter import problems
from genfilter.errors import InversionError
from genfilter.nn.monotone import MonotoneTriangularMap
from genfilter.filters.learned import Standardizer


def _random_map(n=3, m=2, quad_nodes=6, seed=0) -> MonotoneTriangularMap:
    """A float64 map with non-trivial (non-zero) output layer, so every term of S is active."""
    torch.manual_seed(seed)
    net = MonotoneTriangularMap(n, m, width=16, depth=1, head_width=8, quad_nodes=quad_nodes).double()
    with torch.no_grad():
        net.trunk.out.weight.normal_(0.0, 0.5)
        net.trunk.out.bias.normal_(0.0, 0.5)
    return net


def test_log_derivative_matches_finite_differences_of_inverted_map():
    """Catches a log-det that is not the derivative of the discretised map that is inverted
    (e.g. the paper code's softplus(g(x_k)) + eps), and a map that is not triangular."""
    net = _random_map()
    gen = torch.Generator().manual_seed(1)
    y = torch.randn(200, 2, generator=gen, dtype=torch.float64)
    x = 2.0 * torch.randn(200, 3, generator=gen, dtype=torch.float64)
    s, der = net(x, y)
    h = 1e-6
    for k in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[k] = h
        sp, _ = net(x + e, y)
        sm, _ = net(x - e, y)
        fd = (sp - sm) / (2 * h)
        assert torch.allclose(fd[:, k], der[:, k], rtol=1e-6, atol=1e-8), (fd[:, k] - der[:, k]).abs().max()
        # triangular: S_j does not depend on x_k for j < k
        assert torch.equal(sp[:, :k], s[:, :k]) and torch.equal(sm[:, :k], s[:, :k])
    assert bool((der > 0).all())
    # the naive slope r(g(x_k)) differs from the derivative of the quadrature map: the test can fail
    _, u, a = net.context(x, y)
    th = torch.tanh(u + net.v * x[..., None])
    naive = torch.nn.functional.softplus(net.b + (th * a).sum(-1)) + net.eps
    assert (naive - der).abs().max() > 1e-3


def test_inversion_solves_map_to_tolerance():
    """Catches a root finder that stops early or brackets wrongly: S(y*, S^{-1}(y*, z)) = z for
    z far in the tails too (|z| up to 8), and a wrong bracket direction for negative targets."""
    net = _random_map(n=3, m=2)
    gen = torch.Generator().manual_seed(2)
    y_obs = torch.randn(1, 2, generator=gen, dtype=torch.float64)
    z = 3.0 * torch.randn(500, 3, generator=gen, dtype=torch.float64).clamp(-8 / 3, 8 / 3)
    net = net.float()
    xa, diag = net.invert(z, y_obs)
    with torch.no_grad():  # the same evaluation as inside the inversion: float32 trunk, float64 head
        s, _ = net(xa, y_obs, head_dtype=torch.float64)
    assert diag["inversion_residual"] < 1e-6
    assert float((s - z).abs().max()) < 1e-6
    assert max(sum(i) for i in diag["inversion_iters"]) < 60


def test_inversion_failure_raises():
    """Catches silently returning an unconverged inverse: an unreachable tolerance must raise."""
    net = _random_map(n=2, m=1).float()
    z = torch.linspace(-5.0, 5.0, 20, dtype=torch.float64).reshape(10, 2) + 1e-3
    with pytest.raises(InversionError, match="residual"):
        net.invert(z, torch.zeros(1, 1), max_iter=1, tol=1e-300)  # below float64 resolution


def test_gaussian_map_and_posterior_moments():
    """Catches a wrong loss (sign, missing log-det, wrong log-det), a wrong y-conditioning or a
    wrong composition: the learned S must be the exact standardising KR map and the analysis
    must have the exact posterior mean and variance. (600 iterations, seeds 0/1/2: map rms 0.064/
    0.056/0.084, mean error 0.011/0.002/0.029, variance ratio error 0.08/0.06/0.03, error/floor
    1.6/2.0/1.7.)"""
    prob = problems.GaussianProblem(gamma=0.5, y_obs=1.0)
    flt = gf.filters.make("krf", seed=0, spinup_iters=600)
    n = 2000
    err, floor, xa = static_error(flt, prob, n, seed=0)
    # the map, in the filter's standardised coordinates, against the exact map on the bulk
    x, y = prob.sample(n, np.random.default_rng(0))  # the same training data static_error used
    std = Standardizer(x, y)
    xb, yb = prob.sample(2000, np.random.default_rng(7))
    bulk = (np.abs(xb[:, 0]) < 2) & (np.abs(prob.kr_map(yb, xb)[:, 0]) < 2)
    s, _ = flt.standard_map(flt.tensor(std.x(xb[bulk])), flt.tensor(std.y(yb[bulk])))
    diff = s.numpy()[:, 0] - prob.kr_map(yb[bulk], xb[bulk])[:, 0]
    assert np.sqrt(np.mean(diff**2)) < 0.1, np.sqrt(np.mean(diff**2))
    mean, var = prob.posterior_moments()
    assert abs(xa.mean() - mean) < 0.05                   # std. error 0.01
    assert abs(xa.var() / var - 1) < 0.15                 # std. error ~0.03 plus training error
    assert err < 2.5 * floor, (err, floor)


def test_bimodal_posterior_near_floor_with_both_modes():
    """Catches a filter that is unimodal (like EnKF) or misweights the two modes: aa-SW2 within
    2.5x the sampling floor and 40-60 % of the mass on each side of 0. (600 iterations, seeds
    0/1/2: error/floor 1.7/1.3/2.2, 48 % of the mass above 0, 0.11-0.19x the EnKF's error.)"""
    prob = problems.BimodalProblem(noise=0.4, y_obs=1.0)
    flt = gf.filters.make("krf", seed=0, spinup_iters=600)
    err, floor, xa = static_error(flt, prob, 2000, seed=0)
    assert err < 2.5 * floor, (err, floor)
    assert 0.4 <= np.mean(xa[:, 0] > 0) <= 0.6
    enkf_err, _, _ = static_error(gf.filters.make("enkf"), prob, 2000, seed=0)
    assert err < 0.6 * enkf_err  # far better than the unimodal baseline


def test_linear_gaussian_multistep_near_floor_and_gaussian_latent():
    """Catches a broken warm start, a wrong standardisation round trip or a map that stops
    pushing the joint to N(0, I): over 6 steps in 3-D (400 spin-up and 16 online iterations) the
    error stays within 3.5x the floor with the default architecture (measured 1.9x; 2.6x, 1.7x on
    seeds 1, 2) and within 2.5x with the affine (EnKF) part on (measured 1.8x; 2.5x, 1.3x on seeds
    1, 2: the online refit, not the map, limits it), z = S(X, Y) has mean ~0 and covariance ~I,
    and every inversion residual is < 1e-6."""
    model = small_linear_model(dim=3, obs_dim=2)
    for overrides, multiple in (({}, 3.5), ({"affine": True}, 2.5)):
        flt = gf.filters.make("krf", seed=0, spinup_iters=400, online_iters=16, **overrides)
        errors, floors, mean_err, _ = kalman_run(flt, model, n=1000, steps=6, seed=0)
        assert np.mean(errors) < multiple * np.mean(floors), (overrides, errors, floors)
        assert np.max(mean_err) < 0.3, mean_err
        z = flt.last_z.numpy()
        assert np.abs(z.mean(0)).max() < 0.1
        assert np.abs(np.cov(z.T) - np.eye(3)).max() < 0.15
        assert flt.last_inversion["inversion_residual"] < 1e-6


def test_budget_zero_freezes_and_warm_start_continues_and_reset_restarts():
    """Catches online training at budget 0, re-initialisation instead of a warm start, and a
    reset() that keeps weights or random streams: same seed must give bit-identical output."""
    model = small_linear_model(dim=2, obs_dim=1)
    rng = np.random.default_rng(3)
    x = model.sample_initial(400, rng)
    y = model.observe(x, rng)
    x2 = model.transition(x, rng)
    y2 = model.observe(x2, rng)
    yo = np.array([0.3])

    frozen = gf.filters.make("krf", seed=1, budget=0, spinup_iters=100)
    assert frozen.params.online_iters == 0
    frozen.assimilate(x, y, yo)
    w1 = copy.deepcopy(frozen.net.state_dict())
    frozen.assimilate(x2, y2, yo)
    assert frozen.info["spinup"] is False and frozen.info["iters"] == 0
    assert all(torch.equal(w1[k], v) for k, v in frozen.net.state_dict().items())

    warm = gf.filters.make("krf", seed=1, budget=1, spinup_iters=100, online_lr=1e-6)
    assert warm.params.online_iters == warm.online_iters_per_level
    a1 = warm.assimilate(x, y, yo)
    w1 = copy.deepcopy(warm.net.state_dict())
    warm.assimilate(x2, y2, yo)
    moved = max(float((w1[k] - v).abs().max()) for k, v in warm.net.state_dict().items())
    assert 0 < moved < 1e-3  # trained a little from the previous weights, not re-initialised

    warm.reset()
    assert not warm.built and warm.step == 0
    b1 = warm.assimilate(x, y, yo)
    assert warm.info["spinup"] is True
    np.testing.assert_array_equal(a1, b1)


def test_affine_part_at_identity_network_is_the_enkf():
    """Catches a wrong affine whitening or composition: with the network at its identity
    initialisation (no training) the KRF analysis is exactly the stochastic EnKF (the affine KR map of a Gaussian joint is the Kalman update)."""
    model = small_linear_model(dim=3, obs_dim=2)
    rng = np.random.default_rng(5)
    x = model.sample_initial(500, rng)
    y = model.observe(x, rng)
    yo = np.array([0.3, -0.2])
    krf = gf.filters.make("krf", spinup_iters=0, affine=True).assimilate(x, y, yo)
    enkf = gf.filters.make("enkf").assimilate(x, y, yo)
    np.testing.assert_allclose(krf, enkf, atol=1e-5)
    no_affine = gf.filters.make("krf", spinup_iters=0, affine=False).assimilate(x, y, yo)
    np.testing.assert_allclose(no_affine, x, atol=1e-5)  # identity map: nothing moves


def test_inversion_beyond_training_range_continues_linearly_not_flat():
    """Catches an inversion that follows a flat (slope ~ slope_floor) learned map beyond the
    training range of x_k: a tail target z_k then lands |dz| / eps (here ~200) units away. With
    ``bounds`` the root is the linear continuation's, from the crossed bound with slope
    ``max(dS/dx(bound), tail_slope)``, and never further out than the learned map's own root;
    roots inside the range are unchanged."""
    net = MonotoneTriangularMap(1, 1, width=8, depth=1, head_width=4)  # identity network: g = b
    y = torch.zeros(1, 1)
    z = torch.tensor([[-2.0], [0.01], [2.5]], dtype=torch.float64)
    bounds = (torch.tensor([-3.0]), torch.tensor([3.0]))
    with torch.no_grad():
        net.b.fill_(-30.0)  # slope = softplus(-30) + eps ~ eps = 0.01: flat everywhere
    flat, _ = net.invert(z, y)
    assert abs(float(flat[0, 0]) + 200.0) < 1e-3  # the failure mode: 200 units out
    xa, diag = net.invert(z, y, bounds=bounds, tail_slope=1.0)
    s_lo, s_hi = -0.03, 0.03  # S(+-3) of the flat map
    np.testing.assert_allclose(xa[:, 0].numpy(), [-3.0 + (-2.0 - s_lo), 1.0, 3.0 + (2.5 - s_hi)], atol=1e-5)
    assert diag["tail_particles"] == [2]
    with torch.no_grad():
        net.b.fill_(float(np.log(np.expm1(5.0 - net.eps))))  # slope 5: the learned root is the nearer one
    steep, _ = net.invert(z, y)
    xa, _ = net.invert(z, y, bounds=(torch.tensor([-0.2]), torch.tensor([0.2])), tail_slope=1.0)
    np.testing.assert_allclose(xa.numpy(), steep.numpy(), atol=1e-9)
    np.testing.assert_allclose(steep[:, 0].numpy(), z[:, 0].numpy() / 5.0, atol=1e-6)


def test_later_components_are_conditioned_on_the_clamped_tail_root():
    """Catches conditioners evaluated outside the data: when the tail continuation puts a particle's
    x_1 beyond its training range, x_2's map must be solved given x_1 clamped to that range (the
    root itself is kept), not given the far x_1, where the trunk extrapolates (Lorenz-63, N = 100,
    seed 28: such roots made the later coordinates land 11 forecast std beyond the data)."""
    net = _random_map(n=2, m=1, seed=3)
    y = torch.zeros(1, 1, dtype=torch.float64)
    with torch.no_grad():   # targets whose plain roots are x_1 = -2, 0.1, 2
        z, _ = net(torch.tensor([[-2.0, 0.7], [0.1, -0.4], [2.0, 1.1]], dtype=torch.float64), y)
    lo, hi = torch.tensor([-0.5, -5.0]), torch.tensor([0.5, 5.0])
    xa, diag = net.invert(z, y, bounds=(lo, hi), tail_slope=1.0)
    assert diag["tail_particles"][0] == 2   # particles 0 and 2 leave x_1's range
    inside = xa.clone()
    inside[:, 0] = xa[:, 0].clamp(-0.5, 0.5)
    with torch.no_grad():
        s_clamped, _ = net(inside, y)
        s_far, _ = net(xa, y)
    np.testing.assert_allclose(s_clamped[:, 1].numpy(), z[:, 1].numpy(), atol=1e-6)
    assert float((s_far[[0, 2], 1] - z[[0, 2], 1]).abs().min()) > 1e-3   # the case differs
    free, _ = net.invert(z, y)   # without bounds: no clamp, the plain inverse
    with torch.no_grad():
        np.testing.assert_allclose(net(free, y)[0].numpy(), z.numpy(), atol=1e-6)


@pytest.mark.benchmark
def test_quadratic_first_analysis_has_no_far_outliers():
    """Catches the quadratic dim-4 failure: at the first analysis (seed 0, shipped defaults) the
    map conditioned on y_obs and a tail x_<4 is flat below x_4 ~ 0, and without the tail
    continuation particles landed at |x| = 14 (forecast |x| <= 3.7; later steps reached 140+ and
    fed back through the standardisation). Every analysis particle must stay near the forecast
    range (measured 4.8 with the fix). About a minute of CPU (the shipped 2000-iteration spin-up;
    at 500 iterations the map is not yet flat there): the mechanism is tested without training by
    test_inversion_beyond_training_range_continues_linearly_not_flat."""
    model = gf.models.make("quadratic", dim=4)
    flt = gf.filters.make("krf", seed=0)
    res = gf.run(model, flt, n_particles=1000, n_steps=1, seed=0, reference=False)
    forecast_max = float(np.abs(res.particles[0]).max()) + 1.0  # + transition noise margin
    assert float(np.abs(res.particles[1]).max()) < forecast_max + 2.5, np.abs(res.particles[1]).max(0)
    assert flt.last_inversion["inversion_residual"] < 1e-6


def test_tail_continuation_limits_far_reference_targets():
    """Catches the mechanism of the N = 10^4 blow-up (quadratic, seed 601): a target z_k far in
    the reference's tail (|z| = 50: S evaluated at an isolated particle it never learned) must
    not be carried |z| units beyond the data by the linear continuation. With ``tail_z = 6`` it
    lands where z = +-6 would; targets with |z| <= 6 and roots inside the range are unchanged,
    ``tail_capped`` counts the limited ones, and ``tail_z = 0`` is the unlimited continuation."""
    net = MonotoneTriangularMap(1, 1, width=8, depth=1, head_width=4)  # identity network: S(x) = x
    y = torch.zeros(1, 1)
    z = torch.tensor([[-50.0], [-4.0], [0.5], [5.0], [50.0]], dtype=torch.float64)
    bounds = (torch.tensor([-3.0]), torch.tensor([3.0]))
    free, diag = net.invert(z, y, bounds=bounds, tail_slope=1.0)
    np.testing.assert_allclose(free[:, 0].numpy(), z[:, 0].numpy(), atol=1e-6)  # 50 units out
    assert diag["tail_particles"] == [4] and diag["tail_capped"] == [0]
    xa, diag = net.invert(z, y, bounds=bounds, tail_slope=1.0, tail_z=6.0)
    np.testing.assert_allclose(xa[:, 0].numpy(), [-6.0, -4.0, 0.5, 5.0, 6.0], atol=1e-6)
    assert diag["tail_particles"] == [4] and diag["tail_capped"] == [2]
    with torch.no_grad():  # flat beyond the data (slope eps): the continuation's slope is tail_slope
        net.b.fill_(-30.0)
    xa, _ = net.invert(z, y, bounds=bounds, tail_slope=1.0, tail_z=6.0)
    np.testing.assert_allclose(xa[[0, 4], 0].numpy(), [-3.0 - (6.0 - 0.03), 3.0 + (6.0 - 0.03)], atol=1e-5)


def test_filter_limits_targets_of_a_map_that_extrapolates_in_y():
    """Catches KRF.transport not passing ``tail_z`` (or the training range) to the inversion: a
    map whose shift grows linearly in y beyond the bulk (c = 10 (y - 3)_+, as the trunk
    extrapolates at a particle whose own y is far out) gives that particle z ~ 26; it must land
    where z = 6 would (6.0 standardised), not 26 units out as with ``tail_z = 0``, and no other
    particle may move."""
    model = small_linear_model(dim=1, obs_dim=1)
    rng = np.random.default_rng(4)
    x = model.sample_initial(300, rng)
    y = model.observe(x, rng)
    y[0] = y.mean() + 6.0 * y.std()   # one particle's own observation far out

    def analysis(**overrides):
        flt = gf.filters.make("krf", seed=0, spinup_iters=0, **overrides)
        flt.assimilate(x, y, np.zeros(1))  # builds the (identity) network
        base = flt.net.context

        def extrapolating(xs, ys, k=None):
            c, u, a = base(xs, ys, k)
            shift = 10.0 * (ys[:, 0].to(c.dtype) - 3.0).clamp_min(0.0).expand(c.shape[0])
            return c + (shift if c.dim() == 1 else shift[:, None]), u, a
        flt.net.context = extrapolating
        std = flt.standardizer
        yo = flt.tensor(std.y(np.array([[y.mean()]])))
        xa = flt.transport(flt.tensor(std.x(x)), flt.tensor(std.y(y)), yo).numpy()
        return xa, float(std.x(x).max()), flt.last_inversion
    xa, top, info = analysis()
    assert info["tail_capped"] == [1] and info["max_abs_z"] > 25
    assert abs(xa[0, 0] - 6.0) < 1e-6, (xa[0, 0], top)
    free, _, _ = analysis(tail_z=0.0)
    assert free[0, 0] > top + 20, free[0, 0]
    np.testing.assert_allclose(np.delete(xa, 0), np.delete(free, 0))  # nobody else moves


def test_y_smoothing_jitters_y_alone_and_keeps_its_variance():
    """Catches ``y_smoothing`` jittering x as well, adding noise without the sqrt(1 - h^2) factor (the
    batch's y variance would grow by h^2: 1.09 at h = 0.3, against a standard error of about 0.02
    here), or not smoothing at all: the NLL must see the pairs' x unchanged and y standardised
    and jittered by h."""
    model = small_linear_model(dim=2, obs_dim=2)
    rng = np.random.default_rng(5)
    x = model.sample_initial(4000, rng)
    y = model.observe(x, rng)
    flt = gf.filters.make("krf", seed=0, spinup_iters=1, batch_size=4000, y_smoothing=0.3)
    flt.assimilate(x, y, y.mean(0))                   # builds the network and fits one batch
    seen = {}
    nll = flt.net.nll

    def capture(w, yb):
        seen["w"], seen["y"] = w, yb
        return nll(w, yb)
    flt.net.nll = capture
    flt.assimilate(x, y, y.mean(0))                   # an online step: one more batch
    std = flt.standardizer
    xs, ys = (torch.as_tensor(v, dtype=torch.float32) for v in (std.x(x), std.y(y)))
    w, order = seen["w"], torch.argsort(seen["w"][:, 0])
    pairs = torch.argsort(xs[:, 0])                   # the batch is a permutation of the pairs: align it
    torch.testing.assert_close(w[order], xs[pairs])                   # x: the pairs themselves
    var = seen["y"].var(0)
    assert torch.all((var - 1.0).abs() < 0.06), var                   # variance kept (not 1 + h^2)
    jitter = seen["y"][order] - math.sqrt(1 - 0.3 ** 2) * ys[pairs]
    assert torch.all((jitter.std(0) - 0.3).abs() < 0.02), jitter.std(0)   # y jittered by h (0.05 if not)


@pytest.mark.benchmark
def test_quadratic_n10000_seed601_does_not_blow_up():
    """Catches the N = 10^4 blow-up (Reliability, item 12): on the quadratic model (n = 10) with
    seed 601 KRF was fine for 9 steps, then isolated particles, mapped to z = 16 ... 570 by an
    untrained extrapolation of the trunk, were carried that far beyond the data by the tail
    continuation, and through y = x^2 further still each step (aa-SW2 0.85, 1.8, 4.8, 14 at steps
    11-14, 80 at step 20, |x| up to 8e4; mean 9.6). With ``tail_z`` (measured: mean 0.27, largest
    0.61 at step 9) every step's error must stay sane. A few minutes of CPU."""
    model = gf.models.make("quadratic", dim=10)
    flt = gf.filters.make("krf", seed=601, divergence=0)
    res = gf.run(model, flt, n_particles=10_000, n_steps=20, seed=601)
    assert np.mean(res.error) < 0.4 and np.max(res.error) < 1.0, res.error
    assert np.abs(res.particles).max() < 50, np.abs(res.particles).max()


def test_strong_y_smoothing_with_the_regression_move_keeps_a_gaussian_posterior():
    """``y_smoothing`` fits the map to x given a jittered y; at a strong bandwidth (0.8) an unmoved x
    loses much of y's pull (x₀ | y = 1.5: mean 0.72 and std 0.58 against the exact 1.2 and 0.447).
    With ``y_kernel="regression"`` each x moves along the pairs' regression on y with its jittered y,
    so a Gaussian joint keeps its law and the posterior with it. Catches the move left out, a gain of
    the wrong sign or shape, or the setting not reaching the fit."""
    rng = np.random.default_rng(3)
    x = rng.standard_normal((250, 2))
    y = x[:, :1] + 0.5 * rng.standard_normal((250, 1))
    kw = dict(seed=0, spinup_iters=300, y_smoothing=0.8)
    xa = gf.filters.make("krf", y_kernel="regression", **kw).assimilate(x, y, [1.5])
    np.testing.assert_allclose(xa.mean(0), [1.2, 0.0], atol=0.12)
    np.testing.assert_allclose(xa.std(0), [0.447, 1.0], rtol=0.12)
    iso = gf.filters.make("krf", **kw).assimilate(x, y, [1.5])
    assert iso[:, 0].mean() < 1.0   # the unmoved x: the test has the power to see the move


def test_small_ensemble_gaussian_posterior_keeps_its_width_with_the_default_sizing():
    """N = 100 pairs of a 3-D standard normal x with its last coordinate observed, y = x₃ + N(0, ½²):
    the exact posterior of x₃ has std √0.2 and mean 0.8 y, the other two stay N(0, 1). Over six draws
    of the pairs and the observation, the default KRF (whatever the size rule sets at this N) must give
    x₃ that width within 12 % on average and its mean within 0.35 posterior std (rms). Catches the
    former held-out early stopping at small N: 20 held-out pairs stopped the spin-up at 40-100 of its
    401 iterations, and x₃ came out 1.21x too wide on these draws (1.44x over twelve); without it 1.02x
    (rms mean error 0.24 std), and 0.96x (0.22) with the kernel smoothing the rule gives at this size."""
    ratio, err = [], []
    for rep in range(6):
        rng = np.random.default_rng(1000 + rep)
        x = rng.standard_normal((100, 3))
        y = x[:, 2:] + 0.5 * rng.standard_normal((100, 1))
        y_obs = rng.standard_normal(1)
        xa = gf.filters.make("krf", seed=rep).assimilate(x, y, y_obs)
        ratio.append(xa[:, 2].std() / np.sqrt(0.2))
        err.append((xa[:, 2].mean() - 0.8 * y_obs[0]) / np.sqrt(0.2))
    assert abs(np.mean(ratio) - 1.0) < 0.12, ratio
    assert np.sqrt(np.mean(np.square(err))) < 0.35, err
