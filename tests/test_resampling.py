"""Resampling schemes (genfilter.resampling), each against its defining property, and SIR's default.

Offspring counts ``c_i`` of ``N`` draws from weights ``w``: systematic (one uniform shared by all
strata) gives ``|c_i − N w_i| < 1``; stratified (one independent uniform per stratum) gives
``|c_i − N w_i| < 2``; residual keeps ``⌊N w_i⌋`` copies deterministically and draws the rest from
the residual weights; multinomial draws N i.i.d. ancestors (counts multinomial, unbiased with
variance ``N w_i (1 − w_i)``).
"""
from __future__ import annotations

import numpy as np
import pytest

import genfilter as gf
from genfilter.filters.sir import SIRParams
from genfilter.resampling import SCHEMES, ess, normalise_log_weights, resample


def _counts(w, n, rng, scheme):
    idx = resample(w, n, rng, scheme)
    assert idx.shape == (n,) and np.all(np.diff(idx) >= 0)  # ancestors come back in increasing order
    return np.bincount(idx, minlength=len(w))


def _weights(rng, k=50):
    w = rng.exponential(size=k) ** 3   # uneven: some weights far above 1/N, many far below
    return w / w.sum()


@pytest.mark.parametrize("scheme,bound", [("systematic", 1.0), ("stratified", 2.0)])
def test_stratified_schemes_keep_counts_within_their_bound(scheme, bound):
    """Every count within 1 (systematic) or 2 (stratified) of N w_i, for many random weight
    vectors and N not a multiple of their number. Catches an off-by-one in the strata or in the
    inverse CDF, and a scheme that draws i.i.d. uniforms (multinomial counts break both bounds)."""
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(200):
        w, n = _weights(rng), int(rng.integers(30, 400))
        worst = max(worst, float(np.abs(_counts(w, n, rng, scheme) - n * w).max()))
    assert worst < bound, worst
    if scheme == "stratified":
        assert worst > 1.0, worst   # it does use its wider range (it is not systematic)


def test_stratified_strata_are_independent_systematic_strata_are_not():
    """Weights (0.255, 0.245, 0.255, 0.245), N = 100: bins 0 and 2 each end half-way through a
    stratum, so each gets 25 or 26 offspring. Systematic resampling's single uniform decides both
    together (correlation 1); stratified resampling draws each stratum's uniform independently
    (correlation 0). Catches stratified silently sharing one uniform."""
    w = np.array([0.255, 0.245, 0.255, 0.245])
    rng = np.random.default_rng(1)
    for scheme, lo, hi in (("systematic", 0.99, 1.01), ("stratified", -0.15, 0.15)):
        c = np.array([_counts(w, 100, rng, scheme) for _ in range(400)])
        assert set(np.unique(c[:, 0])) <= {25, 26} and set(np.unique(c[:, 2])) <= {25, 26}
        r = np.corrcoef(c[:, 0], c[:, 2])[0, 1]
        assert lo < r < hi, (scheme, r)


def test_residual_keeps_the_deterministic_part():
    """Residual resampling gives every particle at least ⌊N w_i⌋ offspring, and the remaining
    N − Σ⌊N w_i⌋ draws, averaged over repeats, follow the residual weights N w_i − ⌊N w_i⌋.
    Catches a residual scheme that drops the deterministic copies or draws the rest from w."""
    rng = np.random.default_rng(2)
    w, n = _weights(rng, 20), 97
    floor = np.floor(n * w)
    extra = np.array([_counts(w, n, rng, "residual") - floor for _ in range(2000)])
    assert extra.min() >= 0 and np.all(extra.sum(1) == n - floor.sum())
    resid = n * w - floor
    se = np.sqrt(resid * (1 - resid / resid.sum()) / len(extra))   # ≥ the std error of the mean
    assert np.all(np.abs(extra.mean(0) - resid) < 5 * se + 1e-9), (extra.mean(0), resid)


def test_multinomial_counts_are_unbiased_with_multinomial_variance():
    """Over repeats, multinomial counts have mean N w_i and variance N w_i (1 − w_i): i.i.d.
    ancestors. Catches a biased inverse CDF and a low-variance scheme standing in for it."""
    rng = np.random.default_rng(3)
    w, n, reps = np.array([0.05, 0.5, 0.2, 0.25]), 200, 4000
    c = np.array([_counts(w, n, rng, "multinomial") for _ in range(reps)])
    var = n * w * (1 - w)
    assert np.all(np.abs(c.mean(0) - n * w) < 5 * np.sqrt(var / reps)), c.mean(0)
    np.testing.assert_allclose(c.var(0), var, rtol=0.1)


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_every_scheme_is_unbiased(scheme):
    """Average offspring counts equal N w_i for every scheme (catches an off-by-one in the inverse
    CDF that favours a neighbour)."""
    w = np.array([0.05, 0.5, 0.2, 0.25])
    rng = np.random.default_rng(0)
    counts = np.mean([_counts(w, 1000, rng, scheme) for _ in range(200)], axis=0)
    np.testing.assert_allclose(counts / 1000, w, atol=0.005)


def test_sir_resamples_systematically_by_default():
    """SIR's default scheme is systematic: the parameter says so, and the offspring
    counts of an analysis keep the systematic bound |c_i − N w_i| < 1 (multinomial resampling
    of 2000 particles breaks it). Catches a changed default or a scheme parameter ignored."""
    assert SIRParams().resampling == "systematic"
    n = 2000
    x = np.arange(n, dtype=float)[:, None]          # each particle identified by its value
    logw = -0.5 * ((x[:, 0] - 1000.0) / 300.0) ** 2
    w = normalise_log_weights(logw)
    for scheme, systematic_bound in (("systematic", True), ("multinomial", False)):
        kw = {} if scheme == "systematic" else {"resampling": scheme}
        xa = gf.filters.make("sir", seed=4, **kw).assimilate(x, x, np.zeros(1), lambda y, xx: logw)
        c = np.bincount(xa[:, 0].astype(int), minlength=n)
        assert (np.abs(c - n * w).max() < 1) == systematic_bound, scheme


def test_weights_and_ess():
    """Log-weights are normalised stably (a common shift of 10⁴ changes nothing); ESS is N for
    equal weights and 1 for a single particle; all -inf or NaN log-weights raise."""
    logw = np.array([0.0, np.log(3.0), -np.inf])
    np.testing.assert_allclose(normalise_log_weights(logw + 1e4), [0.25, 0.75, 0.0])
    assert ess(np.full(8, 1 / 8)) == pytest.approx(8.0) and ess(np.array([1.0, 0, 0])) == 1.0
    for bad in (np.full(3, -np.inf), np.array([0.0, np.nan])):
        with pytest.raises(ValueError, match="zero likelihood"):
            normalise_log_weights(bad)
    with pytest.raises(ValueError, match="unknown resampling"):
        resample(np.ones(2) / 2, 2, np.random.default_rng(0), "magic")
