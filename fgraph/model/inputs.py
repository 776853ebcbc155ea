"""The input conventions of the node constructors and the graph builder, in one place.

* **Covariances and precisions** on an ``n``-dimensional edge: a scalar ``s`` means ``s I``, a 1-D array
  ``d`` of length ``n`` the diagonal matrix ``diag(d)``, anything else a (batch of) ``n x n`` matrices
  (:func:`as_square`). For a :func:`~fgraph.per_step` parameter the leading axis runs over the sections
  and the rule applies to what is left: shape ``(T,)`` is a scalar per section, ``(T, n)`` a diagonal.
* **Matrices**: a 1-D array of length ``n`` given where a matrix is expected is the ``1 x n`` row
  (:func:`as_matrix`); ``(T, n)`` per section is a row per section.
* **Missing values**: NaN entries of an observed value are missing; the observation is then of the
  observed components only (:func:`observed_components`), in canonical form with the precision
  ``P_o' R_oo^-1 P_o`` of the observed rows ``o`` (zero on the missing rows and columns) and the value's
  NaN set to zero. This is the same factor, with the same scale, as dropping the missing rows (the
  convention of :mod:`kalman`); a value that is missing altogether is no factor at all (a vague message).

Examples
--------
>>> import numpy as np
>>> from fgraph.model.inputs import as_square, as_matrix
>>> as_square(2.0, 3, "cov")[1]
array([0., 2., 0.])
>>> as_square([1.0, 4.0], 2, "cov")
array([[1., 0.],
       [0., 4.]])
>>> as_matrix([1.0, 2.0], "A").shape
(1, 2)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fgraph import linalg as la
from fgraph.exceptions import DimensionError, NumericalError, ParameterError
from fgraph.validate import real_array

__all__ = ["as_square", "as_matrix", "observed_components"]


def as_square(x: ArrayLike | None, n: int, what: str, *, steps: bool = False) -> ArrayLike | None:
    """A covariance or precision as a (batch of) ``n x n`` matrices: a scalar is ``x I``, a 1-D array a
    diagonal.

    Parameters
    ----------
    x : float or array_like, shape (), (n,) or (..., n, n); or None
        The value as given; with ``steps`` its leading axis runs over sections and is not counted.
    n : int
        Dimension of the edge.
    what : str
        How to name the value in an error message.
    steps : bool
        Whether ``x`` is a :func:`~fgraph.per_step` value (its leading axis is the section index).

    Returns
    -------
    ndarray of shape (..., n, n), or ``x`` unchanged when it is None or already a matrix (read as a float
    array where it was not an array).

    Raises
    ------
    DimensionError
        When a diagonal given as a 1-D array does not have ``n`` entries.
    """
    if x is None:
        return None
    arr = real_array(x, what)
    core = arr.ndim - (1 if steps else 0)
    if core == 0:
        return arr[..., None, None] * np.eye(n)
    if core == 1:
        if arr.shape[-1] != n:
            raise DimensionError(f"{what}: a 1-D value is a diagonal, expected {n} entries for an edge of "
                                 f"dimension {n}, got shape {arr.shape}")
        return arr[..., :, None] * np.eye(n)
    return x if isinstance(x, np.ndarray) else arr  # (a list read once: not again by the checks that follow)


def as_matrix(x: ArrayLike, what: str, *, steps: bool = False) -> ArrayLike:
    """A matrix parameter, with a 1-D array of length ``n`` read as the ``1 x n`` row.

    Parameters
    ----------
    x : array_like, shape (n,) or (..., m, n)
    what : str
        How to name the value in an error message.
    steps : bool
        Whether ``x`` is a :func:`~fgraph.per_step` value (its leading axis is the section index).

    Returns
    -------
    ndarray of shape (..., 1, n), or ``x`` unchanged when it has two core axes or more.
    """
    arr = real_array(x, what)
    core = arr.ndim - (1 if steps else 0)
    if core == 1:
        return arr[..., None, :]
    if core == 0 and steps:
        return arr[..., None, None]
    return x


def observed_components(value: ArrayLike, cov: ArrayLike | None, precision: ArrayLike | None, what: str) -> tuple:
    """An observation whose value has NaN (missing) entries, as the factor of its observed components.

    Parameters
    ----------
    value : array_like, shape (..., n)
        The observed value, NaN where missing.
    cov, precision : ndarray, shape (..., n, n), or None
        The noise, already as matrices (:func:`as_square`); neither for a clamp.
    what : str
        How to name the observation in an error message.

    Returns
    -------
    (value, cov, precision)
        Unchanged without NaN (the value read as a float array where it was not an array); otherwise the
        value with NaN set to zero, ``cov = None`` and the precision ``P_o' R_oo^-1 P_o`` of the observed rows
        (for a given ``precision`` ``L``, ``R_oo^-1`` is the Schur complement ``L_oo - L_om L_mm^-1 L_mo``: the
        observed rows' marginal).

    Raises
    ------
    ParameterError
        For a clamp (no noise) with missing entries, or a noise whose observed (or, for a precision, missing)
        block is singular.
    """
    arr = real_array(value, what, allow_nan=True)
    missing = np.isnan(arr)
    if not missing.any():
        return (value if isinstance(value, np.ndarray) else arr), cov, precision
    if cov is None and precision is None:
        raise ParameterError(f"{what}: a clamp cannot have missing (NaN) entries; clamp the observed "
                             f"components alone (a slice of the variable) or give a noise cov=")
    n = arr.shape[-1] if arr.ndim else 1
    D = (~missing)[..., :, None] * np.eye(n)  # projection on the observed rows, (..., n, n)
    M = np.eye(n) - D  # on the missing rows
    try:
        if cov is not None:  # R with the missing block replaced by I: its inverse is blockdiag(R_oo^-1, I)
            R = real_array(cov, what)
            W = D @ la.solve(D @ R @ D + M, D, f"observed block of the noise cov of {what}")
        else:
            L = real_array(precision, what)
            Lmm = M @ L @ M + D  # blockdiag(I, L_mm)
            W = D @ L @ D - D @ L @ M @ la.solve(Lmm, M @ L @ D, f"missing block of the noise precision of {what}")
    except NumericalError as exc:
        raise ParameterError(f"{what}: with missing entries, {exc}") from None
    return np.where(missing, 0.0, arr), None, la.sym(W)
