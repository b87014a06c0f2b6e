"""FMF, SIF-ODE and SIF-SDE (genfilter.filters.interpolant) on problems with exact posteriors.

Iteration counts are reduced through overrides so the default selection runs in about a minute
on 2 cores (the seed-averaged tests are marked ``benchmark``); tolerances are stated as multiples
of Monte Carlo standard errors or of the sampling floor. The SDE drift and the ODE path are also
checked on exact Gaussian fields, without training.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from helpers import kalman_run, small_linear_model, static_analysis, static_error
from scipy import special

import genfilter as gf
from genfilter import problems
from genfilter.filters.interpolant import FMF, SIFODE, SIFSDE, gamma, gamma_dot

NAMES = ("fmf", "sif-ode", "sif-sde")
# decorrelate=False: these tests check the learned velocity itself (under "auto" a Gaussian problem
# would be transported in u = x − K y, where the exact flow is the identity)
FAST = {"spinup_iters": 800, "online_iters": 32, "lr": 2e-3, "decorrelate": False}


def make(name, seed=0, **kw):
    return gf.filters.make(name, seed=seed, **{**FAST, **kw})


def test_registry_and_member_defaults():
    """The three names resolve to the three classes with the paper's (ε, λ) per member, and
    member-fixed values are enforced: catches a registry typo or FMF silently accepting ε > 0."""
    assert isinstance(gf.filters.make("fmf"), FMF)
    assert isinstance(gf.filters.make("sif-ode"), SIFODE)
    assert isinstance(gf.filters.make("sif-sde"), SIFSDE)
    p = {n: gf.filters.make(n).params for n in NAMES}
    assert p["fmf"].eps == 0 and p["fmf"].lam == 0
    assert p["sif-ode"].eps > 0 and p["sif-ode"].lam == 0
    assert p["sif-sde"].eps > 0 and p["sif-sde"].lam == 1
    with pytest.raises(ValueError, match="eps"):
        gf.filters.make("fmf", eps=0.1)
    with pytest.raises(ValueError, match="lam"):
        gf.filters.make("sif-ode", lam=1.0)
    with pytest.raises(ValueError, match="denoiser_weight"):
        gf.filters.make("sif-sde", denoiser_weight=0.0)
    with pytest.raises(ValueError, match="ode_solver"):
        gf.filters.make("fmf", ode_solver="midpoint")
    assert gf.filters.make("sif-sde", lam=2.5).params.lam == 2.5  # any λ ≥ 0
    assert gf.filters.make("fmf", budget=4).params.online_iters == 4 * FMF.online_iters_per_level


class ExactGaussianFields(torch.nn.Module):
    """The exact velocity b and denoiser η of the interpolant from the prior N(0, 1) to
    the posterior N(y/(1+g²), g²/(1+g²)) of ``GaussianProblem``, called as the filter's net is."""

    def __init__(self, eps: float, g: float) -> None:
        super().__init__()
        self.eps, self.g2 = eps, g * g

    def forward(self, x, y, tau, need_eta=True):
        t, eps = float(tau), self.eps
        m1, v1 = y / (1 + self.g2), self.g2 / (1 + self.g2)
        var = (1 - t) ** 2 + t * t * v1 + eps * eps * t * (1 - t)
        dx = x - t * m1
        b = m1 + (t * v1 - (1 - t) + 0.5 * eps * eps * (1 - 2 * t)) / var * dx
        return b, (gamma(t, eps) / var * dx if need_eta else None)


def _exact_transport(name, n, seed=0, info=None, **kw):
    """The filter's own transport (its defaults) on the exact fields, from n prior quantiles at
    y_obs = 1: returns (analysis, exact posterior mean, variance); fills ``info`` with the filter's
    ``transport_info``."""
    prob = problems.GaussianProblem(gamma=0.5, y_obs=1.0)
    flt = gf.filters.make(name, seed=seed, **kw)
    flt.net, flt.ema = ExactGaussianFields(flt.params.eps, prob.gamma), None
    u = (np.arange(n) + 0.5) / n
    x = torch.tensor(math.sqrt(2) * special.erfinv(2 * u - 1))[:, None]
    flt.transport_info = {}
    xa = flt.transport(x, None, torch.tensor([[prob.y_obs]], dtype=torch.float64))
    if info is not None:
        info.update(flt.transport_info)
    return xa[:, 0].numpy(), *prob.posterior_moments()


