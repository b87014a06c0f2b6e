"""References: block-wise SIR against 2-D quadrature, Kalman quantiles, SIR on Lorenz-63, cache."""
import numpy as np
import pytest
from scipy import stats

import genfilter as gf
from genfilter.reference import block_sir_reference, compute, kalman_reference, sir_reference


def _grid_posteriors(model, obs, k=601, lo=-5.0, hi=5.0):
    """Brute-force 2-D quadrature of one quadratic block for len(obs) steps: returns grid, list of p.

    The predictive density is p_pred(x) = g(F^-1 x) with g = p convolved with N(0, (sigma/rho)^2 I),
    because F = rho * rotation; the convolution is a separable Gaussian filter on the grid.
    """
    from scipy import ndimage

    g = np.linspace(lo, hi, k)
    dx = g[1] - g[0]
    X1, X2 = np.meshgrid(g, g, indexing="ij")
    pts = np.stack([X1.ravel(), X2.ravel()], 1)
    rho = np.sqrt(abs(np.linalg.det(model.block)))
    p = np.exp(-0.5 * (pts**2).sum(1) / model.initial_std**2).reshape(k, k)
    out = []
    for y in obs:
        conv = ndimage.gaussian_filter(p, sigma=model.state_std / rho / dx, mode="constant", truncate=6.0)
        src = pts @ np.linalg.inv(model.block).T  # F^-1 x for every grid point
        pred = ndimage.map_coordinates(conv, ((src - lo) / dx).T, order=1, mode="constant").reshape(k, k)
        p = pred * np.exp(-0.5 * (y[0] - X1**2) ** 2 / model.obs_std**2)
        p /= p.sum()
        out.append(p)
    return g, out


def _marginal_quantiles(g, p2d, axis, q):
    marg = p2d.sum(axis=1 - axis)
    cdf = np.cumsum(marg) / marg.sum()
    return np.interp((np.arange(q) + 0.5) / q, cdf, g)


def test_block_sir_matches_two_dimensional_quadrature():
    """After one and two steps the block reference matches the quadrature posterior: the unobserved
    marginal within 0.03 in 1-D W2; the observed one (two sharp modes at +-sqrt(y)) in |x1| within
    0.03 and in its mass on each sign within 0.01. (The quantile function of the observed marginal
    jumps between the modes, so its W2 is dominated by the Monte-Carlo error of the mode masses and is
    compared in these two parts.) A wrong F (no rotation), process noise of 0.1 instead of sqrt(0.1),
    or a wrong likelihood width are off by more than 0.1 at step 2."""
    model = gf.models.make("quadratic", dim=2)
    obs = np.array([[0.8], [1.5]])
    ref = block_sir_reference(model, obs, size=100_000, rng=np.random.default_rng(0))
    g, posts = _grid_posteriors(model, obs)
    u = (np.arange(2000) + 0.5) / 2000
    for t in range(2):
        qg = _marginal_quantiles(g, posts[t], 1, 2000)
        qr = np.quantile(ref.quantiles[t, :, 1], u)
        assert np.sqrt(np.mean((qg - qr) ** 2)) < 0.03, t
        # observed coordinate: distribution of |x1| and the mass on each sign
        pk = posts[t].sum(axis=1)
        order = np.argsort(np.abs(g))
        cdf_abs = np.cumsum(pk[order]) / pk.sum()
        q_abs_grid = np.interp(u, cdf_abs, np.abs(g)[order])
        q_abs_ref = np.quantile(np.abs(ref.quantiles[t, :, 0]), u)
        assert np.sqrt(np.mean((q_abs_grid - q_abs_ref) ** 2)) < 0.03, t
        assert abs((ref.quantiles[t, :, 0] > 0).mean() - pk[g > 0].sum() / pk.sum()) < 0.01


def test_block_reference_stacks_independent_blocks():
    model = gf.models.make("quadratic", dim=4)
    obs = np.array([[0.5, 2.0]])
    ref = block_sir_reference(model, obs, size=20_000, rng=np.random.default_rng(1))
    assert ref.quantiles.shape == (1, 10_000, 4)
    assert np.all(ref.covs[0][:2, 2:] == 0)
    # block 2 saw y = 2.0: its observed coordinate sits near +-sqrt(2)
    assert abs(np.median(np.abs(ref.quantiles[0, :, 2])) - np.sqrt(2.0)) < 0.15


def test_kalman_reference_quantiles_are_gaussian():
    model = gf.models.make("linear-gaussian", dim=2, obs_dim=1)
    ref = kalman_reference(model, np.array([[0.4]]), quantiles=1000, rng=np.random.default_rng(0))
    sd = np.sqrt(ref.covs[0, 0, 0])
    expect = ref.means[0, 0] + sd * stats.norm.ppf((np.arange(1000) + 0.5) / 1000)
    np.testing.assert_allclose(ref.quantiles[0, :, 0], expect, atol=1e-12)


def test_lorenz_sir_reference_concentrates_on_the_truth_and_is_symmetric():
    """A 20 000-particle SIR on Lorenz-63 keeps the truth's x3 inside its central 99% band, and for
    the first three steps is symmetric under (x1, x2) -> (-x1, -x2), as the exact posterior is
    (symmetric prior and dynamics, only x3 observed): each of x1, x2 has 50 ± 5 % of its mass above
    0, its quantile function is odd (mean |q(u) + q(1-u)| below 0.15 std; measured 0.03-0.08) and
    its mean within 0.1 std of 0. Catches a reference whose cloud loses one of the two wings."""
    model = gf.models.make("lorenz63")
    truth, obs = model.simulate_truth(5, np.random.default_rng(0))
    ref = sir_reference(model, obs, size=20_000, rng=np.random.default_rng(1), chunk=5000)
    for t in range(5):
        lo, hi = np.quantile(ref.quantiles[t, :, 2], [0.005, 0.995])
        assert lo < truth[t + 1, 2] < hi
    assert np.all(ref.ess > 10)
    for t in range(3):
        q = ref.quantiles[t, :, :2]
        sd = q.std(0)
        assert np.all(np.abs((q > 0).mean(0) - 0.5) < 0.05), (t, (q > 0).mean(0))
        assert np.all(np.abs(q + q[::-1]).mean(0) < 0.15 * sd), (t, np.abs(q + q[::-1]).mean(0) / sd)
        assert np.all(np.abs(ref.means[t, :2]) < 0.1 * sd), (t, ref.means[t, :2] / sd)


def test_reference_cache_roundtrip(tmp_path, monkeypatch):
    monkeypatch.setenv("GENFILTER_CACHE", str(tmp_path))
    model = gf.models.make("quadratic", dim=2)
    obs = np.array([[0.8], [1.5]])
    a = compute(model, obs, size=5000, seed=3)
    files = list((tmp_path / "references").glob("*.npz"))
    assert len(files) == 1
    b = compute(model, obs, size=5000, seed=3)
    np.testing.assert_array_equal(a.quantiles, b.quantiles)
    np.testing.assert_array_equal(a.samples, b.samples)
    c = compute(model, obs, size=5000, seed=4)  # another seed is another entry
    assert len(list((tmp_path / "references").glob("*.npz"))) == 2
    assert not np.array_equal(a.quantiles, c.quantiles)


def test_reference_needs_a_likelihood():
    model = gf.models.from_functions(dim_x=1, dim_y=1, sample_initial=lambda n, r: r.standard_normal((n, 1)),
                                     transition=lambda x, r: x, observe=lambda x, r: x)
    with pytest.raises(ValueError, match="reference"):
        compute(model, np.zeros((2, 1)), cache=False)
