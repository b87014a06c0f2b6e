"""Stochastic ensemble Kalman filter with perturbed observations (Evensen 1994; Burgers et al. 1998).

The simulated observations ``y_i = h(x_i) + gamma w_i`` already carry the perturbation, so the
update is ``x_i + K (y_obs - y_i)`` with ``K = C_xy C_yy^{-1}`` from ensemble anomalies. It is the
affine special case of the triangular transport (notes §5.4) and exact for linear-Gaussian models
as N grows.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import Params, param
from .base import Filter


@dataclass(frozen=True, kw_only=True)
class EnKFParams(Params):
    owner = "enkf"
    jitter: float = param(1e-9, lo=0.0, hi=1.0, doc="relative ridge added to C_yy before solving")
    inflation: float = param(1.0, lo=1.0, hi=10.0, doc="multiplicative inflation of forecast anomalies")


class EnKF(Filter):
    name = "enkf"
    Params = EnKFParams

    def _analysis(self, x, y, y_obs, log_likelihood):
        p = self.params
        xm = x.mean(axis=0)
        if p.inflation != 1.0:
            x = xm + p.inflation * (x - xm)
        ax, ay = x - xm, y - y.mean(axis=0)
        n = len(x)
        cxy, cyy = ax.T @ ay / (n - 1), ay.T @ ay / (n - 1)
        cyy = cyy + p.jitter * np.trace(cyy) / len(cyy) * np.eye(len(cyy))
        gain = np.linalg.solve(cyy, cxy.T).T
        self.info = {"gain": gain}
        return x + (y_obs[None, :] - y) @ gain.T
