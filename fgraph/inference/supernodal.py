"""Selected inversion by supernodes, level by level: the numpy form of the Takahashi recurrence.

The recurrence of :mod:`fgraph.inference.takahashi` runs column by column; in numpy that is one Python
step per unknown. Here columns are taken together twice over:

Supernodes
    Consecutive columns ``J = f..l`` of ``L`` whose patterns nest (column ``j``'s rows below ``j + 1``
    are column ``j + 1``'s) share the rows ``R`` below ``l``, so their part of the inverse is one dense
    block. With ``L_JJ`` (unit lower triangular), ``L_RJ``, ``D_J`` and ``Y = L_RJ L_JJ^-1``,

        Z_RJ = -Z_RR Y,        Z_JJ = X' D_J^-1 X - Y' Z_RJ,        X = L_JJ^-1,

    from ``Z L = L^-T D^-1`` (upper triangular) read in the rows ``R`` and ``J`` of the columns ``J``.
    The rows ``R`` of a supernode lie among the rows ``J + R`` of its parent in the elimination tree (the
    pattern of a factor is closed under elimination, which is checked), so ``Z_RR`` is a sub-block of the
    parent's block ``Z[J + R, J + R]``, read at the rows' positions there: a supernode with children keeps
    its whole block, a leaf only its columns ``J``.
Levels
    A supernode needs only the blocks of its ancestors in the elimination tree, so all supernodes at one
    depth are independent: each depth is one batched step (``np.linalg.solve`` and ``@`` over a stack of
    blocks padded to a common size, an identity on the padding of ``L_JJ``), split by size so that small
    blocks are not padded to the largest.

The work is a few array operations per depth of the tree instead of per column; its results equal the
column recurrence's to round-off.
"""

from __future__ import annotations

import numpy as np

__all__ = ["supernodal_recurrence"]


def _segments(lengths: np.ndarray) -> tuple:
    """``(owner, t)`` for ragged segments of ``lengths``: the segment and the position in it of each item."""
    total = int(lengths.sum())
    owner = np.repeat(np.arange(len(lengths)), lengths)
    first = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    return owner, np.arange(total) - first[owner]


class _Supernodes:
    """The supernodes of a strictly lower pattern ``(start, rows)``: first columns ``f``, widths ``w``, the
    rows ``R`` below each (``Rall[Roff[J]:Roff[J] + nR[J]]``), and the owner of every column."""

    def __init__(self, n: int, start: np.ndarray, rows: np.ndarray):
        cnt = np.diff(start)
        cont = np.zeros(n, dtype=bool)
        if n > 1 and len(rows):  # (no entries below the diagonal: every column on its own)
            prev = np.arange(n - 1)
            head = rows[np.minimum(start[prev], len(rows) - 1)]
            cont[1:] = (cnt[prev] == cnt[prev + 1] + 1) & (cnt[prev] > 0) & (head == prev + 1)
        cand = np.flatnonzero(cont)
        if cand.size:  # the rest of column j - 1 must be column j's rows exactly
            owner, t = _segments(cnt[cand])
            same = rows[start[cand - 1][owner] + 1 + t] == rows[start[cand][owner] + t]
            bad = np.bincount(owner[~same], minlength=len(cand)) > 0
            cont[cand[bad]] = False
        self.f = np.flatnonzero(~cont)
        self.w = np.diff(np.concatenate([self.f, [n]]))
        last = self.f + self.w - 1
        self.nR = cnt[last]
        self.Roff = np.concatenate([[0], np.cumsum(self.nR)[:-1]]).astype(np.int64)
        owner, t = _segments(self.nR)
        self.Rall = rows[start[last][owner] + t]
        self.sn_of = np.repeat(np.arange(len(self.f)), self.w)
        self.n = n
        has = self.nR > 0
        self.parent = np.full(len(self.f), -1, dtype=np.int64)
        self.parent[has] = self.sn_of[self.Rall[self.Roff[has]]]
        # a block holds the rows J + R of the inverse, in the columns J + R where children read its Z_RR
        # (R of a child lies in J + R of its parent) and in the columns J only for a leaf
        self.span = self.w + self.nR
        inner = np.zeros(len(self.f), dtype=bool)
        inner[self.parent[has]] = True
        self.stride = np.where(inner, self.span, self.w)
        sizes = self.span * self.stride
        self.off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self.size = int(sizes.sum())

    def depths(self) -> np.ndarray:
        """Depth of each supernode in the elimination tree (roots 0); a parent comes after its children."""
        depth = [0] * len(self.f)
        par = self.parent.tolist()
        for J in range(len(self.f) - 1, -1, -1):
            p = par[J]
            if p >= 0:
                depth[J] = depth[p] + 1
        return np.array(depth, dtype=np.intp)

    def relative(self) -> "np.ndarray | None":
        """The position of every row of ``Rall`` in its parent's rows ``J + R`` (None where one is not
        there: a pattern not closed under elimination)."""
        owner = np.repeat(np.arange(len(self.f), dtype=np.int64), self.nR)
        P = self.parent[owner]
        r = self.Rall
        fP, wP = self.f[P], self.w[P]
        inside = (r >= fP) & (r < fP + wP)
        rel = np.where(inside, r - fP, 0)
        out = ~inside
        if out.any():
            keys = owner * self.n + self.Rall  # (sorted: by supernode, then row)
            want = P[out] * self.n + r[out]
            at = np.searchsorted(keys, want)
            if at.max() >= len(keys) or not np.array_equal(keys[at], want):
                return None
            rel[out] = wP[out] + (at - self.Roff[P[out]])
        return rel


