"""Two options that let the interpolant filters train hard online on a narrow, near-Gaussian posterior
(l63-sakov2012): ``obs_draws`` (several simulated observations per particle in the training pairs) and
``confine`` (the field evaluated inside the forecast's box)."""
import numpy as np
import pytest
import torch
from torch import nn

import genfilter as gf
from genfilter.structure import Structure


def _declared(n=3, obs_std=0.5):
    return Structure(h=lambda a: 2.0 * a, obs_cov=obs_std ** 2 * np.eye(n))


def test_obs_draws_pair_each_particle_with_its_own_y_and_fresh_draws_of_the_declared_noise():
    """M = 50 draws of N = 40 particles: the first N pairs are the given ones, every block repeats the
    particles, and the fresh y − h(x) have the declared covariance (within 10 %, 1950 draws) and zero mean; a
    draw from the wrong covariance (R instead of its square root, or the identity) would be off by 4x / 4x.
    The same gain decorrelates them as the given pairs."""
    rng = np.random.default_rng(0)
    N, n = 40, 3
    x = rng.standard_normal((N, n))
    st = _declared(n)
    y = st.h(x) + 0.5 * rng.standard_normal((N, n))
    flt = gf.filters.make("fmf", seed=0, obs_draws=50)
    flt.declare(st)
    flt.step = 3
    xd, yd = flt._more_draws(x, y, None)
    assert xd.shape == (50 * N, n) and np.array_equal(yd[:N], y) and np.array_equal(xd[N:2 * N], x)
    noise = (yd - st.h(xd))[N:]
    assert np.allclose(np.cov(noise.T), st.obs_cov, atol=0.1 * 0.25) and np.abs(noise.mean(0)).max() < 0.05
    gain = 0.3 * np.ones((n, n))
    ud, _ = flt._more_draws(x, y, gain)
    assert np.allclose(ud, xd - yd @ gain.T)


def test_obs_draws_need_a_declared_observation_model():
    flt = gf.filters.make("fmf", obs_draws=4, spinup_iters=5)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((30, 2))
    with pytest.raises(ValueError, match="obs_draws > 1 needs"):
        flt.assimilate(x, x + rng.standard_normal((30, 2)), np.zeros(2), lambda a, b: -np.sum((a - b) ** 2, 1))


def test_obs_draws_keep_a_narrow_gaussian_posterior():
    """N = 100, posterior std a tenth of the prior's, 10 draws per particle: the analysis mean within 0.4
    posterior std of Kalman's and the stds within [0.65, 1.5]x, as without the draws (the draws must not
    bias the pairs: fresh noise at the wrong scale shifts the regression and so the mean)."""
    rng = np.random.default_rng(0)
    n, noise, N = 2, 0.1, 100
    x = rng.standard_normal((N, n))
    y = x + noise * rng.standard_normal((N, n))
    y_obs = rng.standard_normal(n) + noise * rng.standard_normal(n)
    gain = 1.0 / (1.0 + noise ** 2)
    mean, std = gain * y_obs, np.sqrt(1.0 - gain)
    flt = gf.filters.make("fmf", seed=0, obs_draws=10, gain="declared")
    flt.declare(Structure(h=lambda a: a, obs_cov=noise ** 2 * np.eye(n)))
    xa = flt.assimilate(x, y, y_obs, lambda a, b: -0.5 * np.sum((b - a) ** 2, axis=1) / noise ** 2)
    assert np.max(np.abs(xa.mean(axis=0) - mean)) < 0.4 * std, (xa.mean(axis=0), mean)
    ratio = xa.std(axis=0, ddof=1) / std
    assert np.all((ratio > 0.65) & (ratio < 1.5)), ratio


class _Recorder(nn.Module):
    """The filter's fields, scaled up (a steep field, as heavy online training can leave) and recording
    every state they are evaluated at."""

    def __init__(self, fields, scale: float):
        super().__init__()
        self.fields, self.scale, self.seen = fields, scale, []

    def forward(self, x, y, tau, need_eta=True):
        self.seen.append(x.detach().clone())
        b, eta = self.fields(x, y, tau, need_eta)
        return self.scale * b + 3.0, eta


@pytest.mark.parametrize("confine", [False, True])
def test_confine_keeps_the_fields_inputs_inside_the_forecasts_box(confine):
    """With a steep field that pushes every particle far out, the unconfined ODE evaluates the network
    well beyond the forecast's range and carries the particles there; confined, every evaluation is inside
    the box widened by a tenth of its width, and so is FMF's analysis, whose velocity is kept pointing at an
    endpoint in the box (a clamp to the wrong bounds, or one of the inputs alone, would fail)."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((50, 2))
    flt = gf.filters.make("fmf", seed=0, spinup_iters=10, confine=confine, ode_tol=0.0, steps=8, decorrelate=False)
    flt.assimilate(x, x + rng.standard_normal((50, 2)), np.zeros(2), lambda a, b: -np.sum((a - b) ** 2, 1))
    rec = _Recorder(flt.net, scale=50.0)
    flt.net = rec
    xs = torch.as_tensor(x, dtype=torch.float32)
    xa = flt.transport(xs, xs, torch.zeros(1, 2))
    seen = torch.cat(rec.seen)
    lo, hi = xs.min(0).values, xs.max(0).values
    pad = 0.1 * (hi - lo) + 1e-4
    within = lambda v: bool(((v >= lo - pad) & (v <= hi + pad)).all())
    assert within(seen) == confine and within(xa) == confine
