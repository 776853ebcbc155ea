"""Small batched linear-algebra helpers used by the message-update rules.

All functions broadcast over leading batch dimensions: matrices are ``(..., n, n)``, vectors ``(..., n)``.
Nothing here inverts a matrix explicitly; systems are solved (LU, or Cholesky where the matrix is positive
definite) and failures become :class:`~fgraph.exceptions.NumericalError` with a readable context.
"""

from __future__ import annotations

import numpy as np

from fgraph.exceptions import NumericalError

__all__ = ["T", "sym", "mv", "congruence", "dot", "solve", "solve_vec", "solve_pair", "chol", "logdet_pd", "logdet_pos", "eye",
           "quad", "slogdet"]

LOG2PI = float(np.log(2.0 * np.pi))
_PIVOT_RTOL = 1e-12


def T(a: np.ndarray) -> np.ndarray:
    """Transpose the last two axes, ``(..., m, n) -> (..., n, m)``."""
    return a.swapaxes(-1, -2)


def sym(a: np.ndarray) -> np.ndarray:
    """Symmetric part ``(a + a') / 2`` of a batch of square matrices."""
    out = a + a.swapaxes(-1, -2)
    out *= 0.5  # in place: one temporary fewer
    return out


def _fold(op, a: np.ndarray, x: np.ndarray):
    """``op(a, X)`` on vectors ``x`` that vary along batch axes where ``a`` does not, or None.

    ``x (..., n)`` is broadcast against ``a (..., m, n)``; the axes along which ``a`` is constant are folded
    into the columns of one matrix right-hand side ``X (..., n, K)``, so that ``op`` factors or multiplies
    each distinct ``a`` once instead of once per vector (numpy's broadcasting repeats the matrix).
    """
    abatch, xbatch = a.shape[:-2], x.shape[:-1]
    full = np.broadcast_shapes(abatch, xbatch)
    ap = (1,) * (len(full) - len(abatch)) + abatch
    extra = [i for i, (da, df) in enumerate(zip(ap, full)) if da == 1 and df > 1]
    if not extra:
        return None
    n = x.shape[-1]
    if all(d == 1 for d in ap):  # one matrix for all: a single product or factorisation, no transposes
        xb = np.broadcast_to(x, full + (n,)).reshape(-1, n)
        R = op(a.reshape(a.shape[-2:]), xb.T)
        return R.T.reshape(full + (R.shape[0],))
    keep = [i for i in range(len(full)) if i not in extra]
    xb = np.broadcast_to(x, full + (n,))
    X = np.transpose(xb, keep + [len(full)] + extra).reshape(tuple(full[i] for i in keep) + (n, -1))
    A = a.reshape(tuple(ap[i] for i in keep) + a.shape[-2:])
    R = op(A, X)  # (keep..., m, K)
    R = R.reshape(tuple(full[i] for i in keep) + (R.shape[-2],) + tuple(full[i] for i in extra))
    R = np.moveaxis(R, len(keep), -1)  # (keep..., extra..., m)
    order = keep + extra
    return np.transpose(R, [order.index(i) for i in range(len(full))] + [len(full)])


def _mv_trailing(a: np.ndarray, x: np.ndarray):
    """``a @ x`` when ``x`` varies along trailing batch axes where ``a`` is constant (a batch of data
    sequences through one model), as one matrix product per distinct ``a`` without copying ``x``; else None."""
    abatch = a.shape[:-2]
    full = np.broadcast_shapes(abatch, x.shape[:-1])
    ap = (1,) * (len(full) - len(abatch)) + abatch
    k = len(full)
    while k > 0 and ap[k - 1] == 1:
        k -= 1
    if k == len(full):
        return None
    n = x.shape[-1]
    xs = np.broadcast_to(x, full + (n,)).reshape(full[:k] + (-1, n))
    A = a.reshape(ap[:k] + a.shape[-2:])
    return (xs @ A.swapaxes(-1, -2)).reshape(full + (a.shape[-2],))


def _within(small: tuple, big: tuple) -> bool:
    """Whether the batch shape ``small`` broadcasts to ``big`` (no axis of its own)."""
    return len(small) <= len(big) and all(s == 1 or s == b for s, b in zip(small[::-1], big[::-1]))


