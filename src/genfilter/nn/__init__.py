"""Neural-network atoms: residual MLPs, time embedding, the shared training loop, index draws.

Argument order: every network in genfilter is called as ``net(x, y[, tau])`` — state first, then
the observation it is conditioned on, then artificial time — as :class:`ConditionalNet` is. (The
paper writes maps as ``T(y, x)``; the code keeps ``(x, y)`` throughout.) Filters use networks only
through their methods (``features``/``head``, ``value_and_divergence``), never their layers.
"""
from .mlp import ConditionalNet, CoordinatewiseNet, LocalField, LocalNet, ResidualBlock, ResMLP, TimeEmbedding, count_parameters
from .pairs import derangement, independent_pairs, ot_assignment
from .train import EMA, EarlyStopping, OptimConfig, check_finite, fit, make_optimizer, make_schedule

__all__ = ["ConditionalNet", "CoordinatewiseNet", "LocalField", "LocalNet", "ResidualBlock", "ResMLP", "TimeEmbedding", "count_parameters", "EMA",
           "EarlyStopping", "OptimConfig", "check_finite", "fit", "make_optimizer", "make_schedule", "independent_pairs",
           "derangement", "ot_assignment"]
