"""Does an ensemble look jointly Gaussian? The Henze–Zirkler test, with its lognormal null law.

Some settings pay only where the joint law of (x, y) is close to Gaussian (there the exact analysis
is the linear update, and a network should learn only what that misses: ``decorrelate="auto"``).
A filter sees arrays only, so it asks the data. The Henze–Zirkler statistic is a weighted distance
between the empirical characteristic function of the sample, whitened by its own mean and
covariance, and the standard normal's; it is consistent against every alternative and affine
invariant (Henze & Zirkler 1990), and its null law is close to lognormal with known moments, so the
answer comes as a z value. At most ``MAX_ROWS`` rows enter (a fixed random subset): the statistic
costs rows² × d.

Why this test and not moment tests, with the z values it gives on the project's models:
``docs/notes/code-notes.md`` (*Decorrelation and the Gaussianity test*).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtri

__all__ = ["GaussianityTest", "gaussianity", "MIN_SAMPLES_PER_DIM", "MAX_ROWS"]

# below this many samples per dimension the lognormal null law is no longer a fair guide, and the
# test answers "not shown Gaussian"
MIN_SAMPLES_PER_DIM = 10
MAX_ROWS = 2000


@dataclass(frozen=True)
class GaussianityTest:
    """The Henze–Zirkler z value (its log against the lognormal null law), the threshold, the verdict."""

    z: float
    threshold: float

    @property
    def gaussian(self) -> bool:
        """True when z is within the threshold (NaN, from too few samples, is never Gaussian)."""
        return bool(self.z <= self.threshold)

    def as_dict(self) -> dict[str, float | bool]:
        return {"z": self.z, "gaussian": self.gaussian}


def gaussianity(z: np.ndarray, *, level: float = 1e-5) -> GaussianityTest:
    """Test the rows of ``z`` (N, d) for a joint Gaussian law at false-alarm probability ``level``."""
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"gaussianity: expected an (N, d) array, got shape {z.shape}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"gaussianity: level must lie in (0, 1), got {level!r}")
    threshold = float(ndtri(1.0 - level))
    n, d = z.shape
    if n < MIN_SAMPLES_PER_DIM * d or not np.all(np.isfinite(z)):
        return GaussianityTest(math.nan, threshold)
    if n > MAX_ROWS:
        z = z[np.sort(np.random.default_rng(0).choice(n, MAX_ROWS, replace=False))]
        n = MAX_ROWS
    centred = z - z.mean(axis=0)
    try:
        chol = np.linalg.cholesky(centred.T @ centred / n)
    except np.linalg.LinAlgError:        # a coordinate that is (a combination of) the others
        return GaussianityTest(math.nan, threshold)
    w = np.linalg.solve(chol, centred.T).T
    return GaussianityTest(_henze_zirkler_z(w), threshold)


def _henze_zirkler_z(w: np.ndarray) -> float:
    """The statistic of whitened rows ``w`` (n, d) at the usual smoothing β, as a z value of its log."""
    n, d = w.shape
    b2 = 0.5 * ((2 * d + 1) * n / 4.0) ** (2.0 / (d + 4))      # β², β = ((2d+1) n / 4)^(1/(d+4)) / √2
    sq = np.sum(w * w, axis=1)
    pair = np.maximum(sq[:, None] + sq[None, :] - 2.0 * (w @ w.T), 0.0)   # squared distances
    stat = (np.exp(-0.5 * b2 * pair).sum() / n
            - 2.0 * (1 + b2) ** (-d / 2) * np.exp(-0.5 * b2 / (1 + b2) * sq).sum()
            + n * (1 + 2 * b2) ** (-d / 2))
    a, c = 1 + 2 * b2, (1 + b2) * (1 + 3 * b2)
    b4, b8 = b2 * b2, b2 ** 4
    mean = 1 - a ** (-d / 2) * (1 + d * b2 / a + d * (d + 2) * b4 / (2 * a * a))
    var = (2 * (1 + 4 * b2) ** (-d / 2)
           + 2 * a ** (-d) * (1 + 2 * d * b4 / a ** 2 + 3 * d * (d + 2) * b8 / (4 * a ** 4))
           - 4 * c ** (-d / 2) * (1 + 3 * d * b4 / (2 * c) + d * (d + 2) * b8 / (2 * c * c)))
    log_sd = math.sqrt(math.log1p(var / mean ** 2))
    log_mean = math.log(mean) - 0.5 * log_sd ** 2
    return (math.log(max(stat, 1e-300)) - log_mean) / log_sd
