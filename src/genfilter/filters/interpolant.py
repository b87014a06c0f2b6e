"""Interpolant filters: FMF, SIF-ODE and SIF-SDE (paper ``sec:fmf`` and ``sec:sif``).

One family, three registered members. Training regresses a velocity ``b`` (and, with noise, a
denoiser ``η``) on the stochastic interpolant of paper ``eq:sifinterp``,

    X_τ = (1-τ) X̄ + τ X + γ(τ) Z,    γ(τ) = ε √(τ(1-τ)),

with ``X̄`` an independent forecast draw (never paired with its own ``y``), ``Z ~ N(0, I)`` and
``τ ~ U[δ, 1-δ]`` (``γ̇`` is infinite at the end points). Targets: ``b ← X − X̄ + γ̇(τ) Z`` (``eq:fmfloss``)
and ``η ← Z`` (``eq:sifloss``). Inference pushes each forecast particle from ``τ = 0`` to ``τ = 1`` at
``y = y_obs``, through the ODE ``dx = b dτ`` (``eq:fmfode``) or the SDE

    dx = [b − (λ² γ(τ) / 2) η] dτ + λ γ(τ) dW.

**Correction of the paper.** The paper prints the drift as ``b + (λ²γ²/2) η`` (``eq:sifsde``). With
``η = E[Z | X_τ]`` the score is ``−η/γ``, and the drift that keeps the ODE's marginals for noise ``λγ dW``
is ``b − (λ²γ/2) η``; ``test_sde_transport_with_exact_fields_hits_posterior`` fails for the printed one.

A perfectly fitted field reproduces the posterior of the *empirical* forecast mixture, so the defaults
regularise: a small network, short spin-up and online refinement, kernel ``smoothing`` of the targets,
step-size-controlled Heun (``ode_tol``), per-coordinate fields where the pairs are few for many inputs
(:func:`per_coordinate_rule`), and on request local fields for located models (``field="local"``).

Members: ``fmf`` (ε = 0, λ = 0: linear interpolant, no denoiser head), ``sif-ode`` (ε > 0, λ = 0: the
denoiser is an auxiliary target for the shared trunk), ``sif-sde`` (ε > 0, λ ≥ 0, default 1).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from .. import nn as gnn
from ..errors import IntegrationError
from ..integrate import odeint, odeint_adaptive, sdeint
from ..params import int_range, like, linear_range, log_range, param
from .learned import (ONLINE_SPACE, TRAINING_SPACE, HoldoutParams, KernelParams, LearnedFilter, LocalParams,
                      NetParams, TimeParams, TrainingParams, few_pairs_for_many_inputs, input_width)

__all__ = [
    "FMF",
    "SIFODE",
    "SIFSDE",
    "FMFParams",
    "InterpolantFilter",
    "InterpolantParams",
    "SIFODEParams",
    "SIFSDEParams",
    "gamma",
    "gamma_dot",
]


def gamma(tau, eps: float):
    """Interpolant noise amplitude ``γ(τ) = ε √(τ(1−τ))`` (tensor or float ``tau``)."""
    if isinstance(tau, torch.Tensor):
        return eps * torch.sqrt((tau * (1 - tau)).clamp_min(0.0))
    return eps * math.sqrt(max(tau * (1 - tau), 0.0))


def gamma_dot(tau: torch.Tensor, eps: float) -> torch.Tensor:
    """``γ̇(τ) = ε (1 − 2τ) / (2 √(τ(1−τ)))``; finite for τ in (0, 1) (training clips τ)."""
    return eps * (1 - 2 * tau) / (2 * torch.sqrt(tau * (1 - tau)))


@dataclass(frozen=True, kw_only=True)
class InterpolantParams(NetParams, TimeParams, TrainingParams, HoldoutParams, KernelParams, LocalParams):
    """Hyper-parameters of the interpolant family (the defaults of each member are below)."""

    owner = "interpolant"
    # training, network and time embedding: the TrainingParams, NetParams and TimeParams defaults
    eps: float = param(0.0, lo=0.0, hi=10.0, doc="interpolant noise level ε in γ(τ) = ε√(τ(1−τ))")
    lam: float = param(0.0, lo=0.0, hi=10.0, doc="SDE diffusion multiplier λ (0 = ODE)")
    denoiser_weight: float = param(1.0, lo=0.0, hi=100.0, doc="weight of the η loss (used when ε > 0)")
    tau_clip: float = param(1e-3, lo=0.0, hi=0.25, doc="δ: training times τ ~ U[δ, 1−δ]")
    ode_solver: str = param("heun", choices=("euler", "heun", "rk4"), doc="ODE stepper at inference")
    sde_solver: str = param("heun", choices=("euler-maruyama", "heun"), doc="SDE stepper (λ > 0)")
    steps: int = param(5, lo=1, hi=100_000, doc="integration steps over τ in [0, 1] at inference (with ode_tol "
                       "> 0: the fewest)")
    ode_tol: float = param(0.0, lo=0.0, hi=1.0, doc="ODE members: local error tolerance of step-size-controlled "
                           "Heun (RMS over the ensemble, standardised units; 0 = 'steps' equal steps)")
    ema_decay: float = param(0.0, lo=0.0, hi=0.99999, doc="EMA of weights used for transport (0 = off)")
    smoothing: float = param(0.1, lo=0.0, hi=0.9, doc="kernel bandwidth h: training targets X become "
                             "√(1−h²)X + hξ (standardised units), smoothing the empirical posterior")
    field: str = param("shared", choices=("shared", "per-coordinate", "local"), keyless_default=True,
                       doc="the fields' network: 'shared' gives all n coordinates one hidden layer; "
                           "'per-coordinate' evaluates one network per coordinate, told which by a one-hot "
                           "(n× the arithmetic; the size rule picks it where pairs are few for many inputs); "
                           "'local' one network shared by the coordinates, each reading only the state and "
                           "observations within `radius` (a model that declares positions; Lorenz-96)")
    coupling: str = param("independent", choices=("independent", "ot"), keyless_default=True,
                          doc="how a mini-batch pairs sources with targets: 'independent' draws, or 'ot', the "
                              "assignment of least squared distance (straighter paths; where the pairs are "
                              "decorrelated, a field near zero, so the map stays near the EnKF's update)")
    confine: bool = param(False, keyless_default=True,
                          doc="evaluate the field at the state clamped to the box of the forecast (widened by a "
                              "tenth of its width on each side), and for FMF keep the endpoint the velocity points "
                              "at, x + (1 - tau) b, in that box: a trajectory that strays beyond the training "
                              "points meets the network's extrapolation there, which heavy online training can "
                              "make steep enough to stall the ODE or throw the particle away")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.lam > 0 and not (self.eps > 0 and self.denoiser_weight > 0):
            raise ValueError(f"{self._owner()}: lam = {self.lam} > 0 needs eps > 0 and denoiser_weight > 0 "
                             "(the SDE drift uses the learned denoiser)")
        if self.ode_tol > 0 and self.ode_solver != "heun":
            raise ValueError(f"{self._owner()}: ode_tol > 0 controls the step of Heun; it needs ode_solver = 'heun', "
                             f"not {self.ode_solver!r}")


@dataclass(frozen=True, kw_only=True)
class FMFParams(InterpolantParams):
    """FMF: deterministic linear interpolant (ε = 0) and its ODE (λ = 0); both fixed."""

    owner = "fmf"
    eps: float = param(0.0, lo=0.0, hi=0.0, doc="fixed at 0 for FMF (use sif-ode for ε > 0)")
    lam: float = param(0.0, lo=0.0, hi=0.0, doc="fixed at 0 for FMF (use sif-sde for λ > 0)")
    # without the interpolant's noise the field is rougher: a finer tolerance and wider smoothing
    ode_tol: float = like(InterpolantParams, "ode_tol", 0.003)
    smoothing: float = like(InterpolantParams, "smoothing", 0.2)


@dataclass(frozen=True, kw_only=True)
class SIFODEParams(InterpolantParams):
    """SIF-ODE: stochastic interpolant (ε > 0), probability-flow ODE (λ = 0, fixed)."""

    owner = "sif-ode"
    eps: float = param(0.5, lo=1e-8, hi=10.0, doc="interpolant noise level ε > 0")
    lam: float = param(0.0, lo=0.0, hi=0.0, doc="fixed at 0 for SIF-ODE (use sif-sde for λ > 0)")
    ode_tol: float = like(InterpolantParams, "ode_tol", 0.01)


@dataclass(frozen=True, kw_only=True)
class SIFSDEParams(InterpolantParams):
    """SIF-SDE: stochastic interpolant (ε > 0) and the marginal-preserving SDE (λ ≥ 0)."""

    owner = "sif-sde"
    eps: float = param(0.5, lo=1e-8, hi=10.0, doc="interpolant noise level ε > 0")
    lam: float = param(1.0, lo=0.0, hi=10.0, doc="SDE diffusion multiplier λ (noise λγ(τ)dW)")


class _Fields(nn.Module):
    """One trunk on ``(x, y, emb(τ))`` with a velocity head ``b`` and an optional denoiser head ``η``.

    ``field="shared"``: the trunk and ``b`` head are a :class:`~genfilter.nn.ConditionalNet`; ``η`` is a
    second zero-initialised linear head of width n on its ``features`` (built after the trunk, so the
    trunk's initialisation does not depend on whether ``η`` exists). ``field="per-coordinate"``: a
    :class:`~genfilter.nn.CoordinatewiseNet` whose rows give ``(b_k, η_k)`` of one coordinate each.
    """

    def __init__(self, dim_x: int, dim_y: int, p: InterpolantParams, denoiser: bool, tables=None) -> None:
        super().__init__()
        self.has_eta, self.per_coordinate = denoiser, p.field in ("per-coordinate", "local")
        time = dict(time_dim=p.time_dim, time_scale=p.time_scale, time_max_period=p.time_max_period)
        if p.field == "local":
            self.body = gnn.LocalNet(*tables, dim_y, 2 if denoiser else 1, width=p.width, depth=p.depth, act=p.act,
                                     layernorm=p.layernorm, **time)
            return
        if self.per_coordinate:
            self.body = gnn.CoordinatewiseNet(dim_x, dim_y, 2 if denoiser else 1, width=p.width, depth=p.depth,
                                              act=p.act, layernorm=p.layernorm, **time)
            return
        self.body = gnn.ConditionalNet(dim_x, dim_y, dim_x, width=p.width, depth=p.depth, act=p.act,
                                       layernorm=p.layernorm, zero_out=True, **time)
        self.eta = None
        if denoiser:
            self.eta = nn.Linear(self.body.width, dim_x)
            nn.init.zeros_(self.eta.weight)
            nn.init.zeros_(self.eta.bias)

    def forward(self, x, y, tau, need_eta: bool = True):
        if self.per_coordinate:
            out = self.body(x, y, tau)
            return out[..., 0], (out[..., 1] if (need_eta and self.has_eta) else None)
        h = self.body.features(x, y, tau)
        b = self.body.head(h)
        eta = self.eta(h) if (need_eta and self.eta is not None) else None
        return b, eta


def per_coordinate_rule(base: InterpolantParams, dim_x: int, dim_y: int, n_particles: int, shared_width: int) -> dict:
    """``field="per-coordinate"`` where the pairs per input r < 1 and there are more inputs than the 15 the
    defaults were measured at, at :func:`~genfilter.filters.learned.input_width` (one network now holds n
    functions, one per row); elsewhere nothing (Lorenz-63 included).

    One shared hidden layer must carry n different functions at once, and with few pairs per input it
    cannot be widened without overfitting; a network that answers for one coordinate per row has the
    whole layer for each, and widening it then pays.
    """
    if dim_x < 2 or not few_pairs_for_many_inputs(dim_x, dim_y, n_particles):
        return {}
    return {"field": "per-coordinate", "width": input_width(base.width, dim_x, dim_y, shared_width)}


class InterpolantFilter(LearnedFilter):
    """Shared implementation of FMF / SIF-ODE / SIF-SDE (see the module docstring)."""

    Params = InterpolantParams
    online_iters_per_level = 16
    sized_widths, sized_length, sized_online = ("width",), True, True
    sized_longer = True   # a larger problem is undertrained otherwise (code-notes: longer spin-ups)
    VALIDATION_DRAWS = 512   # rows of the held-out loss (its pairs repeated with fixed draws)
    search_space = {"stage1": {**TRAINING_SPACE, "steps": int_range(3, 20), "smoothing": linear_range(0.0, 0.3),
                               "time_scale": log_range(2.0, 100.0)},
                    "stage2": ONLINE_SPACE}

    @classmethod
    def size_rule(cls, base, dim_x, dim_y, n_particles, given=frozenset()):
        """The shared rule, and per-coordinate fields where the pairs are few for many inputs
        (:func:`per_coordinate_rule`). A ``field`` the user gave takes the width the rule gives that
        field, not the width of the field the rule would have chosen."""
        rule = super().size_rule(base, dim_x, dim_y, n_particles, given)
        if base.field == "local" and "field" in given:   # its inputs are local: the written width
            rule.pop("width", None)
        elif "field" not in given:
            rule.update(per_coordinate_rule(base, dim_x, dim_y, n_particles, rule["width"]))
        elif base.field == "per-coordinate":
            rule["width"] = input_width(base.width, dim_x, dim_y, rule["width"])
        return rule

    # -- LearnedFilter pieces --------------------------------------------------------------------
    def build(self, dim_x: int, dim_y: int) -> None:
        p = self.params
        self.net = _Fields(dim_x, dim_y, p, denoiser=self._uses_denoiser(),
                           tables=self.neighbourhood_tables()).to(self.device)
        self.ema = gnn.EMA(self.net, p.ema_decay) if p.ema_decay > 0 else None

    def is_local(self) -> bool:
        """``field="local"``: the decorrelation gain is then tapered, so that u = x − K y of a coordinate
        holds only the observations its field reads."""
        return self.params.field == "local"

    def _uses_denoiser(self) -> bool:
        p = self.params
        return p.eps > 0 and (p.denoiser_weight > 0 or p.lam > 0)

    def _draws(self, x1: torch.Tensor, x0: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The random part of one loss evaluation: times τ, the interpolant noise z and the targets
        ``x1`` (paired with ``y``) kernel-smoothed (:meth:`smooth_pairs`, x alone)."""
        p = self.params
        delta, h = p.tau_clip, p.smoothing
        tau = delta + (1 - 2 * delta) * torch.rand(x1.shape[0], 1, generator=self.gen, device=self.device)
        # Z is drawn for every member (also ε = 0), so that at a fixed seed the random stream,
        # and hence the trained field, is continuous in ε (SIF -> FMF as ε -> 0).
        z = torch.randn(x1.shape, generator=self.gen, device=self.device)
        if h > 0:
            x1, _ = self.smooth_pairs(x1, y, h, 0.0)
        return x1, x0, tau, z

    def _loss(self, net, yb: torch.Tensor, x1: torch.Tensor, x0: torch.Tensor, tau: torch.Tensor,
              z: torch.Tensor) -> torch.Tensor:
        """The interpolant regression loss: velocity b (and denoiser η where ε > 0) on these draws."""
        p = self.params
        w_eta = p.denoiser_weight if self.net.has_eta else 0.0
        xt = (1 - tau) * x0 + tau * x1
        target = x1 - x0
        if p.eps > 0:
            xt = xt + gamma(tau, p.eps) * z
            target = target + gamma_dot(tau, p.eps) * z
        b, eta = net(xt, yb, tau, need_eta=w_eta > 0)
        loss = torch.mean((b - target) ** 2)
        if w_eta > 0:
            loss = loss + w_eta * torch.mean((eta - z) ** 2)
        return loss

    def fit(self, x, y, *, iters, spinup):
        p = self.params
        split = self.holdout_split(x.shape[0], spinup)
        stop = None
        if split is not None:
            fit_i, held = split
            # the held-out loss: its pairs, each with VALIDATION_DRAWS fixed source draws, times and noise
            reps = max(1, -(-self.VALIDATION_DRAWS // len(held)))
            hx, hy = x[held].repeat(reps, 1), y[held].repeat(reps, 1)
            src = fit_i[torch.randint(len(fit_i), (len(hx),), generator=self.gen, device=self.device)]
            fixed = self._draws(hx, x[src], hy)
            ema = self.ema.module if self.ema is not None else None
            stop = self.early_stopping(lambda: float(self._loss(ema or self.net, hy, *fixed)), iters, self.net, ema)
            x, y = x[fit_i], y[fit_i]
        size = min(p.batch(spinup), x.shape[0])

        def loss_fn(_k: int) -> torch.Tensor:
            i, j = gnn.independent_pairs(x.shape[0], size, self.gen)
            x1, yb, x0 = x[i], y[i], x[j]
            if p.coupling == "ot":
                x0 = x0[gnn.ot_assignment(x1, x0, i, j)]
            return self._loss(self.net, yb, *self._draws(x1, x0, yb))

        losses = gnn.fit(self.net, loss_fn, iters, p.optim(spinup), where=self.where(), step=self.step,
                         ema=self.ema, stopping=stop)
        if not losses:
            return {"loss": float("nan")}
        tail = losses[-min(len(losses), 64):]
        return {"loss": sum(tail) / len(tail), **self.stopping_log(stop)}

    def transport(self, x, y, y_obs):
        p = self.params
        net = self.ema.module if self.ema is not None else self.net
        box = None
        if p.confine:   # the training points' range (standardised), widened by a tenth on each side
            lo, hi = x.min(0).values, x.max(0).values
            box = (lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo))
        inside = (lambda xi: xi) if box is None else (lambda xi: torch.maximum(torch.minimum(xi, box[1]), box[0]))
        if p.lam == 0:
            def field(tau: float, xi: torch.Tensor) -> torch.Tensor:
                b = net(inside(xi), y_obs, tau, need_eta=False)[0]
                if box is not None and p.eps == 0:
                    # FMF: x_tau + (1 - tau) b estimates the endpoint E[x_1 | x_tau], which lies in the box
                    gap = max(1.0 - float(tau), 1e-3)
                    return (inside(xi + gap * b) - xi) / gap
                return b

            end = inside if p.eps == 0 else (lambda xi: xi)   # FMF confined: its endpoint in the box
            if p.ode_tol > 0:
                try:
                    xa, steps = odeint_adaptive(field, x, tol=p.ode_tol, min_steps=p.steps)
                except IntegrationError as exc:   # name the filter and step, as the other run-time failures do
                    raise IntegrationError(f"{self.where()}, analysis step {self.step}: {exc}") from None
                self.transport_info = {"ode_steps": steps}
                return end(xa)
            return end(odeint(field, x, steps=p.steps, method=p.ode_solver))

        lam, n_eps = p.lam, p.eps

        def drift(tau: float, xi: torch.Tensor) -> torch.Tensor:
            b, eta = net(inside(xi), y_obs, tau)
            # marginal-preserving drift b − (λ²γ/2)η (the paper's printed b + (λ²γ²/2)η is wrong)
            return b - (0.5 * lam**2 * gamma(tau, n_eps)) * eta

        def diffusion(tau: float) -> float:
            return lam * gamma(tau, n_eps)

        return sdeint(drift, diffusion, x, steps=p.steps, method=p.sde_solver, generator=self.gen)


class FMF(InterpolantFilter):
    """Flow-matching filter: ε = 0, ODE (paper ``sec:fmf``: ``eq:fmfode``, ``eq:fmfloss``, ``eq:fmfinterpolant``)."""

    name = "fmf"
    Params = FMFParams


class SIFODE(InterpolantFilter):
    """Stochastic-interpolant filter with the probability-flow ODE (paper ``sec:sif``, item 2)."""

    name = "sif-ode"
    Params = SIFODEParams
    search_space = {"stage1": {**InterpolantFilter.search_space["stage1"], "eps": log_range(0.05, 1.0)},
                    "stage2": ONLINE_SPACE}


class SIFSDE(InterpolantFilter):
    """Stochastic-interpolant filter with the corrected SDE (paper ``sec:sif``, item 3; see module doc)."""

    name = "sif-sde"
    Params = SIFSDEParams
    search_space = {"stage1": {**InterpolantFilter.search_space["stage1"], "eps": log_range(0.05, 1.0),
                               "lam": linear_range(0.2, 2.0)},
                    "stage2": ONLINE_SPACE}
