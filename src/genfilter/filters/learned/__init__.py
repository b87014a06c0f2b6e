"""Common machinery of the learned-transport filters (OTF, KRF, FMF, SIF, SBF), one job per module.

:mod:`.base` the :class:`LearnedFilter` base class; :mod:`.params` the shared settings and search
spaces; :mod:`.sizing` the size rule; :mod:`.standardize` the standardisation of the pairs;
:mod:`.committee` the ``members`` committee; :mod:`.spinup_cache` the reuse of trained spin-ups;
:mod:`.projection` what the ensemble fixes outside the learned map.
"""
from .base import LINEAR_SHARE, LearnedFilter, linear_share
from .committee import MEMBER_SEED_STRIDE
from .params import (BUDGET_LEVELS, DECORRELATE, KERNELS, ONLINE_SPACE, TRAINING_SPACE, HoldoutParams, KernelParams,
                     LocalMapParams, LocalParams, NetParams, TimeParams, TrainingParams)
from .projection import DETERMINED_RESIDUAL, EXTRAPOLATION_WARN, MAX_COMBINATION_DIM
from .projection import _pair_regression  # noqa: F401  (tests read the regression kernel's gain)
from .sizing import (GROWTH_CAP, PASS_EXPONENT, REFERENCE_INPUTS, REFERENCE_N, REFERENCE_PAIRS_PER_INPUT, WIDTH_CLIP,
                     WIDTH_EXPONENT, few_pairs_for_many_inputs, input_growth, input_width, level_rate, many_inputs,
                     online_passes, pairs_per_input, sized_settings, trajectory_growth)
from .spinup_cache import reuse_spinups
from .standardize import Standardizer

__all__ = ["LearnedFilter", "TrainingParams", "NetParams", "TimeParams", "HoldoutParams", "KernelParams", "LocalParams", "LocalMapParams",
           "Standardizer", "BUDGET_LEVELS", "MEMBER_SEED_STRIDE",
           "sized_settings", "pairs_per_input", "many_inputs", "few_pairs_for_many_inputs", "input_width", "input_growth",
           "trajectory_growth", "online_passes",
           "reuse_spinups", "ONLINE_SPACE", "TRAINING_SPACE", "KERNELS", "level_rate", "linear_share", "LINEAR_SHARE",
           # the constants the module had before the split (attributes still read by their old path)
           "DECORRELATE", "DETERMINED_RESIDUAL", "EXTRAPOLATION_WARN", "MAX_COMBINATION_DIM", "GROWTH_CAP", "PASS_EXPONENT",
           "REFERENCE_INPUTS", "REFERENCE_N", "REFERENCE_PAIRS_PER_INPUT", "WIDTH_CLIP", "WIDTH_EXPONENT"]
