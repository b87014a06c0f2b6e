"""Static conditioning problems with exact posteriors, for verifying any filter's analysis step.

Each problem draws the training data ``(X^i, Y^i)`` of the paper's problem statement and knows
the exact posterior ``P_{X|Y=y_obs}``: in closed form (Gaussian) or by 1-D quadrature
(bimodal), as quantiles usable directly as an aa-SW2 reference.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special

__all__ = ["StaticProblem", "GaussianProblem", "BimodalProblem"]


@dataclass
class StaticProblem:
    """One analysis step: prior X ~ N(0, 1) in 1-D, an observation model, a realised y_obs."""

    y_obs: float

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` pairs (x (n, 1), y (n, 1)) of the joint law."""
        x = rng.standard_normal((n, 1))
        return x, self.observe(x, rng)

    def observe(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def log_likelihood(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    # exact posterior by quadrature on a fine grid (valid for every 1-D problem)
    def _grid(self, lo: float = -8.0, hi: float = 8.0, k: int = 200_001):
        g = np.linspace(lo, hi, k)
        logp = -0.5 * g**2 + self.log_likelihood(np.array([self.y_obs]), g[:, None])
        p = np.exp(logp - logp.max())
        cdf = np.cumsum(p)
        return g, p / p.sum(), cdf / cdf[-1]

    def posterior_quantiles(self, q: int = 20_000) -> np.ndarray:
        """The posterior quantile function at midpoints ``(j + 1/2)/q``, shape (q, 1)."""
        g, _, cdf = self._grid()
        u = (np.arange(q) + 0.5) / q
        return np.interp(u, cdf, g)[:, None]

    def posterior_sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        g, _, cdf = self._grid()
        return np.interp(rng.random(n), cdf, g)[:, None]

    def posterior_moments(self) -> tuple[float, float]:
        g, p, _ = self._grid()
        mean = float(np.sum(g * p))
        return mean, float(np.sum((g - mean) ** 2 * p))

    def mass_above_zero(self) -> float:
        g, p, _ = self._grid()
        return float(p[g > 0].sum())


@dataclass
class GaussianProblem(StaticProblem):
    """``X ~ N(0,1)``, ``Y = X + gamma W``: posterior ``N(y/(1+g^2), g^2/(1+g^2))``."""

    y_obs: float = 1.0
    gamma: float = 0.5

    def observe(self, x, rng):
        return x + self.gamma * rng.standard_normal(x.shape)

    def log_likelihood(self, y, x):
        return -0.5 * np.sum((np.asarray(y)[None, :] - x) ** 2, axis=1) / self.gamma**2

    def posterior_moments(self):
        g2 = self.gamma**2
        return self.y_obs / (1 + g2), g2 / (1 + g2)

    def ot_map(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The exact conditional Brenier map ``T(x, y) = y/(1+g^2) + x g/sqrt(1+g^2)``."""
        g2 = self.gamma**2
        return y / (1 + g2) + x * math.sqrt(g2) / math.sqrt(1 + g2)

    def kr_map(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The exact standardising KR map ``S(y, x) = (x - y/(1+g^2)) / sqrt(g^2/(1+g^2))``."""
        g2 = self.gamma**2
        return (x - y / (1 + g2)) / math.sqrt(g2 / (1 + g2))

    def posterior_quantiles(self, q: int = 20_000):
        mean, var = self.posterior_moments()
        u = (np.arange(q) + 0.5) / q
        return (mean + math.sqrt(var) * math.sqrt(2) * special.erfinv(2 * u - 1))[:, None]


@dataclass
class BimodalProblem(StaticProblem):
    """``X ~ N(0,1)``, ``Y = X^2/2 + noise W``: a symmetric bimodal posterior for ``y_obs = 1``."""

    y_obs: float = 1.0
    noise: float = 0.4

    def observe(self, x, rng):
        return 0.5 * x**2 + self.noise * rng.standard_normal(x.shape)

    def log_likelihood(self, y, x):
        return -0.5 * np.sum((np.asarray(y)[None, :] - 0.5 * x**2) ** 2, axis=1) / self.noise**2
