"""Held-out early stopping of the spin-up: the stopping rule of the shared
training loop, and FMF/SIF/KRF trained with part of their pairs kept aside."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import static_analysis

import genfilter as gf
from genfilter import problems
from genfilter.nn import EarlyStopping, OptimConfig, fit


class _Scalar(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(()))


def test_early_stopping_stops_past_the_held_out_optimum_and_keeps_its_weights():
    """Training pulls w from 0 to 2; the held-out loss (w - 1)² is best at w = 1. The loop must stop
    once that loss has risen for `patience` checks and restore the best check's w (near 1). Catches
    a rule that never stops (w ends near 2), stops at the first rise (patience ignored), or keeps
    the last weights instead of the best."""
    m = _Scalar()
    stop = EarlyStopping(lambda: float((m.w - 1.0) ** 2), every=5, patience=3, modules=(m,))
    losses = fit(m, lambda k: (m.w - 2.0) ** 2, 2000, OptimConfig(lr=0.01, schedule="constant"),
                 where="test", step=1, stopping=stop)
    assert stop.stopped_at == len(losses) < 2000
    assert stop.stopped_at == stop.best_at + 3 * 5          # three checks without improvement
    w = float(m.w.detach())
    assert abs(w - 1.0) < 0.05 and stop.best == pytest.approx((w - 1.0) ** 2)


def test_early_stopping_runs_to_the_end_while_the_held_out_loss_improves():
    m = _Scalar()
    stop = EarlyStopping(lambda: float((m.w - 2.0) ** 2), every=10, patience=2, modules=(m,))
    fit(m, lambda k: (m.w - 2.0) ** 2, 200, OptimConfig(lr=0.01, schedule="constant"), where="t", step=1,
        stopping=stop)
    assert stop.stopped_at == 200 and stop.best_at == 200


@pytest.mark.parametrize("name", ["fmf", "krf", pytest.param("sif-ode", marks=pytest.mark.benchmark)])
def test_holdout_spinup_stops_early_and_keeps_the_posterior(name):
    """X ~ N(0,1), Y = X + 0.5 W, y_obs = 1: posterior N(0.8, 0.2). With 20 % of N = 2000 pairs held
    out and 6000 written iterations, the spin-up must stop before the end and report where, and the
    analysis must still have the posterior's moments (the tolerances of the tests without a
    hold-out, widened by a quarter for the 1600 fitted pairs). Catches a stop at the first check or
    restored initial weights (the prior: mean 0, variance 1), and a hold-out that is never used."""
    flt = gf.filters.make(name, seed=1, holdout=0.2, spinup_iters=6000, sizing="fixed")
    prob = problems.GaussianProblem(gamma=0.5, y_obs=1.0)
    xa = static_analysis(flt, prob, 2000, seed=1)
    info = flt.info
    assert info["stopped_at"] < 6000 and 0 < info["best_at"] <= info["stopped_at"], info
    mean, var = prob.posterior_moments()
    assert abs(xa.mean() - mean) < 0.05, xa.mean()
    assert abs(xa.var() / var - 1) < 0.125, xa.var() / var


def test_no_holdout_by_default_and_none_online():
    """The default trains on every pair for the written iterations; online steps never hold out."""
    flt = gf.filters.make("fmf", seed=0, spinup_iters=50, online_iters=5, holdout=0.3)
    model = gf.models.make("linear-gaussian", dim=2, obs_dim=1)
    rng = np.random.default_rng(0)
    x = model.sample_initial(200, rng)
    for step in range(2):
        y = model.observe(x, rng)
        x = flt.assimilate(x, y, y[0], model.log_likelihood)
        assert ("stopped_at" in flt.info) == (step == 0)
    plain = gf.filters.make("fmf", seed=0, spinup_iters=50)
    plain.assimilate(x, model.observe(x, rng), np.zeros(1), model.log_likelihood)
    assert "stopped_at" not in plain.info and plain.info["iters"] == 50
