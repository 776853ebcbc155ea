"""Selected inversion by supernodes, level by level: the numpy form of the Takahashi recurrence.

The recurrence of :mod:`fgraph.inference.takahashi` runs column by column; in numpy that is one Python
step per unknown. Here columns are taken together twice over:

Supernodes
    Consecutive columns ``J = f..l`` of ``L`` whose patterns nest (column ``j``'s rows below ``j + 1``
    are column ``j + 1``'s) share the rows ``R`` below ``l``, so their part of the inverse is one dense
    block. With ``L_JJ`` (unit lower triangular), ``L_RJ``, ``D_J`` and ``Y = L_RJ L_JJ^-1``,

        Z_RJ = -Z_RR Y,        Z_JJ = L_JJ^-T D_J^-1 L_JJ^-1 - Y' Z_RJ,

    from ``Z L = L^-T D^-1`` (upper triangular) read in the rows ``R`` and ``J`` of the columns ``J``.
    ``Z_RR`` is read from the blocks already found: every pair of ``R`` is on the pattern of ``L + L'``
    (the pattern of a factor is closed under elimination), which is checked.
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
        if n > 1:
            prev = np.arange(n - 1)
            head = rows[np.minimum(start[prev], max(len(rows) - 1, 0))] if len(rows) else np.zeros(0, np.int64)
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
        self.off = np.concatenate([[0], np.cumsum((self.w + self.nR) * self.w)[:-1]]).astype(np.int64)
        self.size = int(np.sum((self.w + self.nR) * self.w))
        self.n = n

    def depths(self) -> np.ndarray:
        """Depth of each supernode in the elimination tree (roots 0); a parent comes after its children."""
        has = self.nR > 0
        parent = np.full(len(self.f), -1, dtype=np.int64)
        parent[has] = self.sn_of[self.Rall[self.Roff[has]]]
        depth = [0] * len(self.f)
        par = parent.tolist()
        for J in range(len(self.f) - 1, -1, -1):
            p = par[J]
            if p >= 0:
                depth[J] = depth[p] + 1
        return np.array(depth, dtype=np.intp)

    def where(self, hi: np.ndarray, lo: np.ndarray) -> "np.ndarray | None":
        """Flat positions of the inverse's entries ``(hi, lo)``, ``hi >= lo``, in the blocks (None where
        one is not on the pattern)."""
        K = self.sn_of[lo]
        f, w = self.f[K], self.w[K]
        inside = hi < f + w
        rowpos = np.where(inside, hi - f, 0)
        out = ~inside
        if out.any():
            Ko, ho = K[out], hi[out]
            keys = self.sn_of_R_keys()
            want = Ko.astype(np.int64) * self.n + ho
            at = np.searchsorted(keys, want)
            if at.size and (at.max() >= len(keys) or not np.array_equal(keys[at], want)):
                return None
            rowpos[out] = w[out] + (at - self.Roff[Ko])
        return self.off[K] + rowpos * w + (lo - f)

    def sn_of_R_keys(self) -> np.ndarray:
        got = getattr(self, "_keys", None)
        if got is None:
            owner = np.repeat(np.arange(len(self.f), dtype=np.int64), self.nR)
            got = self._keys = owner * self.n + self.Rall
        return got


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
    depth = sn.depths()
    store = np.zeros(sn.size + 2)  # (+ a slot that stays zero, read by padding, and one padding writes to)
    zero, dump = sn.size, sn.size + 1
    Lext = np.concatenate([vals, [0.0, 1.0]])
    lzero, lone = len(vals), len(vals) + 1
    order = np.lexsort((_size_class(sn.nR + 1), _size_class(sn.w), depth))
    key = np.stack([depth, _size_class(sn.w), _size_class(sn.nR + 1)])[:, order]
    cuts = np.flatnonzero(np.any(key[:, 1:] != key[:, :-1], axis=0)) + 1
    for grp in np.split(order, cuts):
        if not _level_step(sn, grp, start, D, Lext, lzero, lone, store, zero, dump):
            return None
    # the inverse on the pattern of L: column c of supernode K holds rows c + 1 .. l_K, then R_K
    cols = np.repeat(np.arange(n), np.diff(start))
    K = sn.sn_of[cols]
    t = np.arange(len(rows)) - start[cols]
    c = cols - sn.f[K]
    Z = store[sn.off[K] + (c + 1 + t) * sn.w[K] + c]
    Kd = sn.sn_of
    cd = np.arange(n) - sn.f[Kd]
    zd = store[sn.off[Kd] + cd * sn.w[Kd] + cd]
    return keys, Z, zd


def _level_step(sn, grp, start, D, Lext, lzero, lone, store, zero, dump) -> bool:
    """The blocks of the supernodes ``grp`` (one depth, one size class) from their ancestors' blocks."""
    f, w, nR, Roff = sn.f[grp], sn.w[grp], sn.nR[grp], sn.Roff[grp]
    b, wm, Rm = len(grp), int(w.max()), int(nR.max())
    a = np.arange(wm)
    c = a[None, None, :]
    # L_JJ (b, wm, wm): unit lower triangular, the identity on the padding
    ar = a[None, :, None]
    real = (ar > c) & (c < w[:, None, None]) & (ar < w[:, None, None])
    pos = start[np.minimum(f[:, None, None] + c, len(start) - 2)] + (ar - c - 1)
    idx = np.where(real, pos, lzero)
    idx = np.where(ar == c, lone, idx)
    Ljj = Lext[idx]
    Dinv = np.where(a[None, :] < w[:, None], 1.0 / D[np.minimum(f[:, None] + a, len(D) - 1)], 1.0)
    eye = np.broadcast_to(np.eye(wm), (b, wm, wm))
    Lt = np.swapaxes(Ljj, -1, -2)
    M = np.linalg.solve(Lt, Dinv[:, :, None] * np.linalg.solve(Ljj, eye))  # L_JJ^-T D^-1 L_JJ^-1
    t = np.arange(Rm)
    rowsR = sn.Rall[np.minimum(Roff[:, None] + t, max(len(sn.Rall) - 1, 0))] if Rm else np.zeros((b, 0), np.int64)
    validR = t[None, :] < nR[:, None]
    out_idx = np.full((b, wm + Rm, wm), dump, dtype=np.int64)
    inJ = (a[None, :, None] < w[:, None, None]) & (c < w[:, None, None])
    out_idx[:, :wm] = np.where(inJ, sn.off[grp][:, None, None] + a[None, :, None] * w[:, None, None] + c, dump)
    if Rm:
        tr = t[None, :, None]
        realR = validR[:, :, None] & (c < w[:, None, None])
        pos = start[np.minimum(f[:, None, None] + c, len(start) - 2)] + (w[:, None, None] - 1 - c) + tr
        Lrj = Lext[np.where(realR, pos, lzero)]  # (b, Rm, wm)
        Yt = np.linalg.solve(Lt, np.swapaxes(Lrj, -1, -2))  # Y' = L_JJ^-T L_RJ'  (b, wm, Rm)
        r1, r2 = rowsR[:, :, None], rowsR[:, None, :]
        pair = validR[:, :, None] & validR[:, None, :]
        hi, lo = np.maximum(r1, r2)[pair], np.minimum(r1, r2)[pair]
        where = sn.where(hi, lo)
        if where is None:
            return False
        zidx = np.full((b, Rm, Rm), zero, dtype=np.int64)
        zidx[pair] = where
        Zrj = -(store[zidx] @ np.swapaxes(Yt, -1, -2))  # (b, Rm, wm)
        M = M - Yt @ Zrj
        out_idx[:, wm:] = np.where(realR, sn.off[grp][:, None, None] + (w[:, None, None] + tr) * w[:, None, None] + c,
                                   dump)
        out = np.concatenate([0.5 * (M + np.swapaxes(M, -1, -2)), Zrj], axis=1)
    else:
        out = 0.5 * (M + np.swapaxes(M, -1, -2))
    store[out_idx] = out
    return True
