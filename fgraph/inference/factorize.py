"""Factorisations of the exact method's systems that refuse a singular matrix instead of crashing.

SuperLU (:func:`scipy.sparse.linalg.splu`) can take the whole process down on a structurally or nearly
singular matrix (it hands BLAS an invalid leading dimension, "On entry to DTRSV parameter number 6 had an
illegal value", scipy gh-3312), which no ``try`` catches. So the exact method never gives it a matrix it
can tell is singular beforehand:

* a system of at most :data:`DENSE_FACTOR_LIMIT` unknowns is factored densely by LAPACK (``getrf``,
  ``potrf``), which reports a zero pivot in ``info`` and never fails otherwise; its reciprocal condition
  number comes from ``gecon`` / ``pocon``;
* a larger one goes to SuperLU only with finite entries and full structural rank (a perfect matching of
  its rows and columns, :func:`scipy.sparse.csgraph.structural_rank`); for the definite precision of
  :mod:`fgraph.inference.reduced`, also a positive diagonal (which gives that matching).

A matrix that fails these tests is not factored (None), and the caller examines it densely or takes its
other path.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg.lapack as lapack
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import structural_rank

__all__ = ["DENSE_FACTOR_LIMIT", "COND_LIMIT", "lu", "cholesky", "DenseLU", "DenseCholesky", "SparseLU"]

#: Unknowns up to which a system is factored densely (LAPACK) rather than by SuperLU: a system this small
#: costs a dense factorisation no more than a sparse one, and SuperLU is kept away from the small singular
#: systems of ill-posed random trees, which it aborted on (scipy gh-3312).
DENSE_FACTOR_LIMIT = 600
#: Largest 1-norm condition number for which a factorisation is taken to mean something: ``1 / (1e3 eps)``.
COND_LIMIT = 1.0 / (1e3 * np.finfo(float).eps)


class DenseLU:
    """``P K = L U`` of a dense square matrix (LAPACK ``getrf``)."""

    def __init__(self, lu_, piv, rcond):
        self._lu, self._piv, self.rcond = lu_, piv, rcond

    def solve(self, B: np.ndarray, trans: str = "N") -> np.ndarray:
        """``K^-1 B`` (``trans="T"``: ``K^-T B``), ``B`` of shape ``(n,)`` or ``(n, k)``."""
        x, info = lapack.dgetrs(self._lu, self._piv, B, trans={"N": 0, "T": 1}[trans])
        return x

    def logabsdet(self) -> float:
        return float(np.sum(np.log(np.abs(np.diagonal(self._lu)))))

    def conditioned(self) -> bool:
        return bool(np.isfinite(self.rcond) and self.rcond > 1.0 / COND_LIMIT)


class DenseCholesky:
    """``A = C' C`` of a dense definite matrix (LAPACK ``potrf``), with its inverse for the marginals."""

    def __init__(self, c, rcond):
        self._c, self.rcond = c, rcond

    def solve(self, B: np.ndarray) -> np.ndarray:
        x, info = lapack.dpotrs(self._c, B)
        return x

    def logdet(self) -> float:
        return 2.0 * float(np.sum(np.log(np.diagonal(self._c))))

    def inverse(self) -> np.ndarray:
        """``A^-1`` (by solves against the identity)."""
        n = self._c.shape[0]
        inv = self.solve(np.eye(n))
        return 0.5 * (inv + inv.T)

    def conditioned(self) -> bool:
        return bool(np.isfinite(self.rcond) and self.rcond > 1.0 / COND_LIMIT)


class SparseLU:
    """A SuperLU factorisation with the interface of :class:`DenseLU`."""

    def __init__(self, K, lu_):
        self.K, self.lu = K, lu_

    def solve(self, B: np.ndarray, trans: str = "N") -> np.ndarray:
        return self.lu.solve(B, trans=trans)

    def logabsdet(self) -> float:
        return float(np.sum(np.log(np.abs(self.lu.U.diagonal()))))

    def conditioned(self) -> bool:
        """The 1-norm condition number, estimated from a few solves, below :data:`COND_LIMIT`."""
        inv = spla.LinearOperator(self.K.shape, matvec=self.lu.solve,
                                  rmatvec=lambda v: self.lu.solve(v, trans="T"), dtype=float)
        with np.errstate(all="ignore"):
            cond = spla.norm(self.K, 1) * spla.onenormest(inv)
        return bool(np.isfinite(cond) and cond < COND_LIMIT)


def _finite(K) -> bool:
    return bool(np.all(np.isfinite(K.data)))


def lu(K: sp.spmatrix) -> "DenseLU | SparseLU | None":
    """An LU factorisation of the square sparse ``K``, or None where ``K`` is singular (exactly, or
    structurally for a large one) or has entries that are not finite.

    Parameters
    ----------
    K : scipy.sparse matrix, shape (n, n)
    """
    K = sp.csc_matrix(K)
    n = K.shape[0]
    if not _finite(K):
        return None
    if n <= DENSE_FACTOR_LIMIT:
        A = K.toarray()
        lu_, piv, info = lapack.dgetrf(A)
        if info != 0:  # (info > 0: an exactly zero pivot)
            return None
        rcond, _ = lapack.dgecon(lu_, float(np.abs(A).sum(axis=0).max(initial=0.0)), norm="1")
        return DenseLU(lu_, piv, rcond)
    if structural_rank(K) < n:
        return None
    try:
        with np.errstate(all="ignore"):
            return SparseLU(K, spla.splu(K))
    except RuntimeError:  # exactly singular
        return None


def cholesky(A: sp.spmatrix):
    """A factorisation of the symmetric sparse ``A`` that is definite by construction (a sum of ``T' W T``
    with positive semidefinite ``W``), or None where it is not definite as factored.

    Returns
    -------
    DenseCholesky or scipy.sparse.linalg.SuperLU or None
        Densely up to :data:`DENSE_FACTOR_LIMIT` unknowns; above it SuperLU in symmetric mode with a
        minimum-degree order and no pivoting (``P A P' = L D L'``, checked: ``perm_r == perm_c`` and
        ``D > 0``), the form :func:`fgraph.inference.takahashi.selected_inverse` reads.
    """
    A = sp.csc_matrix(A)
    n = A.shape[0]
    if not _finite(A):
        return None
    if n <= DENSE_FACTOR_LIMIT:
        M = A.toarray()
        c, info = lapack.dpotrf(M, lower=0, clean=1)
        if info != 0:
            return None
        rcond, _ = lapack.dpocon(c, float(np.abs(M).sum(axis=0).max(initial=0.0)))
        return DenseCholesky(c, rcond)
    if not np.all(A.diagonal() > 0):  # (a zero diagonal entry of a semidefinite matrix: singular)
        return None
    try:
        with np.errstate(all="ignore"):
            f = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    except RuntimeError:
        return None
    if not np.array_equal(f.perm_r, f.perm_c):
        return None
    D = f.U.diagonal()
    if not (np.all(np.isfinite(D)) and np.all(D > 0)):
        return None
    return f
