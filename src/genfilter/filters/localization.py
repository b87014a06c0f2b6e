"""Distance-based tapering for localised ensemble analyses (Gaspari & Cohn 1999, eq. 4.10).

``gaspari_cohn(d, radius)`` is the compactly supported fifth-order piecewise rational function
with half-width ``radius``: 1 at distance 0, 5/24 at ``radius``, 0 from ``2 * radius`` on.
DAPPER's ``loc_rad`` names another scale (the distance where the taper is exp(-1/2)):
its ``loc_rad = r`` is our ``radius = 1.82 r`` (:data:`DAPPER_RADIUS_FACTOR`).
"""
from __future__ import annotations

import numpy as np

__all__ = ["gaspari_cohn", "DAPPER_RADIUS_FACTOR"]

DAPPER_RADIUS_FACTOR = 1.82


def gaspari_cohn(distance, radius: float) -> np.ndarray:
    """The Gaspari-Cohn taper of ``distance`` (any shape) for half-width ``radius`` (inf: all ones)."""
    d = np.abs(np.asarray(distance, dtype=np.float64))
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius!r}")
    if np.isinf(radius):
        return np.ones_like(d)
    z = d / radius
    out = np.zeros_like(z)
    inner, outer = z <= 1.0, (z > 1.0) & (z < 2.0)
    a = z[inner]
    out[inner] = 1.0 + a**2 * (-5.0 / 3.0 + a * (5.0 / 8.0 + a * (0.5 - a / 4.0)))
    b = z[outer]
    out[outer] = 4.0 - 5.0 * b + b**2 * (5.0 / 3.0 + b * (5.0 / 8.0 + b * (-0.5 + b / 12.0))) - 2.0 / (3.0 * b)
    return np.clip(out, 0.0, 1.0)
