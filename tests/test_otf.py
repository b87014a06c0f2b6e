"""Tests of the optimal transport filter (OTF, paper ``eq:maxmin``): exact-map, bimodal, Kalman and
training-regime checks. Iteration counts are reduced from the shipped defaults to keep the file
fast; the tolerances are statistical (a few standard errors at the stated N)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import genfilter as gf
from genfilter.errors import NonFiniteError
from genfilter.problems import BimodalProblem, GaussianProblem

from helpers import decorrelated_cycle_ratio, kalman_run, small_linear_model, static_error

# reduced budgets for CI; the exact method. These tests check the learned Brenier map itself, so they
# keep x as its input (under decorrelate="auto" a Gaussian problem would transport u = x − K y instead)
FAST = dict(spinup_iters=300, online_iters=16, smoothing=0.0, decorrelate=False)


def _weights(flt) -> list[torch.Tensor]:
    return [p.detach().clone() for p in list(flt.map.parameters()) + list(flt.critic.parameters())]


@pytest.fixture(scope="module")
def gaussian_run():
    """One trained analysis on the static Gaussian problem (gamma = 0.5, N = 2000)."""
    prob = GaussianProblem(gamma=0.5, y_obs=1.0)
    rng = np.random.default_rng(3)
    x, y = prob.sample(2000, rng)
    flt = gf.filters.make("otf", seed=0, **FAST)
    xa = flt.assimilate(x, y, np.array([prob.y_obs]))
    return prob, x, xa, flt


def test_gaussian_map_matches_exact_brenier_map(gaussian_run):
    """Each particle's analysis must be close to the exact conditional Brenier map
    ``T(x_i, y_obs) = y/(1+g²) + x g/sqrt(1+g²)`` on the bulk (|x| < 2). Catches a wrong loss sign
    (collapse to argmax f), a map that ignores y, or pairing x̄ with its own observation."""
    prob, x, xa, _ = gaussian_run
    exact = prob.ot_map(x, np.array([[prob.y_obs]]))
    bulk = np.abs(x[:, 0]) < 2.0
    rms = np.sqrt(np.mean((xa[bulk] - exact[bulk]) ** 2))
    post_std = math.sqrt(prob.posterior_moments()[1])  # 0.447
    print(f"otf gaussian map rms {rms:.4f}")
    assert rms < 0.12 * post_std, rms  # 0.054: 12% of the posterior std
    # the map is increasing in x (a Brenier map in 1-D is the monotone rearrangement)
    order = np.argsort(x[bulk, 0])
    assert np.mean(np.diff(xa[bulk][order, 0]) >= -1e-3) > 0.98


def test_gaussian_analysis_moments_match_posterior(gaussian_run):
    """Analysis mean and variance close to the exact posterior N(0.8, 0.2): the standard error of
    the mean at N = 2000 is 0.01 and of the variance about 3%; a map that under- or over-contracts
    the ensemble (e.g. a critic that is not maximised) misses these."""
    prob, _, xa, _ = gaussian_run
    mean, var = prob.posterior_moments()
    assert abs(xa.mean() - mean) < 0.05
    assert abs(xa.var() / var - 1) < 0.15


def test_smoothing_inflates_the_posterior_variance_as_predicted():
    """The default kernel smoothing (h) of the joint pairs shrinks their correlation by 1 − h², so the
    static Gaussian posterior (ρ² = 0.8) comes out with variance × (1 − (1 − h²)² ρ²) / (1 − ρ²): 1.69 at
    h = 0.3. Catches smoothing that is not applied, changes the pairs' variance (plain added noise: 1.78),
    or touches only x or only y (1.36)."""
    prob = GaussianProblem(gamma=0.5, y_obs=1.0)
    x, y = prob.sample(2000, np.random.default_rng(3))
    h, rho2 = 0.3, 0.8
    flt = gf.filters.make("otf", seed=0, **{**FAST, "smoothing": h})
    xa = flt.assimilate(x, y, np.array([prob.y_obs]))
    predicted = (1 - (1 - h * h) ** 2 * rho2) / (1 - rho2)
    assert abs(xa.var() / prob.posterior_moments()[1] - predicted) < 0.15, (xa.var(), predicted)


def test_saddle_value_estimates_half_expected_w2(gaussian_run):
    """The logged saddle value J estimates ½ E_y W₂²(P_X, P_X|Y) in standardised units; for the
    Gaussian problem that is ½ (1/(1+g²) + (1 - g/sqrt(1+g²))²) = 0.553. Catches a wrong sign or a
    missing term in the logged value, and a saddle point that was not reached."""
    prob, _, _, flt = gaussian_run
    g2 = prob.gamma**2
    exact = 0.5 * (1 / (1 + g2) + (1 - math.sqrt(g2 / (1 + g2))) ** 2)
    print(f"otf gaussian saddle {flt.info['saddle']:.3f} (exact {exact:.3f})")
    assert abs(flt.info["saddle"] - exact) < 0.1, flt.info["saddle"]


@pytest.mark.benchmark
def test_bimodal_posterior_both_modes_near_floor():
    """Static bimodal problem (Y = X²/2 + 0.4 W, y_obs = 1), three seeds (filter and data): at each,
    each mode holds 40-60 % of the mass and the gap |x| < 0.5 less than 8 % (exact: 0.3 %); the mean
    aa-SW2 to the exact quadrature posterior is within 4.2× the mean sampling floor at N = 2000
    (measured 3.3×; single seeds range 2.0-4.4×, hence the average). A filter that collapses to
    one mode or fills the gap between the modes (the EnKF: about 10×) fails."""
    prob = BimodalProblem(noise=0.4, y_obs=1.0)
    errs, floors = [], []
    for s in range(3):
        err, floor, xa = static_error(gf.filters.make("otf", seed=s, **FAST), prob, 2000, seed=s + 1)
        print(f"otf bimodal seed {s}: aa-SW2 {err:.4f}, floor {floor:.4f}, gap {np.mean(np.abs(xa) < 0.5):.3f}")
        assert 0.4 < np.mean(xa[:, 0] > 0) < 0.6
        assert np.mean(np.abs(xa[:, 0]) < 0.5) < 0.08
        errs.append(err)
        floors.append(floor)
    assert np.mean(errs) < 4.2 * np.mean(floors), (errs, floors)


def test_enkf_fails_bimodal_problem():
    """The EnKF cannot represent the bimodal posterior: its error is far above the floor and it
    leaves much mass between the modes (this is what makes the bimodal OTF test meaningful)."""
    prob = BimodalProblem(noise=0.4, y_obs=1.0)
    err, floor, xa = static_error(gf.filters.make("enkf"), prob, 2000, seed=1)
    print(f"enkf bimodal: aa-SW2 {err:.4f}, floor {floor:.4f}, gap mass {np.mean(np.abs(xa) < 0.5):.3f}")
    assert err > 8.0 * floor, (err, floor)
    assert np.mean(np.abs(xa[:, 0]) < 0.5) > 0.2


@pytest.mark.benchmark
def test_linear_gaussian_multistep_close_to_kalman():
    """Five analysis steps on a 3-D linear-Gaussian model (2 observed coordinates), two seeds: the
    mean aa-SW2 to the exact Kalman posterior within 3.5× the mean sampling floor (measured 3.0×
    and 3.1×) and the mean error within 0.2 posterior standard deviations at every step (measured
    at most 0.15). Catches drift in warm-started online training."""
    model = small_linear_model(dim=3, obs_dim=2)
    errors, floors, worst = [], [], 0.0
    for s in range(2):
        flt = gf.filters.make("otf", seed=s, spinup_iters=200, online_iters=8)
        e, f, mean_err, _ = kalman_run(flt, model, 1000, 5, seed=s + 2)
        print("otf kalman: errors", e.round(3), "floors", f.round(3), "mean err", mean_err.round(3))
        errors.append(e)
        floors.append(f)
        worst = max(worst, mean_err.max())
    assert np.mean(errors) < 3.5 * np.mean(floors), (errors, floors)
    assert worst < 0.2, worst


def _data(seed: int = 0, n: int = 500):
    prob = GaussianProblem(gamma=0.5)
    x, y = prob.sample(n, np.random.default_rng(seed))
    return x, y, np.array([prob.y_obs])


def test_budget_zero_freezes_spinup_weights():
    """``budget=0`` (online_iters = 0): the networks do not change after the spin-up step, and the
    later analysis is the frozen map applied to the new ensemble."""
    flt = gf.filters.make("otf", seed=0, budget=0, spinup_iters=10)
    assert flt.params.online_iters == 0
    flt.assimilate(*_data(0))
    w1 = _weights(flt)
    flt.assimilate(*_data(1))
    assert flt.info["spinup"] is False and flt.info["iters"] == 0
    assert all(torch.equal(a, b) for a, b in zip(w1, _weights(flt)))


def test_warm_start_trains_online_from_previous_weights():
    """The second call trains ``online_iters`` iterations starting from the first call's weights:
    the same network objects, changed (training happened) but only slightly (no re-initialisation,
    which would move the weights by O(1))."""
    flt = gf.filters.make("otf", seed=0, spinup_iters=10, online_iters=8, online_lr=1e-5)
    flt.assimilate(*_data(0))
    net, w1 = flt.map, _weights(flt)
    flt.assimilate(*_data(1))
    assert flt.info["spinup"] is False and flt.info["iters"] == 8
    assert flt.map is net
    w2 = _weights(flt)
    change = max(float((a - b).abs().max()) for a, b in zip(w1, w2))
    assert 0 < change < 1e-3, change


def test_reset_forgets_training_and_is_reproducible():
    """After ``reset()`` the next call spins up again, bit-identical to a fresh filter with the same
    seed (seeded initialisation and mini-batches); a different seed gives a different result."""
    data0, data1 = _data(0), _data(1)
    flt = gf.filters.make("otf", seed=5, spinup_iters=10, online_iters=4)
    first = flt.assimilate(*data0)
    flt.assimilate(*data1)
    flt.reset()
    again = flt.assimilate(*data0)
    assert flt.info["spinup"] is True and flt.info["iters"] == 10
    fresh = gf.filters.make("otf", seed=5, spinup_iters=10, online_iters=4).assimilate(*data0)
    assert np.array_equal(first, again) and np.array_equal(again, fresh)
    other = gf.filters.make("otf", seed=6, spinup_iters=10, online_iters=4).assimilate(*data0)
    assert not np.array_equal(other, fresh)


def test_non_finite_loss_raises():
    """A NaN in the critic's weights makes every loss NaN: training must stop with NonFiniteError
    naming the filter, not return a NaN ensemble silently."""
    flt = gf.filters.make("otf", seed=0, spinup_iters=10)
    build = flt.build

    def poisoned(n, m):
        build(n, m)
        with torch.no_grad():
            next(flt.critic.parameters()).view(-1)[0] = float("nan")

    flt.build = poisoned
    with pytest.raises(NonFiniteError, match="otf"):
        flt.assimilate(*_data(0))


def test_bad_parameter_is_rejected():
    """Invalid hyper-parameters fail at construction with the parameter's name."""
    with pytest.raises(ValueError, match="map_steps"):
        gf.filters.make("otf", map_steps=0)
    with pytest.raises(ValueError, match="critic_lr_ratio"):
        gf.filters.make("otf", critic_lr_ratio=2.0)