@pytest.mark.parametrize("lam", [1.0, 2.0])
def test_sde_transport_with_exact_fields_hits_posterior(lam):
    """SIF-SDE's transport at its defaults (ε = 0.5, Heun, 5 steps) on the exact Gaussian fields
    lands on N(0.8, 0.2): mean within 0.01, variance within 5 % (measured +2.0 % at λ = 1 and −1.9 %
    at λ = 2, the 5-step bias; 2·10⁵ paths, Monte Carlo error 0.3 %). The paper's printed drift
    b + (λ²γ²/2)η gives +17 % (λ = 1) and +61 % (λ = 2), a flipped correction +28 % and +120 %, γ²
    instead of γ +11 % and +34 %, no correction +14 % and +46 %: each fails."""
    xa, mean, var = _exact_transport("sif-sde", 200_000, lam=lam)
    assert abs(xa.mean() - mean) < 0.01, xa.mean()
    assert abs(xa.var() / var - 1) < 0.05, xa.var() / var


@pytest.mark.parametrize("name", ["fmf", "sif-ode"])
def test_ode_transport_with_exact_fields_hits_posterior(name):
    """FMF's and SIF-ODE's transport on the exact fields: deterministic (prior quantiles), mean
    within 0.005 of N(0.8, 0.2) and its variance within 5 % with 5 equal Heun steps (measured +2.4 %
    and +3.4 %, Heun's bias), within 2.5 % with their default step-size control (+0.6 % in 17 steps
    and +1.8 % in 8, recorded in ``transport_info``). Catches a wrong head, time grid or stepper in
    the ODE path, or a default that does not reach the controlled integrator."""
    xa, mean, var = _exact_transport(name, 20_000, ode_tol=0.0)
    assert abs(xa.mean() - mean) < 0.005, xa.mean()
    assert abs(xa.var() / var - 1) < 0.05, xa.var() / var
    info: dict = {}
    xa, mean, var = _exact_transport(name, 20_000, info=info)
    assert abs(xa.mean() - mean) < 0.005, xa.mean()
    assert abs(xa.var() / var - 1) < 0.025, xa.var() / var
    assert info["ode_steps"] > 5, info
    with pytest.raises(ValueError, match="ode_solver"):
        gf.filters.make(name, ode_solver="rk4")
    assert gf.filters.make(name, ode_solver="rk4", ode_tol=0.0).params.ode_solver == "rk4"


def test_gamma_dot_is_the_derivative_of_gamma():
    """γ̇ matches a central finite difference of γ on (0, 1), γ vanishes at both ends, and the float
    and tensor forms of γ agree. Catches a wrong factor in the training target's γ̇ Z term."""
    tau = torch.linspace(0.01, 0.99, 99, dtype=torch.float64)
    for eps in (0.5, 2.0):
        h = 1e-6
        fd = (gamma(tau + h, eps) - gamma(tau - h, eps)) / (2 * h)
        assert torch.allclose(gamma_dot(tau, eps), fd, rtol=1e-6, atol=1e-8)
        assert gamma(0.0, eps) == 0.0 and gamma(1.0, eps) == 0.0
        assert gamma(0.3, eps) == pytest.approx(float(gamma(torch.tensor(0.3, dtype=torch.float64), eps)))
        assert gamma(0.5, eps) == pytest.approx(eps / 2)


@pytest.mark.parametrize("name", NAMES)
def test_static_gaussian_posterior_moments(name):
    """X ~ N(0,1), Y = X + 0.5 W, y_obs = 1: posterior N(0.8, 0.2). With N = 2000 the Monte
    Carlo std error of the mean is 0.01 and of the variance 3 %; we allow the mean within 0.04 and
    the variance within 10 % (measured over seeds 1-3: mean 0.774-0.811, variance −3 % to +6 %).
    Catches a wrong conditioning (x̄ paired with its own y gives the prior), a wrong
    interpolant/target, or an SDE drift that widens the posterior (the printed one: +17 %)."""
    prob = problems.GaussianProblem(gamma=0.5, y_obs=1.0)
    # at SIF's smoothing 0.1: FMF's default 0.2 inflates this variance by design, (1-h²)v + h² in
    # standardised units (+16 % predicted, +11 % measured); OTF's test checks that formula
    xa = static_analysis(make(name, smoothing=0.1), prob, 2000, seed=1)
    mean, var = prob.posterior_moments()
    assert abs(xa.mean() - mean) < 0.04, xa.mean()
    assert abs(xa.var() / var - 1) < 0.10, xa.var() / var


def _bimodal(name, seed):
    prob = problems.BimodalProblem(noise=0.4, y_obs=1.0)
    err, floor, xa = static_error(make(name, seed=seed, spinup_iters=1200), prob, 2000, seed=seed)
    return err, floor, float(np.mean(xa > 0))


