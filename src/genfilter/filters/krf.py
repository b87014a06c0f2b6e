"""Knothe–Rosenblatt filter (KRF, paper ``sec:KRF``; Spantini, Baptista & Marzouk 2022).

A monotone triangular map ``S`` (:class:`genfilter.nn.monotone.MonotoneTriangularMap`) is
learned by maximum likelihood (paper ``eq:KRF``) on the standardised pairs ``(X^i, Y^i)``, and
each forecast particle is moved by the composed map of paper ``eq:KRFcomposed``::

    x_a^i = S(., y_obs)^{-1}( S(X^i, Y^i) )

(the paper writes ``S(y, x)``; genfilter's networks take ``(x, y)``). :meth:`KRF.fit` takes AdamW steps
on the NLL over mini-batches of the (optionally jittered) pairs; :meth:`KRF.transport` inverts
coordinate-wise at ``y_obs`` from each particle's own ``x``, with a tail continuation beyond the range of
the forecast ``x_k`` (``tail_slope``, ``tail_z``; :mod:`genfilter.nn.monotone`). An inversion residual
above ``tol`` raises :class:`genfilter.errors.InversionError`.

``tail_z`` limits the continuation's target to ``+-tail_z`` (default 6: probability 2e-9 under the N(0, 1)
reference): an isolated forecast particle, mapped by an untrained extrapolation of the trunk, otherwise
lands far beyond the data and feeds back through its next observation. ``y_smoothing`` (faded by the size
rule where the pairs per input are many: :func:`faded_bandwidth`) smooths the pairs' ``y`` alone, as OTF
smooths its pairs, so the learned map depends on ``y`` more smoothly and the composed map moves fewer
particles between modes; ``y_kernel="regression"`` moves each x along the pairs' regression on y with it.
Measurements for both: ``docs/notes/code-notes.md`` (*KRF*).

``affine=True`` first whitens ``x`` given ``y`` with the ensemble's affine KR map ``w = L^{-1}(x - K y)``
(exact for Gaussians) and learns the network on ``w``: better on linear-Gaussian models, worse on the
bimodal quadratic benchmark, so off by default.

``local=True`` makes the map sparse (:class:`~genfilter.nn.monotone.LocalMonotoneMap`): component ``k``
conditions only on the observations and the earlier coordinates within ``radius`` of the declared
positions, one shared trunk for all components; with ``decorrelate=True`` the gain is tapered to the
neighbourhood.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ..errors import InversionError, NonFiniteError
from ..nn import fit as nn_fit
from ..nn.monotone import LocalMonotoneMap, MonotoneTriangularMap
from ..params import choice, int_range, like, linear_range, param
from .enkf import ensemble_gain
from .learned import (KERNELS, ONLINE_SPACE, TRAINING_SPACE, HoldoutParams, LearnedFilter, LocalMapParams, NetParams,
                      TrainingParams, level_rate, online_passes, pairs_per_input)

# InversionError and MonotoneTriangularMap are re-exported: their homes are genfilter.errors and
# genfilter.nn.monotone, but `from genfilter.filters.krf import ...` keeps working.
__all__ = ["KRF", "KRFParams", "InversionError", "MonotoneTriangularMap"]


@dataclass(frozen=True, kw_only=True)
class KRFParams(TrainingParams, NetParams, HoldoutParams, LocalMapParams):
    """Hyper-parameters of KRF: the trunk's architecture (``width``, ``depth``, ``act``,
    ``layernorm`` of :class:`NetParams`), the head and quadrature, the inversion, training."""

    owner = "krf"
    head_width: int = param(32, lo=1, hi=1024, doc="tanh units of the slope head g_k(t)")
    quad_nodes: int = param(8, lo=1, hi=128, doc="Gauss-Legendre nodes of the integral over [0, x_k]")
    slope_floor: float = param(1e-2, lo=1e-6, hi=1.0, doc="eps added to softplus(g): minimum slope")
    newton_iters: int = param(100, lo=1, hi=10_000, doc="maximum safeguarded-Newton iterations")
    tail_slope: float = param(1.0, lo=0.0, hi=1e3,
                              doc="minimum slope of the linear continuation of S_k beyond the training x_k "
                                  "in the inversion (0 = off: the learned map everywhere)")
    tol: float = param(1e-6, lo=1e-14, hi=1e-2, doc="maximum allowed inversion residual (standardised)")
    tail_z: float = param(6.0, lo=0.0, hi=1e3,
                          doc="largest |z_k| that the tail continuation maps beyond the training x_k: a root out there "
                              "is at most the continuation's root of +-tail_z (0 = no limit)")
    affine: bool = param(False, doc="whiten x given y by the ensemble's affine KR map (EnKF part) first")
    smoothing: float = param(0.0, lo=0.0, hi=1.0,
                             doc="kernel smoothing of the training pairs: std of the Gaussian jitter added "
                                 "to standardised x and y of each mini-batch (0 = off)")
    y_smoothing: float = param(0.3, lo=0.0, hi=0.9, keyless_value=0.0,
                               doc="kernel smoothing of the pairs' y alone, variance-preserving: each mini-batch's "
                                   "standardised y becomes sqrt(1-h^2) y + h xi (0 = off); the size rule fades it "
                                   "where the pairs per input are many (KRF.size_rule)")
    y_kernel: str = param("isotropic", choices=KERNELS, keyless_default=True,
                          doc="'regression': under y_smoothing each particle's x moves along the pairs' linear "
                              "regression on y with its jittered y, so a Gaussian joint keeps its law (needed at a "
                              "strong bandwidth, where an unmoved x loses y's pull); 'isotropic': x stays")
    online_lr: float = like(TrainingParams, "online_lr", 3e-4)
    decorrelate: bool | str = like(TrainingParams, "decorrelate", False,
                                   doc="as for the other learned filters, but off by default: KRF's likelihood fit "
                                       "lost on linear-Gaussian posteriors with it; its own linear part is ``affine``")


# Pairs per input (the size rule's r) up to which KRF's y-smoothing keeps its written bandwidth.
Y_SMOOTHING_FULL_UP_TO = 10.0

# Below half the reference's pairs per input, KRF's pairs get kernel smoothing (``smoothing``) of
# this std; r >= 1 (the bench's sizes, N = 10^4) is untouched (code-notes: KRF).
FEW_PAIRS_SMOOTHING, FEW_PAIRS_SMOOTHING_BELOW = 0.2, 0.5


def faded_bandwidth(h: float, dim_x: int, dim_y: int, n_particles: int) -> float:
    """KRF's ``y_smoothing`` for a problem's size: the written ``h`` up to r = 10 pairs per input
    (:func:`~genfilter.filters.learned.pairs_per_input`), then ``h * 10 / r``. A smoothing bandwidth
    has to shrink as the pairs grow, or its bias stays where the fit no longer needs the
    regularisation (the error it adds grows as h^2)."""
    r = pairs_per_input(dim_x, dim_y, n_particles)
    if r <= Y_SMOOTHING_FULL_UP_TO * (1 + 1e-9):   # r = 10 exactly (n = 10, N = 10^4) keeps h
        return float(h)
    return round(float(h) * Y_SMOOTHING_FULL_UP_TO / r, 3)


class KRF(LearnedFilter):
    """Knothe–Rosenblatt filter: learned monotone triangular map, composed-map analysis."""

    name = "krf"
    Params = KRFParams
    online_iters_per_level = 16
    # a smaller online batch did not help KRF: it keeps its own
    sized_widths, sized_length, sized_online = ("width",), True, False
    search_space = {"stage1": {**TRAINING_SPACE, "spinup_iters": int_range(500, 3000, log=True),
                               "head_width": int_range(8, 64, log=True), "quad_nodes": int_range(4, 16),
                               "smoothing": linear_range(0.0, 0.3), "affine": choice(False, True)},
                    "stage2": ONLINE_SPACE}

    @classmethod
    def size_rule(cls, base, dim_x, dim_y, n_particles, given=frozenset()):
        """The shared rule; the online rate falls above the written budget level
        (:func:`~genfilter.filters.learned.level_rate`); below N = 10^3 the online steps make the
        written passes over the pairs (:func:`~genfilter.filters.learned.online_passes`); ``y_smoothing``
        fades where the pairs per input are many (:func:`faded_bandwidth`); and where they are fewer
        than half the reference's, jitter on the pairs (``smoothing``) regularises the fit. Measurements:
        ``docs/notes/code-notes.md`` (*KRF*)."""
        rule = {**super().size_rule(base, dim_x, dim_y, n_particles, given), **level_rate(cls, base),
                "online_iters": online_passes(base, n_particles),
                "y_smoothing": faded_bandwidth(base.y_smoothing, dim_x, dim_y, n_particles)}
        if base.local:   # a local map's inputs do not grow with n: the written width, no pair jitter
            rule.pop("width", None)
            return rule
        # No held-out early stopping at any size: with few pairs the held-out NLL is ruled by the pairs
        # the conditioners extrapolate to, and it stopped the spin-up far too early (code-notes: KRF).
        if pairs_per_input(dim_x, dim_y, n_particles) < FEW_PAIRS_SMOOTHING_BELOW:
            rule["smoothing"] = FEW_PAIRS_SMOOTHING
        return rule

    def build(self, dim_x: int, dim_y: int) -> None:
        p = self.params
        shape = dict(width=p.width, depth=p.depth, head_width=p.head_width, quad_nodes=p.quad_nodes,
                     slope_floor=p.slope_floor, act=p.act, layernorm=p.layernorm)
        tables = self.neighbourhood_tables()
        if tables is not None:
            self.net = LocalMonotoneMap(*tables, dim_y, **shape).to(self.device)
        else:
            self.net = MonotoneTriangularMap(dim_x, dim_y, **shape).to(self.device)

    def _affine(self, x: torch.Tensor, y: torch.Tensor) -> None:
        """The ensemble's affine KR map ``w = L^{-1}(x - K y)`` (lower-triangular in x).

        ``K = C_xy C_yy^{-1}`` (:func:`ensemble_gain`, on the CPU in float64) and
        ``L L^T = C_xx - K C_yx`` from the standardised pairs: the exact KR map of a Gaussian
        joint, so the network only learns the non-Gaussian remainder;
        with the network at its identity initialisation the analysis is exactly the stochastic
        EnKF. Without ``affine``: ``K = 0``, ``L = I``.
        """
        n, m = x.shape[1], y.shape[1]
        f64 = dict(dtype=torch.float64, device=self.device)
        if not self.params.affine:
            self.K, self.L = torch.zeros(n, m, **f64), torch.eye(n, **f64)
            return
        xd, yd = x.double(), y.double()
        self.K = torch.as_tensor(ensemble_gain(xd.cpu().numpy(), yd.cpu().numpy()), **f64)
        xd, yd = xd - xd.mean(0), yd - yd.mean(0)
        N = x.shape[0]
        cxx, cxy = xd.T @ xd / (N - 1), xd.T @ yd / (N - 1)
        P = cxx - self.K @ cxy.T
        P = 0.5 * (P + P.T) + 1e-6 * torch.eye(n, **f64)
        self.L = torch.linalg.cholesky(P)

    def _whiten(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """``w = L^{-1}(x - K y)`` in float64 (rows are particles)."""
        r = x.double() - y.double() @ self.K.T
        return torch.linalg.solve_triangular(self.L, r.T, upper=False).T

    def _fill_fixed(self, w: torch.Tensor) -> torch.Tensor:
        """``w`` with each coordinate that has no spread in the forecast (``fixed_x``) replaced by a
        standard normal placeholder, the same draws in the fit and the transport of one step.

        The likelihood of a point mass is unbounded: the fit drives that component's slope to infinity
        and wrecks the shared trunk (a 3-D Gaussian problem with one fixed coordinate gave x₁ an
        analysis mean of 3.9 at 1000 spin-up iterations, for an exact 1.38). An independent
        placeholder is fitted as such, and the analysis gives the fixed coordinate back its value."""
        fixed = self.fixed_x
        if fixed is None or not bool(fixed.any()):
            return w
        gen = torch.Generator(device=self.device).manual_seed(self.seed * 1_000_003 + self.step)
        w = w.clone()
        w[:, fixed] = torch.randn((w.shape[0], int(fixed.sum())), generator=gen, device=self.device).to(w.dtype)
        return w

    def fit(self, x: torch.Tensor, y: torch.Tensor, *, iters: int, spinup: bool) -> dict:
        p = self.params
        self._affine(x, y)
        w = self._fill_fixed(self._whiten(x, y).to(x.dtype))
        split = self.holdout_split(x.shape[0], spinup)
        stop = None
        if split is not None:   # held-out negative log-likelihood of the unsmoothed pairs
            fit_i, held = split
            hw, hy = w[held], y[held]
            stop = self.early_stopping(lambda: float(self.net.nll(hw, hy)), iters, self.net)
            w, y = w[fit_i], y[fit_i]
        n = w.shape[0]
        gain = None
        if p.y_smoothing > 0 and p.y_kernel == "regression":   # the fit pairs' regression of w on y, (n, m)
            gain = torch.as_tensor(ensemble_gain(w.double().cpu().numpy(), y.double().cpu().numpy()),
                                   dtype=w.dtype, device=w.device)

        def loss_fn(_k: int) -> torch.Tensor:
            i = self.batch_indices(n, p.batch(spinup))
            wb, yb = w[i], y[i]
            if p.smoothing > 0:  # kernel-smoothed empirical joint: a smoother map, less degeneracy
                wb = wb + p.smoothing * torch.randn(wb.shape, generator=self.gen, device=self.device)
                yb = yb + p.smoothing * torch.randn(yb.shape, generator=self.gen, device=self.device)
            if p.y_smoothing > 0:  # a smoother dependence on y, with x's conditional widths left as they are
                yj = self.kernel_smooth(yb, p.y_smoothing)
                if gain is not None:   # x follows its linear regression on y: w = K y + u becomes K y~ + u
                    wb = wb + (yj - yb) @ gain.T
                yb = yj
            return self.net.nll(wb, yb)

        self.net.train()
        losses = nn_fit(self.net, loss_fn, iters, p.optim(spinup), where=self.where(), step=self.step,
                        stopping=stop)
        return {"loss": losses[-1] if losses else None, **self.stopping_log(stop)}

    @torch.no_grad()
    def standard_map(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The learned ``S(x, y)`` on standardised inputs (float64 head) and ``dS_k/dx_k``."""
        z, der = self.net(self._whiten(x, y), y, head_dtype=torch.float64)
        return z, der / torch.diagonal(self.L)

    @torch.no_grad()
    def transport(self, x: torch.Tensor, y: torch.Tensor, y_obs: torch.Tensor) -> torch.Tensor:
        """``x_a = K y_obs + L S(., y_obs)^{-1}(S(w, Y))``, ``w = L^{-1}(X - K Y)`` (paper ``eq:KRFcomposed``)."""
        p = self.params
        self.net.eval()
        w = self._fill_fixed(self._whiten(x, y))
        c, u, a = self.net.context(w, y)
        val, _ = self.net.integral(u, a, w.to(u.dtype), derivative=False)  # float32: z is only the target
        z = (c + val).double()
        if not bool(torch.isfinite(z).all()):
            raise NonFiniteError(f"{self.where()}: S(X, Y) is not finite at analysis step {self.step}")
        bounds = (w.min(0).values, w.max(0).values) if p.tail_slope > 0 else None
        wa, diag = self.net.invert(z, y_obs, x_init=w, max_iter=p.newton_iters, tol=p.tol, bounds=bounds,
                                   tail_slope=p.tail_slope, tail_z=p.tail_z)
        xa = y_obs.double() @ self.K.T + wa @ self.L.T
        self.last_z = z
        self.last_inversion = {**diag, "max_abs_z": float(z.abs().max()), "max_abs_xa": float(xa.abs().max()),
                               "max_abs_y_obs": float(y_obs.abs().max())}
        self.transport_info = {"inversion": self.last_inversion}
        return xa
