"""genfilter: simulation-based nonlinear filtering with generative models.

Examples
--------
>>> import genfilter as gf
>>> model = gf.models.make("quadratic", dim=10)
>>> flt = gf.filters.make("fmf", seed=0)
>>> res = gf.run(model, flt, n_particles=1000, n_steps=20, seed=0)
>>> res.error, res.floor, res.seconds  # aa-SW2 per step, its sampling floor, seconds per step
"""
from ._torch import passive_openmp

passive_openmp()  # before anything imports torch: a core lost to another process must not stall training

# the imports below come after passive_openmp() on purpose (E402)
from ._version import __version__  # noqa: E402
from . import experiment, filters, metrics, models, problems, reference  # noqa: E402
from .cycle import AssimilationResult, RunResult, assimilate, run  # noqa: E402

__all__ = ["models", "filters", "metrics", "problems", "reference", "run", "RunResult", "assimilate",
           "AssimilationResult", "experiment", "__version__"]

