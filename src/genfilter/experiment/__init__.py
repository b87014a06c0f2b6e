"""Experiments: run specs, the one driver (:func:`run_specs`), the result store, sweeps, and the
records as a DataFrame (:func:`load`). :func:`run`, :func:`assimilate` and their results live in
:mod:`genfilter.cycle` and are re-exported here."""
from ..cycle import AssimilationResult, RunResult, assimilate, run
from .driver import run_specs
from .load import load
from .spec import RunSpec, execute
from .store import ResultStore
from .sweep import load_sweep

__all__ = ["RunResult", "AssimilationResult", "run", "assimilate", "RunSpec", "execute", "run_specs", "ResultStore",
           "load", "load_sweep"]
