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
    """One analysis step with a known posterior: prior X ~ N(0, 1) in 1-D, an observation model, a
    realised observation. Subclasses implement :meth:`observe` and :meth:`log_likelihood`; the exact
    posterior follows by quadrature on a fine grid.

    Parameters
    ----------
    y_obs : float
        The realised observation.
    """

    y_obs: float

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draw pairs of the joint law of state and observation.

        Parameters
        ----------
        n : int
        rng : numpy.random.Generator

        Returns
        -------
        x, y : numpy.ndarray
            Shapes (n, 1) each.
        """
        x = rng.standard_normal((n, 1))
        return x, self.observe(x, rng)

    def observe(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:  # pragma: no cover
        """Simulate an observation of every row of ``x`` (n, 1); returns (n, 1)."""
        raise NotImplementedError

    def log_likelihood(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:  # pragma: no cover
        """The log-density of ``y`` (1,) under every row of ``x`` (n, 1); returns (n,)."""
        raise NotImplementedError

    # exact posterior by quadrature on a fine grid (valid for every 1-D problem)
    def _grid(self, lo: float = -8.0, hi: float = 8.0, k: int = 200_001):
        g = np.linspace(lo, hi, k)
        logp = -0.5 * g**2 + self.log_likelihood(np.array([self.y_obs]), g[:, None])
        p = np.exp(logp - logp.max())
        cdf = np.cumsum(p)
        return g, p / p.sum(), cdf / cdf[-1]

    def posterior_quantiles(self, q: int = 20_000) -> np.ndarray:
        """The exact posterior's quantile function, a reference for aa-SW2.

        Parameters
        ----------
        q : int
            Number of midpoints ``(j + 1/2)/q``.

        Returns
        -------
        numpy.ndarray
            Shape (q, 1).
        """
        g, _, cdf = self._grid()
        u = (np.arange(q) + 0.5) / q
        return np.interp(u, cdf, g)[:, None]

    def posterior_sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw from the exact posterior (inverse CDF on the grid).

        Parameters
        ----------
        n : int
        rng : numpy.random.Generator

        Returns
        -------
        numpy.ndarray
            Shape (n, 1).
        """
        g, _, cdf = self._grid()
        return np.interp(rng.random(n), cdf, g)[:, None]

    def posterior_moments(self) -> tuple[float, float]:
        """The exact posterior's mean and variance.

        Returns
        -------
        mean, var : float
        """
        g, p, _ = self._grid()
        mean = float(np.sum(g * p))
        return mean, float(np.sum((g - mean) ** 2 * p))

    def mass_above_zero(self) -> float:
        """The exact posterior probability of X > 0 (the weight of the positive mode).

        Returns
        -------
        float
        """
        g, p, _ = self._grid()
        return float(p[g > 0].sum())


@dataclass
class GaussianProblem(StaticProblem):
    """``X ~ N(0, 1)``, ``Y = X + gamma W``: the posterior is ``N(y/(1+g^2), g^2/(1+g^2))``.

    Parameters
    ----------
    y_obs : float
        The realised observation.
    gamma : float
        Std of the observation noise.
    """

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
        """The exact conditional Brenier map ``T(x, y) = y/(1+g^2) + x g/sqrt(1+g^2)``.

        Parameters
        ----------
        x, y : numpy.ndarray
            Prior draws and observations, of one shape.

        Returns
        -------
        numpy.ndarray
            Posterior draws given ``y``.
        """
        g2 = self.gamma**2
        return y / (1 + g2) + x * math.sqrt(g2) / math.sqrt(1 + g2)

    def kr_map(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The exact standardising Knothe-Rosenblatt map ``S(y, x) = (x - y/(1+g^2)) / sqrt(g^2/(1+g^2))``.

        Parameters
        ----------
        y, x : numpy.ndarray
            Observations and states, of one shape.

        Returns
        -------
        numpy.ndarray
            Standard normal under the posterior given ``y``.
        """
        g2 = self.gamma**2
        return (x - y / (1 + g2)) / math.sqrt(g2 / (1 + g2))

    def posterior_quantiles(self, q: int = 20_000):
        mean, var = self.posterior_moments()
        u = (np.arange(q) + 0.5) / q
        return (mean + math.sqrt(var) * math.sqrt(2) * special.erfinv(2 * u - 1))[:, None]


@dataclass
class BimodalProblem(StaticProblem):
    """``X ~ N(0, 1)``, ``Y = X^2/2 + noise W``: a symmetric bimodal posterior for ``y_obs = 1``.

    Parameters
    ----------
    y_obs : float
        The realised observation.
    noise : float
        Std of the observation noise.
    """

    y_obs: float = 1.0
    noise: float = 0.4

    def observe(self, x, rng):
        return 0.5 * x**2 + self.noise * rng.standard_normal(x.shape)

    def log_likelihood(self, y, x):
        return -0.5 * np.sum((np.asarray(y)[None, :] - 0.5 * x**2) ** 2, axis=1) / self.noise**2
