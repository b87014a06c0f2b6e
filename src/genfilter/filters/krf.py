"""Knothe–Rosenblatt filter (KRF, paper §III-E): a monotone triangular map learned by maximum
likelihood (paper eq. 10) and the composed analysis map ``S(y_obs, .)^{-1} o S(Y^i, X^i)``
(paper eq. KRFcomposed; Spantini, Baptista & Marzouk 2022).

Map, in standardised units, component ``k = 1..n`` (each sees the whole ``y``)::

    S_k(y, x_<=k) = c_k(y, x_<k) + x_k * sum_q w_q r(g_k(y, x_<k, x_k s_q)),   r = softplus + eps

i.e. ``c_k + int_0^{x_k} r(g_k(t)) dt`` by Gauss–Legendre quadrature on [0, 1] after the
substitution ``t = x_k s``. The log-derivative in the loss is the *exact* derivative of this
discretised map (the map that is inverted), in closed form::

    dS_k/dx_k = sum_q w_q [ r(g_q) + x_k s_q sigmoid(g_q) dg/dt(x_k s_q) ],

not ``r(g(x_k))`` (the derivative of the exact integral, not of the quadrature; the paper's
code uses that and so maximises the likelihood of a map it does not invert).

One network serves every component: a residual MLP ("trunk") on
``[y, x * mask_<k, onehot(k)]`` evaluated for all k in one batched call, returning the shift
``c_k`` and the parameters ``(u, a)`` of a small head that is cheap to evaluate at many ``t``::

    g_k(t) = b + sum_j a_j tanh(u_j + v_j t)         (v shared, learned)

so the quadrature and every root-finding iteration re-evaluate only the head; the trunk runs
once per component. ``g`` is bounded in ``t``, so each ``S_k`` is linear in its far tails.

Analysis: ``z = S(Y^i, X^i)`` for every particle, then for ``k = 1..n`` the 1-D equations
``S_k(y_obs, xa_<k, xi) = z_k`` are solved for all particles at once: an expanding bracket
walked out from the particle's own ``x_k`` (far from the data a fixed-node quadrature of a
localised slope bump is not monotone, so a global bracket can hold spurious far roots), then
safeguarded Newton with bisection fallback. The head runs in float64 for ``z`` and for the
inversion (the trunk stays float32; the same evaluation is used for both), so the residual goes
far below 1e-6; a residual above ``tol`` (default 1e-6, standardised units) raises
:class:`InversionError`.

The map is identified only on the range of the training ``x_k``. Conditioned on ``y_obs`` and
an analysis ``x_<k`` where training pairs are sparse, the learned ``S_k`` can be flat (slope at
``slope_floor``) beyond that range, and a tail ``z_k`` then lands ``|dz| / eps`` away (seen:
|x| = 14 to 140 standardised on the quadratic model with n = 4, fed back into later steps through
the standardisation). A root outside ``[min_i X^i_k, max_i X^i_k]`` is therefore replaced by the
root of ``S_k`` continued linearly from the crossed bound with slope at least ``tail_slope``
(default 1, a unit-scale tail) and never further out than the learned root; roots inside the range
are unchanged (``tail_slope = 0`` restores the plain inverse).

Option ``affine=True`` first whitens ``x`` given ``y`` with the ensemble's affine KR map
``w = L^{-1}(x - K y)`` (exact for Gaussians, = EnKF at an identity network) and learns the
network on ``w``; it is better on linear-Gaussian models but worse on the bimodal quadratic
benchmark, so it is off by default.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..nn import ResMLP
from ..nn import fit as nn_fit
from ..params import param
from .base import NonFiniteError
from .learned import LearnedFilter, TrainingParams

__all__ = ["KRF", "InversionError", "KRFParams", "MonotoneTriangularMap"]


class InversionError(RuntimeError):
    """The triangular map could not be inverted to the required residual."""


@dataclass(frozen=True, kw_only=True)
class KRFParams(TrainingParams):
    owner = "krf"
    width: int = param(64, lo=4, hi=4096, doc="trunk width (shared over components)")
    depth: int = param(2, lo=0, hi=16, doc="residual blocks of the trunk")
    head_width: int = param(32, lo=1, hi=1024, doc="tanh units of the slope head g_k(t)")
    quad_nodes: int = param(8, lo=1, hi=128, doc="Gauss-Legendre nodes of the integral over [0, x_k]")
    slope_floor: float = param(1e-2, lo=1e-6, hi=1.0, doc="eps added to softplus(g): minimum slope")
    act: str = param("silu", choices=("silu", "tanh", "gelu", "elu", "relu"), doc="trunk activation")
    newton_iters: int = param(100, lo=1, hi=10_000, doc="maximum safeguarded-Newton iterations")
    tail_slope: float = param(1.0, lo=0.0, hi=1e3,
                              doc="minimum slope of the linear continuation of S_k beyond the training x_k "
                                  "in the inversion (0 = off: the learned map everywhere)")
    tol: float = param(1e-6, lo=1e-14, hi=1e-2, doc="maximum allowed inversion residual (standardised)")
    affine: bool = param(False, doc="whiten x given y by the ensemble's affine KR map (EnKF part) first")
    train_noise: float = param(0.0, lo=0.0, hi=1.0,
                               doc="std of Gaussian jitter added to standardised (x, y) in training batches")
    # shipped defaults (chosen by measurement on the quadratic benchmark, see module report)
    spinup_iters: int = param(2000, lo=0, hi=10**7, doc="optimizer iterations at the first analysis step")
    online_iters: int = param(64, lo=0, hi=10**7, doc="optimizer iterations at each later step (warm start)")
    lr: float = param(1e-3, lo=1e-8, hi=1.0, doc="spin-up learning rate")
    online_lr: float = param(3e-4, lo=1e-8, hi=1.0, doc="online learning rate")
    batch_size: int = param(256, lo=2, hi=10**6, doc="mini-batch size (capped at N)")


class MonotoneTriangularMap(nn.Module):
    """``S(y, x)``: n monotone components sharing one masked trunk (see the module docstring)."""

    def __init__(self, dim_x: int, dim_y: int, *, width: int = 64, depth: int = 2, head_width: int = 32,
                 quad_nodes: int = 8, slope_floor: float = 1e-2, act: str = "silu") -> None:
        super().__init__()
        self.n, self.m, self.h, self.eps = dim_x, dim_y, head_width, float(slope_floor)
        self.trunk = ResMLP(dim_y + 2 * dim_x, 1 + 2 * head_width, width=width, depth=depth, act=act,
                            zero_out=True)
        # shared t-slopes of the head, spread so the tanh units cover standardised t in [-4, 4]
        self.v = nn.Parameter(torch.linspace(-2.0, 2.0, head_width) + 0.1 * torch.randn(head_width))
        # bias so that r(g) = 1 at initialisation: S starts as the identity of standardised x
        self.b = nn.Parameter(torch.tensor(math.log(math.expm1(1.0 - self.eps))))
        s, w = np.polynomial.legendre.leggauss(quad_nodes)
        self.register_buffer("s", torch.tensor((s + 1) / 2, dtype=torch.float32))
        self.register_buffer("w", torch.tensor(w / 2, dtype=torch.float32))
        self.register_buffer("mask", torch.tril(torch.ones(dim_x, dim_x), diagonal=-1))  # mask[k, j] = j < k
        self.register_buffer("onehot", torch.eye(dim_x))

    # -- trunk: one call for all (particle, component) pairs ---------------------------------------
    def context(self, y: torch.Tensor, x: torch.Tensor, k: int | None = None):
        """Trunk outputs ``(c, u, a)`` for components ``k`` (all if None) given ``x_<k`` and ``y``.

        Shapes: all components -> (B, n), (B, n, H), (B, n, H); one k -> (B,), (B, H), (B, H).
        """
        B = x.shape[0]
        wdt = self.trunk.inp.weight.dtype  # the trunk runs in its own precision (float32 by default)
        x, y = x.to(wdt), y.to(wdt)
        if y.shape[0] != B:
            y = y.expand(B, -1)
        if k is None:
            inp = torch.cat([y[:, None, :].expand(B, self.n, self.m), x[:, None, :] * self.mask,
                             self.onehot.expand(B, self.n, self.n)], dim=-1)
        else:
            inp = torch.cat([y, x * self.mask[k], self.onehot[k].expand(B, self.n)], dim=-1)
        out = self.trunk(inp)
        return out[..., 0], out[..., 1:1 + self.h], out[..., 1 + self.h:]

    # -- head: the integral part and its exact x-derivative ---------------------------------------
    def integral(self, u: torch.Tensor, a: torch.Tensor, xk: torch.Tensor, derivative: bool = True):
        """``x_k sum_q w_q r(g(x_k s_q))`` and its exact derivative in ``x_k``; dtype follows ``u``.

        ``u, a``: (..., H); ``xk``: (...). Returns two tensors of shape (...). The sums over the
        tanh units are contractions (einsum), and without autograd the (..., Q, H) buffer is reused in
        place: this evaluation is the inner loop of the inversion.
        """
        dt = u.dtype
        s, w, v, b = self.s.to(dt), self.w.to(dt), self.v.to(dt), self.b.to(dt)
        t = xk[..., None] * s                                        # (..., Q)
        pre = torch.addcmul(u[..., None, :], t[..., None], v)        # u_j + v_j t, (..., Q, H)
        inplace = not torch.is_grad_enabled()
        th = pre.tanh_() if inplace else torch.tanh(pre)
        g = b + torch.einsum("...qh,...h->...q", th, a)            # (..., Q)
        r = F.softplus(g) + self.eps
        val = xk * (r * w).sum(-1)
        if not derivative:
            return val, None
        av = a * v
        th2 = th.square_() if inplace else th * th
        g_t = av.sum(-1, keepdim=True) - torch.einsum("...qh,...h->...q", th2, av)  # dg/dt at the nodes
        der = (w * (r + t * torch.sigmoid(g) * g_t)).sum(-1)         # d/dx [x sum_q w_q r(g(x s_q))]
        return val, der

    def forward(self, y: torch.Tensor, x: torch.Tensor, head_dtype: torch.dtype | None = None):
        """``S(y, x)`` (B, n) and ``dS_k/dx_k`` (B, n) of the discretised map."""
        c, u, a = self.context(y, x)
        if head_dtype is not None:
            c, u, a, x = c.to(head_dtype), u.to(head_dtype), a.to(head_dtype), x.to(head_dtype)
        val, der = self.integral(u, a, x)
        return c + val, der

    def nll(self, y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Paper eq. (10): ``mean[ |S|^2 / 2 - sum_k log dS_k/dx_k ]`` on a mini-batch."""
        z, der = self(y, x)
        # the discretised map is monotone wherever it is trained, but clamp so that a rare
        # non-monotone point gives a large finite penalty instead of NaN
        return (0.5 * (z * z).sum(-1) - torch.log(der.clamp_min(1e-12)).sum(-1)).mean()

    # -- inversion --------------------------------------------------------------------------------
    def _solve(self, u, a, zk, x0, width0, goal, max_iter):
        """Vectorised root of ``integral(u, a, xi) = zk`` near ``x0``, in the dtype of ``u``.

        Expanding bracket from ``x0`` (first step ``width0``, doubling) towards the root, then
        safeguarded Newton: a Newton step is taken while it stays inside the bracket and the
        previous Newton step halved ``|f|``; otherwise bisection. Each pass evaluates only the
        particles still open (most close within two or three). Returns ``(xi, slope, iterations,
        walk)``, ``slope`` the derivative at each particle's last Newton evaluation.
        """
        def f(idx, xi):
            return self.integral(u[idx], a[idx], xi, derivative=False)[0] - zk[idx]

        everyone = torch.arange(zk.shape[0], device=zk.device)
        f0 = f(everyone, x0)
        lo, hi, flo, fhi = x0.clone(), x0.clone(), f0.clone(), f0.clone()
        width = width0.clone()
        act = everyone[f0 != 0]
        walk = 0
        while act.numel():
            walk += 1
            if walk > 200:
                raise InversionError("KRF inversion: no bracket found within 200 doublings")
            up = f0[act] < 0
            l, h, fl, fh = lo[act], hi[act], flo[act], fhi[act]
            cand = torch.where(up, h + width[act], l - width[act])
            fc = f(act, cand)
            # moving up: the old hi becomes lo; moving down: the old lo becomes hi
            l, h = torch.where(up, h, cand), torch.where(up, cand, l)
            fl, fh = torch.where(up, fh, fc), torch.where(up, fc, fl)
            lo[act], hi[act], flo[act], fhi[act] = l, h, fl, fh
            width[act] = 2 * width[act]
            act = act[~((fl <= 0) & (fh >= 0))]
        span = fhi - flo  # start from the regula-falsi point of the bracket
        xi = torch.where(span > 0, lo - flo * (hi - lo) / torch.where(span > 0, span, 1.0), x0)
        prev = torch.full_like(zk, math.inf)
        took_newton = torch.zeros_like(zk, dtype=torch.bool)
        tiny = 4 * torch.finfo(zk.dtype).eps
        slope = torch.zeros_like(zk)
        act, it = everyone, 0
        for it in range(1, max_iter + 1):
            x = xi[act]
            val, der = self.integral(u[act], a[act], x)
            slope[act] = der
            fx = val - zk[act]
            res = fx.abs()
            done = res <= goal[act]
            l, h = torch.where(fx < 0, x, lo[act]), torch.where(fx > 0, x, hi[act])
            newton = x - fx / der
            ok = (der > 0) & (newton > l) & (newton < h) & (~took_newton[act] | (res <= 0.5 * prev[act]))
            x = torch.where(done, x, torch.where(ok, newton, 0.5 * (l + h)))
            lo[act], hi[act], xi[act], prev[act], took_newton[act] = l, h, x, res, ok
            act = act[~done & ((h - l) > tiny * (1.0 + x.abs()))]
            if not act.numel():
                break
        return xi, slope, it, walk

    @torch.no_grad()
    def invert(self, y_obs: torch.Tensor, z: torch.Tensor, x_init: torch.Tensor | None = None, *,
               max_iter: int = 100, tol: float = 1e-6, bounds: tuple[torch.Tensor, torch.Tensor] | None = None,
               tail_slope: float = 1.0) -> tuple[torch.Tensor, dict]:
        """Solve ``S(y_obs, xa) = z`` (float64 ``z`` of shape (N, n)) one coordinate at a time.

        Per coordinate, for all particles at once: :meth:`_solve` from ``x_init[:, k]`` (default
        0) with the head in float32 to ~1e-5, then polished by the same solver in float64 from
        that point (a bracket of width ~1e-5 and one or two Newton steps). Walking out from a
        start inside the data finds the root of the region where the map was trained (far
        outside it the fixed-node quadrature of a localised slope bump need not stay monotone);
        the walk ends by ``|xi| = |z_k - c_k| / eps`` at the latest (``|S_k - c_k| >= eps |xi|``).
        Raises :class:`InversionError` if the largest float64 residual exceeds ``tol``.

        ``bounds = (lo, hi)`` (each (n,)): the range of the training ``x_k``, the only place where
        the map is identified. A root that falls outside it is replaced by the root of the learned
        ``S_k`` continued linearly from the bound it crossed, with slope
        ``max(dS_k/dx_k(bound), tail_slope)`` (closed form). Without this, a conditional map that
        is flat (slope near ``slope_floor``) beyond the data sends a tail ``z_k`` tens or hundreds
        of units away (``|dx| = |dz| / eps``); roots inside the range are unchanged.
        """
        N = z.shape[0]
        dt = torch.float64
        xa = torch.zeros(N, self.n, dtype=torch.float32, device=z.device)
        xa64 = torch.zeros(N, self.n, dtype=dt, device=z.device)
        iters, walks, tails, worst = [], [], [], 0.0
        for k in range(self.n):
            c, u, a = self.context(y_obs, xa, k)
            zk = z[:, k] - c.to(dt)
            x0 = torch.zeros_like(zk) if x_init is None else x_init[:, k].to(dt)
            xi, info = self._invert_1d(u, a, zk, x0, max_iter, tol, k)
            out = None
            if bounds is not None:
                xi, out = self._tails(u, a, zk, xi, float(bounds[0][k]), float(bounds[1][k]), tail_slope)
            (it1, it2), (w1, w2), resid = info
            worst = max(worst, resid)
            iters.append((it1, it2))
            walks.append((w1, w2))
            tails.append(0 if out is None else int(out.sum()))
            xa64[:, k] = xi
            xa[:, k] = xi.to(torch.float32)
        return xa64, {"inversion_iters": iters, "bracket_steps": walks, "tail_particles": tails,
                      "inversion_residual": worst}

    def _tails(self, u, a, zk, xi, lo: float, hi: float, tail_slope: float):
        """Replace roots ``xi`` outside ``[lo, hi]`` by those of the linear continuation (float64 head).

        The continuation beyond a bound has value ``S_k(bound)`` and slope
        ``max(dS_k/dx_k(bound), tail_slope)``; ``zk`` is already shifted by ``c_k``. The new root
        lies between the bound and the learned root (a learned map steeper than the continuation
        keeps its root; one that puts the root outside while the continuation's is inside, i.e.
        is not monotone there, gives the bound). Returns ``(xi, out)``, ``out`` marking the
        particles that were outside.
        """
        below, above = xi < lo, xi > hi
        out = below | above
        if not bool(out.any()):
            return xi, out
        dt = torch.float64
        end = torch.where(below[out], torch.tensor(lo, dtype=dt, device=xi.device),
                          torch.tensor(hi, dtype=dt, device=xi.device))
        val, der = self.integral(u[out].to(dt), a[out].to(dt), end)
        step = (zk[out] - val) / der.clamp_min(tail_slope)
        # on the crossed side, and never further out than the learned map's own root
        learned = xi[out] - end
        sign = torch.sign(learned)
        step = sign * torch.minimum((sign * step).clamp_min(0.0), learned.abs())
        return xi.masked_scatter(out, end + step), out

    def _invert_1d(self, u, a, zk, x0, max_iter: int, tol: float, k: int):
        """Coarse float32 solve then float64 polish of ``integral(u, a, xi) = zk`` (coordinate ``k``)."""
        dt = torch.float64
        N = zk.shape[0]
        if N == 0:
            return zk.clone(), ((0, 0), (0, 0), 0.0)
        # coarse solve with a float32 head (cheap), then float64 polish of the same map: chord
        # steps with the float32 slope, re-evaluating only the particles above the goal
        z32 = zk.float()
        xi32, slope, it1, w1 = self._solve(u.float(), a.float(), z32, x0.float(), torch.full_like(z32, 0.5),
                                           1e-5 * (1 + z32.abs()), max_iter)
        u64, a64 = u.to(dt), a.to(dt)
        goal = torch.clamp((1.0 + zk.abs()) * 1e-9, max=0.01 * tol)
        xi, slope, it2, w2 = xi32.to(dt), slope.to(dt), 0, 0
        fx = self.integral(u64, a64, xi, derivative=False)[0] - zk
        act = torch.nonzero(fx.abs() > goal).squeeze(-1)
        while it2 < 3 and act.numel():
            it2 += 1
            xs = xi[act] - torch.where(slope[act] > 0, fx[act] / slope[act], torch.zeros_like(fx[act]))
            xi[act] = xs
            fx[act] = self.integral(u64[act], a64[act], xs, derivative=False)[0] - zk[act]
            act = act[fx[act].abs() > goal[act]]
        if act.numel():  # rare: full float64 safeguarded solve for the particles left over
            xb, _, it3, w2 = self._solve(u64[act], a64[act], zk[act], xi[act], 1e-5 * (1 + xi[act].abs()),
                                         goal[act], max_iter)
            xi[act] = xb
            it2 += it3
            fx[act] = self.integral(u64[act], a64[act], xb, derivative=False)[0] - zk[act]
        resid = float(fx.abs().max()) if N else 0.0
        if not resid < tol:
            raise InversionError(f"KRF inversion of coordinate {k + 1}: residual {resid:.3g} >= {tol:g} "
                                 f"after {it1}+{it2} Newton/bisection iterations (standardised units)")
        return xi, ((it1, it2), (w1, w2), resid)


