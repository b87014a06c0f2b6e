"""Neural-network atoms: residual MLPs, time embedding, the shared training loop."""
from .mlp import ConditionalNet, ResidualBlock, ResMLP, TimeEmbedding, count_parameters
from .train import EMA, OptimConfig, check_finite, fit, make_optimizer, make_schedule

__all__ = ["ConditionalNet", "ResidualBlock", "ResMLP", "TimeEmbedding", "count_parameters", "EMA",
           "OptimConfig", "check_finite", "fit", "make_optimizer", "make_schedule"]