def test_critic_layernorm_normalises_the_critic_alone():
    """``critic_layernorm`` puts LayerNorm in every residual block of the critic and none in the map
    (``layernorm`` puts it in both); at its default the parameter stays out of the record key, so the
    stores made before it keep their keys. Catches the option wired to the wrong network, or a key
    that moved for runs that did not use it."""
    def norms(net):
        return sum(isinstance(m, torch.nn.LayerNorm) for m in net.modules())

    flt = gf.filters.make("otf", critic_layernorm=True, critic_depth=3)
    flt.configure(4, 2, 500)
    flt.build(4, 2)
    assert (norms(flt.critic), norms(flt.map)) == (3, 0)
    plain = gf.filters.make("otf")
    assert "critic_layernorm" not in plain.params.keyed()
    assert "critic_layernorm" in flt.params.keyed()


def test_gradient_map_and_quadratic_form_are_exact_gradients():
    """``GradientMap`` returns ∇ₓ of its potential (network + quadratic form) as autograd does, for a
    single broadcast observation row too, and ``QuadraticForm.gradient`` is ∇ₓ of its value. Catches a
    missing symmetrisation of S, a y-column leaking into the gradient or a wrong broadcast."""
    from genfilter.filters.otf import GradientMap, QuadraticForm
    from genfilter.nn import ConditionalNet

    torch.manual_seed(0)
    net = ConditionalNet(3, 2, 1, width=8, depth=1, zero_out=False).double()
    quad = QuadraticForm(3, 2).double()
    torch.nn.init.normal_(quad.s)
    torch.nn.init.normal_(quad.b)
    gmap = GradientMap(net, quad)
    x = torch.randn(5, 3, dtype=torch.float64, requires_grad=True)
    for y in (torch.randn(5, 2).double(), torch.randn(1, 2).double()):
        exact = torch.autograd.grad((net(x, y).squeeze(-1) + quad(x, y)).sum(), x)[0]
        assert torch.allclose(gmap(x, y), exact, atol=1e-10)
        q_exact = torch.autograd.grad(quad(x, y).sum(), x)[0]
        assert torch.allclose(quad.gradient(x, y.expand(5, -1)), q_exact, atol=1e-10)


