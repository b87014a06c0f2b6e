"""Narrow posteriors: where the observations fix most of the state, a learned filter must do at least what
the EnKF does. The affine start (``decorrelate``: transport u = x − K y, add K y_obs back) gives it the
EnKF's update for free; "auto" takes it where the pairs look Gaussian or where the regression explains
most of the forecast's variance."""
import numpy as np
import pytest

import genfilter as gf
from genfilter.filters.learned import linear_share, LINEAR_SHARE
from genfilter.experiment.configs import load_config

LEARNED = ["otf", "fmf", "sif-ode", "sif-sde", "sbf", "krf"]


def _narrow_problem(seed: int, n: int = 2, noise: float = 0.1, N: int = 100):
    """x ~ N(0, I), y = x + N(0, noise² I): the posterior std is 0.0995, a tenth of the prior's."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((N, n))
    y = x + noise * rng.standard_normal((N, n))
    y_obs = rng.standard_normal(n) + noise * rng.standard_normal(n)
    gain = 1.0 / (1.0 + noise ** 2)
    post_mean, post_std = gain * y_obs, np.sqrt(1.0 - gain)
    loglik = lambda xx, yy: -0.5 * np.sum((yy - xx) ** 2, axis=1) / noise ** 2
    return x, y, y_obs, loglik, post_mean, post_std


@pytest.mark.parametrize("name", LEARNED)
def test_a_narrow_gaussian_posterior_is_met_at_n100(name):
    """Static linear-Gaussian, posterior std 0.1× the prior's, N = 100 pairs: the analysis mean within
    0.4 posterior std of Kalman's (the EnKF's own Monte-Carlo error here is 0.06–0.3) and each std within
    [0.65, 1.5]× Kalman's. A map trained on the raw pairs misses the mean by 0.4–2 posterior stds (KRF at
    its defaults, which keep ``decorrelate`` off: it lost on linear-Gaussian cycles with it, so here its
    linear part ``affine`` is on), and kernel smoothing of x, were it applied to x and not to u, would
    widen the posterior about 1.5×."""
    x, y, y_obs, loglik, mean, std = _narrow_problem(seed=0)
    kw = {"affine": True} if name == "krf" else {}
    xa = gf.filters.make(name, seed=0, **kw).assimilate(x, y, y_obs, loglik)
    assert np.max(np.abs(xa.mean(axis=0) - mean)) < 0.4 * std, (xa.mean(axis=0), mean)
    ratio = xa.std(axis=0, ddof=1) / std
    assert np.all((ratio > 0.65) & (ratio < 1.5)), ratio


def test_krf_without_its_linear_part_misses_a_narrow_posterior():
    """Why KRF's ``affine`` matters here: the monotone map on raw pairs leaves the mean more than 0.4
    posterior std off on this problem (measured 0.45, 1.26, 2.06 on seeds 0–2)."""
    errors = []
    for seed in (1, 2):
        x, y, y_obs, loglik, mean, std = _narrow_problem(seed)
        xa = gf.filters.make("krf", seed=seed).assimilate(x, y, y_obs, loglik)
        errors.append(np.max(np.abs(xa.mean(axis=0) - mean)) / std)
    assert min(errors) > 0.4, errors


def test_linear_share_separates_the_linear_problems_from_the_folded_ones():
    """The first forecast of Lorenz-63 with every coordinate observed (l63-sakov2012) has a share above
    LINEAR_SHARE, those of Lorenz-63 with x_3 observed and of the quadratic model well below it, where the
    regression folds the posterior (measured: 0.75–0.83, 0.32, ≤ 0.01). A share computed on raw
    covariances, or without the coordinates' own variances, would mix them up."""
    cfg = load_config("l63-sakov2012")
    cases = [(gf.models.make(cfg.model, **cfg.model_params), True),
             (gf.models.make("lorenz63"), False), (gf.models.make("quadratic", dim=4), False)]
    for model, linear in cases:
        rng = np.random.default_rng(1)
        x = model.transition(model.sample_initial(100, rng), rng)
        share = linear_share(x, model.observe(x, rng))
        assert (share >= LINEAR_SHARE + 0.1) if linear else (share <= LINEAR_SHARE - 0.1), (model.name, share)
    assert linear_share(np.ones((10, 2)), np.zeros((10, 1))) == 0.0      # no spread: nothing explained


def test_auto_takes_the_linear_route_and_holds_it():
    """On pairs that fail the Gaussianity test but are mostly explained by a regression, "auto"
    decorrelates, says so in ``info``, and does not leave the route at a later, less linear step."""
    rng = np.random.default_rng(0)
    N = 200
    x = rng.standard_normal((N, 2)) ** 3            # heavy-tailed: not Gaussian
    y = x + 0.1 * rng.standard_normal((N, 2))
    flt = gf.filters.make("fmf", seed=0, spinup_iters=50, online_iters=5)
    loglik = lambda xx, yy: -0.5 * np.sum((yy - xx) ** 2, axis=1) / 0.01
    flt.assimilate(x, y, y[0], loglik)
    assert flt.info["decorrelated"] and flt.info.get("linear_route") and not flt.info.get("gaussianity_gaussian")
    flt.assimilate(x, rng.standard_normal((N, 2)), y[0], loglik)   # y now unrelated to x
    assert flt.info["decorrelated"] and not flt.info.get("respun")


def test_the_share_is_adjusted_for_the_fitted_slopes():
    """With N ≤ m + 1 pairs the in-sample regression is exact for any law: no share (else the route
    would collapse the ensemble onto K y_obs); with y unrelated to x the adjusted share is about 0, where
    the raw one would be m / (N − 1)."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal((8, 3))
    assert linear_share(x, rng.standard_normal((8, 10))) == 0.0
    x = rng.standard_normal((400, 3))
    assert abs(linear_share(x, rng.standard_normal((400, 40)))) < 0.05
