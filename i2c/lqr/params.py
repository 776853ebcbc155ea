"""Checks of the per-step parameters of the LQR and I2C records, and read-only arrays.

A per-step parameter is given once (the same at every step) or once per step (a leading time axis of length
``T``); these helpers read either as an array with the time axis and name the record's field in their errors.
"""

from __future__ import annotations

import numpy as np

from fgraph.validate import check_matrix, check_psd, check_vector
from fgraph.exceptions import DimensionError

__all__ = ["frozen", "same_at_every_step", "step_matrices", "step_psd", "step_vectors", "steps_of"]


def frozen(a: np.ndarray) -> np.ndarray:
    """A read-only float copy of ``a`` (the records' arrays are immutable)."""
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


def same_at_every_step(x: np.ndarray) -> bool:
    """Whether the per-step array ``x (T, ...)`` holds the same value at every step."""
    return bool((x == x[:1]).all())


def steps_of(value, T: int, ndim: int, what: str) -> np.ndarray:
    """``value`` with a leading time axis of length ``T`` (a constant is repeated)."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == ndim:
        return np.broadcast_to(arr, (T,) + arr.shape)
    if arr.ndim == ndim + 1 and arr.shape[0] == T:
        return arr
    raise DimensionError(
        f"{what}: expected a {'vector' if ndim == 1 else 'matrix'} or one per time step (leading axis {T}), "
        f"got shape {arr.shape}"
    )


def step_matrices(value, T, what, rows=None, cols=None) -> np.ndarray:
    """A real finite matrix ``(r, c)`` or one per step ``(T, r, c)``, as ``(T, r, c)``; ``what`` names it."""
    m = check_matrix(value, what)
    if m.ndim > 3:
        raise DimensionError(f"{what}: expected shape (r, c) or ({T}, r, c), got {m.shape}")
    m = steps_of(m, T, 2, what)
    if rows is not None and m.shape[1] != rows:
        raise DimensionError(f"{what}: expected {rows} rows, got shape {m.shape[1:]}")
    if cols is not None and m.shape[2] != cols:
        raise DimensionError(f"{what}: expected {cols} columns, got shape {m.shape[1:]}")
    return m


def step_psd(value, T, what, n, definite=False) -> np.ndarray:
    """:func:`step_matrices` of ``n x n`` symmetric positive semidefinite (or definite) matrices
    (:func:`fgraph.validate.check_psd`), ``(T, n, n)``."""
    m = step_matrices(value, T, what, n, n)
    return check_psd(np.array(m), what, n, definite=definite)


def step_vectors(value, T, what, n) -> np.ndarray:
    """A real finite vector ``(n,)`` or one per step ``(T, n)``, as ``(T, n)``; ``what`` names it."""
    v = check_vector(value, what)
    if v.ndim > 2:
        raise DimensionError(f"{what}: expected shape ({n},) or ({T}, {n}), got {v.shape}")
    v = steps_of(v, T, 1, what)
    if v.shape[1] != n:
        raise DimensionError(f"{what}: expected vectors of length {n}, got shape {v.shape[1:]}")
    return v
