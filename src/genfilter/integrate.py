"""Fixed-step ODE and SDE integrators, and a step-size-controlled Heun, over artificial time ``tau``.

Used by FMF and SIF (``dx = b dtau`` or ``dx = drift dtau + sigma(tau) dW``); SBF steps its own
Euler-Maruyama chains on a graded grid (``filters/sbf.py``). Each stepper is a small final class
that declares its order of (strong for SDE, global for ODE) accuracy; tests fit the log-log
convergence slope against it. Fields are callables
``f(tau, x) -> dx/dtau`` with ``tau`` a Python float, so a network call needs no time tensor
of its own. Everything runs on whatever device/dtype ``x`` has.
"""
from __future__ import annotations

import math
from typing import Callable, ClassVar

import torch

from .errors import IntegrationError

__all__ = ["ODE_SOLVERS", "SDE_SOLVERS", "odeint", "odeint_adaptive", "sdeint", "Euler", "Heun", "RK4", "EulerMaruyama",
           "StochasticHeun"]

Field = Callable[[float, torch.Tensor], torch.Tensor]


class OdeStepper:
    order: ClassVar[int]
    evals_per_step: ClassVar[int]

    def step(self, f: Field, t: float, x: torch.Tensor, h: float) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError


class Euler(OdeStepper):
    """Explicit Euler, order 1."""

    order, evals_per_step = 1, 1

    def step(self, f, t, x, h):
        return x + h * f(t, x)


class Heun(OdeStepper):
    """Explicit trapezoidal rule (improved Euler), order 2."""

    order, evals_per_step = 2, 2

    def step(self, f, t, x, h):
        k1 = f(t, x)
        k2 = f(t + h, x + h * k1)
        return x + 0.5 * h * (k1 + k2)


class RK4(OdeStepper):
    """The classical fourth-order Runge-Kutta method."""

    order, evals_per_step = 4, 4

    def step(self, f, t, x, h):
        k1 = f(t, x)
        k2 = f(t + 0.5 * h, x + 0.5 * h * k1)
        k3 = f(t + 0.5 * h, x + 0.5 * h * k2)
        k4 = f(t + h, x + h * k3)
        return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


ODE_SOLVERS: dict[str, type[OdeStepper]] = {"euler": Euler, "heun": Heun, "rk4": RK4}


def _grid(t0: float, t1: float, steps: int) -> list[float]:
    if steps < 1:
        raise ValueError(f"number of integration steps must be >= 1, got {steps}")
    return [t0 + (t1 - t0) * k / steps for k in range(steps + 1)]


def odeint(f: Field, x0: torch.Tensor, *, steps: int, method: str = "heun", t0: float = 0.0,
           t1: float = 1.0) -> torch.Tensor:
    """Integrate ``dx/dtau = f(tau, x)`` from ``t0`` to ``t1`` with ``steps`` equal steps."""
    if method not in ODE_SOLVERS:
        raise ValueError(f"unknown ODE method {method!r}; choose from {', '.join(ODE_SOLVERS)}")
    stepper, ts, x = ODE_SOLVERS[method](), _grid(t0, t1, steps), x0
    for k in range(steps):
        x = stepper.step(f, ts[k], x, ts[k + 1] - ts[k])
    return x


