"""Does an ensemble look jointly Gaussian? A two-part test on the whitened sample.

Some settings pay only where the joint law of (x, y) is close to Gaussian (there the exact analysis
is the linear update, and a network should learn only what that misses: ``decorrelate="auto"``).
A filter sees arrays only, so it asks the data. Two statistics of the sample whitened by its own
mean and covariance, each compared with its sampling law under a Gaussian:

* Mardia's multivariate kurtosis ``b₂ = mean(|w|⁴)``, whose mean is ``d(d+2)(N−1)/(N+1)`` and whose
  standard deviation is ``√(8d(d+2)/N)``: it sees heavy or light tails and several modes;
* the largest marginal skewness of the whitened coordinates, each with standard deviation ``√(6/N)``:
  it sees an asymmetric law (``y = x²``) whose kurtosis happens to be close to Gaussian.

Half of the false-alarm ``level`` goes to each part, the skewness half split over the ``d``
coordinates (Bonferroni). Measured on first forecasts (three seeds each; ``z`` of the kurtosis, of
the largest skewness): linear-Gaussian n = 4–8, N = 100–10⁴: |z| ≤ 2.5 and ≤ 3.1; quadratic
n = 2–40, N = 10³–10⁴: ≥ 39 and ≥ 30; Lorenz-63, N = 100: ≥ 10 and ≥ 4.0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtri

__all__ = ["GaussianityTest", "gaussianity", "MIN_SAMPLES_PER_DIM"]

# below this many samples per dimension the whitened sample's moments are dominated by the
# covariance estimate itself, and the test answers "not shown Gaussian"
MIN_SAMPLES_PER_DIM = 10


@dataclass(frozen=True)
class GaussianityTest:
    """The two standardised statistics, their thresholds, and the verdict."""

    kurtosis_z: float
    skewness_z: float
    kurtosis_threshold: float
    skewness_threshold: float

    @property
    def gaussian(self) -> bool:
        """Both statistics within their thresholds (NaN, from too few samples, is never Gaussian)."""
        return bool(abs(self.kurtosis_z) <= self.kurtosis_threshold and self.skewness_z <= self.skewness_threshold)

    def as_dict(self) -> dict[str, float | bool]:
        return {"kurtosis_z": self.kurtosis_z, "skewness_z": self.skewness_z, "gaussian": self.gaussian}


def gaussianity(z: np.ndarray, *, level: float = 1e-5) -> GaussianityTest:
    """Test the rows of ``z`` (N, d) for a joint Gaussian law at false-alarm probability ``level``."""
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"gaussianity: expected an (N, d) array, got shape {z.shape}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"gaussianity: level must lie in (0, 1), got {level!r}")
    n, d = z.shape
    kurt_thr = float(ndtri(1.0 - level / 4.0))            # two-sided, level / 2
    skew_thr = float(ndtri(1.0 - level / (4.0 * d)))      # two-sided, level / 2 over d coordinates
    nan = GaussianityTest(math.nan, math.nan, kurt_thr, skew_thr)
    if n < MIN_SAMPLES_PER_DIM * d or not np.all(np.isfinite(z)):
        return nan
    centred = z - z.mean(axis=0)
    cov = centred.T @ centred / n
    try:
        chol = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:        # a coordinate that is (a combination of) the others
        return nan
    w = np.linalg.solve(chol, centred.T).T
    b2 = float(np.mean(np.sum(w * w, axis=1) ** 2))
    kurtosis_z = (b2 - d * (d + 2) * (n - 1) / (n + 1)) / math.sqrt(8.0 * d * (d + 2) / n)
    skewness_z = float(np.max(np.abs(np.mean(w ** 3, axis=0)))) / math.sqrt(6.0 / n)
    return GaussianityTest(float(kurtosis_z), skewness_z, kurt_thr, skew_thr)
