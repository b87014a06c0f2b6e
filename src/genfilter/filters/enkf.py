"""Stochastic ensemble Kalman filter with perturbed observations (Evensen 1994; Burgers et al. 1998).

The simulated observations ``y_i = h(x_i) + gamma w_i`` already carry the perturbation, so the
update is ``x_i + K (y_obs - y_i)`` with ``K = C_xy C_yy^{-1}`` from ensemble anomalies. It is the
affine special case of the triangular transport (notes §5.4) and exact for linear-Gaussian models
as N grows.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import param
from .base import DEFAULT_DIVERGENCE, Filter, FilterParams

__all__ = ["EnKF", "EnKFParams", "ensemble_gain"]


def ensemble_gain(x: np.ndarray, y: np.ndarray, ridge: float = 1e-9) -> np.ndarray:
    """The regression gain ``K = C_xy (C_yy + ridge * tr(C_yy)/m * I)^{-1}`` (n, m) of ``x`` on ``y``.

    The ridge is relative to the mean observation variance, so it is scale-free; a singular
    ``C_yy`` (an observation that does not vary over the ensemble) gets the pseudo-inverse, which
    gives that observation no weight instead of a ``LinAlgError``.
    """
    n = len(x)
    ax, ay = x - x.mean(axis=0), y - y.mean(axis=0)
    cxy, cyy = ax.T @ ay / (n - 1), ay.T @ ay / (n - 1)
    m = cyy.shape[0]
    scale = np.trace(cyy) / m
    cyy = cyy + ridge * (scale if scale > 0 else 1.0) * np.eye(m)
    try:
        if np.linalg.cond(cyy) < 1e12:
            return np.linalg.solve(cyy, cxy.T).T
    except np.linalg.LinAlgError:  # pragma: no cover - cond already guards
        pass
    return cxy @ np.linalg.pinv(cyy, rcond=1e-12, hermitian=True)


@dataclass(frozen=True, kw_only=True)
class EnKFParams(FilterParams):
    owner = "enkf"
    divergence: float = param(DEFAULT_DIVERGENCE, lo=0.0, hi=1e9,
                              doc="in a scored run, DivergenceError when the aa-SW2 exceeds this many reference "
                                  "posterior std (0 = off); no per-particle range check: the linear update leaves "
                                  "the forecast's range by design")
    ridge: float = param(1e-9, lo=0.0, hi=1.0, doc="ridge added to C_yy, relative to its mean diagonal")
    inflation: float = param(1.0, lo=1.0, hi=10.0, doc="multiplicative inflation of forecast anomalies")


class EnKF(Filter):
    """The stochastic EnKF. Its analysis ``x_i + K (y_obs - y_i)`` is not a transport onto the
    forecast's support: for an observation far in the forecast's tail (the Kalman answer itself lies
    there) or a nonlinear ``h`` (``y = x²``: a particle out in the tail has a large ``y_i`` and is moved
    further out), particles land beyond the forecast's range. That is the method's error, to be scored,
    not a divergence of the software, so the per-particle range check is off (``range_checked``); a
    blow-up still stops a scored run through the aa-SW2 bound (``divergence``)."""

    name = "enkf"
    Params = EnKFParams
    range_checked = False

    def _analysis(self, x, y, y_obs, log_likelihood):
        p = self.params
        if p.inflation != 1.0:
            xm = x.mean(axis=0)
            x = xm + p.inflation * (x - xm)
        gain = ensemble_gain(x, y, p.ridge)
        self.info = {"gain": gain}
        return x + (y_obs[None, :] - y) @ gain.T
