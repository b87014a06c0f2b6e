"""Common machinery of the learned-transport filters (OTF, KRF, FMF, SIF, SBF)."""
from .base import *  # noqa: F401,F403
from .base import KERNELS, __all__, _pair_regression, level_rate  # noqa: F401
