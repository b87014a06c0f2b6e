"""Tests of the Schrödinger-bridge filter: the bridge trainer on Gaussian
boundaries, static posteriors, a linear-Gaussian run against Kalman, and the regimes. (The
closed-form divergence its loss uses is tested in test_nn.py.)"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import genfilter as gf
from genfilter import problems
from genfilter.filters.sbf import SBFParams, SchrodingerBridge
from genfilter.nn import OptimConfig, TimeEmbedding

from helpers import decorrelated_cycle_ratio, kalman_run, small_linear_model, static_error

# small, fast settings shared by the 1-D tests (the defaults are sized for the n = 10 benchmark)
# decorrelate=False: these tests check the bridge itself (under "auto" a Gaussian problem would be
# bridged in u = x − K y, whose exact bridge is trivial)
FAST = dict(width=32, depth=2, steps=20, grid_power=1.5, batch_size=32, spinup_iters=150,
            spinup_stages=4, lr=3e-3, decorrelate=False)
# the tests against exact Gaussian moments train on the raw pairs: the default kernel smoothing
# widens a Gaussian posterior by design (its closed form is tested below)
EXACT = {**FAST, "smoothing": 0.0}


def test_gaussian_bridge_matches_closed_form_coupling_and_hits_both_marginals():
    """1-D bridge N(-0.5, 1) (tau = 0) <-> N(0.5, 1) (tau = 1), g = 1, six IPF stages: the learned coupling's
    cross-covariance must be near rho = (sqrt(eps^2 + 4 s0^2 s1^2) - eps)/2 = 0.618 (the static Schrödinger bridge of two Gaussians),
    and forward/backward simulation must land on the other end's mean and std. Catches a single
    biased IPF stage (Brownian coupling: rho = 1, end std sqrt 2), an independent coupling (rho = 0),
    a sign error in either drift (ends at the wrong mean) and wrong stored-drift pairing."""
    m0, s0, m1, s1, g = -0.5, 1.0, 0.5, 1.0, 1.0
    p = SBFParams(g=g, **{k: v for k, v in FAST.items() if k not in ("spinup_iters", "spinup_stages", "lr")})
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    br = SchrodingerBridge(1, 0, p, device="cpu", gen=gen)
    n = 2000
    x0 = m0 + s0 * torch.randn(n, 1, generator=gen)
    x1 = m1 + s1 * torch.randn(n, 1, generator=gen)
    none = torch.zeros(n, 0)
    cfg = OptimConfig(lr=3e-3, warmup_frac=0.02, grad_clip=1.0)
    for stage in range(6):  # IPF: the mean gap shrinks ~2x per stage at this correlation
        if stage:
            br.train_forward(x1[torch.randperm(n, generator=gen)], none, 100, cfg, where="test", step=0)
        br.train_backward(x0, none, 100, cfg, where="test", step=0)
    m = 20000
    a = m0 + s0 * torch.randn(m, 1, generator=gen)
    b = br.sample_forward(a, torch.zeros(m, 0))
    c = m1 + s1 * torch.randn(m, 1, generator=gen)
    d = br.sample_backward(c, torch.zeros(m, 0))
    rho = (math.sqrt(g**4 + 4 * s0**2 * s1**2) - g**2) / 2
    cov_f = float(((a - a.mean()) * (b - b.mean())).mean())
    cov_b = float(((c - c.mean()) * (d - d.mean())).mean())
    assert abs(cov_f - rho) < 0.1 and abs(cov_b - rho) < 0.1, (cov_f, cov_b, rho)
    assert abs(float(b.mean()) - m1) < 0.1 and abs(float(b.std()) - s1) < 0.1, (b.mean(), b.std())
    assert abs(float(d.mean()) - m0) < 0.1 and abs(float(d.std()) - s0) < 0.1, (d.mean(), d.std())


def test_static_gaussian_posterior_recovered():
    """X ~ N(0,1), Y = X + 0.5 W, y_obs = 1: the analysis mean and variance must be near the exact
    N(0.8, 0.2): mean within 0.07, variance in [0.17, 0.24] (the Euler reverse kernel inflates the
    spread by a few per cent at 20 steps; measured over seeds 0-2: mean 0.74-0.81, variance
    0.192-0.213), aa-SW2 within 4× the floor (measured 1.4×). The trained bridge's other end is
    the independent coupling: the forward chain from the joint pairs (X^i, Y^i) ends uncorrelated
    with Y (|corr| < 0.1; measured 0.02, and 0.88 if the tau = 1 pairs keep their own y) with the
    forecast's unit variance. Catches a lost y-conditioning (prior N(0,1)), a reversed direction
    (a forecast-like spread), a transport that stops one step short and a wrong tau = 1 pairing."""
    flt = gf.filters.make("sbf", seed=0, **EXACT)
    prob = problems.GaussianProblem(gamma=0.5)
    err, floor, xa = static_error(flt, prob, 2000, seed=0)
    assert abs(xa.mean() - 0.8) < 0.07, xa.mean()
    assert 0.17 < xa.var() < 0.24, xa.var()
    assert err < 4 * floor, (err, floor)
    x, y = prob.sample(2000, np.random.default_rng(0))        # the data static_error used
    ys = flt.tensor(flt.standardizer.y(y))
    x1 = flt.bridge.sample_forward(flt.tensor(flt.standardizer.x(x)), ys)[:, 0].numpy()
    assert abs(np.corrcoef(x1, ys[:, 0].numpy())[0, 1]) < 0.1
    assert 0.8 < x1.var() < 1.2, x1.var()


def test_kernel_smoothing_gives_the_smoothed_joints_gaussian_posterior():
    """Kernel smoothing h trains the bridge on √(1−h²)(X, Y) + hξ in standardised units, whose
    correlation is (1−h²)ρ. For X ~ N(0,1), Y = X + 0.5 W, y_obs = 1 (ρ = 0.894) and h = 0.4 the
    analysis is then N(0.672, 0.436) in original units (exact posterior: N(0.8, 0.2)). Measured
    on seeds 0 / 1 / 2: mean 0.66 / 0.68 / 0.60, variance 0.39 / 0.43 / 0.51; bounds on seed 0:
    mean within 0.08, variance in [0.35, 0.55]. Catches smoothing that is not applied (variance
    0.19-0.21 at h = 0) or applied with h² for h (about 0.24)."""
    flt = gf.filters.make("sbf", seed=0, **{**FAST, "smoothing": 0.4})
    _, _, xa = static_error(flt, problems.GaussianProblem(gamma=0.5), 2000, seed=0)
    assert abs(xa.mean() - 0.672) < 0.08, xa.mean()
    assert 0.35 < xa.var() < 0.55, xa.var()


@pytest.mark.benchmark
@pytest.mark.parametrize("smoothing, bound", [(0.0, 5.5), (0.15, 7.5)])
def test_static_bimodal_posterior_keeps_both_modes(smoothing, bound):
    """Y = X^2/2 + 0.4 W, y_obs = 1: modes at +-1.41 with equal mass and only 8 % of the exact mass
    in |x| < 0.5. At each of three seeds (filter and data) each side must hold 40-60 % of the
    particles, each mode's neighbourhood at least 20 %, the trough less than 20 % (measured
    15 %); the mean aa-SW2 within ``bound`` × the mean floor: without smoothing measured 4.8×
    (single seeds 4.2-5.6×), at the default smoothing 0.15, which widens each mode by design,
    6.3× (5.3-7.0×). Catches mode collapse (one side empty) and a unimodal, EnKF-like answer
    centred at 0 (most mass in the trough; the EnKF scores about 10× the floor)."""
    errs, floors = [], []
    for seed in range(3):
        flt = gf.filters.make("sbf", seed=seed, **{**FAST, "smoothing": smoothing})
        err, floor, xa = static_error(flt, problems.BimodalProblem(noise=0.4, y_obs=1.0), 2000, seed=seed)
        x = xa[:, 0]
        assert 0.4 <= np.mean(x > 0) <= 0.6, np.mean(x > 0)
        assert np.mean(np.abs(x - 1.41) < 0.5) > 0.2 and np.mean(np.abs(x + 1.41) < 0.5) > 0.2
        assert np.mean(np.abs(x) < 0.5) < 0.2, np.mean(np.abs(x) < 0.5)
        errs.append(err)
        floors.append(floor)
    assert np.mean(errs) < bound * np.mean(floors), (errs, floors)


@pytest.mark.benchmark
def test_linear_gaussian_run_stays_within_a_multiple_of_the_floor():
    """Four analysis steps on a 2-D linear-Gaussian model (one observed coordinate) with online
    warm-started training (128 steps per policy), two seeds: the mean aa-SW2 to the Kalman
    posterior within 2.6× the mean sampling floor (measured 1.6× and 2.1×; single steps reach
    3.7×) and the mean error below 0.15 posterior std at every step (measured at most 0.11).
    Catches drift in the online regime, a broken re-standardisation between steps and a wrong
    conditioning in more than one dimension."""
    model = small_linear_model(dim=2, obs_dim=1)
    errors, floors, worst = [], [], 0.0
    for seed in range(2):
        flt = gf.filters.make("sbf", seed=seed, **{**EXACT, "online_iters": 128, "online_lr": 1e-3})
        e, f, mean_err, _ = kalman_run(flt, model, n=1000, steps=4, seed=seed)
        errors.append(e)
        floors.append(f)
        worst = max(worst, mean_err.max())
    assert np.mean(errors) < 2.6 * np.mean(floors), (errors, floors)
    assert worst < 0.15, worst


def _weights(flt):
    return [t.detach().clone() for t in flt.bridge.bwd.parameters()]


def test_budget_zero_warm_start_and_reset_behave_as_documented():
    """budget=0 freezes the spin-up policies (no weight changes at step 2, info iters = 0);
    budget=1 warm-starts (step 2 trains online_iters_per_level steps from the step-1 weights:
    changed, but close to them); reset() forgets training and the same seed reproduces step 1
    bit-identically. Catches retraining from scratch online, ignored budgets and leaking state."""
    rng = np.random.default_rng(0)
    prob = problems.GaussianProblem(gamma=0.5)
    x, y = prob.sample(500, rng)
    x2, y2 = prob.sample(500, rng)
    yo = np.array([1.0])
    small = {**FAST, "spinup_iters": 40, "spinup_stages": 2}

    frozen = gf.filters.make("sbf", seed=3, budget=0, **small)
    assert frozen.params.online_iters == 0
    frozen.assimilate(x, y, yo)
    w1 = _weights(frozen)
    frozen.assimilate(x2, y2, yo)
    assert frozen.info["spinup"] is False and frozen.info["iters"] == 0
    assert all(torch.equal(a, b) for a, b in zip(w1, _weights(frozen)))

    warm = gf.filters.make("sbf", seed=3, budget=1, **small)
    assert warm.params.online_iters == type(warm).online_iters_per_level
    first = warm.assimilate(x, y, yo)
    w1 = _weights(warm)
    warm.assimilate(x2, y2, yo)
    w2 = _weights(warm)
    assert warm.info["spinup"] is False and warm.info["iters"] == warm.params.online_iters
    moved = sum(float((a - b).norm()) for a, b in zip(w1, w2))
    size = sum(float(a.norm()) for a in w1)
    assert 0 < moved < 0.2 * size, (moved, size)

    warm.reset()
    assert not warm.built
    again = warm.assimilate(x, y, yo)
    assert warm.info["spinup"] is True
    np.testing.assert_array_equal(first, again)


def test_parameters_validated_and_device_defaults():
    """Bad overrides fail at construction naming the parameter; the registry builds the class."""
    with pytest.raises(ValueError, match="steps"):
        gf.filters.make("sbf", steps=0)
    with pytest.raises(ValueError, match="time_dim"):
        gf.filters.make("sbf", time_dim=7)
    with pytest.raises(ValueError, match="unknown"):
        gf.filters.make("sbf", not_a_parameter=1)
    flt = gf.filters.make("sbf", budget=4)
    assert flt.params.online_iters == 4 * type(flt).online_iters_per_level and flt.device == "cpu"
    p = SBFParams()   # SBF's own defaults of the shared groups: 20 steps, time embedding on (20, 20)
    assert (p.steps, p.time_dim, p.time_scale, p.time_max_period) == (20, 16, 20.0, 20.0)
    br = SchrodingerBridge(1, 1, p, device="cpu", gen=torch.Generator().manual_seed(0))
    assert br.K == 20 and torch.equal(br.fwd.embed.freqs, TimeEmbedding(16, 20.0, 20.0).freqs)


def _trained_bridge(**kw):
    """A 2-D bridge (1-D y) after one backward half-step on 200 standard-normal pairs."""
    p = SBFParams(**{k: v for k, v in FAST.items() if k not in ("spinup_iters", "spinup_stages", "lr")}, **kw)
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    br = SchrodingerBridge(2, 1, p, device="cpu", gen=gen)
    x0, y0 = torch.randn(200, 2, generator=gen), torch.randn(200, 1, generator=gen)
    br.train_backward(x0, y0, 20, OptimConfig(lr=1e-2), where="test", step=0)
    return p, br, x0, y0


def test_policies_are_queried_inside_the_box_of_their_training_points():
    """A chain state beyond the points a policy was fitted on gets the drift at the box's edge, so an
    outward-growing extrapolation cannot run a particle away (Lorenz-63 at N = 100 went to 72 forecast
    std in one analysis); inside the box the drift is the network's. Catches a missing or inverted clamp
    and a box taken from the wrong chain (the box must hold the fitted points of every label)."""
    p, br, x0, y0 = _trained_bridge()
    lo, hi = br.box_bwd
    assert lo.shape == hi.shape == (p.steps, 2) and bool((lo < hi).all())
    assert float(hi.max()) < 10.0
    net, y = br.sampler(False), y0[:1]
    far = torch.tensor([[100.0, -100.0]])
    edge = torch.stack([hi[3, 0], lo[3, 1]])[None]
    inside = 0.5 * (lo[3] + hi[3])[None]
    with torch.no_grad():
        assert torch.equal(br._query(net, br.box_bwd, far, y, 3), net(edge, y, br.labels[3]))
        assert torch.equal(br._query(net, br.box_bwd, inside, y, 3), net(inside, y, br.labels[3]))


@pytest.mark.parametrize("confine", [True, False])
def test_backward_chain_is_kept_inside_the_forward_chains_box(confine):
    """With ``confine`` (the default) every state of the backward chain, the analysis included, lies
    in the box of the forward chain simulated from the joint pairs at the same grid time: a chain
    started far outside ends inside the forecast's range. Without it the same start stays far out.
    Catches a clamp at the wrong grid time (the last state must be in the tau = 0 box, the pairs'
    own range) or none at all (Lorenz-63, N = 100: particles 11-14 forecast std out, 3 of 3 seeds)."""
    p, br, x0, y0 = _trained_bridge(confine=confine)
    lo, hi = br.box_states
    assert lo.shape == hi.shape == (p.steps + 1, 2)
    assert torch.equal(lo[0], x0.amin(0)) and torch.equal(hi[0], x0.amax(0))    # tau = 0: the pairs
    start = torch.full((50, 2), 30.0)
    xs, _ = br.simulate_backward(start, y0[:50])
    inside = ((xs[:-1] >= lo[:-1, None]) & (xs[:-1] <= hi[:-1, None])).all()
    assert bool(inside) == confine
    assert (float(xs[0].abs().max()) <= float(x0.abs().max())) == confine


def test_decorrelated_bridge_uses_the_smaller_reference_diffusion():
    """Where the filter transports decorrelated pairs u = x − K y (``decorrelate`` true, or "auto" on
    pairs that look Gaussian) and ``g`` is not given, the bridge runs at ``DECORRELATED_G``; on raw
    pairs, or with ``g`` given, at ``g``; every step's ``info`` says which. Catches the rule applied to
    non-Gaussian pairs (it would change the quadratic and Lorenz-63 runs), an explicit ``g`` overridden,
    or a later step's warm-started bridge switching its diffusion."""
    from genfilter.filters.sbf import DECORRELATED_G

    rng = np.random.default_rng(0)
    model = gf.models.make("linear-gaussian", dim=4, obs_dim=2)
    x = model.sample_initial(400, rng)
    y = model.observe(x, rng)
    xq = rng.standard_normal((400, 2))
    yq = xq ** 2 + 0.2 * rng.standard_normal((400, 2))   # even in x: far from jointly Gaussian
    tiny = dict(width=16, spinup_iters=3, online_iters=2, spinup_stages=1)
    cases = [({"decorrelate": True}, x, y, DECORRELATED_G), ({"decorrelate": "auto"}, x, y, DECORRELATED_G),
             ({"decorrelate": False}, x, y, 1.0), ({"decorrelate": True, "g": 0.7}, x, y, 0.7),
             ({"decorrelate": "auto"}, xq, yq, 1.0)]
    for kw, xs, ys, g in cases:
        flt = gf.filters.make("sbf", seed=0, **tiny, **kw)
        for _ in range(2):
            flt.assimilate(xs, ys, ys[0])
            assert flt.bridge.g == g and flt.info["g"] == g, (kw, flt.bridge.g, flt.info.get("g"))
    assert DECORRELATED_G < 1.0 == gf.filters.make("sbf").params.g


def test_default_linear_gaussian_cycle_stays_near_the_kalman_floor():
    """Linear-Gaussian n = 6, m = 3, N = 2000, 10 steps, seed 1, the defaults: the first pairs look
    jointly Gaussian, so SBF bridges u = x − K y (independent of y: both ends of the bridge share one
    law) at its smaller reference diffusion. The mean aa-SW2 must be within 2.5× the mean Kalman
    floor (the linear-Gaussian bench's target; measured 1.75 on this seed, against 2.61 at the written g = 1). Catches
    the decorrelated bridge running at the written diffusion, or the decision lost after step 1."""
    ratio = decorrelated_cycle_ratio("sbf", dim=6, seed=1)
    assert ratio < 2.5, ratio
