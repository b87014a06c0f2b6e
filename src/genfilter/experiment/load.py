"""Run records as a pandas DataFrame, for notebooks: ``gf.experiment.load("results/sweeps/dim-quick")``."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .store import ResultStore

__all__ = ["load"]

STEP_ARRAYS = ("error", "floor", "seconds", "rmse", "spread", "paper_error", "paper_floor", "switching_steps",
               "crossings_steps", "mode_weight_error")


def load(folder: str | os.PathLike, *, status: str | None = None, arrays: bool = True):
    """The run records of a folder as a pandas DataFrame, one row per record.

    Columns: the identity (hash, status, filter, model, n_particles, seed, n_steps, tag, prior,
    budget), the model's parameters (``model.<key>``), every summary figure (error, floor, ratio,
    paper_ratio, online_seconds, ...) and the failure reason. Unreadable files are skipped and
    listed in ``df.attrs["problems"]``.

    Parameters
    ----------
    folder : str or os.PathLike
        A store's folder (its ``runs/``), or a folder of record files itself.
    status : str, optional
        Only records of this status; None for all.
    arrays : bool
        Add the per-step arrays as NumPy arrays in columns ``<name>_steps`` (``error_steps``, ...).

    Returns
    -------
    pandas.DataFrame
    """
    import pandas as pd

    folder = Path(folder)
    store = ResultStore(folder if (folder / "runs").is_dir() or not folder.is_dir() else folder)
    if not (folder / "runs").is_dir() and folder.is_dir():
        store.runs = folder
    rows = []
    for rec in store.records(status=status):
        spec = rec.get("spec", {})
        row = {"hash": rec.get("hash"), "status": rec.get("status"), "filter": rec.get("filter"),
               "model": spec.get("model", rec.get("model")), "n_particles": rec.get("n_particles"),
               "seed": rec.get("seed"), "n_steps": rec.get("n_steps", spec.get("n_steps")),
               "tag": rec.get("tag", spec.get("tag")), "prior": spec.get("prior"), "budget": spec.get("budget"),
               "reason": rec.get("reason")}
        for k, v in (rec.get("config", {}).get("model") or {}).items():
            if isinstance(v, (int, float, str, bool)):
                row[f"model.{k}"] = v
        row.update(rec.get("summary", {}))
        if arrays:
            for k in STEP_ARRAYS:
                if k in rec:
                    name = k if k.endswith("_steps") else f"{k}_steps"
                    row[name] = np.asarray(rec[k], dtype=float)
        rows.append(row)
    df = pd.DataFrame(rows)
    df.attrs["problems"] = [(str(p), why) for p, why in store.problems]
    return df