class KRF(LearnedFilter):
    """Knothe–Rosenblatt filter: learned monotone triangular map, composed-map analysis."""

    name = "krf"
    Params = KRFParams
    online_iters_per_level = 16

    def build(self, dim_x: int, dim_y: int) -> None:
        p = self.params
        self.net = MonotoneTriangularMap(dim_x, dim_y, width=p.width, depth=p.depth, head_width=p.head_width,
                                         quad_nodes=p.quad_nodes, slope_floor=p.slope_floor,
                                         act=p.act).to(self.device)

    def _affine(self, x: torch.Tensor, y: torch.Tensor) -> None:
        """The ensemble's affine KR map ``w = L^{-1}(x - K y)`` (lower-triangular in x).

        ``K = C_xy C_yy^{-1}`` and ``L L^T = C_xx - K C_yx`` from the standardised pairs: the exact
        KR map of a Gaussian joint (notes §5.4), so the network only learns the non-Gaussian
        remainder, which changes little from one analysis step to the next; with the network at
        its identity initialisation the analysis is exactly the stochastic EnKF.
        """
        n, m = x.shape[1], y.shape[1]
        if not self.params.affine:
            self.K = torch.zeros(n, m, dtype=torch.float64, device=self.device)
            self.L = torch.eye(n, dtype=torch.float64, device=self.device)
            return
        xd, yd = x.double() - x.double().mean(0), y.double() - y.double().mean(0)
        N = x.shape[0]
        cxx, cxy, cyy = xd.T @ xd / (N - 1), xd.T @ yd / (N - 1), yd.T @ yd / (N - 1)
        cyy = cyy + 1e-9 * torch.trace(cyy) / m * torch.eye(m, dtype=torch.float64, device=self.device)
        K = torch.linalg.solve(cyy, cxy.T).T
        P = cxx - K @ cxy.T
        P = 0.5 * (P + P.T) + 1e-6 * torch.eye(n, dtype=torch.float64, device=self.device)
        self.K, self.L = K, torch.linalg.cholesky(P)

    def _whiten(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """``w = L^{-1}(x - K y)`` in float64 (rows are particles)."""
        r = x.double() - y.double() @ self.K.T
        return torch.linalg.solve_triangular(self.L, r.T, upper=False).T

    def fit(self, x: torch.Tensor, y: torch.Tensor, *, iters: int, spinup: bool) -> dict:
        p = self.params
        n = x.shape[0]
        self._affine(x, y)
        w = self._whiten(x, y).to(x.dtype)

        def loss_fn(_k: int) -> torch.Tensor:
            i = self.batch_indices(n, p.batch_size)
            wb, yb = w[i], y[i]
            if p.train_noise > 0:  # kernel-smoothed empirical joint: a smoother map, less degeneracy
                wb = wb + p.train_noise * torch.randn(wb.shape, generator=self.gen, device=self.device)
                yb = yb + p.train_noise * torch.randn(yb.shape, generator=self.gen, device=self.device)
            return self.net.nll(yb, wb)

        self.net.train()
        losses = nn_fit(self.net, loss_fn, iters, p.optim(spinup), where=self.where(), step=self.step)
        return {"loss": losses[-1] if losses else None}

    @torch.no_grad()
    def standard_map(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The learned ``S(y, x)`` on standardised inputs (float64 head) and ``dS_k/dx_k``."""
        z, der = self.net(y, self._whiten(x, y), head_dtype=torch.float64)
        return z, der / torch.diagonal(self.L)

    def transport(self, x: torch.Tensor, y: torch.Tensor, y_obs: torch.Tensor) -> torch.Tensor:
        """``x_a = K y_obs + L S_net(y_obs, .)^{-1}(S_net(Y, L^{-1}(X - K Y)))`` (paper eq. KRFcomposed)."""
        p = self.params
        self.net.eval()
        w = self._whiten(x, y)
        c, u, a = self.net.context(y, w)
        val, _ = self.net.integral(u, a, w.to(u.dtype), derivative=False)  # float32: z is only the target
        z = (c + val).double()
        if not bool(torch.isfinite(z).all()):
            raise NonFiniteError(f"{self.where()}: S(Y, X) is not finite at analysis step {self.step}")
        bounds = (w.min(0).values, w.max(0).values) if p.tail_slope > 0 else None
        wa, diag = self.net.invert(y_obs, z, x_init=w, max_iter=p.newton_iters, tol=p.tol, bounds=bounds,
                                   tail_slope=p.tail_slope)
        xa = y_obs.double() @ self.K.T + wa @ self.L.T
        self.last_z = z
        self.last_inversion = {**diag, "max_abs_z": float(z.abs().max()), "max_abs_xa": float(xa.abs().max()),
                               "max_abs_y_obs": float(y_obs.abs().max())}
        self.transport_info = {"inversion": self.last_inversion}
        return xa
