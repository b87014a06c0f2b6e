"""Per-coordinate standardisation of the pairs by ensemble statistics."""
from __future__ import annotations

import numpy as np

__all__ = ["Standardizer"]


class Standardizer:
    """Per-coordinate affine standardisation of x and y by ensemble statistics.

    A coordinate with no spread in the ensemble (a fixed parameter in the state, an observation that
    every particle predicts alike) is *degenerate*: ``fixed_x`` / ``fixed_y`` mark them. Its scale is
    1, and a degenerate observation coordinate maps to 0 for the realised observation too, so a
    network never conditions on a value that no training pair had (the pairs carry no information
    on how x depends on it)."""

    def __init__(self, x: np.ndarray, y: np.ndarray) -> None:
        self.mx, self.sx, self.fixed_x = x.mean(axis=0), *_safe_std(x)
        self.my, self.sy, self.fixed_y = y.mean(axis=0), *_safe_std(y)

    def x(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mx) / self.sx

    def y(self, y: np.ndarray) -> np.ndarray:
        return np.where(self.fixed_y, 0.0, (y - self.my) / self.sy)

    def x_inverse(self, z: np.ndarray) -> np.ndarray:
        return self.mx + self.sx * z


def _safe_std(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each column's std (1 where it has none) and the mask of the columns without spread."""
    s = a.std(axis=0)
    scale = max(float(np.max(s)), 1.0)
    fixed = s <= 1e-12 * scale
    return np.where(fixed, 1.0, s), fixed