def _size_class(x: np.ndarray) -> np.ndarray:
    """``ceil(log2(x))`` for ``x >= 1`` (0 for 1): blocks within a factor 2 of each other share a batch."""
    return np.ceil(np.log2(np.maximum(x, 1))).astype(np.intp)


def supernodal_recurrence(n: int, start: np.ndarray, rows: np.ndarray, vals: np.ndarray, keys: np.ndarray,
                          D: np.ndarray):
    """The selected inverse from ``P A P' = L D L'`` (see the module docstring).

    Parameters
    ----------
    n : int
    start, rows, vals : ndarray
        The strictly lower part of ``L`` column by column (rows sorted): ``(n + 1,)``, ``(nnz,)``, ``(nnz,)``.
    keys : ndarray of int64, shape (nnz,)
        ``col * n + row`` of those entries.
    D : ndarray, shape (n,)

    Returns
    -------
    tuple or None
        ``(keys, Z (nnz,), diag (n,))`` as :func:`fgraph.inference.takahashi.selected_inverse`, or None
        where the pattern is not closed under elimination.
    """
    sn = _Supernodes(n, start, rows)
    rel = sn.relative()
    if rel is None:
        return None
    depth = sn.depths()
    store = np.zeros(sn.size + 2)  # (+ a slot that stays zero, read by padding, and one padding writes to)
    zero, dump = sn.size, sn.size + 1
    Lext = np.concatenate([vals, [0.0, 1.0]])
    lzero, lone = len(vals), len(vals) + 1
    order = np.lexsort((_size_class(sn.nR + 1), _size_class(sn.w), depth))
    key = np.stack([depth, _size_class(sn.w), _size_class(sn.nR + 1)])[:, order]
    cuts = np.flatnonzero(np.any(key[:, 1:] != key[:, :-1], axis=0)) + 1
    for grp in np.split(order, cuts):
        _level_step(sn, grp, rel, start, D, Lext, lzero, lone, store, zero, dump)
    # the inverse on the pattern of L: column c of supernode K holds rows c + 1 .. l_K, then R_K
    cols = np.repeat(np.arange(n), np.diff(start))
    K = sn.sn_of[cols]
    t = np.arange(len(rows)) - start[cols]
    c = cols - sn.f[K]
    Z = store[sn.off[K] + (c + 1 + t) * sn.stride[K] + c]
    Kd = sn.sn_of
    cd = np.arange(n) - sn.f[Kd]
    zd = store[sn.off[Kd] + cd * sn.stride[Kd] + cd]
    return keys, Z, zd