@pytest.mark.parametrize("variant", [dict(gradient_map=True), dict(affine=True), dict(ema_decay=0.99),
                                     dict(critic_layernorm=True, spinup_iters=300), dict(members=2)])
def test_map_variants_recover_the_gaussian_brenier_map(variant):
    """Each optional parameterisation (gradient map, affine path + quadratic critic, EMA weights, a
    normalised critic, a committee of two maps) still learns the exact 1-D Gaussian Brenier map to within
    10 % of the posterior std on the bulk at N = 2000 after 150 spin-up iterations (measured 4.5-5.4 %, the
    committee about 5 %; 2.6-3.2 % after 300, as the default). The normalised critic converges more slowly at
    two inputs (8.7 % after 150), so it gets 300 (5-6 %; the rule uses it only above 15 inputs). Catches an
    option that is wired in but breaks training (e.g. a critic term left out of the critic's optimiser, or the
    EMA copy never updated: that map stays the identity, 100 % off)."""
    prob = GaussianProblem(gamma=0.5, y_obs=1.0)
    x, y = prob.sample(2000, np.random.default_rng(3))
    short = {**FAST, "spinup_iters": 150}   # half the budget of the default's test: the suite's time
    xa = gf.filters.make("otf", seed=0, **{**short, **variant}).assimilate(x, y, np.array([prob.y_obs]))
    exact = prob.ot_map(x, np.array([[prob.y_obs]]))
    bulk = np.abs(x[:, 0]) < 2.0
    rms = np.sqrt(np.mean((xa[bulk] - exact[bulk]) ** 2))
    print(f"otf {variant}: gaussian map rms {rms:.4f}")
    assert rms < 0.10 * math.sqrt(prob.posterior_moments()[1]), rms


