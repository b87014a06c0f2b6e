"""The shape of the learned filters' kernel smoothing (``kernel``): "regression" smooths x only in what its
linear regression on y leaves, "isotropic" (the default) every standardised coordinate alike."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import genfilter as gf
from genfilter.filters.learned import _pair_regression


def _smooth(kernel: str, x: np.ndarray, y: np.ndarray, h: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Standardised pairs ``(x, y)`` through one ``smooth_pairs`` of an OTF with this ``kernel``, at ``h``."""
    flt = gf.filters.make("otf", seed=0, kernel=kernel)
    flt.pair_regression = _pair_regression(x, y, flt.tensor) if kernel == "regression" else None
    return flt.smooth_pairs(flt.tensor(x), flt.tensor(y), h, h)


def _smoothed(kernel: str, h: float, rho: float = 0.9, n: int = 200_000):
    """Pairs of a standard Gaussian with correlation ``rho`` through one smoothing at bandwidth ``h``."""
    rng = np.random.default_rng(0)
    y = rng.standard_normal((n, 1))
    x = np.hstack([rho * y + np.sqrt(1 - rho**2) * rng.standard_normal((n, 1)), rng.standard_normal((n, 1))])
    xs, ys = _smooth(kernel, x, y, h)
    return xs.double().numpy(), ys.double().numpy()


def test_the_regression_kernel_keeps_a_gaussian_joint_where_the_isotropic_one_shrinks_its_correlation():
    """At h = 0.4 the isotropic kernel keeps each variance and shrinks the x-y covariance by 1 - h² (0.9 ->
    0.756), so the conditional of x given y widens; the regression kernel keeps covariance and conditional
    spread (catches noise scaled by x's spread instead of the residual's, a gain of the wrong sign, or the
    residual's shrink left out)."""
    h = 0.4
    x, y = _smoothed("isotropic", h)
    np.testing.assert_allclose(np.cov(np.hstack([x, y]).T)[[0, 1, 2], [0, 1, 2]], 1.0, atol=0.01)
    np.testing.assert_allclose(np.cov(x[:, 0], y[:, 0])[0, 1], 0.9 * (1 - h * h), atol=0.01)
    x, y = _smoothed("regression", h)
    cov = np.cov(np.hstack([x, y]).T)
    np.testing.assert_allclose(cov, [[1.0, 0.0, 0.9], [0.0, 1.0, 0.0], [0.9, 0.0, 1.0]], atol=0.01)
    residual = x[:, 0] - 0.9 * y[:, 0]
    np.testing.assert_allclose(residual.std(), np.sqrt(1 - 0.81), rtol=0.02)


def test_without_correlation_the_two_kernels_are_the_same():
    """K = 0 (x unrelated to y): the regression kernel is the isotropic one, draw for draw, up to the
    sample's gain of order 1/sqrt(N) (catches a regression kernel that changes what it need not)."""
    rng = np.random.default_rng(1)
    x, y = rng.standard_normal((4000, 3)), rng.standard_normal((4000, 2))
    out = {kernel: _smooth(kernel, x, y, 0.2) for kernel in ("isotropic", "regression")}
    np.testing.assert_allclose(out["regression"][1].numpy(), out["isotropic"][1].numpy(), atol=1e-6)
    diff = np.abs(out["regression"][0].numpy() - out["isotropic"][0].numpy())
    assert diff.mean() < 0.01 and diff.max() < 0.1


@pytest.mark.parametrize("name", ["fmf", "otf"])
def test_the_regression_kernel_follows_a_narrow_posterior(name):
    """Static bimodal prior ½N(−2, ½²) + ½N(2, ½²), y = x + N(0, ½²), y_obs = 3: the exact posterior
    (quadrature) has mean 2.50 and std 0.354, against a prior spread of 2.06. The isotropic kernel widens
    it by h times the prior's spread (std 0.52 for FMF, 0.43 for OTF at this size); the regression kernel
    gives it back within 15 % (0.33 and 0.35; catches the option not reaching the filter's training, or the kernel widening by x's spread)."""
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    n = 1000
    x = np.where(rng.random(n) < 0.5, -2.0, 2.0)[:, None] + 0.5 * rng.standard_normal((n, 1))
    y = x + 0.5 * rng.standard_normal((n, 1))
    grid = np.linspace(-6.0, 8.0, 40001)
    prior = np.exp(-0.5 * ((grid + 2) / 0.5) ** 2) + np.exp(-0.5 * ((grid - 2) / 0.5) ** 2)
    post = prior * np.exp(-0.5 * ((3.0 - grid) / 0.5) ** 2)
    post /= post.sum()
    mean = float((grid * post).sum())
    std = float(np.sqrt(((grid - mean) ** 2 * post).sum()))
    xa = gf.filters.make(name, seed=0, kernel="regression").assimilate(x, y, np.array([3.0]))
    assert abs(float(xa.mean()) - mean) < 0.1
    assert abs(float(xa.std()) - std) < 0.15 * std
