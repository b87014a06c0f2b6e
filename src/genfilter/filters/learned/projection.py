"""What the ensemble fixes outside the learned map: coordinates (and combinations) that are affine in y,
the linear regression of the pairs, and how far the observation lies beyond the simulated ones."""
from __future__ import annotations

import numpy as np
import torch

from ..enkf import ensemble_gain

__all__ = ["DETERMINED_RESIDUAL", "MAX_COMBINATION_DIM", "EXTRAPOLATION_WARN"]


# A state coordinate whose regression residual on y has at most this share of its own spread is taken as
# determined by the observations (10^-6: the gain's ridge leaves a noise-free observation's residual at 10^-9).
DETERMINED_RESIDUAL = 1e-6
# The largest state dimension for which combinations of coordinates are checked too (_keep_determined): the
# check costs an N × n² product and an n × n eigenproblem per step (seconds at this bound).
MAX_COMBINATION_DIM = 2048
# How far (in spreads of the simulated observations) the realised observation may lie beyond their range
# before a learned filter warns that its map extrapolates (there OTF, KRF and SBF lag the exact posterior).
EXTRAPOLATION_WARN = 0.5


def _pair_regression(x: np.ndarray, y: np.ndarray, tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The least-squares gain ``K`` (n, m) of the standardised pairs' x on y and the std of each coordinate's
    residual ``x − K y`` (n,), as the filter's tensors: the shape of the "regression" kernel."""
    gain = ensemble_gain(x, y)
    return tensor(gain), tensor((x - y @ gain.T).std(axis=0))


def _beyond_range(y: torch.Tensor, y_obs: torch.Tensor) -> float:
    """How far ``y_obs`` (1, m) lies outside the per-coordinate range of the pairs' ``y`` (N, m), both
    standardised, so in units of each coordinate's spread (0 inside)."""
    lo, hi = y.min(dim=0).values, y.max(dim=0).values
    return float(torch.clamp(torch.maximum(y_obs[0] - hi, lo - y_obs[0]), min=0.0).max()) if y.shape[1] else 0.0


def _keep_determined(xa: np.ndarray, x: np.ndarray, y: np.ndarray, y_obs: np.ndarray,
                     gain: np.ndarray | None = None) -> None:
    """Set, in place, the analysis of each coordinate, and of each linear combination of coordinates, that
    the ensemble makes an affine function of y.

    There ``x_k = (K y)_k + u_k`` with u_k (nearly) the same for every particle (a noise-free linear
    observation of x_k, or of x_k plus observed terms), so the posterior is the point mass at
    ``(K y_obs)_k + u_k``, which the networks cannot represent (the EnKF's analysis is exact there). Each
    particle keeps its own residual u_k, so a residual of tiny spread keeps it. With no more particles than
    m + 1 the regression fits every coordinate exactly in the sample, which says nothing, so nothing is set.

    The same holds for a combination c·x whose residual has no spread: a conserved quantity of the model
    (x_2 = x_0 + x_1 in every particle, so c·K = 0) or a noise-free observation of a sum. Each particle's
    analysis is moved, by the shortest step in units of each coordinate's spread, onto the value its forecast
    gives that combination. This needs more particles than n + m + 1, or the sample alone leaves directions
    without spread, and at most ``MAX_COMBINATION_DIM`` coordinates. Measurements: ``docs/notes/code-notes.md``
    (*What the ensemble fixes outside the map*)."""
    n_particles, dim_x = x.shape
    if n_particles <= y.shape[1] + 1:
        return
    spread = x.std(axis=0)
    if gain is None:
        gain = ensemble_gain(x, y)
    resid = x - y @ gain.T
    target = resid + y_obs @ gain.T   # each particle's analysis along a direction its residual fixes
    determined = (resid.std(axis=0) <= DETERMINED_RESIDUAL * spread) & (spread > 0)
    if np.any(determined):
        xa[:, determined] = target[:, determined]
    if n_particles <= dim_x + y.shape[1] + 1 or dim_x > MAX_COMBINATION_DIM:
        return
    scale = np.where(spread > 0, spread, 1.0)
    r = (resid - resid.mean(axis=0)) / scale
    variance, directions = np.linalg.eigh(r.T @ r / n_particles)
    null = directions[:, variance <= DETERMINED_RESIDUAL ** 2]
    if null.shape[1] == 0:
        return
    xs = xa / scale
    xs += ((target / scale - xs) @ null) @ null.T
    xa[:] = xs * scale