def test_linear_gaussian_cycle_stays_near_the_kalman_floor():
    """Linear-Gaussian n = 6, m = 3, N = 2000, 10 steps (the cheapest size that tells the settings apart): the
    mean aa-SW2 over the cycle within 4.5× the mean sampling floor of the exact Kalman posterior
    (measured 3.88 with the defaults, whose smoothing biases a Gaussian posterior; 2.99 without it at
    online rate 10⁻³, which collapses Lorenz-63 ensembles; 4.42 at a constant 10⁻⁴ and 7.9 with a
    frozen map, neither of which follows the changing posterior)."""
    from genfilter.cycle import run

    model = gf.models.make("linear-gaussian", dim=6, obs_dim=3)
    r = run(model, gf.filters.make("otf", seed=0, decorrelate=False), 2000, 10, seed=0, keep_particles=False)
    ratio = float(np.mean(r.error) / np.mean(r.floor))
    print("otf linear-gaussian per-step error/floor", (r.error / r.floor).round(2))
    assert ratio < 4.5, ratio


def test_decorrelated_map_at_the_identity_is_the_enkf_analysis():
    """With ``decorrelate`` the filter transports u = x − K y and adds K y_obs back, so an untrained map
    (the identity: T's output layer starts at zero) must give exactly the stochastic EnKF's analysis
    x + K (y_obs − y) on the same pairs. Catches K y_obs left out (the mean stays at the forecast's),
    the wrong sign of either term, or a gain estimated on other pairs than the EnKF's."""
    model = gf.models.make("linear-gaussian", dim=4, obs_dim=2)
    rng = np.random.default_rng(0)
    x = model.sample_initial(500, rng)
    y = model.observe(x, rng)
    y_obs = y[0] + 1.5
    xa = gf.filters.make("otf", seed=0, spinup_iters=0, decorrelate=True).assimilate(x, y, y_obs)
    xe = gf.filters.make("enkf").assimilate(x, y, y_obs)
    assert np.abs(xe - x).max() > 0.1                      # the update is not trivial
    assert np.allclose(xa, xe, atol=1e-4 * np.abs(xe).max()), np.abs(xa - xe).max()


