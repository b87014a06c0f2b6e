"""genfilter: simulation-based nonlinear filtering with generative models.

    import genfilter as gf
    model = gf.models.make("quadratic", dim=10)
    flt = gf.filters.make("fmf", seed=0)
    res = gf.run(model, flt, n_particles=1000, n_steps=20, seed=0)
    res.error, res.floor, res.seconds
"""
from ._torch import passive_openmp

passive_openmp()  # before anything imports torch: a core lost to another process must not stall training

from ._version import __version__  # noqa: E402
from . import experiment, filters, metrics, models, problems, reference
from .cycle import AssimilationResult, RunResult, assimilate, run

__all__ = ["models", "filters", "metrics", "problems", "reference", "run", "RunResult", "assimilate", "AssimilationResult", "experiment", "__version__"]

