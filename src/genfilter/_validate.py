"""Array checks shared by models, filters, metrics and the run loop (one home, in the bottom layer)."""
from __future__ import annotations

import numbers

import numpy as np

__all__ = ["check_array", "as_rows", "check_int", "count_nonfinite_rows"]


def count_nonfinite_rows(a: np.ndarray) -> int:
    """Number of rows of a 2-D array with a NaN or inf."""
    return int(np.sum(~np.isfinite(a).all(axis=1)))


def check_array(a, dim: int | None, what: str, *, min_rows: int = 1, rows: int | None = None,
                error: type[Exception] = ValueError) -> np.ndarray:
    """``a`` as a finite float64 (N, dim) array (``dim=None``: any width), else ``error``.

    ``rows`` demands exactly that many rows, ``min_rows`` at least that many.
    """
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise error(f"{what} must be a numeric array, got {type(a).__name__}") from None
    if arr.ndim != 2 or (dim is not None and arr.shape[1] != dim):
        want = f"(N, {dim})" if dim is not None else "(N, dim): a 2-D array with particles as rows"
        raise error(f"{what} must have shape {want}, got {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise error(f"{what} must have {rows} rows (particles), got {arr.shape[0]}")
    if arr.shape[0] < min_rows:
        raise error(f"{what} needs at least {min_rows} rows (particles), got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise error(f"{what} contains NaN or inf in {count_nonfinite_rows(arr)} row(s)")
    return arr


def as_rows(a, what: str) -> np.ndarray:
    """A 1-D array as one column, a 2-D array as is: (N,) -> (N, 1)."""
    arr = np.asarray(a, dtype=np.float64)
    return arr[:, None] if arr.ndim == 1 else arr


def check_int(value, what: str, *, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int within ``[lo, hi]`` (bools and non-integral floats refused)."""
    ok = isinstance(value, numbers.Integral) or (isinstance(value, float) and value.is_integer())
    if isinstance(value, bool) or not ok or (lo is not None and value < lo) or (hi is not None and value > hi):
        rng = (f" >= {lo}" if hi is None else f" in [{lo}, {hi}]") if lo is not None else ""
        raise ValueError(f"{what} must be an integer{rng}, got {value!r}")
    return int(value)


def first_partial_row(values: np.ndarray) -> tuple[int, int] | None:
    """(row, column) of the first NaN in a row that is only partly NaN, or None.

    A row of NaN is a time step without data; a partly missing row is an error wherever observations
    are read (files, arrays, the run loop), each caller naming the place its own way.
    """
    nan = np.isnan(values)
    partial = nan.any(axis=1) & ~nan.all(axis=1)
    if not partial.any():
        return None
    i = int(np.argmax(partial))
    return i, int(np.argmax(nan[i]))