def test_static_bimodal_both_modes_and_near_floor():
    """X ~ N(0,1), Y = X²/2 + 0.4 W, y_obs = 1: symmetric bimodal posterior. FMF must populate both
    modes (mass on each side of 0 in [0.4, 0.6]) and reach aa-SW2 within 2× the sampling floor at
    N = 2000 on this data (measured 0.9×). Catches mode collapse and an EnKF-like (unimodal)
    transport (the EnKF scores about 10× the floor here). All members, averaged: the next test."""
    err, floor, above = _bimodal("fmf", 3)
    assert 0.4 <= above <= 0.6, above
    assert err < 2.0 * floor, (err, floor)


@pytest.mark.benchmark
@pytest.mark.parametrize("name", NAMES)
def test_static_bimodal_near_floor_averaged_over_seeds(name):
    """As above for every member over three seeds (filter and data): both modes populated at each
    seed, and the mean aa-SW2 within 2.6× the mean floor (measured 1.8-2.1×). One seed alone is
    too noisy for such a bound: data sets whose empirical mode masses are off by 0.03 reach 3.4×,
    which any analysis of that empirical prior inherits."""
    runs = [_bimodal(name, s) for s in (3, 4, 5)]
    assert all(0.4 <= above <= 0.6 for _, _, above in runs), runs
    errs, floors = np.array([r[:2] for r in runs]).T
    assert errs.mean() < 2.6 * floors.mean(), runs


@pytest.mark.parametrize("name", ["fmf", pytest.param("sif-sde", marks=pytest.mark.benchmark)])
def test_linear_gaussian_multistep_near_kalman(name):
    """Eight analyses on a 3-D linear-Gaussian model (2 observed coordinates) with warm-started
    online training, for two seeds: mean aa-SW2 to the exact Kalman posterior within 2.5× the
    mean sampling floor (measured 1.3-1.8× per seed) and ensemble means within 0.15 posterior
    std (measured at most 0.085). Catches errors that only show after standardisation changes
    between steps, broken warm starts, or drift that accumulates over time."""
    model = small_linear_model(dim=3, obs_dim=2)
    runs = [kalman_run(make(name, seed=s, online_iters=64), model, n=1500, steps=8, seed=s) for s in (3, 4)]
    errors, floors = np.array([r[0] for r in runs]), np.array([r[1] for r in runs])
    assert errors.mean() < 2.5 * floors.mean(), (errors, floors)
    assert max(r[2].max() for r in runs) < 0.15, [r[2] for r in runs]


def test_per_coordinate_field_linear_gaussian_multistep_near_kalman():
    """The per-coordinate field (one network row per state coordinate, picked by a one-hot; the size
    rule's choice where pairs are few for many inputs) on the multistep Kalman test above, with its
    bounds. Catches rows that do not know their coordinate (a lost one-hot gives every coordinate the
    same velocity: 20-30x the floor) or a field that cannot couple coordinates (each row sees the whole state)."""
    model = small_linear_model(dim=3, obs_dim=2)
    runs = [kalman_run(make("fmf", seed=s, online_iters=64, field="per-coordinate"), model, n=1500, steps=8, seed=s)
            for s in (3, 4)]
    errors, floors = np.array([r[0] for r in runs]), np.array([r[1] for r in runs])
    assert errors.mean() < 2.5 * floors.mean(), (errors, floors)
    assert max(r[2].max() for r in runs) < 0.15, [r[2] for r in runs]


def test_per_coordinate_sde_uses_its_denoiser_row():
    """SIF-SDE with the per-coordinate field: the SDE drift reads η from the second output of each
    row; on the static Gaussian of the moments test its posterior keeps the bounds there. Catches η
    taken from the velocity's output (the drift then shrinks or widens the posterior)."""
    prob = problems.GaussianProblem(gamma=0.5, y_obs=1.0)
    xa = static_analysis(make("sif-sde", smoothing=0.1, field="per-coordinate"), prob, 2000, seed=1)
    mean, var = prob.posterior_moments()
    assert abs(xa.mean() - mean) < 0.04, xa.mean()
    assert abs(xa.var() / var - 1) < 0.10, xa.var() / var


@pytest.mark.benchmark
def test_per_coordinate_fields_beat_the_enkf_where_pairs_are_few():
    """The few-pairs target at N = 10^3: quadratic n = 30 (45 inputs, r = 1/3), 20 steps, seed 0,
    FMF at its defaults (the size rule's per-coordinate field at width 128) at most 0.8x the EnKF's mean
    aa-SW2 (measured 0.563 against 0.936; the shared field gave 1.017, above the EnKF). Catches a rule that
    stops choosing the per-coordinate field there, or a field that loses what it gained (about 6 minutes)."""
    from genfilter.cycle import run

    model = gf.models.make("quadratic", dim=30)
    fmf = gf.filters.make("fmf", seed=0)
    errors = {name: float(np.mean(run(model, flt, n_particles=1000, n_steps=20, seed=0).error))
              for name, flt in (("fmf", fmf), ("enkf", gf.filters.make("enkf", seed=0)))}
    assert fmf.params.field == "per-coordinate"
    assert errors["fmf"] < 0.8 * errors["enkf"], errors


