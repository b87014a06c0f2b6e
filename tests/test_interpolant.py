"""FMF, SIF-ODE and SIF-SDE (genfilter.filters.interpolant) on problems with exact posteriors.

Iteration counts are reduced through overrides so the file runs in about a minute on 2 cores;
tolerances are stated as multiples of Monte Carlo standard errors or of the sampling floor.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import kalman_run, small_linear_model, static_analysis, static_error

import genfilter as gf
from genfilter import problems
from genfilter.filters.interpolant import FMF, SIFODE, SIFSDE

NAMES = ("fmf", "sif-ode", "sif-sde")
FAST = {"spinup_iters": 800, "online_iters": 32, "lr": 2e-3}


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


@pytest.mark.parametrize("name", NAMES)
def test_static_gaussian_posterior_moments(name):
    """X ~ N(0,1), Y = X + 0.5 W, y_obs = 1: posterior N(0.8, 0.2). With N = 2000 the Monte
    Carlo std error of the mean is 0.01 and of the variance 0.006; we allow the mean within 0.06
    and the variance within 25 %. Catches a wrong conditioning (x̄ paired with its own y gives
    the prior), a wrong interpolant/target, or an SDE drift that widens the posterior."""
    prob = problems.GaussianProblem(gamma=0.5, y_obs=1.0)
    xa = static_analysis(make(name), prob, 2000, seed=1)
    mean, var = prob.posterior_moments()
    assert abs(xa.mean() - mean) < 0.06, xa.mean()
    assert abs(xa.var() / var - 1) < 0.25, xa.var()


@pytest.mark.parametrize("name", NAMES)
def test_static_bimodal_both_modes_and_near_floor(name):
    """X ~ N(0,1), Y = X²/2 + 0.4 W, y_obs = 1: symmetric bimodal posterior. Both modes must be
    populated (mass on each side of 0 in [0.4, 0.6]) and aa-SW2 within 3× the sampling floor at
    N = 2000 (measured 1.4-1.6× on this data; data sets whose empirical mode masses are off by
    0.03 reach 3×, which any analysis of that empirical prior inherits). Catches mode collapse and
    an EnKF-like (unimodal) transport (the EnKF scores about 10× the floor here)."""
    prob = problems.BimodalProblem(noise=0.4, y_obs=1.0)
    err, floor, xa = static_error(make(name, spinup_iters=1200), prob, 2000, seed=3)
    above = float(np.mean(xa > 0))
    assert 0.4 <= above <= 0.6, above
    assert err < 3.0 * floor, (err, floor)


@pytest.mark.parametrize("name", ["fmf", "sif-sde"])
def test_linear_gaussian_multistep_near_kalman(name):
    """Eight analyses on a 3-D linear-Gaussian model (2 observed coordinates) with warm-started
    online training: mean aa-SW2 to the exact Kalman posterior within 3× the sampling floor and
    ensemble means within 0.3 posterior std. Catches errors that only show after standardisation
    changes between steps, broken warm starts, or drift that accumulates over time."""
    model = small_linear_model(dim=3, obs_dim=2)
    errors, floors, mean_err, _ = kalman_run(make(name, online_iters=64), model, n=1500, steps=8, seed=3)
    assert errors.mean() < 3.0 * floors.mean(), (errors, floors)
    assert mean_err.max() < 0.3, mean_err


def test_sif_with_vanishing_noise_matches_fmf():
    """SIF-ODE with ε = 1e-4 is FMF up to O(ε): same seed and data must give nearly the same
    particles (mean |Δx| below 5 % of the posterior std). Catches an interpolant or target whose
    ε → 0 limit is not the FMF linear interpolant, or a random stream that differs between the
    members (Z is drawn for every member so the limit is continuous)."""
    prob = problems.BimodalProblem(noise=0.4, y_obs=1.0)
    x_f = static_analysis(make("fmf"), prob, 1000, seed=4)
    x_s = static_analysis(make("sif-ode", eps=1e-4, denoiser_weight=1.0), prob, 1000, seed=4)
    x_far = static_analysis(make("sif-ode", eps=1.0), prob, 1000, seed=4)
    d_small = np.abs(x_f - x_s).mean() / x_f.std()
    d_far = np.abs(x_f - x_far).mean() / x_f.std()
    assert d_small < 0.05, d_small
    assert d_far > 2 * d_small  # the comparison is sensitive: a real ε changes the particles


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