def _level_step(sn, grp, rel, start, D, Lext, lzero, lone, store, zero, dump) -> None:
    """The blocks of the supernodes ``grp`` (one depth, one size class) from their parents' blocks."""
    f, w, nR, Roff = sn.f[grp], sn.w[grp], sn.nR[grp], sn.Roff[grp]
    b, wm, Rm = len(grp), int(w.max()), int(nR.max())
    a = np.arange(wm)
    c, ar = a[None, None, :], a[None, :, None]
    wc = w[:, None, None]
    # L_JJ (b, wm, wm): unit lower triangular, the identity on the padding
    real = (ar > c) & (ar < wc)
    col0 = start[np.minimum(f[:, None, None] + c, len(start) - 2)]
    Ljj = Lext[np.where(ar == c, lone, np.where(real, col0 + (ar - c - 1), lzero))]
    Dinv = np.where(a[None, :] < w[:, None], 1.0 / D[np.minimum(f[:, None] + a, len(D) - 1)], 1.0)
    if wm == 1:  # (single columns, most of the leaves: L_JJ = 1)
        X = None
        M = Dinv[:, :, None]
    else:  # X = L_JJ^-1 (the inverse is what is computed), M = X' D^-1 X
        X = np.linalg.solve(Ljj, np.broadcast_to(np.eye(wm), (b, wm, wm)))
        M = np.swapaxes(X, -1, -2) @ (Dinv[:, :, None] * X)
    t = np.arange(Rm)
    validR = t[None, :] < nR[:, None]
    if Rm:
        realR = validR[:, :, None] & (c < wc)
        Lrj = Lext[np.where(realR, col0 + (wc - 1 - c) + t[None, :, None], lzero)]  # (b, Rm, wm)
        Yt = np.swapaxes(Lrj, -1, -2)
        if X is not None:
            Yt = np.swapaxes(X, -1, -2) @ Yt  # Y' = L_JJ^-T L_RJ'  (b, wm, Rm)
        # Z_RR (b, Rm, Rm): a sub-block of the parent's block, at the rows' positions there
        P = sn.parent[grp]
        pos = rel[np.minimum(Roff[:, None] + t, len(rel) - 1)]  # (b, Rm)
        sP = sn.stride[P][:, None, None]
        pair = validR[:, :, None] & validR[:, None, :]
        Zrr = store[np.where(pair, sn.off[P][:, None, None] + pos[:, :, None] * sP + pos[:, None, :], zero)]
        Zrj = -(Zrr @ np.swapaxes(Yt, -1, -2))  # (b, Rm, wm)
        M = M - Yt @ Zrj
        top = np.concatenate([0.5 * (M + np.swapaxes(M, -1, -2)), np.swapaxes(Zrj, -1, -2)], axis=2)
        out = np.concatenate([top, np.concatenate([Zrj, Zrr], axis=2)], axis=1)  # rows, columns J + R
    else:
        out = 0.5 * (M + np.swapaxes(M, -1, -2))
    # where each padded row / column of ``out`` goes in the block (row stride ``stride``, columns up to it)
    q = np.arange(wm + Rm)
    place = np.where(q[None, :] < wm, q[None, :], w[:, None] + q[None, :] - wm)  # (b, wm + Rm)
    ok = np.where(q[None, :] < wm, q[None, :] < w[:, None], q[None, :] - wm < nR[:, None])
    stride = sn.stride[grp]
    ncol = wm + Rm if (stride > w).any() else wm  # (leaves only: their columns J)
    okc = ok[:, :ncol] & (place[:, :ncol] < stride[:, None])
    idx = sn.off[grp][:, None, None] + place[:, :, None] * stride[:, None, None] + place[:, None, :ncol]
    store[np.where(ok[:, :, None] & okc[:, None, :], idx, dump)] = out[:, :, :ncol]