def mv(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Batched matrix-vector product, ``(..., m, n) @ (..., n) -> (..., m)``."""
    if a.ndim == 2:
        return a @ x if x.ndim == 1 else x @ a.T
    m, n = a.shape[-2:]
    if a.size == m * n and x.ndim > 1:  # one matrix (length-1 batch axes): one product on the rows of x
        out = x @ a.reshape(m, n).T
        return out.reshape((1,) * (a.ndim - x.ndim - 1) + out.shape) if a.ndim - 1 > x.ndim else out
    if x.shape[:-1] != a.shape[:-2] and not _within(x.shape[:-1], a.shape[:-2]):
        got = _mv_trailing(a, x)
        if got is None:
            got = _fold(np.matmul, a, x)
        if got is not None:
            return got
    if a.shape[-1] <= 6 and (a.size > 4096 or x.size > 4096):
        return np.einsum("...ij,...j->...i", a, x)  # for small blocks faster than matmul with a unit axis
    return (a @ x[..., None])[..., 0]


#: Blocks up to this size whose congruence runs over this many entries of ``W`` take einsum (see below).
_TINY, _MANY = 3, 4096


def congruence(A: np.ndarray, W: np.ndarray) -> np.ndarray:
    """``A' W A`` for ``A (..., n, m)`` and ``W (..., n, n)``, batched, shape ``(..., m, m)``.

    For blocks up to 3 x 3 over many matrices, einsum's contraction path avoids matmul's cost per block
    (measured: 1,000 problems' 2 x 3 matrices against their 60 steps' 2 x 2 precisions, 4.0 ms with two
    matmuls, 0.47 ms with einsum); larger blocks keep matmul, which is faster there."""
    if max(A.shape[-2:]) <= _TINY and W.size >= _MANY:
        return np.einsum("...ji,...jk,...kl->...il", A, W, A, optimize=True)
    return A.swapaxes(-1, -2) @ W @ A


def dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Batched inner product over the last axis, ``(..., n), (..., n) -> (...)`` (no temporary product)."""
    return np.einsum("...i,...i->...", x, y)


def quad(x: np.ndarray, a: np.ndarray, y: np.ndarray | None = None) -> np.ndarray:
    """Batched quadratic form ``x' a y`` (``y = x`` by default), shape ``(...)``.

    As ``x' (a y)``: the matrix-vector product by BLAS, then an inner product (a three-operand einsum loops
    in C without BLAS: 19 us against 4 us for one 100 x 100 form)."""
    y = x if y is None else y
    return dot(x, mv(a, y))


def eye(n: int, dtype=float) -> np.ndarray:
    """Identity matrix of size ``n``."""
    return np.eye(n, dtype=dtype)


#: From this many systems of size 1 or 2 in one call, closed forms beat LAPACK's per-matrix overhead.
_SMALL_BATCH = 64


def _det2(a: np.ndarray) -> np.ndarray:
    """Determinants of a batch of 1 x 1 or 2 x 2 matrices."""
    if a.shape[-1] == 1:
        return a[..., 0, 0]
    return a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]


def _usable(det: np.ndarray) -> bool:
    """No determinant is zero or overflowed: the closed forms are then as good as LU (Cramer's rule is
    forward stable for 2 x 2 systems, Higham, Accuracy and Stability of Numerical Algorithms, 2002, 1.10.1);
    otherwise LAPACK decides (scaled pivots, and its error for an exactly singular matrix)."""
    d = np.abs(det)
    return bool(d.size and d.min() > 0.0 and d.max() < np.inf)


def _solve_small(a: np.ndarray, b: np.ndarray):
    """``a^-1 b`` for many 1 x 1 or 2 x 2 systems in closed form, or None where LAPACK should decide."""
    det = _det2(a)
    if not _usable(det):
        return None
    if a.shape[-1] == 1:
        return b / a
    inv = (1.0 / det)[..., None]
    b0, b1 = b[..., 0, :], b[..., 1, :]
    out = np.empty(np.broadcast_shapes(a.shape[:-2], b.shape[:-2]) + b.shape[-2:])
    out[..., 0, :] = (a[..., 1, 1, None] * b0 - a[..., 0, 1, None] * b1) * inv
    out[..., 1, :] = (a[..., 0, 0, None] * b1 - a[..., 1, 0, None] * b0) * inv
    return out


def _many_small(a: np.ndarray, count: int) -> bool:
    return a.shape[-1] <= 2 and a.ndim > 2 and count >= _SMALL_BATCH


