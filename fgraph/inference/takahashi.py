"""Selected inversion: the entries of ``A^-1`` on the pattern of the factor of a sparse definite ``A``.

From ``P A P' = L D L'`` (``L`` unit lower triangular) the entries ``Z`` of ``(P A P')^-1`` on the
pattern of ``L + L'`` follow column by column from the last (Takahashi, Fagan and Chen 1973):

    Z[S, j] = -Z[S, S] L[S, j],        Z[j, j] = 1 / D_j - L[S, j]' Z[S, j],

``S`` the rows below the diagonal of column ``j``. Every ``Z[S, S]`` it reads is on the pattern, since
the pattern of a factor is closed under elimination (for ``p < q`` in ``S``, ``L[q, p]`` is a stored
entry) — unless the factorisation dropped entries, which :func:`selected_inverse` detects and reports.

Two implementations of the same recurrence: a compiled one (numba, where installed: the ``fast`` extra),
which walks each column's rows in order, and a numpy one (:mod:`fgraph.inference.supernodal`), which takes
the columns by supernodes and the supernodes a level of the elimination tree at a time. numba is
optional because the toolkit's core needs only numpy and scipy; the compiled loop is what makes the
marginals of a graph of 10^5 unknowns cost about as much as its factorisation.
"""

from __future__ import annotations

import importlib.util

import numpy as np

from fgraph.inference.supernodal import supernodal_recurrence

__all__ = ["selected_inverse", "HAVE_NUMBA"]

#: Whether the compiled recurrence is available (numba, imported on first use: it takes a while to load).
HAVE_NUMBA = importlib.util.find_spec("numba") is not None


def _takahashi_loop(start, rows, vals, D, Z, zd):  # pragma: no cover - compiled by numba
    """The recurrence over CSC arrays of the strictly lower ``L`` (sorted rows); False where the pattern
    is not closed under elimination."""
    n = len(D)
    tmp = np.zeros(n)
    for j in range(n - 1, -1, -1):
        a, b = start[j], start[j + 1]
        if a == b:
            zd[j] = 1.0 / D[j]
            continue
        s = b - a
        for t in range(s):
            tmp[t] = 0.0
        for u in range(s):
            cu = rows[a + u]
            lu = vals[a + u]
            tmp[u] -= zd[cu] * lu
            ptr, end = start[cu], start[cu + 1]
            for t in range(u + 1, s):  # Z[S_t, S_u], stored in column S_u at row S_t
                r = rows[a + t]
                while ptr < end and rows[ptr] < r:
                    ptr += 1
                if ptr == end or rows[ptr] != r:
                    return False
                z = Z[ptr]
                tmp[t] -= z * lu
                tmp[u] -= z * vals[a + t]
        acc = 0.0
        for t in range(s):
            Z[a + t] = tmp[t]
            acc += vals[a + t] * tmp[t]
        zd[j] = 1.0 / D[j] - acc
    return True


_compiled = None


def _loop():
    global _compiled
    if _compiled is None:
        import numba

        _compiled = numba.njit(cache=True, nogil=True)(_takahashi_loop)
    return _compiled


def _lower(lu):
    """The strictly lower pattern of SuperLU's ``L`` column by column: ``(start, rows, vals)``."""
    L = lu.L.tocsc()
    L.sort_indices()
    n = L.shape[0]
    col = np.repeat(np.arange(n), np.diff(L.indptr))
    below = L.indices > col
    rows, vals, col = L.indices[below].astype(np.int64), L.data[below], col[below]
    start = np.r_[0, np.cumsum(np.bincount(col, minlength=n))].astype(np.int64)
    return n, start, rows, vals, col


def selected_inverse(lu, compiled: "bool | None" = None) -> "tuple | None":
    """The entries of ``A^-1`` on the pattern of ``L + L'`` from ``P A P' = L D L'``.

    Parameters
    ----------
    lu : scipy.sparse.linalg.SuperLU
        In symmetric mode (``perm_r == perm_c``, no pivoting): ``U = D L'``.
    compiled : bool, optional
        Use the compiled recurrence (default: where numba is installed); False forces the numpy one.

    Returns
    -------
    tuple or None
        ``(keys, values, diag)`` in the permuted order: ``keys (nnz,)`` the sorted ``col * n + row`` of the
        strictly lower entries (row > col), ``values (nnz,)`` those entries of the inverse, ``diag (n,)``
        its diagonal. None where the stored pattern of ``L`` is not closed under elimination.
    """
    n, start, rows, vals, col = _lower(lu)
    D = np.ascontiguousarray(lu.U.diagonal())
    keys = col.astype(np.int64) * n + rows
    use = HAVE_NUMBA if compiled is None else compiled and HAVE_NUMBA
    if use:
        Z, zd = np.zeros(len(keys)), np.zeros(n)
        ok = _loop()(start, rows, np.ascontiguousarray(vals), D, Z, zd)
        return (keys, Z, zd) if ok else None
    return supernodal_recurrence(n, start, rows, vals, keys, D)
