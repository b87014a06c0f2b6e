"""Experiments: one run (:func:`run`), filtering given data (:func:`assimilate`), run specs, the
one driver (:func:`run_specs`), the result store, sweeps, and the records as a DataFrame (:func:`load`)."""
from .driver import run_specs
from .load import load
from .run import AssimilationResult, RunResult, assimilate, run
from .spec import RunSpec, execute
from .store import ResultStore
from .sweep import load_sweep

__all__ = ["RunResult", "AssimilationResult", "run", "assimilate", "RunSpec", "execute", "run_specs", "ResultStore",
           "load", "load_sweep"]
