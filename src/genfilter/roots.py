"""Vectorised root finding for many independent increasing scalar equations at once.

:func:`solve_increasing` finds, for every element ``i`` of a batch, a root of ``f_i(x) = 0``
where each ``f_i`` is non-decreasing in ``x`` (a decreasing function: negate it). The batch is
given as one callable evaluated on index subsets, so a pass costs only the elements still open:

    fun(idx, x, derivative) -> (f, df)     f = f_idx(x), df = f'_idx(x) or None

``idx`` is a 1-D ``long`` tensor of element indices, ``x`` the points (same length, dtype of
``x0``). Two phases:

1. **Bracket.** From each start ``x0_i`` walk towards the sign change (up where
   ``f_i(x0_i) < 0``, down where it is ``> 0``) with steps ``step_i, 2 step_i, 4 step_i, ...``
   until ``f(lo) <= 0 <= f(hi)``. Walking out from a start (instead of a fixed global bracket)
   finds the root nearest to the start's side, which matters for functions that are only
   monotone near the start.
2. **Safeguarded Newton.** From the regula-falsi point of the bracket: a Newton step is taken
   while it lands strictly inside the current bracket, the derivative is positive and (after a
   Newton step) the residual at least halved; otherwise bisection. Every evaluation shrinks the
   bracket. An element closes when ``|f| <= tol_i`` or its bracket is below a few ulps.

Failures are reported, not hidden: an element not bracketed within ``max_expansions`` doublings (or
whose ``f`` is not finite) raises :class:`genfilter.errors.InversionError` (``strict=True``) or is
returned with ``bracketed = False``; the result holds each element's final residual.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional, Tuple, Union

import torch

from .errors import InversionError

__all__ = ["RootResult", "solve_increasing", "bracket_increasing"]

Fun = Callable[[torch.Tensor, torch.Tensor, bool], Tuple[torch.Tensor, Optional[torch.Tensor]]]


@dataclass
class RootResult:
    """The roots and their diagnostics (all tensors have the batch's shape ``(N,)``).

    ``x``: the roots. ``residual``: ``|f(x)|`` at the returned ``x``. ``derivative``: ``f'`` at
    each element's last Newton evaluation (not necessarily at ``x``: an element closed by a
    collapsed bracket moved after it). ``converged``: ``residual <= tol``. ``bracketed``: a sign
    change was found. ``evaluations``: Newton/bisection evaluations per element;
    ``expansions``: bracket steps per element. ``iterations`` / ``bracket_steps``: the number of
    vectorised passes of each phase (the maxima of the per-element counts).
    """

    x: torch.Tensor
    residual: torch.Tensor
    derivative: torch.Tensor
    converged: torch.Tensor
    bracketed: torch.Tensor
    evaluations: torch.Tensor
    expansions: torch.Tensor
    iterations: int
    bracket_steps: int

    @property
    def max_residual(self) -> float:
        return float(self.residual.max()) if self.residual.numel() else 0.0


def _as_batch(v: Union[float, torch.Tensor], like: torch.Tensor) -> torch.Tensor:
    v = torch.as_tensor(v, dtype=like.dtype, device=like.device)
    return v.expand_as(like).clone() if v.shape != like.shape else v.clone()


def bracket_increasing(fun: Fun, x0: torch.Tensor, step: Union[float, torch.Tensor], *,
                       max_expansions: int = 200):
    """Phase 1 of :func:`solve_increasing`: expanding brackets ``[lo, hi]`` with ``f(lo) <= 0 <= f(hi)``.

    Returns ``(lo, hi, flo, fhi, f0, expansions, passes, failed, nonfinite)``; ``failed`` marks
    the elements that were not bracketed, because ``max_expansions`` doublings did not reach a
    sign change or because ``f`` was not finite at a probed point (``nonfinite``); their
    ``lo``/``hi`` hold the last two points probed.
    """
    n = x0.shape[0]
    everyone = torch.arange(n, device=x0.device)
    f0 = fun(everyone, x0, False)[0]
    lo, hi, flo, fhi = x0.clone(), x0.clone(), f0.clone(), f0.clone()
    width = _as_batch(step, x0)
    expansions = torch.zeros(n, dtype=torch.long, device=x0.device)
    failed = ~torch.isfinite(f0)
    nonfinite = failed.clone()
    act = everyone[(f0 != 0) & ~failed]
    passes = 0
    while act.numel():
        if passes >= max_expansions:
            failed[act] = True
            break
        passes += 1
        up = f0[act] < 0
        left, right, fl, fh = lo[act], hi[act], flo[act], fhi[act]
        cand = torch.where(up, right + width[act], left - width[act])
        fc = fun(act, cand, False)[0]
        # moving up: the old hi becomes lo; moving down: the old lo becomes hi
        left, right = torch.where(up, right, cand), torch.where(up, cand, left)
        fl, fh = torch.where(up, fh, fc), torch.where(up, fc, fl)
        lo[act], hi[act], flo[act], fhi[act] = left, right, fl, fh
        width[act] = 2 * width[act]
        expansions[act] += 1
        bad = ~torch.isfinite(fc)
        failed[act[bad]] = True
        nonfinite[act[bad]] = True
        act = act[~((fl <= 0) & (fh >= 0)) & ~bad]
    return lo, hi, flo, fhi, f0, expansions, passes, failed, nonfinite


def solve_increasing(fun: Fun, x0: torch.Tensor, *, step: Union[float, torch.Tensor] = 1.0,
                     tol: Union[float, torch.Tensor] = 0.0, max_iter: int = 100, max_expansions: int = 200,
                     strict: bool = True, what: str = "root finding") -> RootResult:
    """Roots of the non-decreasing functions ``fun(i, .)`` for all ``i`` at once (module docstring).

    ``x0`` (N,): starts, whose dtype is the working precision. ``step``: first bracket step (a
    float or per element). ``tol``: residual goal ``|f| <= tol`` (float or per element; 0 = run
    until the bracket collapses to a few ulps). ``max_iter``: Newton/bisection passes.
    ``strict``: raise :class:`InversionError` naming ``what`` if an element cannot be bracketed;
    otherwise report it (``bracketed = False``; its ``x`` is the last point probed, its residual
    ``inf``, or ``nan`` where ``f`` was not finite). Elements that do not reach ``tol`` within
    ``max_iter`` are never an error here: check ``converged`` / ``residual``.
    """
    if x0.dim() != 1:
        raise ValueError(f"{what}: x0 must be 1-D (one start per element), got shape {tuple(x0.shape)}")
    n = x0.shape[0]
    dev = x0.device
    if n == 0:
        empty, none = x0.clone(), torch.zeros(0, dtype=torch.long, device=dev)
        return RootResult(x=empty, residual=empty.clone(), derivative=empty.clone(),
                          converged=torch.ones(0, dtype=torch.bool, device=dev),
                          bracketed=torch.ones(0, dtype=torch.bool, device=dev), evaluations=none,
                          expansions=none.clone(), iterations=0, bracket_steps=0)
    lo, hi, flo, fhi, f0, expansions, passes, failed, nonfinite = bracket_increasing(
        fun, x0, step, max_expansions=max_expansions)
    if strict and bool(failed.any()):
        bad = torch.nonzero(failed).squeeze(-1)
        i = int(bad[0])
        raise InversionError(
            f"{what}: no sign change found for {bad.numel()} of {n} element(s) within {max_expansions} "
            f"bracket doublings ({int(nonfinite.sum())} with a non-finite function value); e.g. element {i}: "
            f"f({float(x0[i]):.6g}) = {float(f0[i]):.6g}, last bracket [{float(lo[i]):.6g}, {float(hi[i]):.6g}] "
            f"with f = [{float(flo[i]):.6g}, {float(fhi[i]):.6g}] (is the target within the function's range?)")
    goal = _as_batch(tol, x0)
    span = fhi - flo  # start from the regula-falsi point of the bracket
    xi = torch.where(span > 0, lo - flo * (hi - lo) / torch.where(span > 0, span, 1.0), x0)
    xi = torch.where(failed, torch.where(f0 < 0, hi, lo), xi)
    prev = torch.full_like(x0, math.inf)
    took_newton = torch.zeros_like(x0, dtype=torch.bool)
    tiny = 4 * torch.finfo(x0.dtype).eps
    slope = torch.zeros_like(x0)
    residual = torch.full_like(x0, math.inf)
    evaluated = torch.zeros_like(x0, dtype=torch.bool)  # residual[i] is |f(xi[i])|
    evaluations = torch.zeros(n, dtype=torch.long, device=dev)
    act = torch.nonzero(~failed).squeeze(-1)
    it = 0
    while act.numel() and it < max_iter:
        it += 1
        x = xi[act]
        fx, der = fun(act, x, True)
        slope[act] = der
        evaluations[act] += 1
        res = fx.abs()
        done = res <= goal[act]
        left, right = torch.where(fx < 0, x, lo[act]), torch.where(fx > 0, x, hi[act])
        newton = x - fx / der
        ok = (der > 0) & (newton > left) & (newton < right) & (~took_newton[act] | (res <= 0.5 * prev[act]))
        x = torch.where(done, x, torch.where(ok, newton, 0.5 * (left + right)))
        lo[act], hi[act], xi[act], prev[act], took_newton[act] = left, right, x, res, ok
        residual[act], evaluated[act] = res, done
        act = act[~done & ((right - left) > tiny * (1.0 + x.abs()))]
    # residual at the returned point for the elements that moved after their last evaluation
    todo = torch.nonzero(~evaluated & ~failed).squeeze(-1)
    if todo.numel():
        residual[todo] = fun(todo, xi[todo], False)[0].abs()
    if bool(failed.any()):
        residual[failed] = math.inf
        residual[nonfinite] = math.nan
    return RootResult(x=xi, residual=residual, derivative=slope, converged=residual <= goal, bracketed=~failed,
                      evaluations=evaluations, expansions=expansions, iterations=it, bracket_steps=passes)
