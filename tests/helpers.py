"""Shared test drivers: static one-step problems and linear-Gaussian runs against Kalman."""
from __future__ import annotations

import numpy as np

import genfilter as gf
from genfilter.metrics import aa_sw2


def static_analysis(flt, problem, n: int, seed: int = 0) -> np.ndarray:
    """One analysis step of ``flt`` on a static problem: returns the analysis ensemble (n, 1)."""
    rng = np.random.default_rng(seed)
    x, y = problem.sample(n, rng)
    return flt.assimilate(x, y, np.array([problem.y_obs]), problem.log_likelihood)


def static_error(flt, problem, n: int, seed: int = 0):
    """(aa-SW2 of the analysis to the exact posterior, sampling floor at this n, analysis)."""
    xa = static_analysis(flt, problem, n, seed)
    ref = problem.posterior_quantiles()
    rng = np.random.default_rng(seed + 1000)
    floor = np.mean([aa_sw2(problem.posterior_sample(n, rng), ref) for _ in range(5)])
    return aa_sw2(xa, ref), floor, xa


def kalman_run(flt, model, n: int, steps: int, seed: int = 0):
    """Run ``flt`` on a linear-Gaussian ``model`` for ``steps`` analyses.

    Returns per-step arrays (errors, floors, mean_errors, analysis ensembles), where error is the
    aa-SW2 to an exact Kalman posterior sample of 20 000 draws and floor the aa-SW2 of n exact
    draws to the same sample.
    """
    rng = np.random.default_rng(seed)
    truth, obs = model.simulate_truth(steps, rng)
    means, covs = model.kalman(obs)
    x = model.sample_initial(n, rng)
    errors, floors, mean_err, ens = [], [], [], []
    for t in range(steps):
        x = model.transition(x, rng)
        y = model.observe(x, rng)
        x = flt.assimilate(x, y, obs[t], model.log_likelihood)
        chol = np.linalg.cholesky(covs[t])
        ref = means[t] + rng.standard_normal((20_000, model.dim_x)) @ chol.T
        draw = means[t] + rng.standard_normal((n, model.dim_x)) @ chol.T
        errors.append(aa_sw2(x, ref))
        floors.append(aa_sw2(draw, ref))
        mean_err.append(np.abs(x.mean(0) - means[t]).max() / np.sqrt(np.diag(covs[t])).max())
        ens.append(x)
    return np.array(errors), np.array(floors), np.array(mean_err), ens


def small_linear_model(dim: int = 2, obs_dim: int = 1):
    return gf.models.make("linear-gaussian", dim=dim, obs_dim=obs_dim)


def decorrelated_cycle_ratio(name: str, *, dim: int, seed: int, n: int = 2000, steps: int = 10) -> float:
    """The linear-Gaussian cycle (m = dim / 2, N = 2000, 10 steps) with filter ``name`` at its defaults and ``seed``:
    checks that every step transported decorrelated pairs and returns the mean aa-SW2 over the mean
    Kalman floor (the bench's error/floor)."""
    from genfilter.cycle import run

    model = gf.models.make("linear-gaussian", dim=dim, obs_dim=dim // 2)
    r = run(model, gf.filters.make(name, seed=seed), n, steps, seed=seed, keep_particles=False)
    assert all(step["decorrelated"] for step in r.info["steps"])
    print(f"{name} decorrelated linear-gaussian per-step error/floor", (r.error / r.floor).round(2))
    return float(np.mean(r.error) / np.mean(r.floor))