def solve(a: np.ndarray, b: np.ndarray, what: str = "matrix") -> np.ndarray:
    """Solve ``a x = b`` for a matrix right-hand side ``b`` of shape ``(..., n, k)``.

    Many 1 x 1 or 2 x 2 systems at once are solved in closed form (see :func:`_usable`).

    Raises
    ------
    NumericalError
        If ``a`` is singular (``what`` names it in the message).
    """
    if _many_small(a, max(a.size // max(a.shape[-1] ** 2, 1), b.size // max(b.shape[-1] * b.shape[-2], 1))):
        out = _solve_small(a, b)
        if out is not None:
            return out
    try:
        return np.linalg.solve(a, b)
    except np.linalg.LinAlgError as exc:
        raise NumericalError(f"cannot solve with the {what}: it is singular ({exc})") from None


def slogdet(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(sign, log |det a|)`` of a batch of square matrices, as :func:`numpy.linalg.slogdet` (closed form for
    many 1 x 1 or 2 x 2 matrices)."""
    if a.shape[-1] and _many_small(a, a.size // a.shape[-1] ** 2):
        det = _det2(a)
        if _usable(det):
            return np.sign(det), np.log(np.abs(det))
    return np.linalg.slogdet(a)


def solve_vec(a: np.ndarray, b: np.ndarray, what: str = "matrix") -> np.ndarray:
    """Solve ``a x = b`` for a vector right-hand side ``b`` of shape ``(..., n)``.

    Where ``b`` varies along batch axes that ``a`` does not have, each distinct ``a`` is factored once.
    """
    if b.ndim - 1 > a.ndim - 2 or b.shape[:-1] != a.shape[:-2]:
        got = _fold(lambda A, X: solve(A, X, what), a, b)
        if got is not None:
            return got
    return solve(a, b[..., None], what)[..., 0]


def solve_pair(a: np.ndarray, B: np.ndarray, v: np.ndarray, what: str = "matrix"):
    """``(a^-1 B, a^-1 v)`` for a matrix ``B (..., n, k)`` and a vector ``v (..., n)``: one factorisation of
    ``a`` for both when ``v`` carries no batch axes beyond the matrices' (else as :func:`solve_vec`)."""
    mats = np.broadcast_shapes(a.shape[:-2], B.shape[:-2])
    if v.shape[:-1] == mats:
        k = B.shape[-1]
        X = solve(a, np.concatenate([np.broadcast_to(B, mats + B.shape[-2:]), v[..., None]], axis=-1), what)
        return X[..., :k], X[..., k]
    return solve(a, B, what), solve_vec(a, v, what)


def _chol_small(a: np.ndarray):
    """Cholesky factors of many 1 x 1 or 2 x 2 matrices in closed form (LAPACK's operations, without its
    per-matrix overhead), or None where a pivot is not healthy (then LAPACK and :func:`chol`'s own test
    decide, and name the failure)."""
    a11 = a[..., 0, 0]
    if a.shape[-1] == 1:
        ok = a11 > _PIVOT_RTOL * np.abs(a11)
        return np.sqrt(a11)[..., None, None] if ok.all() else None
    a21, a22 = a[..., 1, 0], a[..., 1, 1]
    with np.errstate(all="ignore"):
        l11 = np.sqrt(a11)
        l21 = a21 / l11
        p2 = a22 - l21 * l21
    if not ((a11 > _PIVOT_RTOL * np.abs(a11)) & (p2 > _PIVOT_RTOL * np.abs(a22))).all():
        return None
    L = np.zeros(a.shape)
    L[..., 0, 0], L[..., 1, 0], L[..., 1, 1] = l11, l21, np.sqrt(p2)
    return L


def chol(a: np.ndarray, what: str = "matrix") -> np.ndarray:
    """Lower Cholesky factor of a batch of positive definite matrices.

    Raises
    ------
    NumericalError
        If ``a`` is not positive definite.
    """
    if a.shape[-1] == 1 or _many_small(a, a.size // max(a.shape[-1] ** 2, 1)):  # (1 x 1: a square root)
        L = _chol_small(a)
        if L is not None:
            return L
    try:
        L = np.linalg.cholesky(a)
    except np.linalg.LinAlgError:
        raise NumericalError(f"the {what} is not positive definite (singular or indefinite)") from None
    # a pivot that lost (almost) all its digits to cancellation means "singular within round-off"; the test
    # is relative to each diagonal entry, so it is blind to scaling (a covariance of 1e-20 next to 1 is fine)
    # (a's diagonal is positive where the factorisation succeeded: a_ii = L_ii^2 + sum_j L_ij^2)
    d = L.diagonal(0, -2, -1)
    if (d * d <= _PIVOT_RTOL * a.diagonal(0, -2, -1)).any():
        raise NumericalError(f"the {what} is singular within round-off (not positive definite)")
    return L


def logdet_pd(a: np.ndarray, what: str = "matrix") -> np.ndarray:
    """``log det a`` of positive definite matrices via Cholesky, shape ``(...)``."""
    return logdet_chol(chol(a, what))


def logdet_chol(L: np.ndarray) -> np.ndarray:
    """``log det (L L')`` from a Cholesky factor ``L (..., n, n)``, shape ``(...)``."""
    return 2.0 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(axis=-1)


def logdet_pos(a: np.ndarray, what: str = "matrix") -> np.ndarray:
    """``log det a`` for matrices with positive determinant that need not be symmetric (e.g. ``I + V W``)."""
    sign, logdet = slogdet(a)
    if (sign <= 0).any():
        raise NumericalError(f"the {what} has a non-positive determinant")
    return logdet
