"""Monotone triangular map of the Knothe–Rosenblatt filter (paper ``sec:KRF``, loss ``eq:KRF``).

The paper writes the map ``S(y, x)``; here, as for every network in genfilter, the arguments are
``(x, y)``. In standardised units, component ``k = 1..n`` (each sees the whole ``y``)::

    S_k(x_<=k, y) = c_k(x_<k, y) + x_k * sum_q w_q r(g_k(x_k s_q; x_<k, y)),   r = softplus + eps

i.e. ``c_k + int_0^{x_k} r(g_k(t)) dt`` by Gauss–Legendre quadrature on [0, 1]. The log-derivative in
the loss is the *exact* derivative of this discretised map, the map that is inverted
(``dS_k/dx_k = sum_q w_q [r(g_q) + x_k s_q sigmoid(g_q) dg/dt(x_k s_q)]``), not ``r(g(x_k))``, which the
paper's code uses and so maximises the likelihood of a map it does not invert.

One network serves every component: a residual MLP ("trunk") on ``[y, x * mask_<k, onehot(k)]``,
evaluated for all k in one batched call, returns the shift ``c_k`` and the parameters ``(u, a)`` of a
small head ``g_k(t) = b + sum_j a_j tanh(u_j + v_j t)`` (``v`` shared), so the quadrature and every
root-finding iteration re-evaluate only the head. ``g`` is bounded in ``t``, so each ``S_k`` is linear
in its far tails. The trunk runs in its parameters' dtype (float32); the head in its inputs' dtype.

:meth:`MonotoneTriangularMap.invert` solves coordinate by coordinate, all particles at once. The map is
identified only on the range of the training ``x_k``; beyond it the learned ``S_k`` can be flat, so a
root outside that range is replaced by the root of ``S_k`` continued linearly from the crossed bound,
the continuation's target is limited to ``±tail_z``, and the later components' conditioners see each
recovered ``x_<k`` clamped into the training box. Why, with the failures each step prevents:
``docs/notes/code-notes.md`` (*KRF*).
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..errors import InversionError
from ..roots import solve_increasing
from .mlp import ResMLP

__all__ = ["MonotoneTriangularMap", "LocalMonotoneMap"]


class MonotoneTriangularMap(nn.Module):
    """``S(x, y)`` (the paper's ``S(y, x)``): n monotone components sharing one masked trunk.

    See the module docstring for the parameterisation, the precision of each part and the
    inversion. ``slope_floor`` is ``eps``, the minimum of ``r = softplus + eps``.
    """

    def __init__(self, dim_x: int, dim_y: int, *, width: int = 64, depth: int = 2, head_width: int = 32,
                 quad_nodes: int = 8, slope_floor: float = 1e-2, act: str = "silu",
                 layernorm: bool = False, trunk_inputs: int | None = None) -> None:
        super().__init__()
        self.n, self.m, self.h, self.eps = dim_x, dim_y, head_width, float(slope_floor)
        inputs = dim_y + 2 * dim_x if trunk_inputs is None else trunk_inputs
        self.trunk = ResMLP(inputs, 1 + 2 * head_width, width=width, depth=depth, act=act,
                            layernorm=layernorm, zero_out=True)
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
    def context(self, x: torch.Tensor, y: torch.Tensor, k: int | None = None):
        """Trunk outputs ``(c, u, a)`` for components ``k`` (all if None) given ``x_<k`` and ``y``.

        ``y`` may have one row (broadcast). Shapes: all components -> (B, n), (B, n, H),
        (B, n, H); one k -> (B,), (B, H), (B, H). Runs in the trunk's dtype.
        """
        B = x.shape[0]
        wdt = self.trunk.inp.weight.dtype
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

        ``u, a``: (..., H); ``xk``: (...). Returns two tensors of shape (...) (the second None
        without ``derivative``). The sums over the tanh units are contractions (einsum), and
        without autograd the (..., Q, H) buffer is reused in place: this evaluation is the inner
        loop of the inversion.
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

    def forward(self, x: torch.Tensor, y: torch.Tensor, head_dtype: torch.dtype | None = None):
        """``S(x, y)`` (B, n) and ``dS_k/dx_k`` (B, n) of the discretised map.

        The trunk runs in its own dtype; the head in ``head_dtype`` (default: the trunk's).
        """
        c, u, a = self.context(x, y)
        if head_dtype is not None:
            c, u, a, x = c.to(head_dtype), u.to(head_dtype), a.to(head_dtype), x.to(head_dtype)
        val, der = self.integral(u, a, x)
        return c + val, der

    def nll(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Paper ``eq:KRF``: ``mean[ |S|^2 / 2 - sum_k log dS_k/dx_k ]`` on a mini-batch."""
        z, der = self(x, y)
        # the discretised map is monotone wherever it is trained, but clamp so that a rare
        # non-monotone point gives a large finite penalty instead of NaN
        return (0.5 * (z * z).sum(-1) - torch.log(der.clamp_min(1e-12)).sum(-1)).mean()

    # -- inversion --------------------------------------------------------------------------------
    @torch.no_grad()
    def invert(self, z: torch.Tensor, y: torch.Tensor, x_init: torch.Tensor | None = None, *,
               max_iter: int = 100, tol: float = 1e-6, bounds: tuple[torch.Tensor, torch.Tensor] | None = None,
               tail_slope: float = 1.0, tail_z: float = 0.0) -> tuple[torch.Tensor, dict]:
        """Solve ``S(xa, y) = z`` for ``xa`` (float64, (N, n)) one coordinate at a time.

        ``z``: (N, n) float64 targets; ``y``: (1, m) or (N, m); ``x_init``: (N, n) starts of the
        bracket walks (default 0). For each k the trunk gives ``(c_k, u, a)`` at the analysis ``x_<k``;
        :func:`genfilter.roots.solve_increasing` walks a bracket out from ``x_init[:, k]`` and runs
        safeguarded Newton with a float32 head, then a float64 head polishes (chord steps, a full
        float64 solve for the few left). With ``bounds = (lo, hi)`` (each (n,), the training range of
        each ``x_k``) a root outside it is the root of the linear continuation from the crossed bound,
        slope ``max(dS_k/dx_k(bound), tail_slope)``, for ``z_k`` limited to ``±tail_z`` (0: no limit).
        Raises :class:`InversionError` if the largest float64 residual (before the tail replacement)
        exceeds ``tol``.

        Diagnostics, one entry per coordinate: ``inversion_iters`` (coarse, polish) passes,
        ``bracket_steps`` (coarse, polish) expansion passes, ``tail_particles`` (roots replaced
        by the continuation), ``tail_capped`` (those of them whose ``|z_k| > tail_z``);
        ``inversion_residual`` (largest float64 residual).
        """
        N = z.shape[0]
        dt = torch.float64
        xa = torch.zeros(N, self.n, dtype=torch.float32, device=z.device)
        xa64 = torch.zeros(N, self.n, dtype=dt, device=z.device)
        iters, walks, tails, capped, worst = [], [], [], [], 0.0
        box = None if bounds is None else (bounds[0].to(torch.float32), bounds[1].to(torch.float32))
        for k in range(self.n):
            # the conditioners see the recovered coordinates inside the training box: a root that the tail
            # continuation put beyond it must not make the next components extrapolate in their inputs
            cond = xa if box is None else torch.maximum(torch.minimum(xa, box[1]), box[0])
            c, u, a = self.context(cond, y, k)
            zk = z[:, k] - c.to(dt)
            x0 = torch.zeros_like(zk) if x_init is None else x_init[:, k].to(dt)
            xi, info = self._invert_1d(u, a, zk, x0, max_iter, tol, k)
            out = cap = None
            if bounds is not None:
                zt = zk if tail_z <= 0 else z[:, k].clamp(-tail_z, tail_z) - c.to(dt)
                xi, out, cap = self._tails(u, a, zk, zt, xi, float(bounds[0][k]), float(bounds[1][k]), tail_slope)
            (it1, it2), (w1, w2), resid = info
            worst = max(worst, resid)
            iters.append((it1, it2))
            walks.append((w1, w2))
            tails.append(0 if out is None else int(out.sum()))
            capped.append(0 if cap is None else int(cap.sum()))
            xa64[:, k] = xi
            xa[:, k] = xi.to(torch.float32)
        return xa64, {"inversion_iters": iters, "bracket_steps": walks, "tail_particles": tails,
                      "tail_capped": capped, "inversion_residual": worst}

    def _tails(self, u, a, zk, zt, xi, lo: float, hi: float, tail_slope: float):
        """Replace roots ``xi`` outside ``[lo, hi]`` by those of the linear continuation (float64 head).

        The continuation beyond a bound has value ``S_k(bound)`` and slope
        ``max(dS_k/dx_k(bound), tail_slope)``; ``zk`` (the target) and ``zt`` (the target the
        continuation is solved for: ``zk``, or ``zk`` with ``z_k`` limited to ``+-tail_z``) are
        already shifted by ``c_k``. The new root lies between the bound and the learned root (a
        learned map steeper than the continuation keeps its root; one that puts the root outside
        while the continuation's is inside, i.e. is not monotone there, gives the bound). Returns
        ``(xi, out, capped)``: ``out`` marks the particles that were outside, ``capped`` those of
        them whose continuation target was limited.
        """
        below, above = xi < lo, xi > hi
        out = below | above
        capped = out & (zt != zk)
        if not bool(out.any()):
            return xi, out, capped
        dt = torch.float64
        end = torch.where(below[out], torch.tensor(lo, dtype=dt, device=xi.device),
                          torch.tensor(hi, dtype=dt, device=xi.device))
        val, der = self.integral(u[out].to(dt), a[out].to(dt), end)
        step = (zt[out] - val) / der.clamp_min(tail_slope)
        # on the crossed side, and never further out than the learned map's own root
        learned = xi[out] - end
        sign = torch.sign(learned)
        step = sign * torch.minimum((sign * step).clamp_min(0.0), learned.abs())
        return xi.masked_scatter(out, end + step), out, capped

    def _head_fun(self, u, a, zk):
        """``fun(idx, xi, derivative)`` of :func:`solve_increasing` for ``integral(u, a, xi) - zk``."""
        def fun(idx, xi, derivative):
            val, der = self.integral(u[idx], a[idx], xi, derivative=derivative)
            return val - zk[idx], der
        return fun

    def _invert_1d(self, u, a, zk, x0, max_iter: int, tol: float, k: int):
        """Coarse float32 solve then float64 polish of ``integral(u, a, xi) = zk`` (coordinate ``k``)."""
        dt = torch.float64
        N = zk.shape[0]
        if N == 0:
            return zk.clone(), ((0, 0), (0, 0), 0.0)
        what = f"KRF inversion of coordinate {k + 1}"
        z32 = zk.float()
        coarse = solve_increasing(self._head_fun(u.float(), a.float(), z32), x0.float(), step=0.5,
                                  tol=1e-5 * (1 + z32.abs()), max_iter=max_iter, what=what)
        it1, w1 = coarse.iterations, coarse.bracket_steps
        u64, a64 = u.to(dt), a.to(dt)
        goal = torch.clamp((1.0 + zk.abs()) * 1e-9, max=0.01 * tol)
        xi, slope, it2, w2 = coarse.x.to(dt), coarse.derivative.to(dt), 0, 0
        fx = self.integral(u64, a64, xi, derivative=False)[0] - zk
        act = torch.nonzero(fx.abs() > goal).squeeze(-1)
        while it2 < 3 and act.numel():  # chord steps with the float32 slope
            it2 += 1
            xs = xi[act] - torch.where(slope[act] > 0, fx[act] / slope[act], torch.zeros_like(fx[act]))
            xi[act] = xs
            fx[act] = self.integral(u64[act], a64[act], xs, derivative=False)[0] - zk[act]
            act = act[fx[act].abs() > goal[act]]
        if act.numel():  # rare: full float64 safeguarded solve for the particles left over
            fine = solve_increasing(self._head_fun(u64[act], a64[act], zk[act]), xi[act],
                                    step=1e-5 * (1 + xi[act].abs()), tol=goal[act], max_iter=max_iter, what=what)
            xi[act] = fine.x
            it2 += fine.iterations
            w2 = fine.bracket_steps
            fx[act] = fine.residual
        resid = float(fx.abs().max())
        if not resid < tol:
            raise InversionError(f"{what}: residual {resid:.3g} >= {tol:g} after {it1}+{it2} "
                                 f"Newton/bisection iterations (standardised units)")
        return xi, ((it1, it2), (w1, w2), resid)


class LocalMonotoneMap(MonotoneTriangularMap):
    """A sparse triangular map: component ``k`` conditions only on the observations and on the earlier
    coordinates ``x_j`` (``j < k``) within a radius (Spantini, Baptista & Marzouk 2022, sec. 6).

    ``x_table``/``y_table`` are the neighbourhood tables of
    :meth:`genfilter.structure.Structure.neighbourhoods` ((n, kx) and (n, ky), padded with -1). Row
    ``k`` of the shared trunk reads ``(y[y_table[k]], x[x_table[k]] * lower[k], lower[k], y mask)``,
    where ``lower[k, j]`` marks the neighbours that come before ``k``, so its inputs do not grow with n
    and every particle gives n rows of one small function. The head, the likelihood and the inversion
    are the dense map's; with neighbourhoods that hold every coordinate it is the dense map's
    conditioning with other inputs' order.
    """

    def __init__(self, x_table, y_table, dim_y: int, **kwargs) -> None:
        xt, yt = torch.as_tensor(x_table, dtype=torch.long), torch.as_tensor(y_table, dtype=torch.long)
        n = xt.shape[0]
        y_pad = not bool((yt >= 0).all())
        super().__init__(n, dim_y, trunk_inputs=2 * xt.shape[1] + yt.shape[1] * (2 if y_pad else 1), **kwargs)
        self.register_buffer("x_index", torch.where(xt < 0, torch.full_like(xt, n), xt))
        self.register_buffer("y_index", torch.where(yt < 0, torch.full_like(yt, dim_y), yt))
        self.register_buffer("lower", ((xt >= 0) & (xt < torch.arange(n)[:, None])).float())
        self.register_buffer("y_mask", (yt >= 0).float() if y_pad else torch.zeros(n, 0))

    def context(self, x: torch.Tensor, y: torch.Tensor, k: int | None = None):
        B = x.shape[0]
        wdt = self.trunk.inp.weight.dtype
        x, y = x.to(wdt), y.to(wdt)
        if y.shape[0] != B:
            y = y.expand(B, -1)
        xp, yp = torch.cat([x, x.new_zeros(B, 1)], dim=1), torch.cat([y, y.new_zeros(B, 1)], dim=1)
        if k is None:
            inp = torch.cat([yp[:, self.y_index], xp[:, self.x_index] * self.lower,
                             self.lower.expand(B, -1, -1), self.y_mask.expand(B, -1, -1)], dim=-1)
        else:
            inp = torch.cat([yp[:, self.y_index[k]], xp[:, self.x_index[k]] * self.lower[k],
                             self.lower[k].expand(B, -1), self.y_mask[k].expand(B, -1)], dim=-1)
        out = self.trunk(inp)
        return out[..., 0], out[..., 1:1 + self.h], out[..., 1 + self.h:]
