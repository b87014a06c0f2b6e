"""Stochastic ensemble Kalman filter with perturbed observations (Evensen 1994; Burgers et al. 1998).

The simulated observations ``y_i = h(x_i) + v_i`` already carry the perturbations, so the update
is ``x_i + K (y_obs - y_i)``. Where the model declares ``y = h(x) + N(0, R)`` the gain is
``K = C_xh (C_hh + R)^{-1}`` from the ensemble of ``h(x_i)`` and ``R`` itself, which exists for any
N (also N <= m); otherwise it is the simulation-based regression gain ``C_xy C_yy^{-1}``. It is the
affine special case of the triangular transport and exact for linear-Gaussian models as N grows.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import param
from .base import DEFAULT_DIVERGENCE, Filter, FilterParams

__all__ = ["EnKF", "EnKFParams", "ensemble_gain", "declared_gain", "GAINS"]

GAINS = ("auto", "declared", "simulated")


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


def declared_gain(x: np.ndarray, hx: np.ndarray, obs_cov: np.ndarray) -> np.ndarray:
    """The gain ``K = C_xh (C_hh + R)^{-1}`` (n, m) from the ensemble of ``h(x)`` and the declared ``R``.

    ``C_hh + R`` is positive definite whatever N, so the gain exists for N <= m. For m > N it is
    computed in ensemble space, ``A^T (H^T R^{-1} H + (N-1) I)^{-1} H^T R^{-1}`` with ``H`` the
    (N, m) anomalies of ``h(x)``: an N x N solve instead of an m x m one (the same matrix).
    """
    n = len(x)
    ax, ah = x - x.mean(axis=0), hx - hx.mean(axis=0)
    m = ah.shape[1]
    if m <= n:
        chh = ah.T @ ah / (n - 1) + obs_cov
        cxh = ax.T @ ah / (n - 1)
        return np.linalg.solve(chh, cxh.T).T
    rinv_h = np.linalg.solve(obs_cov, ah.T)                       # R^{-1} H^T (m, N)
    small = ah @ rinv_h + (n - 1) * np.eye(n)                      # H R^{-1} H^T + (N-1) I
    return ax.T @ np.linalg.solve(small, rinv_h.T)


@dataclass(frozen=True, kw_only=True)
class EnKFParams(FilterParams):
    owner = "enkf"
    divergence: float = param(DEFAULT_DIVERGENCE, lo=0.0, hi=1e9,
                              doc="in a scored run, DivergenceError when the aa-SW2 exceeds this many reference "
                                  "posterior std (0 = off); no per-particle range check: the linear update leaves "
                                  "the forecast's range by design")
    ridge: float = param(1e-9, lo=0.0, hi=1.0, doc="ridge added to C_yy of the simulation-based gain, relative to "
                                                   "its mean diagonal")
    # keyed at 1 as before (the EnKF's stored runs carry it); applied in the cycle like every filter's
    inflation: float = param(1.0, lo=1.0, hi=10.0,
                             doc="multiplicative inflation of the forecast anomalies, applied in the cycle before "
                                 "the forecast's observations are simulated (1 = none)")
    gain: str = param("auto", choices=GAINS, keyless_value="simulated",
                      doc="'declared': C_xh (C_hh + R)^-1 from h and R that the model declares; 'simulated': "
                          "C_xy C_yy^-1 from the simulated observations; 'auto': declared where the model declares "
                          "them")
    center: bool = param(False, keyless_default=True,
                         doc="with the declared gain, centre the observation perturbations y_i - h(x_i) over the "
                             "ensemble (their mean is sampling noise)")


class EnKF(Filter):
    """The stochastic EnKF. Its analysis ``x_i + K (y_obs - y_i)`` is not a transport onto the
    forecast's support: for an observation far in the forecast's tail or a nonlinear ``h``,
    particles land beyond the forecast's range. That is the method's error, to be scored, not a
    divergence of the software, so the per-particle range check is off (``range_checked``); a
    blow-up still stops a scored run through the aa-SW2 bound (``divergence``)."""

    name = "enkf"
    Params = EnKFParams
    range_checked = False

    def _analysis(self, x, y, y_obs, log_likelihood):
        p = self.params
        declared = self.structure.gaussian and p.gain != "simulated"
        if p.gain == "declared" and not self.structure.gaussian:
            raise ValueError(f"{self.where()}: gain='declared' needs a model that declares y = h(x) + N(0, R) "
                             "(h and obs_std or obs_cov)")
        if declared:
            hx = np.asarray(self.structure.h(x), dtype=np.float64)
            gain = declared_gain(x, hx, self.structure.obs_cov)
            innovation = y_obs[None, :] - y
            if p.center:
                v = y - hx
                innovation = innovation + v.mean(axis=0)
        else:
            gain = ensemble_gain(x, y, p.ridge)
            innovation = y_obs[None, :] - y
        self.info = {"gain": gain, "declared": declared}
        return x + innovation @ gain.T
