"""Optimal transport filter (OTF, paper ``sec:otf``, ``eq:maxmin``; Al-Jarrah et al. 2024).

The analysis map ``T(x, y)`` is the conditional Brenier map from the forecast ``P_X`` to the
posterior ``P_{X|Y=y}``, found as the saddle point of the quadratic-cost semi-dual ``eq:maxmin``

    max_f min_T  J(f, T) = E_{P_XY} f(X, Y) + E_{P_X ⊗ P_Y} [ ½|T(X̄, Y) - X̄|² - f(T(X̄, Y), Y) ].

Both the critic ``f`` (scalar) and the map ``T = x + net(x, y)`` are residual networks; the map's
output layer starts at zero, so training starts from the identity. Training alternates
``map_steps`` AdamW steps on ``T`` with one step on ``f`` (with ``lr_f = critic_lr_ratio * lr_T <
lr_T``, notes §1.5), on a fresh independent pairing ``(X̄, Y)`` at every step. The joint pairs are
kernel-smoothed (``smoothing``, as the interpolants' targets are): the empirical joint's conditional at
an observed ``y^i`` is the single point ``x^i``, and a map trained on towards it, step after step, shrank
Lorenz-63 ensembles to one mode within 20 steps. The price is a known bias: the smoothed joint's
correlation is (1 − h²) times the true one, so a posterior with correlation ρ² between x and y has its
variance inflated by (1 − (1 − h²)² ρ²) / (1 − ρ²) (static Gaussian, ρ² = 0.8, h = 0.15: +18 %);
``kernel="regression"`` (:meth:`~genfilter.filters.learned.LearnedFilter.smooth_pairs`) removes it.
The analysis is one network evaluation, ``x_a^i = T(x^i, y_obs)``. At the saddle ``J`` estimates
``½ E_y W₂²(P_X, P_{X|Y})`` (in standardised units); ``fit`` returns it as ``"saddle"``.

With ``members = K > 1`` (every learned filter has it, :class:`~genfilter.filters.learned.LearnedFilter`) the
filter is a committee: K independently initialised pairs of networks train on the same pairs, and each step
every particle is carried by one of them, a fresh random 1/K of the ensemble each. Where a single map splits
the particles between the modes of a posterior moves from step to step with its initialisation and
mini-batches (README), and those errors of the members are independent, so the mixture's weights err less.
It costs K times the training.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import nn

from .. import nn as gnn
from ..params import int_range, like, linear_range, log_range, param
from .learned import (ONLINE_SPACE, TRAINING_SPACE, KernelParams, LearnedFilter, NetParams, TrainingParams,
                      few_pairs_for_many_inputs, input_width, level_rate, many_inputs)

__all__ = ["OTF", "OTFParams"]

RULE_MEMBERS = 2            # the committee where the size rule sets one (OTF.size_rule)


@dataclass(frozen=True, kw_only=True)
class OTFParams(NetParams, TrainingParams, KernelParams):
    """Hyper-parameters of OTF. ``spinup_iters``/``online_iters`` count outer iterations, each made of
    ``map_steps`` steps on the map and one on the critic; ``lr``/``online_lr`` are the map's rates.
    :class:`NetParams` sizes the map T (its ``act`` and ``layernorm`` apply to both networks)."""

    owner = "otf"
    spinup_iters: int = like(TrainingParams, "spinup_iters", 500, doc="outer iterations at the first analysis step")
    online_iters: int = like(TrainingParams, "online_iters", 32, doc="outer iterations at each later step")
    lr: float = like(TrainingParams, "lr", 3e-3, doc="spin-up learning rate of the map T")
    online_lr: float = like(TrainingParams, "online_lr", 3e-4, doc="online learning rate of the map T")
    online_schedule: str = like(TrainingParams, "online_schedule", "cosine",
                                doc="online schedule: cosine decays to zero within each step (issue 12)")
    grad_clip: float = like(TrainingParams, "grad_clip", 1.0, doc="gradient-norm clip per network (0 = off)")
    map_steps: int = param(4, lo=1, hi=1000, doc="map (T) steps per critic (f) step")
    critic_lr_ratio: float = param(0.5, lo=1e-4, hi=1.0, doc="lr_f / lr_T (keep below 1: notes §1.5)")
    critic_width: int = like(NetParams, "width", 64, doc="hidden width of the critic f")
    critic_depth: int = like(NetParams, "depth", 2, doc="residual blocks of the critic f")
    critic_layernorm: bool = param(False, keyless_default=True,
                                   doc="LayerNorm in the critic's blocks alone (``layernorm`` puts it in both "
                                       "networks): a better-scaled critic where the inputs are many (README)")
    ema_decay: float = param(0.0, lo=0.0, hi=0.99999, doc="the analysis uses an exponential moving average "
                                                          "of the map's weights over its training steps (0 = off)")
    gradient_map: bool = param(False, doc="T = x + ∇ₓψ(x, y) for a scalar network ψ (closed-form gradient): "
                                          "a symmetric Jacobian, as every Brenier map has")
    smoothing: float = param(0.15, lo=0.0, hi=0.9, doc="kernel bandwidth h of the joint pairs: (X, Y) become "
                             "√(1−h²)(X, Y) + hξ (standardised units), so that no pair is its own posterior "
                             "(without it the online steps collapsed Lorenz-63 ensembles)")
    affine: bool = param(False, doc="an affine path in T and a quadratic form in f (zero at start): the "
                                    "Gaussian case's exact map and critic, so the networks learn only the rest")


class OTF(LearnedFilter):
    """Optimal transport filter: max-min of paper ``eq:maxmin`` over a critic f and a residual map T."""

    name = "otf"
    Params = OTFParams
    # a smaller online batch made the max-min noisier (Lorenz-63, N = 250: 5.40 against 3.80 with the
    # written batch): OTF keeps its online batch
    sized_widths, sized_length, sized_online = ("width", "critic_width"), True, False
    sized_batch = True   # a less noisy max-min on larger problems (quadratic n = 20, N = 10^4: 0.657 -> 0.332)
    online_iters_per_level = 8  # outer iterations per budget level (paper code: 16, of 15 map steps)
    search_space = {"stage1": {**TRAINING_SPACE, "spinup_iters": int_range(200, 2000, log=True),
                               "map_steps": int_range(1, 8), "critic_lr_ratio": log_range(0.1, 1.0),
                               "critic_width": int_range(32, 192, log=True), "smoothing": linear_range(0.0, 0.3)},
                    "stage2": ONLINE_SPACE}

    @classmethod
    def size_rule(cls, base, dim_x, dim_y, n_particles, given=frozenset()):
        """The shared rule, the online rate for the budget, tanh where the pairs are few for many inputs, and a
        normalised critic and a committee of two maps where the inputs are many and the pairs are not few.

        * Above the written online iterations the rate falls in proportion, so a higher level spends its
          iterations on a more precise step, not a longer one. Quadratic n = 10, 3 seeds, mean aa-SW2
          (level 0: 0.667 at N = 10³, 1.04 at 10⁴): level 16 at the written 10⁻³ gave 0.82 and 0.83, at
          3·10⁻⁴ 0.64 and 0.55, at 10⁻⁴ 0.60 and 0.56; the rule gives 2.5·10⁻⁴.
        * Where ``few_pairs_for_many_inputs``: ``act="tanh"`` for both networks, at ``input_width``
          (the interpolants' per-coordinate width: 128 at n = 30, N = 10³; 77 at n = 12). There the
          observed coordinates' posteriors are narrow against the forecast; with SiLU the first analysis
          did not follow y at all (README), and a saturating map squeezes them better (our reading of
          these figures). Quadratic, 20 steps, mean aa-SW2, SiLU at 64 / tanh at 64 / the rule:
          N = 10³, n = 30 (seeds 0–2; EnKF 0.924) 0.844 / 0.740 / 0.713; n = 20 (seeds 0–1) 0.628 /
          0.611 / 0.539; n = 12 0.509 / 0.520 / 0.415; N = 2000, n = 30, seed 0, 0.685 / – / 0.524.
          With more pairs tanh did not pay (n = 40, N = 10⁴, seeds 0–2: 0.560 against 0.525), so SiLU
          and the width rule stay there.
        * An ``act`` the user gave takes the widths the rule gives that activation here: tanh's wider
          ones, any other the width rule's (so ``act="silu"`` alone restores the former networks).
        * Where the inputs are more than the reference's 15 and the pairs are not few (r ≥ 1):
          ``critic_layernorm``. Quadratic, 20 steps, mean aa-SW2 with / without it on the same seeds:
          N = 10⁴, n = 40 (12 seeds) 0.561 / 0.577, n = 30 (5) 0.429 / 0.483, n = 20 (11) 0.391 /
          0.414; r = 1: n = 20, N = 2000 (4) 0.454 / 0.488, n = 30, N = 3000 (3) 0.626 / 0.642; better on
          24 of the 35 runs, by a median 0.027 (the means carry OTF's occasional runs whose mode weights
          drift, with or without it). At 15 inputs it did not pay (n = 10, N = 10⁴, 3 seeds: 0.343 / 0.317), nor
          with few pairs (n = 30, N = 10³, 3 seeds: 0.813 / 0.713), so neither changes.
        * In the same regime: ``members=2``, a committee of two maps (module docstring). Quadratic, 20 steps,
          mean aa-SW2 with two members / one, same seeds: N = 10⁴, n = 40 (12 seeds) 0.464 / 0.561, n = 30 (5)
          0.361 / 0.429, n = 20 (11) 0.346 / 0.391; r = 1: n = 20, N = 2000 (4) 0.410 / 0.454, n = 30, N = 3000
          (3) 0.527 / 0.626; better on 34 of the 35 runs, at twice the training.
          At n = 10, N = 10³ (12 seeds: 0.429 / 0.455, within the noise) it does not pay its cost.
        """
        rule = {**super().size_rule(base, dim_x, dim_y, n_particles, given), **level_rate(cls, base)}
        act = base.act if "act" in given else "tanh"
        few = few_pairs_for_many_inputs(dim_x, dim_y, n_particles)
        if act == "tanh" and few:
            rule["act"] = act
            for key in cls.sized_widths:
                rule[key] = input_width(getattr(base, key), dim_x, dim_y, rule[key])
        if many_inputs(dim_x, dim_y) and not few:
            rule["critic_layernorm"] = True
            rule["members"] = RULE_MEMBERS
        return rule

    def build(self, dim_x: int, dim_y: int) -> None:
        p = self.params
        if p.gradient_map:
            self.map = GradientMap(gnn.ConditionalNet(dim_x, dim_y, 1, width=p.width, depth=p.depth, act=p.act,
                                                      layernorm=p.layernorm, zero_out=True),
                                   QuadraticForm(dim_x, dim_y) if p.affine else None).to(self.device)
        else:
            self.map = gnn.ConditionalNet(dim_x, dim_y, dim_x, width=p.width, depth=p.depth, act=p.act,
                                          layernorm=p.layernorm, zero_out=True, linear=p.affine).to(self.device)
        self.critic = gnn.ConditionalNet(dim_x, dim_y, 1, width=p.critic_width, depth=p.critic_depth,
                                         act=p.act, layernorm=p.layernorm or p.critic_layernorm, zero_out=True,
                                         linear=p.affine).to(self.device)
        self.quadratic = QuadraticForm(dim_x, dim_y).to(self.device) if p.affine else None
        self.map_ema = gnn.EMA(self.map, p.ema_decay, warmup=True) if p.ema_decay > 0 else None

    def apply_map(self, x: torch.Tensor, y: torch.Tensor, *, averaged: bool = False) -> torch.Tensor:
        """``T(x, y) = x + net(x, y)`` (standardised units); ``averaged``: the EMA weights, if kept."""
        net = self.map_ema.module if averaged and self.map_ema is not None else self.map
        return x + net(x, y)

    def potential(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """The critic ``f(x, y)`` as a vector (B,)."""
        f = self.critic(x, y).squeeze(-1)
        return f if self.quadratic is None else f + self.quadratic(x, y)

    def fit(self, x, y, *, iters, spinup):
        p = self.params
        cfg_t = p.optim(spinup)
        cfg_f = dataclasses.replace(cfg_t, lr=cfg_t.lr * p.critic_lr_ratio)
        log = {}
        if iters > 0:
            log = self._train(x, y, iters, cfg_t, cfg_f, p.batch(spinup))
        log["saddle"] = self.saddle_value(x, y)
        return log

    def _train(self, x, y, iters, cfg_t, cfg_f, batch: int) -> dict:
        p = self.params
        t_params = [q for q in self.map.parameters() if q.requires_grad]
        f_params = [q for q in self.critic.parameters() if q.requires_grad]
        if self.quadratic is not None:
            f_params += list(self.quadratic.parameters())
        opt_t, opt_f = gnn.make_optimizer(t_params, cfg_t), gnn.make_optimizer(f_params, cfg_f)
        sched_t = gnn.make_schedule(opt_t, iters * p.map_steps, cfg_t)
        sched_f = gnn.make_schedule(opt_f, iters, cfg_f)
        saddle = torch.empty(iters, device=self.device)
        where = self.where()
        if self.map_ema is not None:
            self.map_ema.restart()
        for k in range(iters):
            for _ in range(p.map_steps):
                xj, yj, xbar = self.independent_pairs(x, y, batch)
                if p.smoothing > 0:
                    xj, yj = self.smooth_pairs(xj, yj, p.smoothing, p.smoothing)
                tx = self.apply_map(xbar, yj)
                loss_t = (0.5 * (tx - xbar).pow(2).sum(-1) - self.potential(tx, yj)).mean()
                _step(opt_t, t_params, loss_t, cfg_t.grad_clip)
                sched_t.step()
                if self.map_ema is not None:
                    self.map_ema.update(self.map)
            tx = tx.detach()  # the last map step's output (one update stale), as the critic's input
            f_joint, f_map = self.potential(xj, yj).mean(), self.potential(tx, yj).mean()
            loss_f = f_map - f_joint
            _step(opt_f, f_params, loss_f, cfg_f.grad_clip)
            sched_f.step()
            saddle[k] = (0.5 * (tx - xbar).pow(2).sum(-1).mean() - loss_f).detach()
            if (k & 63) == 63 or k == iters - 1:  # check in blocks: no device sync every iteration
                gnn.check_finite(saddle[max(0, k - 63):k + 1], where, self.step, k)
        tail = saddle[-max(1, iters // 10):]
        return {"saddle_train": float(tail.mean())}

    @torch.no_grad()
    def saddle_value(self, x: torch.Tensor, y: torch.Tensor) -> float:
        """``J = E f(X,Y) - E f(T(X̄,Y),Y) + ½E|T(X̄,Y) - X̄|²`` on the whole ensemble, ``X̄ = X^σ``
        for a fresh derangement σ; at the saddle it estimates ½ E_y W₂²(P_X, P_{X|Y})."""
        xbar = x[gnn.derangement(x.shape[0], self.gen)]
        tx = self.apply_map(xbar, y)
        value = (self.potential(x, y).mean() - self.potential(tx, y).mean()
                 + 0.5 * (tx - xbar).pow(2).sum(-1).mean())
        gnn.check_finite(value, self.where(), self.step, -1)
        return float(value)

    def transport(self, x, y, y_obs):
        return self.apply_map(x, y_obs, averaged=True)


class QuadraticForm(nn.Module):
    """``½ xᵀ S x + xᵀ B y`` with S symmetric, both zero at start: the part of the critic that is
    quadratic in x. With the critic's affine path it is the exact critic of a Gaussian posterior
    (``∇ₓ f = x − T⁻¹(x, y)`` is affine when T is)."""

    def __init__(self, dim_x: int, dim_y: int) -> None:
        super().__init__()
        self.s = nn.Parameter(torch.zeros(dim_x, dim_x))
        self.b = nn.Parameter(torch.zeros(dim_x, dim_y))

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """``x · (½ S x + B y)`` (B,); one observation row is broadcast."""
        return (x * (0.5 * (x @ self._sym()) + y @ self.b.t())).sum(-1)

    def gradient(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """``∇ₓ = S x + B y`` (B, dim_x)."""
        return x @ self._sym() + y @ self.b.t()

    def _sym(self) -> torch.Tensor:
        return 0.5 * (self.s + self.s.t())


class GradientMap(nn.Module):
    """The displacement ``∇ₓψ(x, y)`` of a scalar potential ψ (a ConditionalNet, plus a
    :class:`QuadraticForm` whose gradient is the affine part), in closed form through the network's
    forward-mode tangents (:meth:`genfilter.nn.ResMLP.jvp`): first-order autograd trains it."""

    def __init__(self, potential: "gnn.ConditionalNet", quadratic: "QuadraticForm | None" = None) -> None:
        super().__init__()
        self.potential, self.quadratic = potential, quadratic

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        _, jv = self.potential.net.jvp(self.potential.inputs(x, y), None, k=x.shape[1])
        grad = jv[..., 0]
        if self.quadratic is not None:
            grad = grad + self.quadratic.gradient(x, y)
        return grad


def _step(opt: torch.optim.Optimizer, params: list[nn.Parameter], loss: torch.Tensor, clip: float) -> None:
    """One optimiser step on ``params`` only (gradients of the other network are not formed)."""
    grads = torch.autograd.grad(loss, params, allow_unused=True)  # a potential's output bias has no gradient
    for q, g in zip(params, grads):
        q.grad = g
    if clip > 0:
        nn.utils.clip_grad_norm_(params, clip)
    opt.step()