def test_decorrelated_linear_gaussian_cycle_stays_near_the_kalman_floor():
    """The same cycle as above with the defaults: the first pairs look jointly Gaussian, so
    ``decorrelate="auto"`` transports u = x − K y, which on a linear-Gaussian model is independent of y
    (the map has only the identity to learn); the error must be within 2.0× the Kalman floor (the
    linear-Gaussian bench's target; measured 1.59 on this seed, 1.81 over seeds 0-2, against 3.65 without it). Catches the
    Gaussianity test failing on a Gaussian ensemble, or the decision lost after the first step."""
    ratio = decorrelated_cycle_ratio("otf", dim=6, seed=0)
    assert ratio < 2.0, ratio


@pytest.mark.benchmark
def test_tanh_where_pairs_are_few_takes_otf_below_the_enkf():
    """The few-pairs target at N = 10^3: quadratic n = 30 (45 inputs, r = 1/3), 20 steps, seed 0,
    OTF at its defaults (the size rule's tanh at width 128) at most 0.8x the EnKF's mean aa-SW2 (measured
    0.685 against 0.936; with SiLU at 64 0.842, 0.90x, which fails it; checked). Catches a rule that stops
    choosing tanh there, or an OTF that loses what it gained (about a minute)."""
    from genfilter.cycle import run

    model = gf.models.make("quadratic", dim=30)
    otf = gf.filters.make("otf", seed=0)
    errors = {name: float(np.mean(run(model, flt, n_particles=1000, n_steps=20, seed=0).error))
              for name, flt in (("otf", otf), ("enkf", gf.filters.make("enkf", seed=0)))}
    assert (otf.params.act, otf.params.width) == ("tanh", 128)
    assert errors["otf"] < 0.8 * errors["enkf"], errors
