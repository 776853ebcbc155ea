"""Checks of the i2c records' parameters and options, and read-only arrays.

A per-step parameter is given once (the same at every step) or once per step (a leading time axis of length
``T``); the ``step_*`` helpers read either as an array with the time axis. Every check names the field or
option in its error (a :class:`~fgraph.exceptions.ParameterError` or
:class:`~fgraph.exceptions.DimensionError`), so that bad input never surfaces as a raw numpy or Python error.

Positive definiteness is decided as the engine's nodes decide it (:func:`fgraph.model.covariance_status`):
a Cholesky factor whose pivots keep their digits, else eigenvalues above round-off of the largest one
(``1e-12 n`` of it). A well-conditioned matrix is not required: ``diag(1, 1e-8)`` is definite.
"""

from __future__ import annotations

import numpy as np

import numbers

from fgraph.validate import check_matrix, check_psd, check_vector
from fgraph.exceptions import DimensionError, ParameterError
from fgraph.model import covariance_status

__all__ = ["check_definite", "check_weight", "frozen", "integer_option", "number_option", "same_at_every_step",
           "step_matrices", "step_psd", "step_vectors", "steps_of"]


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
    with np.errstate(over="ignore"):  # the finiteness test sums the entries first: huge finite ones overflow it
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
    """:func:`step_matrices` of ``n x n`` symmetric positive semidefinite (or, with ``definite``, definite:
    :func:`check_definite`) matrices, ``(T, n, n)``; see :func:`check_weight`."""
    m = step_matrices(value, T, what, n, n)
    return check_weight(np.array(m), what, n, definite=definite)


def check_weight(value, what: str, n: int | None = None, *, definite: bool = False) -> np.ndarray:
    """A symmetric positive semidefinite (``definite``: definite) matrix ``(..., n, n)`` that is finite once
    symmetrised.

    Raises
    ------
    ParameterError
        Not symmetric, indefinite, not definite when asked, or entries so large (above half the largest
        double) that the symmetrised matrix overflows.
    DimensionError
        Not ``n x n``.
    """
    # the symmetrisation (a + a') / 2 overflows for entries above half the largest double: refuse those here,
    # where the field can be named, instead of storing inf
    with np.errstate(over="ignore", invalid="ignore"):
        arr = check_psd(value, what, n)
        big = float(np.max(np.abs(check_matrix(value, what)), initial=0.0))
    if not np.isfinite(arr).all():
        raise ParameterError(
            f"{what}: entries up to {big:.3g} overflow double precision when symmetrised; expected magnitudes "
            f"below {np.finfo(float).max / 2:.3g} (scale all cost weights down by a common factor: the "
            f"controller does not change)")
    return check_definite(arr, what) if definite else arr


def check_definite(arr: np.ndarray, what: str) -> np.ndarray:
    """``arr`` (symmetric positive semidefinite, ``(..., n, n)``, as :func:`check_weight` returns it) when
    every matrix is positive definite by the engine's rule (see the module docstring).

    Raises
    ------
    ParameterError
        A singular matrix (within round-off), naming its smallest eigenvalue.
    """
    if arr.shape[-1] == 0 or (arr.any() and covariance_status(arr) == "definite"):
        return arr
    w = np.linalg.eigvalsh(arr)
    raise ParameterError(
        f"{what}: expected a positive definite matrix, got a singular one (smallest eigenvalue {w.min():.3g}, "
        f"largest {w.max():.3g}: not above round-off of the largest)")


def integer_option(value, what: str, minimum: int = 1) -> int:
    """``value`` as an ``int`` when it is an integer (not a bool, not a non-integral float) ``>= minimum``.

    Raises
    ------
    ParameterError
    """
    ok = isinstance(value, numbers.Integral) or (isinstance(value, numbers.Real) and float(value).is_integer())
    if isinstance(value, bool) or not ok or value < minimum:
        raise ParameterError(f"{what} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def number_option(value, what: str, *, positive: bool = True, minimum: float | None = None) -> float:
    """``value`` as a finite ``float``: positive (``positive``), or at least ``minimum``.

    Raises
    ------
    ParameterError
    """
    bad = isinstance(value, bool) or not isinstance(value, numbers.Real)
    x = float("nan") if bad else float(value)
    if not np.isfinite(x) or (positive and x <= 0) or (minimum is not None and x < minimum):
        expected = ("a positive finite number" if positive else
                    "a finite number" + ("" if minimum is None else f" >= {minimum}"))
        raise ParameterError(f"{what} must be {expected}, got {value!r}")
    return x


def step_vectors(value, T, what, n) -> np.ndarray:
    """A real finite vector ``(n,)`` or one per step ``(T, n)``, as ``(T, n)``; ``what`` names it."""
    v = check_vector(value, what)
    if v.ndim > 2:
        raise DimensionError(f"{what}: expected shape ({n},) or ({T}, {n}), got {v.shape}")
    v = steps_of(v, T, 1, what)
    if v.shape[1] != n:
        raise DimensionError(f"{what}: expected vectors of length {n}, got shape {v.shape[1:]}")
    return v
