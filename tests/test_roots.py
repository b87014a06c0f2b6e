"""genfilter.roots: the vectorised bracketed safeguarded-Newton root finder, on closed forms.

Each test names in its docstring the mistake it would catch. All functions here are increasing
with known roots, so every check is exact up to the stated tolerance.
"""
from __future__ import annotations

import math

import pytest
import torch

from genfilter.errors import InversionError
from genfilter.roots import solve_increasing


def elementwise(f, df, target):
    """``fun(idx, x, derivative)`` for ``f(x) - target[idx]``, recording the index sets it is asked for."""
    calls = []

    def fun(idx, x, derivative):
        calls.append((idx.clone(), derivative))
        val = f(x) - target[idx]
        return val, (df(x) if derivative else None)
    fun.calls = calls
    return fun


CUBIC = (lambda x: x**3 + x, lambda x: 3 * x**2 + 1)
TANH = (torch.tanh, lambda x: 1 - torch.tanh(x) ** 2)
EXP = (torch.exp, torch.exp)


def cubic_root(c):
    """The real root of x^3 + x = c (Cardano, in the cancellation-free form ``a - 1/(3a)``)."""
    a = (c.abs() / 2 + torch.sqrt(c * c / 4 + 1 / 27)) ** (1 / 3)
    return torch.sign(c) * (a - 1 / (3 * a))


@pytest.mark.parametrize("name,fd,root,targets", [
    ("cubic", CUBIC, cubic_root, torch.linspace(-1000.0, 1000.0, 41, dtype=torch.float64)),
    ("tanh", TANH, torch.atanh, torch.linspace(-0.999, 0.999, 41, dtype=torch.float64)),
    ("exp", EXP, torch.log, torch.logspace(-6, 6, 41, dtype=torch.float64)),
])
def test_closed_form_roots_float64(name, fd, root, targets):
    """Catches a wrong Newton update (sign, missing derivative), a bracket walked the wrong way
    for negative/positive residuals, a Newton step never taken (bisection only: 40 passes, not
    5-9), and stopping before the tolerance: roots of x^3 + x = c,
    tanh x = c and exp x = c over wide ranges of c, to |f| <= 1e-12 (1 + |c|), from x0 = 0."""
    fun = elementwise(*fd, targets)
    tol = 1e-12 * (1 + targets.abs())
    res = solve_increasing(fun, torch.zeros_like(targets), step=0.5, tol=tol)
    assert bool(res.bracketed.all()) and bool(res.converged.all()), res.residual.max()
    assert bool((res.residual <= tol).all())
    # the reported residual is |f| at the returned x
    torch.testing.assert_close(res.residual, (fd[0](res.x) - targets).abs(), rtol=0, atol=0)
    exact = root(targets)
    # |x - x*| <= |f| / min f' on the bracket; the minima are >= 1, 1 - 0.999^2, exp(x*)
    slope = {"cubic": torch.ones_like(exact), "tanh": torch.full_like(exact, 1 - 0.999**2),
             "exp": targets}[name]
    assert bool(((res.x - exact).abs() <= 2 * tol / slope + 1e-14).all()), (res.x - exact).abs().max()
    # Newton converges quadratically (measured 5, 7, 9 passes); bisection alone needs ~40
    assert res.iterations <= 15 and res.bracket_steps <= 6, (res.iterations, res.bracket_steps)


def test_starts_far_from_the_root_and_on_both_sides():
    """Catches a bracket that does not expand (fixed step: 1e6 needs ~20 doublings of 0.5), that
    expands in the wrong direction from a start above the root, or that loses the old end of the
    bracket when it moves: starts at +-1e6 for roots near 0, and at 0 for a root at ~100."""
    c = torch.tensor([0.3, -0.3, 1e6 + 100.0, 2.0], dtype=torch.float64)
    x0 = torch.tensor([1e6, -1e6, 0.0, 1e6], dtype=torch.float64)
    fun = elementwise(*CUBIC, c)
    res = solve_increasing(fun, x0, step=0.5, tol=1e-12 * (1 + c.abs()))
    torch.testing.assert_close(res.x, cubic_root(c), rtol=1e-12, atol=1e-12)
    assert res.expansions.tolist()[0] >= 20 and bool(res.converged.all())