def test_sif_with_vanishing_noise_matches_fmf():
    """SIF-ODE with ε = 1e-4 is FMF up to O(ε): same seed and data must give nearly the same
    particles (mean |Δx| below 1.5 % of the posterior std; measured 0.5 %), while ε = 1 moves them
    at least 3× as far (measured 4×). Catches an interpolant or target whose ε → 0 limit is not
    the FMF linear interpolant, or a random stream that differs between the members (Z is drawn
    for every member so the limit is continuous)."""
    prob = problems.BimodalProblem(noise=0.4, y_obs=1.0)
    short = {"spinup_iters": 300, "smoothing": 0.1, "ode_tol": 0.01}   # the members' own defaults differ
    x_f = static_analysis(make("fmf", **short), prob, 1000, seed=4)
    x_s = static_analysis(make("sif-ode", eps=1e-4, denoiser_weight=1.0, **short), prob, 1000, seed=4)
    x_far = static_analysis(make("sif-ode", eps=1.0, **short), prob, 1000, seed=4)
    d_small = np.abs(x_f - x_s).mean() / x_f.std()
    d_far = np.abs(x_f - x_far).mean() / x_f.std()
    assert d_small < 0.015, d_small
    assert d_far > 3 * d_small, (d_far, d_small)  # the comparison is sensitive: a real ε moves particles


def test_budget_zero_warm_start_and_reset():
    """Budget 0 freezes the spin-up network (no online iterations, weights unchanged); a warm
    start trains only the online budget from the previous weights; reset() restarts from the seed
    and reproduces the first analysis bit for bit. Catches re-initialisation at every step, a
    budget that is ignored, or state that survives reset()."""
    prob = problems.GaussianProblem(gamma=0.5, y_obs=1.0)
    rng = np.random.default_rng(5)
    x, y = prob.sample(1000, rng)
    x2, y2 = prob.sample(1000, rng)
    yo = np.array([prob.y_obs])

    flt = gf.filters.make("sif-sde", budget=0, spinup_iters=300)
    first = flt.assimilate(x, y, yo)
    assert flt.info["spinup"] and flt.info["iters"] == 300
    w0 = [p.detach().clone() for p in flt.net.parameters()]
    flt.assimilate(x2, y2, yo)
    assert not flt.info["spinup"] and flt.info["iters"] == 0
    assert all(torch.equal(a, b) for a, b in zip(w0, flt.net.parameters()))

    warm = make("fmf", spinup_iters=300, online_iters=20)
    warm.assimilate(x, y, yo)
    w1 = [p.detach().clone() for p in warm.net.parameters()]
    warm.assimilate(x2, y2, yo)
    assert not warm.info["spinup"] and warm.info["iters"] == 20
    moved = max(float((a - b.detach()).abs().max()) for a, b in zip(w1, warm.net.parameters()))
    assert 0 < moved < 0.05  # trained a little, from the previous weights (not re-initialised)

    flt.reset()
    again = flt.assimilate(x, y, yo)
    assert np.array_equal(first, again)
    assert np.array_equal(first, gf.filters.make("sif-sde", budget=0, spinup_iters=300).assimilate(x, y, yo))


def test_seed_changes_result_and_inputs_validated():
    """Different seeds give different analyses (randomness flows from ``seed``), dimension
    changes without reset() raise. Catches a generator that ignores the seed."""
    prob = problems.GaussianProblem(gamma=0.5, y_obs=1.0)
    x, y = prob.sample(500, np.random.default_rng(6))
    yo = np.array([prob.y_obs])
    a = make("fmf", seed=0, spinup_iters=100).assimilate(x, y, yo)
    flt = make("fmf", seed=1, spinup_iters=100)
    b = flt.assimilate(x, y, yo)
    assert not np.array_equal(a, b)
    with pytest.raises(ValueError, match="dimensions"):
        flt.assimilate(np.hstack([x, x]), y, yo)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("name", NAMES)
def test_runs_on_cuda(name):
    """On CUDA the filter trains and transports on the device with a finite result close to
    the posterior. Catches tensors created on the CPU inside fit/transport."""
    prob = problems.GaussianProblem(gamma=0.5, y_obs=1.0)
    flt = gf.filters.make(name, device="cuda", **FAST)
    xa = static_analysis(flt, prob, 2000, seed=1)
    mean, var = prob.posterior_moments()
    assert np.isfinite(xa).all() and abs(xa.mean() - mean) < 0.06 and abs(xa.var() / var - 1) < 0.25
