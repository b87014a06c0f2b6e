"""Experiments: one run (:func:`run`), sweeps, executors and the result store."""
from .run import RunResult, run

__all__ = ["RunResult", "run"]