def test_flat_region_falls_back_to_bisection():
    """Catches an unguarded Newton step: tanh is flat (f' = 0 in float64) at x0 = +-30, so a
    plain Newton step divides by zero or jumps out of the bracket; the safeguard must bisect and
    still converge. Also a function flat *at* its root (x^3: f'(0) = 0, Newton only linear)."""
    c = torch.tensor([0.5, -0.5, 0.0], dtype=torch.float64)
    x0 = torch.tensor([30.0, -30.0, 30.0], dtype=torch.float64)
    res = solve_increasing(elementwise(*TANH, c), x0, step=1.0, tol=1e-13)
    assert bool(torch.isfinite(res.x).all()) and bool(res.converged.all())
    torch.testing.assert_close(res.x, torch.atanh(c), rtol=0, atol=1e-12)
    cube = (lambda x: x**3, lambda x: 3 * x**2)
    z = torch.tensor([0.0, 1e-12, -8.0], dtype=torch.float64)
    res = solve_increasing(elementwise(*cube, z), torch.tensor([5.0, 5.0, 5.0], dtype=torch.float64),
                           step=1.0, tol=1e-15)
    assert bool(res.converged.all())
    torch.testing.assert_close(res.x, torch.tensor([0.0, 1e-4, -2.0], dtype=torch.float64), rtol=1e-9, atol=1e-5)


def test_no_root_in_reach_raises_or_reports():
    """Catches silently returning a non-root: tanh x = 2 and exp x = -1 have no root, so the
    bracket can never close. strict mode must raise InversionError saying so (naming the caller's
    ``what``); report mode must flag exactly those elements as not bracketed, with a non-finite
    residual, and still solve the others."""
    c = torch.tensor([2.0, 0.25, -2.0], dtype=torch.float64)
    with pytest.raises(InversionError, match=r"my solve: no sign change found for 2 of 3 element"):
        solve_increasing(elementwise(*TANH, c), torch.zeros(3, dtype=torch.float64), max_expansions=30,
                         what="my solve")
    res = solve_increasing(elementwise(*TANH, c), torch.zeros(3, dtype=torch.float64), max_expansions=30,
                           strict=False, tol=1e-12)
    assert res.bracketed.tolist() == [False, True, False]
    assert res.converged.tolist() == [False, True, False]
    assert not bool(torch.isfinite(res.residual[[0, 2]]).any())
    assert res.bracket_steps == 30 and res.expansions.tolist() == [30, 1, 30]
    assert abs(float(res.x[1]) - math.atanh(0.25)) < 1e-12
    e = torch.tensor([-1.0], dtype=torch.float64)
    with pytest.raises(InversionError, match="no sign change"):
        solve_increasing(elementwise(*EXP, e), torch.zeros(1, dtype=torch.float64))


def test_non_finite_function_is_reported_not_iterated():
    """Catches a NaN that loops to the expansion limit or leaks into a 'converged' answer: a
    function that is NaN beyond x = 3 (a root at 5 is out of reach) must fail at once."""
    c = torch.tensor([5.0, 1.0], dtype=torch.float64)
    f = (lambda x: torch.where(x > 3, torch.nan, x), lambda x: torch.ones_like(x))
    with pytest.raises(InversionError, match="1 with a non-finite"):
        solve_increasing(elementwise(*f, c), torch.zeros(2, dtype=torch.float64), step=1.0)
    res = solve_increasing(elementwise(*f, c), torch.zeros(2, dtype=torch.float64), step=1.0, strict=False)
    assert res.bracketed.tolist() == [False, True] and res.expansions.tolist()[0] < 10
    assert math.isnan(float(res.residual[0])) and float(res.x[1]) == 1.0


