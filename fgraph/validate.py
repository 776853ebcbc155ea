"""Input validation shared by messages, nodes and models: real finite arrays, symmetric PSD matrices."""

from __future__ import annotations

import math

import numpy as np

from fgraph import linalg as la
from fgraph.exceptions import DimensionError, GraphError, NumericalError, ParameterError

__all__ = ["real_array", "check_vector", "check_matrix", "check_psd", "psd_eigen", "symmetric", "definite_factor", "sum_is_finite", "check_batch",
           "SYM_RTOL"]

#: Relative tolerance for symmetry and positive-semidefiniteness checks of user input.
SYM_RTOL = 1e-8


_add_reduce = np.add.reduce


def sum_is_finite(*arrays) -> bool:
    """Whether the sum of all entries of ``arrays`` is finite: then none of them is NaN or inf (either would
    propagate). False only says that the elementwise test must decide (the sum may have overflowed)."""
    total = 0.0
    for a in arrays:
        total += float(_add_reduce(a, axis=None))
    return math.isfinite(total)


def real_array(x, what: str, *, allow_nan: bool = False) -> np.ndarray:
    """Return ``x`` as a float array, refusing complex, object, boolean-like junk and non-finite values.

    Parameters
    ----------
    x : array_like
        The value given by the user.
    what : str
        How to name the value in an error message, e.g. ``"cov of node 'prior' (edge 'x0')"``.
    allow_nan : bool
        Let NaN through (used for missing observations); inf is always refused.
    """
    # (a float array, e.g. a value checked once already and read again, needs no conversion)
    arr = x if type(x) is np.ndarray and x.dtype == np.float64 else _numeric(x, what)
    if not allow_nan and sum_is_finite(arr):
        return arr
    bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
    if np.any(bad):
        kind = "inf" if allow_nan else "NaN or inf"
        raise ParameterError(f"{what}: contains {kind} values")
    return arr


def _numeric(x, what: str) -> np.ndarray:
    """``x`` as a float array, refusing what is not real and numeric (:func:`real_array`'s types)."""
    try:
        arr = np.asarray(x)
    except Exception as exc:  # ragged lists and the like
        raise ParameterError(f"{what}: cannot be read as an array ({exc})") from None
    if arr.dtype == object:
        raise ParameterError(f"{what}: expected a real numeric array, got an object array")
    if np.iscomplexobj(arr):
        raise ParameterError(f"{what}: expected a real array, got complex values")
    if arr.dtype.kind not in "fiub":
        raise ParameterError(f"{what}: expected a real numeric array, got dtype {arr.dtype}")
    return arr.astype(float, copy=False)


def check_vector(x, what: str, dim: int | None = None) -> np.ndarray:
    """A real finite array of shape ``(..., n)`` (a scalar is read as ``n = 1``)."""
    arr = real_array(x, what)
    if arr.ndim == 0:
        arr = arr[None]
    if dim is not None and arr.shape[-1] != dim:
        raise DimensionError(f"{what}: expected a vector of length {dim}, got shape {arr.shape}")
    return arr


def check_batch(owner: str, **shapes) -> tuple:
    """The common batch shape of several parameters of ``owner`` (e.g. ``"the source"``), given as
    ``name=batch_shape``; raises :class:`DimensionError` naming them and their shapes when they do not
    broadcast."""
    try:
        return np.broadcast_shapes(*shapes.values())
    except ValueError:
        listed = " and ".join(f"{k} {tuple(v)}" for k, v in shapes.items())
        raise DimensionError(f"the batch shapes of {owner}'s {listed} do not broadcast") from None


