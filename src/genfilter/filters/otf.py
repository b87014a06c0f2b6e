"""Optimal transport filter (OTF, paper ``sec:otf``, ``eq:maxmin``; Al-Jarrah et al. 2024).

The analysis map ``T(x, y)`` is the conditional Brenier map from the forecast ``P_X`` to the
posterior ``P_{X|Y=y}``, found as the saddle point of the quadratic-cost semi-dual ``eq:maxmin``

    max_f min_T  J(f, T) = E_{P_XY} f(X, Y) + E_{P_X ⊗ P_Y} [ ½|T(X̄, Y) - X̄|² - f(T(X̄, Y), Y) ].

Both the critic ``f`` (scalar) and the map ``T = x + net(x, y)`` are residual networks; the map's
output layer starts at zero, so training starts from the identity. Training alternates
``map_steps`` AdamW steps on ``T`` with one step on ``f`` (with ``lr_f = critic_lr_ratio * lr_T <
lr_T``: alternating descent-ascent need not converge, a slower critic steadies it), on a fresh pairing
``(X̄, Y)`` at every step. The joint pairs are kernel-smoothed (``smoothing``): the empirical joint's
conditional at an observed ``y^i`` is the single point ``x^i``, and a map trained towards it, step after
step, shrinks ensembles to one mode. The price is a known bias: the smoothed joint's correlation is
(1 − h²) times the true one, which widens a Gaussian posterior; ``kernel="regression"``
(:meth:`~genfilter.filters.learned.LearnedFilter.smooth_pairs`) removes it.
The analysis is one network evaluation, ``x_a^i = T(x^i, y_obs)``. At the saddle ``J`` estimates
``½ E_y W₂²(P_X, P_{X|Y})`` (in standardised units); ``fit`` returns it as ``"saddle"``.

With ``members = K > 1`` (every learned filter has it, :class:`~genfilter.filters.learned.LearnedFilter`) the
filter is a committee: K independently initialised pairs of networks train on the same pairs, and each step
every particle is carried by one of them, a fresh random 1/K of the ensemble each. How a single map splits
the particles between a posterior's modes varies with its initialisation and mini-batches, independently
across members, so the mixture's weights err less; it costs K times the training.

``local=True`` localises both networks on a model that declares positions: coordinate k's displacement
reads only the state and the observations within ``radius`` (:class:`~genfilter.nn.LocalNet`), and the critic
is a sum of local terms ``f_k(x_N(k), y_N(k))``. The semi-dual over that smaller class of critics is
maximised by a map that matches each neighbourhood's joint law rather than the whole one: the localisation
of an ensemble filter, stated as a restriction of the dual.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import nn

from .. import nn as gnn
from ..params import int_range, like, linear_range, log_range, param
from .learned import (ONLINE_SPACE, TRAINING_SPACE, KernelParams, LearnedFilter, LocalMapParams, NetParams,
                      TrainingParams, few_pairs_for_many_inputs, input_width, level_rate, many_inputs)

__all__ = ["OTF", "OTFParams"]

RULE_MEMBERS = 2            # the committee where the size rule sets one (OTF.size_rule)


@dataclass(frozen=True, kw_only=True)
class OTFParams(NetParams, TrainingParams, KernelParams, LocalMapParams):
    """Hyper-parameters of OTF. ``spinup_iters``/``online_iters`` count outer iterations, each made of
    ``map_steps`` steps on the map and one on the critic; ``lr``/``online_lr`` are the map's rates.
    :class:`NetParams` sizes the map T (its ``act`` and ``layernorm`` apply to both networks)."""

    owner = "otf"
    spinup_iters: int = like(TrainingParams, "spinup_iters", 500, doc="outer iterations at the first analysis step")
    online_iters: int = like(TrainingParams, "online_iters", 32, doc="outer iterations at each later step")
    lr: float = like(TrainingParams, "lr", 3e-3, doc="spin-up learning rate of the map T")
    online_lr: float = like(TrainingParams, "online_lr", 3e-4, doc="online learning rate of the map T")
    online_schedule: str = like(TrainingParams, "online_schedule", "cosine",
                                doc="online schedule: cosine decays to zero within each step")
    grad_clip: float = like(TrainingParams, "grad_clip", 1.0, doc="gradient-norm clip per network (0 = off)")
    map_steps: int = param(4, lo=1, hi=1000, doc="map (T) steps per critic (f) step")
    critic_lr_ratio: float = param(0.5, lo=1e-4, hi=1.0, doc="lr_f / lr_T (keep below 1: a slower critic)")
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
    dense_options = ("gradient_map", "affine")   # local=True cannot take them (LocalMapParams)


class OTF(LearnedFilter):
    """Optimal transport filter: max-min of paper ``eq:maxmin`` over a critic f and a residual map T."""

    name = "otf"
    Params = OTFParams
    # a smaller online batch made the max-min noisier: OTF keeps its online batch
    sized_widths, sized_length, sized_online = ("width", "critic_width"), True, False
    sized_batch = True   # a less noisy max-min on larger problems
    online_iters_per_level = 8  # outer iterations per budget level (paper code: 16, of 15 map steps)
    search_space = {"stage1": {**TRAINING_SPACE, "spinup_iters": int_range(200, 2000, log=True),
                               "map_steps": int_range(1, 8), "critic_lr_ratio": log_range(0.1, 1.0),
                               "critic_width": int_range(32, 192, log=True), "smoothing": linear_range(0.0, 0.3)},
                    "stage2": ONLINE_SPACE}

    @classmethod
    def size_rule(cls, base, dim_x, dim_y, n_particles, given=frozenset()):
        """The shared rule, the online rate for the budget, tanh where the pairs are few for many inputs, and a
        normalised critic and a committee of two maps where the inputs are many and the pairs are not few.

        * Above the written online iterations the rate falls in proportion
          (:func:`~genfilter.filters.learned.level_rate`): a higher level buys a more precise step.
        * Where ``few_pairs_for_many_inputs``: ``act="tanh"`` for both networks, at ``input_width``. There
          the observed coordinates' posteriors are narrow against the forecast, and a saturating map
          squeezes them better than SiLU; with more pairs tanh did not pay.
        * An ``act`` the user gave takes the widths the rule gives that activation here: tanh's wider
          ones, any other the width rule's (so ``act="silu"`` alone restores the former networks).
        * Where the inputs are more than the reference's 15 and the pairs are not few (r ≥ 1):
          ``critic_layernorm`` and ``members=2`` (a committee of two maps, at twice the training).

        Measurements: ``docs/notes/code-notes.md`` (*OTF*).
        """
        rule = {**super().size_rule(base, dim_x, dim_y, n_particles, given), **level_rate(cls, base)}
        if base.local:   # local inputs do not grow with n: the written widths and form
            for key in cls.sized_widths:
                rule.pop(key, None)
            return rule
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
        if p.local:
            self._build_local(dim_y)
        elif p.gradient_map:
            self.map = GradientMap(gnn.ConditionalNet(dim_x, dim_y, 1, width=p.width, depth=p.depth, act=p.act,
                                                      layernorm=p.layernorm, zero_out=True),
                                   QuadraticForm(dim_x, dim_y) if p.affine else None).to(self.device)
        else:
            self.map = gnn.ConditionalNet(dim_x, dim_y, dim_x, width=p.width, depth=p.depth, act=p.act,
                                          layernorm=p.layernorm, zero_out=True, linear=p.affine).to(self.device)
        if not p.local:
            self.critic = gnn.ConditionalNet(dim_x, dim_y, 1, width=p.critic_width, depth=p.critic_depth,
                                             act=p.act, layernorm=p.layernorm or p.critic_layernorm, zero_out=True,
                                             linear=p.affine).to(self.device)
        self.quadratic = QuadraticForm(dim_x, dim_y).to(self.device) if p.affine else None
        self.map_ema = gnn.EMA(self.map, p.ema_decay, warmup=True) if p.ema_decay > 0 else None

    def _build_local(self, dim_y: int) -> None:
        """A displacement whose coordinate k reads its neighbourhood, and a critic that sums local terms."""
        p = self.params
        tables = self.neighbourhood_tables()
        self.map = gnn.LocalField(gnn.LocalNet(*tables, dim_y, 1, width=p.width, depth=p.depth, act=p.act,
                                           layernorm=p.layernorm)).to(self.device)
        self.critic = gnn.LocalField(gnn.LocalNet(*tables, dim_y, 1, width=p.critic_width, depth=p.critic_depth,
                                              act=p.act, layernorm=p.layernorm or p.critic_layernorm),
                                 summed=True).to(self.device)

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