def test_float32_and_float64_work_in_their_own_precision():
    """Catches a solver that silently promotes to float64 (or demotes), or whose collapse test
    is float64-only and then never stops in float32: the result keeps the start's dtype, float32
    reaches a float32-sized residual and float64 a far smaller one on the same problem. With
    tol = 0 elements close by a collapsed bracket, so this also catches a stale residual (that of
    the last evaluated point, not of the returned one)."""
    c64 = torch.linspace(-50.0, 50.0, 101, dtype=torch.float64)
    out = {}
    for dt in (torch.float32, torch.float64):
        c = c64.to(dt)
        seen = []

        def fun(idx, x, derivative):
            seen.append(x.dtype)
            return CUBIC[0](x) - c[idx], (CUBIC[1](x) if derivative else None)
        res = solve_increasing(fun, torch.zeros_like(c), step=0.5, max_iter=100)  # tol 0: to collapse
        assert res.x.dtype == dt and set(seen) == {dt}
        assert res.iterations < 100  # stopped by the bracket collapse, not by max_iter
        # the reported residual is |f| at the returned x, also where x moved after its last evaluation
        assert torch.equal(res.residual, (CUBIC[0](res.x) - c).abs())
        out[dt] = (res.x.double() - cubic_root(c64)).abs().max()
    assert out[torch.float32] < 1e-5 and out[torch.float64] < 1e-13
    assert out[torch.float64] < 1e-6 * out[torch.float32]


def test_many_elements_evaluate_only_the_open_ones():
    """Catches a solver that re-evaluates closed elements every pass (what makes the KRF
    inversion cheap) or that lets one slow element's work change the others: 20 000 equations
    with per-element tolerances are solved at once; each pass is asked only for still-open
    indices (never a closed one), the total work is far below passes x N, and the answers equal
    those of solving every element on its own."""
    gen = torch.Generator().manual_seed(0)
    n = 20_000
    c = 10.0 * torch.randn(n, generator=gen, dtype=torch.float64)
    c[:5] = torch.tensor([1e8, -1e8, 1e-9, 0.0, 3e4], dtype=torch.float64)
    tol = torch.where(torch.arange(n) % 2 == 0, 1e-6, 1e-12).to(torch.float64) * (1 + c.abs())
    x0 = torch.randn(n, generator=gen, dtype=torch.float64)
    fun = elementwise(*CUBIC, c)
    res = solve_increasing(fun, x0, step=0.5, tol=tol)
    assert bool(res.converged.all()) and bool((res.residual <= tol).all())
    torch.testing.assert_close(res.x, cubic_root(c), rtol=1e-6, atol=1e-6)
    # each phase asks only for the still-open elements: its index sets are nested and shrink
    newton = [i for i, d in fun.calls if d]
    walk = [i for i, d in fun.calls[1:] if not d][:res.bracket_steps]
    for phase in (walk, newton):
        for prev, cur in zip(phase, phase[1:]):
            assert cur.numel() <= prev.numel() and bool(torch.isin(cur, prev).all())
    assert newton[0].numel() == n and newton[-1].numel() < n // 100
    sizes = [i.numel() for i, _ in fun.calls]
    assert sum(sizes) < 0.5 * n * (res.iterations + res.bracket_steps + 1), (sum(sizes), res.iterations)
    assert int(res.evaluations.sum()) == sum(i.numel() for i in newton)
    # looser tolerance -> at most as many evaluations as the strict half
    assert res.evaluations[0::2].float().mean() <= res.evaluations[1::2].float().mean()
    # independent of the batch: the same answers element by element (a few, for speed)
    for i in (0, 1, 2, 3, 4, 777):
        one = solve_increasing(elementwise(*CUBIC, c[i:i + 1]), x0[i:i + 1], step=0.5, tol=tol[i:i + 1])
        assert float(one.x[0]) == float(res.x[i])
