"""Integrators of genfilter.integrate on exact fields (no learning).

The Gaussian fields are the exact ones of flow matching and of the stochastic interpolant for a
1-D source N(0, 1) and target N(3, 0.5²) with the independent coupling; the transport must land on
the target. Convergence orders are fitted on closed-form flows and compared with each stepper's
declared ``order``.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import special

from genfilter.integrate import ODE_SOLVERS, SDE_SOLVERS, odeint, odeint_adaptive, sdeint

M0, S0, M1, S1 = 0.0, 1.0, 3.0, 0.5


def gaussian_fields(eps: float):
    """Exact velocity b(τ, x), denoiser η(τ, x) and γ(τ) of the interpolant."""

    def gam(t):
        return eps * math.sqrt(max(t * (1 - t), 0.0))

    def parts(t, x):
        g = gam(t)
        var = (1 - t) ** 2 * S0**2 + t**2 * S1**2 + g**2
        return g, var, x - ((1 - t) * M0 + t * M1)

    def b(t, x):
        _, var, dx = parts(t, x)
        ggd = 0.5 * eps**2 * (1 - 2 * t)  # γ γ̇, finite at the end points
        return (M1 - M0) + (t * S1**2 - (1 - t) * S0**2 + ggd) / var * dx

    def eta(t, x):
        g, var, dx = parts(t, x)
        return g / var * dx

    return b, eta, gam


def source_quantiles(n: int) -> torch.Tensor:
    """Deterministic N(0, 1) sample (midpoint quantiles): ODE results carry no Monte Carlo noise."""
    u = (np.arange(n) + 0.5) / n
    return torch.tensor(M0 + S0 * math.sqrt(2) * special.erfinv(2 * u - 1), dtype=torch.float64)


def quantile_std(n: int) -> float:
    """Std of the midpoint quantiles of N(0, 1), slightly below 1: the ODE target for the std."""
    return float(source_quantiles(n).std())


@pytest.mark.parametrize("method,steps", [("euler", 400), ("heun", 40), ("rk4", 20)])
@pytest.mark.parametrize("eps", [0.0, 2.0])
def test_ode_transports_gaussian_to_target(method, steps, eps):
    """Each ODE stepper on the exact field (FMF ε = 0, SIF-ODE ε = 2) lands on N(3, 0.5²).
    Catches a wrong stepper (stages, weights, time grid) or a wrong closed-form field."""
    b, _, _ = gaussian_fields(eps)
    x0 = source_quantiles(20_000)
    x1 = odeint(b, x0, steps=steps, method=method)
    assert abs(float(x1.mean()) - M1) < 0.01
    assert abs(float(x1.std()) - S1 * quantile_std(20_000)) < 0.01


def _sde(eps, lam, drift_kind, method="euler-maruyama", steps=500, n=40_000, seed=0):
    b, eta, gam = gaussian_fields(eps)
    if drift_kind == "corrected":      # b − (λ²γ/2) η  (= b + (λ²γ²/2) score)
        def drift(t, x):
            return b(t, x) - 0.5 * lam**2 * gam(t) * eta(t, x)
    elif drift_kind == "printed":      # the paper's eq:sifsde as printed: b + (λ²γ²/2) η
        def drift(t, x):
            return b(t, x) + 0.5 * lam**2 * gam(t) ** 2 * eta(t, x)
    else:
        raise ValueError(drift_kind)
    g = torch.Generator().manual_seed(seed)
    x0 = M0 + S0 * torch.randn(n, generator=g, dtype=torch.float64)
    return sdeint(drift, lambda t: lam * gam(t), x0, steps=steps, method=method, generator=g)


@pytest.mark.parametrize("lam", [1.0, 2.0])
@pytest.mark.parametrize("method,steps", [("euler-maruyama", 500), ("heun", 100)])
def test_sde_drift_preserves_ode_marginals(lam, method, steps):
    """The corrected SIF SDE (noise λγ dW, drift b − λ²γη/2) transports N(0,1) to N(3, 0.5²)
    for λ = 1 and 2 with both SDE steppers (ε = 2; 4·10⁴ paths: Monte Carlo std error of the std
    0.002, discretisation bias of Euler–Maruyama at 500 steps 0.003). Catches a sign, a wrong
    power of γ or a wrong noise scaling."""
    x1 = _sde(2.0, lam, "corrected", method=method, steps=steps)
    assert abs(float(x1.mean()) - M1) < 0.01
    assert abs(float(x1.std()) - S1) < 0.01


def test_paper_printed_sde_drift_fails():
    """Regression guard: the paper's printed drift b + (λ²γ²/2)η does NOT keep the marginals
    (the printed drift gives std 0.785 for a 0.5 target). If this passes with std ≈ 0.5 the test fields
    or the integrator have lost the effect that the correction is about."""
    x1 = _sde(2.0, 1.0, "printed", steps=100, n=5000)
    assert float(x1.std()) > 0.7


def test_sde_noise_reproducible_and_backwards_time():
    """Same generator seed gives identical SDE paths; integrating t1 < t0 uses |dτ| in the noise
    (a negative variance would give NaN). Catches use of global RNG state or a sqrt of negative h."""
    a = _sde(2.0, 1.0, "corrected", steps=50, n=1000, seed=3)
    b = _sde(2.0, 1.0, "corrected", steps=50, n=1000, seed=3)
    assert torch.equal(a, b)
    g = torch.Generator().manual_seed(0)
    xb = sdeint(lambda t, x: torch.zeros_like(x), lambda t: 0.3, torch.zeros(4000, dtype=torch.float64),
                steps=20, generator=g, t0=1.0, t1=0.0)
    assert torch.isfinite(xb).all() and abs(float(xb.std()) - 0.3) < 0.015


def _slope(hs, errs) -> float:
    return float(np.polyfit(np.log(hs), np.log(errs), 1)[0])


@pytest.mark.parametrize("method", sorted(ODE_SOLVERS))
def test_ode_order_of_accuracy(method):
    """Global error slope at τ = 1 on dx/dτ = x cos τ (x(τ) = x0 e^{sin τ}) matches the declared
    order within ±0.3. Catches a stepper that is silently of lower order (e.g. a wrong stage time)."""
    stepper = ODE_SOLVERS[method]
    x0 = torch.tensor([0.5, 1.0, 2.0], dtype=torch.float64)
    exact = x0 * math.exp(math.sin(1.0))
    f = lambda t, x: x * math.cos(t)
    steps = [4, 8, 16, 32] if stepper.order >= 4 else [8, 16, 32, 64]
    errs = [float((odeint(f, x0, steps=k, method=method) - exact).abs().max()) for k in steps]
    slope = _slope([1.0 / k for k in steps], errs)
    assert abs(slope - stepper.order) < 0.3, (method, slope, errs)


@pytest.mark.parametrize("method", sorted(SDE_SOLVERS))
def test_sde_strong_order(method):
    """Strong error slope (same Brownian path, finest grid as reference) on the additive-noise SDE
    dx = −sin(x) dτ + (0.5 + 0.5τ) dW matches the declared order within ±0.3. Catches a drift or
    diffusion evaluated at the wrong time or a wrong noise scaling."""
    stepper = SDE_SOLVERS[method]
    g = torch.Generator().manual_seed(1)
    n, fine = 4000, 1024
    z = torch.randn(fine, n, generator=g, dtype=torch.float64)
    x0 = torch.randn(n, generator=g, dtype=torch.float64)
    a = lambda t, x: -torch.sin(x)
    s = lambda t: 0.5 + 0.5 * t

    def solve(k):
        r = fine // k  # coarse increments = sums of fine ones, renormalised to unit variance
        zc = z.reshape(k, r, n).sum(1) / math.sqrt(r)
        return sdeint(a, s, x0, steps=k, method=method, noise=list(zc))

    ref = solve(fine)
    steps = [8, 16, 32, 64]
    errs = [float(torch.sqrt(torch.mean((solve(k) - ref) ** 2))) for k in steps]
    slope = _slope([1.0 / k for k in steps], errs)
    assert abs(slope - stepper.order) < 0.3, (method, slope, errs)


def test_unknown_method_and_bad_steps_raise():
    """Bad solver names and non-positive step counts fail with ValueError, not silently."""
    x = torch.zeros(3)
    with pytest.raises(ValueError):
        odeint(lambda t, x: x, x, steps=4, method="midpoint")
    with pytest.raises(ValueError):
        odeint(lambda t, x: x, x, steps=0)
    with pytest.raises(ValueError):
        sdeint(lambda t, x: x, lambda t: 1.0, x, steps=4, method="milstein")


def _to_narrow_target(s1: float):
    """The exact flow-matching field from N(0, 1) to N(3, s1²)."""
    def b(t, x):
        var = (1 - t) ** 2 + t**2 * s1**2
        return 3.0 + (t * s1**2 - (1 - t)) / var * (x - 3.0 * t)

    return b


def test_adaptive_heun_follows_its_tolerance():
    """Step-size-controlled Heun on a target 20x narrower than the source: five equal steps land at
    2.2x its std, the controlled ones at tolerance 10⁻² within 10 % (measured +6.6 %, 9 steps) and
    at 10⁻³ within 2 % (+1.1 %, 16 steps); it always ends exactly at τ = 1 and honours min_steps.
    Catches an error estimate of the wrong size (too few steps: the first bound fails), steps that
    are accepted without the check, or a last step that stops short of (or past) τ = 1."""
    x0, b = source_quantiles(2000), _to_narrow_target(0.05)
    assert float(odeint(b, x0, steps=5, method="heun").std()) / 0.05 > 2.0
    results = {}
    for tol in (1e-2, 1e-3):
        ts = []
        x, n = odeint_adaptive(lambda t, x: (ts.append(t), b(t, x))[1], x0, tol=tol, min_steps=5)
        results[tol] = (abs(float(x.std()) / 0.05 - 1), n)
        assert max(ts) == pytest.approx(1.0) and abs(float(x.mean()) - 3.0) < 1e-3
    assert results[1e-2][0] < 0.10 and results[1e-3][0] < 0.02, results
    assert 5 < results[1e-2][1] < results[1e-3][1] < 40, results
    assert odeint_adaptive(b, x0, tol=1.0, min_steps=12)[1] >= 12


def test_adaptive_heun_rejects_bad_settings_and_names_a_stall():
    """A tolerance <= 0, min_steps > max_steps or t1 <= t0 is a ValueError; a budget of attempts too small to
    reach τ = 1 is a RuntimeError that says where it stopped, not a silently short integration."""
    x0, b = source_quantiles(200), _to_narrow_target(0.05)
    with pytest.raises(ValueError):
        odeint_adaptive(b, x0, tol=0.0)
    with pytest.raises(ValueError):
        odeint_adaptive(b, x0, tol=1e-2, min_steps=10, max_steps=5)
    with pytest.raises(ValueError):
        odeint_adaptive(b, x0, tol=1e-2, t0=1.0, t1=0.0)
    with pytest.raises(RuntimeError, match="did not reach"):
        odeint_adaptive(b, x0, tol=1e-6, min_steps=2, max_steps=4)
    # a run-time failure of the filter, not a programming error: a tuning trial that stalls is recorded as
    # failed (tune.CAUGHT) instead of stopping the study, as a SIF-ODE level-16 trial once did
    from genfilter.errors import GenfilterError, IntegrationError
    from genfilter.experiment.tune import CAUGHT

    with pytest.raises(IntegrationError) as info:
        odeint_adaptive(b, x0, tol=1e-6, min_steps=2, max_steps=4)
    assert isinstance(info.value, GenfilterError) and isinstance(info.value, CAUGHT)