def check_matrix(x, what: str, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    """A real finite array of shape ``(..., m, n)`` (a scalar is read as a 1 x 1 matrix)."""
    arr = real_array(x, what)
    if arr.ndim == 0:
        arr = arr[None, None]
    if arr.ndim == 1:
        raise DimensionError(f"{what}: expected a matrix, got a vector of shape {arr.shape}")
    if rows is not None and arr.shape[-2] != rows:
        raise DimensionError(f"{what}: expected {rows} rows, got shape {arr.shape}")
    if cols is not None and arr.shape[-1] != cols:
        raise DimensionError(f"{what}: expected {cols} columns, got shape {arr.shape}")
    return arr


def check_psd(x, what: str, dim: int | None = None, *, definite: bool = False) -> np.ndarray:
    """A symmetric positive semidefinite (or definite) matrix of shape ``(..., n, n)``.

    Symmetry and the eigenvalue sign are checked relative to the matrix's scale, so that round-off in
    user-computed covariances passes while genuinely asymmetric or indefinite input is refused. Without
    ``definite``, a Cholesky factor with healthy pivots (:func:`definite_factor`) settles the common case
    without an eigendecomposition (``definite`` keeps the eigenvalue test: its threshold is relative to the
    matrix's scale, the pivots' to each diagonal entry).
    """
    arr, scale = symmetric(x, what, dim)
    if not definite and scale > 0.0 and definite_factor(arr) is not None:
        return arr
    return _eigen_checked(arr, scale, what, definite, False)[0]


def symmetric(x, what: str, dim: int | None = None) -> tuple:
    """A real finite square matrix ``(..., n, n)``, checked symmetric relative to its scale and symmetrised;
    also its scale ``max |x|`` (0 for a zero matrix)."""
    arr = check_matrix(x, what, dim, dim)
    n = arr.shape[-1]
    if arr.shape[-2] != n:
        raise DimensionError(f"{what}: expected a square matrix, got shape {arr.shape}")
    scale = float(np.abs(arr).max()) if arr.size else 0.0
    if (np.abs(arr - arr.swapaxes(-1, -2)) > SYM_RTOL * max(scale, 1e-300)).any():
        raise ParameterError(f"{what}: expected a symmetric matrix, got an asymmetric one")
    return la.sym(arr), scale


def definite_factor(arr: np.ndarray, well: float = 0.0) -> np.ndarray | None:
    """The lower Cholesky factor of symmetric ``arr (..., n, n)`` when every matrix is positive definite with
    healthy pivots (:func:`fgraph.linalg.chol`), else None. ``well > 0`` also asks every squared pivot to
    exceed ``well`` times its matrix's largest diagonal entry (clearly well conditioned: a matrix of rank
    ``n - 1`` can factor with healthy pivots relative to its own diagonal)."""
    try:
        L = la.chol(arr)
    except NumericalError:
        return None
    if well > 0.0:
        piv = np.diagonal(L, axis1=-2, axis2=-1) ** 2
        if (piv <= well * np.diagonal(arr, axis1=-2, axis2=-1).max(axis=-1, keepdims=True)).any():
            return None
    return L


def psd_eigen(x, what: str, dim: int | None = None, *, definite: bool = False, vectors: bool = False):
    """:func:`check_psd`, also returning the eigenvalues it checked and (``vectors``) the eigenvectors, so
    that a caller can classify the matrix or use its decomposition without a second one.

    Returns
    -------
    arr : ndarray, shape (..., n, n)
        The symmetrised matrix.
    w : ndarray, shape (..., n), or None
        Its eigenvalues (ascending), None for a zero matrix.
    U : ndarray, shape (..., n, n), or None
        Its eigenvectors with ``vectors``, else None.
    """
    arr, scale = symmetric(x, what, dim)
    return _eigen_checked(arr, scale, what, definite, vectors)


def _eigen_checked(arr: np.ndarray, scale: float, what: str, definite: bool, vectors: bool) -> tuple:
    """The eigenvalue half of :func:`psd_eigen` on a symmetrised ``arr`` of the given scale."""
    n = arr.shape[-1]
    if scale == 0.0:
        if definite:
            raise ParameterError(f"{what}: expected a positive definite matrix, got zeros")
        return arr, None, None
    w, U = np.linalg.eigh(arr) if vectors else (np.linalg.eigvalsh(arr), None)
    low = float(w.min())
    if definite and low <= SYM_RTOL * scale:
        raise ParameterError(f"{what}: expected a positive definite matrix (smallest eigenvalue {low:.3g})")
    if low < -SYM_RTOL * scale * n:
        raise ParameterError(
            f"{what}: expected a positive semidefinite matrix, but it is indefinite "
            f"(smallest eigenvalue {low:.3g})"
        )
    return arr, w, U


def edge_list(edges, what: str) -> list:
    """``edges`` (one edge name or an iterable of them) as a list of names; GraphError for anything else."""
    if isinstance(edges, str):
        return [edges]
    try:
        names = list(edges)
    except TypeError:
        raise GraphError(f"{what}: expected an edge name or a sequence of edge names, got "
                         f"{type(edges).__name__}") from None
    bad = [e for e in names if not isinstance(e, str)]
    if bad:
        raise GraphError(f"{what}: edge names are strings, got {bad[0]!r} ({type(bad[0]).__name__})")
    return names
