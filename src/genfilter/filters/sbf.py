"""SBF: the Schrödinger-bridge filter (paper ``sec:sbf``, min-energy drift ``eq:sbfcontrol``).

A conditional Schrödinger bridge over the state only: reference ``g dW`` on ``x`` over
``tau in [0, 1]`` with ``y`` frozen as a network input. Boundary ``tau = 0`` is the joint law
``P_{XY}`` (pairs ``(X^i, Y^i)``), boundary ``tau = 1`` the independent law ``P_X ⊗ P_Y``
(pairs ``(X^σ(i), Y^i)``). Because ``y`` never moves, the joint bridge is the family of per-``y``
bridges from ``P_{X|Y=y}`` to ``P_X``, so running the backward SDE from a forecast particle at
``y_obs`` samples the posterior.

The forward policy ``Z`` and backward policy ``Ẑ`` are trained alternately as in SB-FBSDE
(Chen, Liu & Theodorou 2022, the alternate scheme, eqs. 18-19): simulate trajectories under the
frozen (EMA) policy of one direction, then fit the other by implicit score matching (its minimiser
is the time reversal of the simulated chain). Each such half-step is one IPF half-iteration, so
several are needed from scratch: the first, with ``Z ≡ 0``, reverses plain diffusion and is biased.
The discretisation is :class:`SchrodingerBridge`'s.

Kernel smoothing (``smoothing`` h): each IPF stage simulates from a fresh smoothed copy
``√(1−h²)(X, Y) + hξ`` of the standardised pairs, as OTF trains on; unsmoothed, the bridge follows the
empirical joint and the sign-symmetric modes of a Lorenz-63 ensemble drift apart. The price is a wider
Gaussian posterior, unless ``kernel="regression"``. Decorrelated pairs (``decorrelate``) run at the
weaker diffusion ``DECORRELATED_G`` unless ``g`` is given. Measurements: ``docs/notes/code-notes.md``
(*SBF*). Divergence: exact for ``dim_x <= exact_div_max_dim``, Hutchinson (Rademacher probes) above,
both from :meth:`genfilter.nn.ConditionalNet.value_and_divergence` (first-order autograd only).

``local=True`` gives both policies local inputs (:class:`~genfilter.nn.LocalField`): coordinate k's drift
reads only the state and observations within ``radius``, so its divergence is one forward-mode tangent per
row, exact at any n; with ``decorrelate=True`` the gain is tapered to the neighbourhood.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import nn

from ..nn import EMA, ConditionalNet, LocalField, LocalNet, OptimConfig, derangement, fit as fit_module
from ..params import int_range, like, log_range, param
from .learned import (ONLINE_SPACE, TRAINING_SPACE, KernelParams, LearnedFilter, LocalMapParams, NetParams,
                      TimeParams, TrainingParams)

__all__ = ["SBF", "SBFParams", "SchrodingerBridge", "DECORRELATED_G"]

# The reference diffusion of a bridge between decorrelated pairs u = x − K y (``decorrelate``), where
# g is not given. Such pairs look jointly Gaussian, so u is nearly independent of y and the bridge's
# two ends (the posterior of u and its prior) share one law: the exact bridge then barely moves a
# particle, and the reference noise is what the learned drifts must undo. Raw pairs keep g.
DECORRELATED_G = 0.3


@dataclass(frozen=True, kw_only=True)
class SBFParams(NetParams, TimeParams, TrainingParams, KernelParams, LocalMapParams):
    """Hyper-parameters of SBF; the architecture (both policies alike) is :class:`NetParams`."""

    owner = "sbf"
    # training budget: counted in gradient steps per direction per IPF stage
    spinup_iters: int = like(TrainingParams, "spinup_iters", 300,
                             doc="gradient steps per policy in each spin-up IPF stage")
    online_iters: int = like(TrainingParams, "online_iters", 64,
                             doc="gradient steps per policy in each online IPF stage (0 = frozen)")
    spinup_stages: int = param(4, lo=1, hi=100, doc="IPF stages at the first analysis step")
    online_stages: int = param(1, lo=1, hi=100, doc="IPF stages at each later analysis step")
    lr: float = like(TrainingParams, "lr", 3e-3)
    online_lr: float = like(TrainingParams, "online_lr", 1e-3)
    batch_size: int = like(TrainingParams, "batch_size", 32,
                           doc="trajectories per gradient step (x all K time rows)")
    # the K midpoint labels on unit time get distinct features at these frequencies
    time_max_period: float = like(TimeParams, "time_max_period", 20.0)
    # bridge
    affine: bool = param(False, doc="an affine path in both policies (zero at start), the form of the "
                                    "Gaussian bridge's drifts")
    g: float = param(1.0, lo=1e-3, hi=100.0, doc="reference diffusion g (standardised units per unit tau); "
                                                 "not given, a bridge of decorrelated pairs runs at DECORRELATED_G")
    steps: int = param(20, lo=1, hi=1000, doc="Euler-Maruyama steps K on tau in [0, 1]")
    grid_power: float = param(1.5, lo=1.0, hi=4.0, doc="time grid tau_j = (j/K)^power (1 = uniform)")
    max_trajectories: int = param(4096, lo=2, hi=10**7,
                                  doc="trajectories simulated per half-step (capped at N)")
    ema_decay: float = param(0.99, lo=0.0, hi=0.99999, doc="EMA decay of the sampling policies (0 = off)")
    smoothing: float = param(0.15, lo=0.0, hi=0.9, doc="kernel bandwidth h of the joint pairs: (X, Y) become "
                             "√(1−h²)(X, Y) + hξ (standardised units) before each half-step's simulation")
    confine: bool = param(True, doc="keep the backward chain, at each grid time, inside the box of the forward "
                                    "chain simulated from the joint pairs (the analysis stays in the forecast's range)")
    exact_div_max_dim: int = param(4, lo=0, hi=10**4,
                                   doc="exact divergence up to this state dimension, Hutchinson above")
    hutchinson_probes: int = param(1, lo=1, hi=1000, doc="Rademacher probes per row above that dimension")


# -- the bridge trainer -----------------------------------------------------------------------

class SchrodingerBridge:
    """Two policies on a fixed grid, their simulators and the alternating (IPF) trainer.

    K Euler-Maruyama steps on the grid ``τ_j = (j/K)^grid_power``, interval ``j`` of length ``Δ_j``
    labelled by its midpoint ``s_j``: forward ``X_{j+1} = X_j + g Z(s_j, X_j) Δ_j + g √Δ_j ξ``, backward
    ``X_j = X_{j+1} + g Ẑ(s_j, X_{j+1}) Δ_j + g √Δ_j ξ``. The grid is finer near ``τ = 0``, where the Euler
    reverse kernel's fixed variance ``g² Δ_j`` inflates the analysis spread most. The exact reverse-kernel
    mean gives ``Ẑ(s_j, x) = g ∇log p_{j+1}(x) − E[Z(s_j, X_j) | X_{j+1} = x]``, so the loss
    ``E sum_j Δτ [½|Ẑ|² + g ∇·Ẑ + Zᵀ Ẑ]`` pairs each point with the drift used in its simulated step
    (stored), and both policies are queried only at the K labels they were trained on.

    ``y`` may have zero columns (an unconditional bridge, used by the tests on Gaussian
    boundaries). Tensors live on ``device``; all randomness comes from ``gen``.
    """

    def __init__(self, dim_x: int, dim_y: int, p: SBFParams, *, device: str, gen: torch.Generator,
                 tables=None) -> None:
        self.p, self.device, self.gen = p, device, gen
        self.batch = p.batch_size   # trajectories per gradient step; SBF.fit sets it per regime
        self.dim_x, self.dim_y = dim_x, dim_y
        self.K, self.g = p.steps, p.g
        time = dict(time_dim=p.time_dim, time_scale=p.time_scale, time_max_period=p.time_max_period)

        def policy() -> nn.Module:
            if tables is not None:   # local drifts (``local``): (x_table, y_table) of the neighbourhoods
                return LocalField(LocalNet(*tables, dim_y, 1, width=p.width, depth=p.depth, act=p.act,
                                           layernorm=p.layernorm, **time)).to(device)
            return ConditionalNet(dim_x, dim_y, dim_x, width=p.width, depth=p.depth, act=p.act,
                                  layernorm=p.layernorm, zero_out=True, linear=p.affine, **time).to(device)

        self.fwd, self.bwd = policy(), policy()                 # Z and Ẑ, both start at zero
        self.ema_fwd = EMA(self.fwd, p.ema_decay, warmup=True) if p.ema_decay > 0 else None
        self.ema_bwd = EMA(self.bwd, p.ema_decay, warmup=True) if p.ema_decay > 0 else None
        # grid tau_j = (j/K)^power: finer near tau = 0, where the posterior side is narrow and the
        # Euler reverse kernel's fixed variance g^2 Δ errs most (it inflates the analysis spread)
        grid = (torch.arange(self.K + 1, dtype=torch.float64) / self.K) ** p.grid_power
        self.taus = grid.to(device=device, dtype=torch.float32)
        self.dts = (grid[1:] - grid[:-1]).tolist()
        self.labels = (0.5 * (grid[1:] + grid[:-1])).to(device=device, dtype=torch.float32)
        self.exact_div = dim_x <= p.exact_div_max_dim or tables is not None   # a local divergence is exact
        self.trained_fwd = False   # Z is still identically zero: its simulation needs no net
        self.trained_bwd = False
        # per label j, the box [lo, hi] (K, n) of the points each policy was last fitted on; a
        # policy is evaluated at the state clamped to it (see _query)
        self.box_fwd: tuple[torch.Tensor, torch.Tensor] | None = None
        self.box_bwd: tuple[torch.Tensor, torch.Tensor] | None = None
        # per grid time tau_j, the box (K+1, n) of the forward chain last simulated from the joint
        # pairs: the backward chain (the analysis) is kept inside it (see simulate_backward)
        self.box_states: tuple[torch.Tensor, torch.Tensor] | None = None

    def sampler(self, forward: bool) -> nn.Module:
        """The weights used to simulate: EMA copies when enabled."""
        ema, net = (self.ema_fwd, self.fwd) if forward else (self.ema_bwd, self.bwd)
        return ema.module if ema is not None else net

    def _step(self, x: torch.Tensor, z: torch.Tensor, j: int) -> torch.Tensor:
        """One Euler-Maruyama step over interval j with drift g z (either direction)."""
        dt = self.dts[j]
        noise = torch.randn(x.shape, generator=self.gen, device=self.device)
        return x + (self.g * dt) * z + (self.g * dt ** 0.5) * noise

    def _query(self, net: nn.Module, box, x: torch.Tensor, y: torch.Tensor, j: int) -> torch.Tensor:
        """The policy's drift at label j, evaluated at ``x`` clamped to the box of its training points.

        Inside the box nothing changes. Outside, a network's extrapolation can point outwards and
        grow with the distance, and a chain that strays there runs away: Lorenz-63, N = 100, a
        particle at 1.6 forecast std went to 72 in one analysis, its drift growing from 2 to 490
        (seed 2, step 3). Clamped, the drift stays within the values it was trained on.
        """
        if box is not None:
            x = x.clamp(box[0][j], box[1][j])
        return net(x, y, self.labels[j])

    @staticmethod
    def _box(pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-label coordinate-wise range (K, n) of query points (K, M, n)."""
        return pts.amin(1), pts.amax(1)

    @torch.no_grad()
    def simulate_forward(self, x0: torch.Tensor, y: torch.Tensor):
        """Forward chain from ``x0`` (tau = 0): states (K+1, M, n) and drifts Z(s_j, X_j) (K, M, n)."""
        net = self.sampler(True)
        xs, zs, x = [x0], [], x0
        for j in range(self.K):
            z = self._query(net, self.box_fwd, x, y, j) if self.trained_fwd else torch.zeros_like(x)
            x = self._step(x, z, j)
            xs.append(x)
            zs.append(z)
        return torch.stack(xs), torch.stack(zs)

    @torch.no_grad()
    def simulate_backward(self, x1: torch.Tensor, y: torch.Tensor):
        """Backward chain from ``x1`` (tau = 1): states (K+1, M, n) indexed by tau_j and drifts
        Ẑ(s_j, X_{j+1}) (K, M, n) indexed by interval."""
        net = self.sampler(False)
        xs, zs, x = [None] * (self.K + 1), [None] * self.K, x1
        xs[self.K] = x1
        for j in reversed(range(self.K)):
            z = self._query(net, self.box_bwd, x, y, j)
            x = self._step(x, z, j)
            if self.p.confine and self.box_states is not None:
                x = x.clamp(self.box_states[0][j], self.box_states[1][j])
            xs[j], zs[j] = x, z
        return torch.stack(xs), torch.stack(zs)

    def _loss(self, net: ConditionalNet, pts: torch.Tensor, other: torch.Tensor, y: torch.Tensor, b: int):
        """One mini-batch of ``E sum_j Δτ [½|u|² + g ∇·u + vᵀu]``: ``b`` trajectories
        × all K rows, ``pts`` (K, M, n) the query points, ``other`` (K, M, n) the stored drifts v."""
        K, M, n = pts.shape
        idx = torch.randperm(M, generator=self.gen, device=self.device)[:b]
        x = pts[:, idx].reshape(K * len(idx), n)
        v = other[:, idx].reshape(K * len(idx), n)
        yy = y[idx].unsqueeze(0).expand(K, -1, -1).reshape(K * len(idx), self.dim_y)
        tau = self.labels[:, None].expand(K, len(idx)).reshape(-1)
        probes = None
        if not self.exact_div:
            probes = torch.randint(0, 2, (x.shape[0], self.p.hutchinson_probes, n), generator=self.gen,
                                   device=self.device).to(x.dtype) * 2 - 1
        u, div = net.value_and_divergence(x, yy, tau, probes)
        # every interval weighted alike (= the Δτ-weighted sum on a uniform grid): each label is
        # its own regression, and on a graded grid Δτ weights would starve the finest steps
        return (0.5 * (u * u).sum(-1) + self.g * div + (v * u).sum(-1)).mean()

    def train_backward(self, x0: torch.Tensor, y0: torch.Tensor, iters: int, cfg: OptimConfig, *,
                       where: str, step: int) -> list[float]:
        """Half-step: simulate forward from the tau = 0 pairs under frozen Z, fit Ẑ to its reversal."""
        if iters <= 0:
            return []
        xs, zs = self.simulate_forward(x0, y0)
        # Ẑ(s_j, ·) is queried at X_{j+1}
        losses = self._fit_policy(self.bwd, self.ema_bwd, xs[1:], zs, y0, iters, cfg,
                                  where=where + " (backward policy)", step=step)
        lo, hi = self.box_states = self._box(xs)
        self.trained_bwd, self.box_bwd = True, (lo[1:], hi[1:])   # Ẑ's query points are X_1..X_K
        return losses

    def train_forward(self, x1: torch.Tensor, y1: torch.Tensor, iters: int, cfg: OptimConfig, *,
                      where: str, step: int) -> list[float]:
        """Half-step: simulate backward from the tau = 1 pairs under frozen Ẑ, fit Z to its reversal."""
        if iters <= 0:
            return []
        xs, zs = self.simulate_backward(x1, y1)
        # Z(s_j, ·) is queried at X_j
        losses = self._fit_policy(self.fwd, self.ema_fwd, xs[:-1], zs, y1, iters, cfg,
                                  where=where + " (forward policy)", step=step)
        self.trained_fwd, self.box_fwd = True, self._box(xs[:-1])
        return losses

    def _fit_policy(self, net, ema, pts, zs, y, iters, cfg, *, where: str, step: int) -> list[float]:
        """Fit ``net`` on simulated points against the other direction's drifts ``zs``."""
        b = min(self.batch, y.shape[0])
        if ema is not None:
            ema.restart()
        return fit_module(net, lambda k: self._loss(net, pts, zs, y, b), iters, cfg, where=where, step=step,
                          ema=ema)

    def sample_backward(self, x1: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Backward SDE over the full horizon tau = 1 -> 0 (the analysis map)."""
        return self.simulate_backward(x1, y)[0][0]

    def sample_forward(self, x0: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return self.simulate_forward(x0, y)[0][-1]


class SBF(LearnedFilter):
    """Schrödinger-bridge filter; hyper-parameters in :class:`SBFParams`.

    ``spinup_iters`` / ``online_iters`` count gradient steps of each policy per IPF stage. A stage
    is a forward-policy half-step then a backward-policy half-step, so every analysis follows an
    update of Ẑ; the first stage of a fresh bridge has no forward half-step (Z ≡ 0 is the start).
    """

    name = "sbf"
    Params = SBFParams
    online_iters_per_level: ClassVar[int] = 16
    # the spin-up's IPF stages need their iterations at every N (each trains on fresh simulated
    # trajectories, so the pairs are not refitted as a regression's are): the size rule sets the
    # widths, and the online rate below N = 10^3 (where the online batch makes more passes)
    sized_widths, sized_length, sized_online = ("width",), False, False
    sized_online_lr = True
    # less noisy IPF half-steps on larger problems and with more pairs, at every N: the trajectories
    # are simulated afresh, so the pairs do not cap it (trajectory_growth)
    sized_batch = "trajectories"
    search_space = {"stage1": {**TRAINING_SPACE, "batch_size": int_range(16, 128, log=True),
                               "spinup_iters": int_range(100, 600, log=True), "spinup_stages": int_range(2, 6),
                               "steps": int_range(10, 40), "g": log_range(0.3, 3.0)},
                    "stage2": {**ONLINE_SPACE, "online_batch_size": int_range(16, 128, log=True)}}

    @classmethod
    def size_rule(cls, base, dim_x, dim_y, n_particles, given=frozenset()):
        """The shared rule; local policies keep the written trajectory batch and widths, since their inputs
        do not grow with n (a 4x batch for Lorenz-96's 80 inputs made each spin-up step 10^5 rows)."""
        rule = super().size_rule(base, dim_x, dim_y, n_particles, given)
        if base.local:
            rule.pop("batch_size", None)
            rule.pop("width", None)
        return rule

    def build(self, dim_x: int, dim_y: int) -> None:
        p = self.params
        if self.decorrelated and "g" not in self.explicit:
            p = p.replace(g=DECORRELATED_G)
        self.bridge = SchrodingerBridge(dim_x, dim_y, p, device=self.device, gen=self.gen,
                                        tables=self.neighbourhood_tables())

    def fit(self, x: torch.Tensor, y: torch.Tensor, *, iters: int, spinup: bool) -> dict:
        p, br = self.params, self.bridge
        if iters <= 0:
            return {"stages": 0}
        cfg = p.optim(spinup)
        br.batch = p.batch(spinup)
        stages = p.spinup_stages if spinup else p.online_stages
        n = x.shape[0]
        m = min(n, p.max_trajectories)
        last_b, last_f = [], []
        h = p.smoothing
        for s in range(stages):
            # a fresh kernel-smoothed copy of the pairs per stage
            xs, ys = self.smooth_pairs(x, y, h, h) if h > 0 else (x, y)
            if br.trained_bwd:  # a fresh bridge starts from Z ≡ 0: no forward half-step
                sig = derangement(n, self.gen)  # tau = 1 pairs (X^σ(i), Y^i)
                keep = torch.randperm(n, generator=self.gen, device=self.device)[:m] if m < n else None
                yi = ys if keep is None else ys[keep]
                xi = xs[sig] if keep is None else xs[sig[keep]]
                last_f = br.train_forward(xi, yi, iters, cfg, where=self.where(), step=self.step)
            i = torch.randperm(n, generator=self.gen, device=self.device)[:m]  # tau = 0 pairs
            last_b = br.train_backward(xs[i], ys[i], iters, cfg, where=self.where(), step=self.step)
        return {"stages": stages, "g": br.g, "loss_backward": last_b[-1] if last_b else None,
                "loss_forward": last_f[-1] if last_f else None}

    def transport(self, x: torch.Tensor, y: torch.Tensor, y_obs: torch.Tensor) -> torch.Tensor:
        return self.bridge.sample_backward(x, y_obs.expand(x.shape[0], -1))