def odeint_adaptive(f: Field, x0: torch.Tensor, *, tol: float, min_steps: int = 1, max_steps: int = 1000,
                    t0: float = 0.0, t1: float = 1.0) -> tuple[torch.Tensor, int]:
    """Heun with step-size control from ``t0`` to ``t1``; returns ``(x, accepted steps)``.

    The local error of a step of length h is estimated by the Heun-Euler difference
    ``h/2 (k2 - k1)`` and measured as the root mean square over all of ``x`` (every particle and
    coordinate: the ensemble is one system). A step is accepted where that is at most ``tol`` and
    the next one is scaled by ``0.9 (tol / err)^(1/2)`` within [0.2, 2]. Steps are never longer than
    ``(t1 - t0) / min_steps``; more than ``max_steps`` attempts raise ``RuntimeError``.
    """
    if not tol > 0:
        raise ValueError(f"tolerance must be > 0, got {tol}")
    if min_steps < 1 or max_steps < min_steps:
        raise ValueError(f"need 1 <= min_steps <= max_steps, got {min_steps} and {max_steps}")
    if not t1 > t0:
        raise ValueError(f"odeint_adaptive integrates forwards: need t1 > t0, got {t0} and {t1}")
    span = t1 - t0
    h_max = span / min_steps
    t, x, h, accepted = t0, x0, h_max, 0
    for _ in range(max_steps):
        h = min(h, t1 - t)
        k1 = f(t, x)
        k2 = f(t + h, x + h * k1)
        x_next = x + 0.5 * h * (k1 + k2)
        err = float(torch.sqrt(torch.mean((0.5 * h * (k2 - k1)) ** 2)))
        if math.isnan(err):   # the caller's finiteness checks name it
            return x_next, accepted + 1
        if err <= tol:
            t, x, accepted = t + h, x_next, accepted + 1
            if t >= t1 - 1e-12 * span:
                return x, accepted
        h = min(h_max, h * min(2.0, max(0.2, 0.9 * (tol / max(err, 1e-300)) ** 0.5)))
    raise IntegrationError(f"odeint_adaptive: {max_steps} steps did not reach t1 = {t1} at tolerance {tol} "
                       f"(stopped at t = {t:.4g})")


class SdeStepper:
    """Steps ``dx = a(tau, x) dtau + s(tau) dW`` with additive (state-independent) noise."""

    order: ClassVar[float]

    def step(self, a: Field, s: Callable[[float], float], t: float, x: torch.Tensor, h: float,
             dw: torch.Tensor) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError


class EulerMaruyama(SdeStepper):
    """Euler-Maruyama: strong order 1 for additive noise (order 1/2 in general)."""

    order = 1.0  # strong order 1 for additive noise

    def step(self, a, s, t, x, h, dw):
        return x + h * a(t, x) + s(t) * dw


class StochasticHeun(SdeStepper):
    """Predictor-corrector (Heun) for additive noise: trapezoidal in drift and diffusion."""

    order = 1.0

    def step(self, a, s, t, x, h, dw):
        a1, s1 = a(t, x), s(t)
        pred = x + h * a1 + s1 * dw
        return x + 0.5 * h * (a1 + a(t + h, pred)) + 0.5 * (s1 + s(t + h)) * dw


SDE_SOLVERS: dict[str, type[SdeStepper]] = {"euler-maruyama": EulerMaruyama, "heun": StochasticHeun}


def sdeint(a: Field, s: Callable[[float], float], x0: torch.Tensor, *, steps: int,
           method: str = "euler-maruyama", generator: torch.Generator | None = None, t0: float = 0.0,
           t1: float = 1.0, noise: list[torch.Tensor] | None = None) -> torch.Tensor:
    """Integrate ``dx = a(tau, x) dtau + s(tau) dW`` from ``t0`` to ``t1`` (``t1 < t0`` runs
    backwards in tau with ``|dtau|`` in the noise). ``noise`` optionally gives the standard
    normal increments (one tensor like ``x0`` per step), e.g. for convergence tests."""
    if method not in SDE_SOLVERS:
        raise ValueError(f"unknown SDE method {method!r}; choose from {', '.join(SDE_SOLVERS)}")
    stepper, ts, x = SDE_SOLVERS[method](), _grid(t0, t1, steps), x0
    for k in range(steps):
        h = ts[k + 1] - ts[k]
        z = noise[k] if noise is not None else torch.randn(x.shape, generator=generator, device=x.device,
                                                           dtype=x.dtype)
        x = stepper.step(a, s, ts[k], x, h, abs(h) ** 0.5 * z)
    return x
