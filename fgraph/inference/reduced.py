"""The exact system of a graph reduced to a positive definite precision, with marginals by selected
inversion: the fast path of :mod:`fgraph.inference.exact`.

The saddle-point system of :mod:`fgraph.inference.exact` keeps every relation and moment term as a
constraint, which handles point masses and vague messages but makes its matrix indefinite and its marginal
covariances cost one solve per column. Most graphs need none of that, and then the same posterior is a
positive definite precision over fewer unknowns:

Substitution
    A relation block in which one edge has the coefficient ``I`` or ``-I`` and appears in no other relation
    (the output of a matrix, sum or difference) defines that edge: ``z_e = -/+ sum_k M_k z_k``. Substituted
    in turn (an edge may be defined by edges defined elsewhere), the relations leave ``z = T y`` over the
    remaining edges ``y``; the delta integrates to one (unit Jacobian), so nothing enters the evidence.
Moment terms
    A moment term ``N(z_e; m, V)`` whose covariance is definite and well conditioned (the test of
    :func:`fgraph.inference.store.statuses`) becomes the canonical term ``W = V^-1``, ``xi = V^-1 m`` (by
    Cholesky solves) with its normaliser ``-(n log 2 pi + log |V| + m' V^-1 m) / 2`` in the scale.
Precision
    ``Lambda = sum_e T_e' W_e T_e`` and ``b = sum_e T_e' xi_e``; the posterior of ``y`` is
    ``N(Lambda^-1 b, Lambda^-1)`` and ``log Z = c + n_y/2 log 2 pi - log |Lambda| / 2 + b' Lambda^-1 b / 2``.
Selected inversion
    ``Lambda`` is factored as ``P Lambda P' = L D L'`` (SuperLU in symmetric mode with a minimum-degree
    order, no pivoting); the entries of ``Lambda^-1`` on the pattern of ``L + L'`` follow column by column
    from the last (Takahashi, Fagan and Chen 1973): ``Z[S, j] = -Z[S, S] L[S, j]`` and
    ``Z[j, j] = 1 / D_j - L[S, j]' Z[S, j]`` with ``S`` the rows below the diagonal of column ``j``. Every
    pair of unknowns that share a factor is on that pattern, so the marginal of every edge, substituted or
    not, is read from it; a pair off it (an edge whose unknowns no factor couples) costs a solve.

Where any step does not apply (a relation without such an edge, a singular or badly conditioned
covariance, batch axes, a precision that is not positive definite in the factorisation or is near
singular by the saddle-point system's test, a symmetric factorisation that pivoted) :func:`reduce_system` returns None and the saddle-point system runs instead.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from fgraph.inference.store import STATUSES, statuses

__all__ = ["reduce_system", "ReducedSystem", "selected_inverse"]

LOG2PI = math.log(2.0 * math.pi)


def reduce_system(terms, offsets, N, targets, graph_name):
    """The reduced system of a graph's terms (see the module docstring), or None where it does not apply.

    Parameters
    ----------
    terms : list
        ``("rel", {edge: M})``, ``("can", edge, Gaussian)``, ``("mom", edge, Gaussian)`` without batch axes.
    offsets : dict of str to (int, int)
        Each edge's offset and dimension in ``z`` (length ``N``).
    """
    rels, grams = [], []
    count: dict = {}  # z-block offset -> relation blocks it appears in
    for term in terms:
        if term[0] == "rel":
            if any(M.ndim != 2 for M in term[1].values()):
                return None
            block = [(offsets[e][0], M) for e, M in term[1].items()]
            rels.append(block)
            for o in {o for o, _ in block}:
                count[o] = count.get(o, 0) + 1
        else:
            if term[2].batch_shape:
                return None
            grams.append(term)
    dims = {o: n for o, n in offsets.values()}
    # substitution: each relation block defines one block of z with coefficient +-I, found in it alone
    defined: dict = {}  # offset -> [(offset, C)] with z_o = sum C z_offset
    for block in rels:
        pick = None
        for o, M in block:
            n = dims[o]
            if count[o] == 1 and M.shape == (n, n):
                sign = _unit_sign(M, n)
                if sign:
                    pick = (o, -sign)
                    break
        if pick is None:
            return None
        o, sign = pick
        defined[o] = [(k, sign * M) for k, M in block if k != o]
    ny, ypos = 0, {}
    for o in sorted(dims):
        if o not in defined:
            ypos[o] = ny
            ny += dims[o]
    memo: dict = {}
    busy: set = set()

    def expand(o):
        """``{y position: C}`` with ``z_block(o) = sum C y_block`` (C None: the identity), or None where
        the definitions go round in a cycle."""
        got = memo.get(o)
        if got is not None:
            return got
        if o in ypos:
            got = {ypos[o]: None}
        else:
            if o in busy:
                return None
            busy.add(o)
            got = {}
            for k, C in defined[o]:
                sub = expand(k)
                if sub is None:
                    return None
                for yo, S in sub.items():
                    part = C if S is None else C @ S
                    got[yo] = part if yo not in got else got[yo] + part
            busy.discard(o)
        memo[o] = got
        return got

    c = 0.0
    # the Gaussian terms in canonical form, grouped by dimension: (offsets, W (k, n, n), xi (k, n))
    by_dim: dict = {}
    for kind, e, msg in grams:
        o, n = offsets[e]
        by_dim.setdefault((kind, n), []).append((o, msg))
    canon = []
    for (kind, n), part in by_dim.items():
        os_ = np.array([o for o, _ in part], dtype=np.intp)
        ls = [msg.log_scale for _, msg in part]
        c += float(sum(float(x) for x in ls if x is not None))
        if kind == "can":
            W = np.stack([np.asarray(msg.precision, float) for _, msg in part])
            xi = np.stack([np.asarray(msg.xi, float) for _, msg in part])
        else:
            V = np.stack([np.asarray(msg.cov, float) for _, msg in part])
            m = np.stack([np.asarray(msg.mean, float) for _, msg in part])
            if (statuses(V) != STATUSES.index("definite")).any():
                return None
            Lv = np.linalg.cholesky(V)
            W = np.linalg.solve(V, np.broadcast_to(np.eye(n), V.shape))  # V^-1 of definite, well-conditioned V
            W = 0.5 * (W + np.swapaxes(W, -1, -2))
            xi = np.einsum("kij,kj->ki", W, m)
            logdet = 2.0 * np.log(np.diagonal(Lv, axis1=-2, axis2=-1)).sum(axis=-1)
            c -= 0.5 * float(np.sum(n * LOG2PI + logdet + np.einsum("ki,ki->k", m, xi)))
        canon.append((os_, W, xi))
    # each term through the map of its block onto y, grouped by the shape of that map
    groups: dict = {}
    for os_, W, xi in canon:
        for j, o in enumerate(os_.tolist()):
            comb = expand(o)
            if comb is None:
                return None
            shape = tuple((C is None, dims[o] if C is None else C.shape[1]) for C in comb.values())
            got = groups.setdefault((W.shape[-1], shape), ([], [], [], []))
            got[0].append(list(comb))
            got[1].append([C for C in comb.values()])
            got[2].append(W[j])
            got[3].append(xi[j])
    rows, cols, vals = [], [], []
    b = np.zeros(ny)
    for (n, shape), (yos, Cs, Ws, xis) in groups.items():
        W, xi = np.stack(Ws), np.stack(xis)
        yo = np.array(yos, dtype=np.intp)  # (k, q)
        maps = [np.broadcast_to(np.eye(n), (len(Ws), n, n)) if ident else np.stack([C[q] for C in Cs])
                for q, (ident, _) in enumerate(shape)]
        for q, Cq in enumerate(maps):
            nq = Cq.shape[-1]
            np.add.at(b, yo[:, q, None] + np.arange(nq), np.einsum("kin,ki->kn", Cq, xi))
            WC = W @ Cq  # (k, n, nq)
            for q2, Cq2 in enumerate(maps):
                nq2 = Cq2.shape[-1]
                blk = np.swapaxes(Cq2, -1, -2) @ WC  # (k, nq2, nq)
                rows.append(np.broadcast_to(yo[:, q2, None, None] + np.arange(nq2)[:, None], blk.shape).ravel())
                cols.append(np.broadcast_to(yo[:, q, None, None] + np.arange(nq)[None, :], blk.shape).ravel())
                vals.append(blk.ravel())
    if ny == 0:
        return None
    cat = (lambda xs: np.concatenate(xs) if xs else np.zeros(0))
    Lam = sp.csc_matrix((cat(vals), (cat(rows).astype(np.intp), cat(cols).astype(np.intp))), shape=(ny, ny))
    Lam = (0.5 * (Lam + Lam.T)).tocsc()
    try:
        lu = spla.splu(Lam, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    except RuntimeError:
        return None
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None
    D = lu.U.diagonal()
    if not (np.all(np.isfinite(D)) and np.all(D > 0)):
        return None
    y = lu.solve(b)
    scale = abs(Lam).max() * (np.max(np.abs(y)) + 1.0) + np.max(np.abs(b), initial=0.0)
    if not np.all(np.isfinite(y)) or np.max(np.abs(Lam @ y - b), initial=0.0) > 1e-9 * scale:
        return None
    if not _conditioned(Lam, lu):
        return None
    logZ = c + 0.5 * ny * LOG2PI - 0.5 * float(np.log(D).sum()) + 0.5 * float(b @ y)
    return ReducedSystem(offsets, expand, y, lu, logZ, targets, graph_name,
                         {ypos[o]: dims[o] for o in ypos})


_EYES: dict = {}


def _unit_sign(M: np.ndarray, n: int) -> float:
    """``1`` where ``M`` is ``I``, ``-1`` where it is ``-I``, else ``0``."""
    d = M[0, 0]
    if d not in (1.0, -1.0):
        return 0.0
    if n == 1:
        return float(d)
    eye = _EYES.get(n)
    if eye is None:
        eye = _EYES[n] = np.eye(n)
    return float(d) if np.array_equal(M, d * eye) else 0.0


def _conditioned(A, lu) -> bool:
    """Whether ``A`` is far enough from singular for its factorisation to mean something: the 1-norm
    condition number, estimated from a few solves, below ``1 / (1e3 eps)`` (the saddle-point system's test,
    :mod:`fgraph.inference.exact`)."""
    inv = spla.LinearOperator(A.shape, matvec=lu.solve, rmatvec=lambda v: lu.solve(v, trans="T"), dtype=float)
    with np.errstate(all="ignore"):
        cond = spla.norm(A, 1) * spla.onenormest(inv)
    return bool(np.isfinite(cond) and cond < 1.0 / (1e3 * np.finfo(float).eps))


def selected_inverse(lu) -> tuple:
    """The entries of ``A^-1`` on the pattern of ``L + L'`` from ``P A P' = L D L'`` (``lu`` from SuperLU in
    symmetric mode, ``perm_r == perm_c``): ``(keys, values, diag)`` in the permuted order, ``keys`` the
    sorted ``col * n + row`` of the strictly lower entries (row > col), ``diag`` the diagonal; None where
    the stored pattern of ``L`` is not closed under elimination (then the recurrence cannot run on it)."""
    L = lu.L.tocsc()
    L.sort_indices()
    n = L.shape[0]
    D = lu.U.diagonal()
    indptr, indices, data = L.indptr, L.indices, L.data
    # the strictly lower pattern, column by column (SuperLU stores the unit diagonal explicitly)
    col = np.repeat(np.arange(n), np.diff(indptr))
    below = indices > col
    rows, vals, col = indices[below], data[below], col[below]
    start = np.r_[0, np.cumsum(np.bincount(col, minlength=n))].astype(np.intp)
    keys = col.astype(np.int64) * n + rows
    Z = np.zeros(len(keys))
    zd = np.zeros(n)
    pairs: dict = {}  # s -> the positions a < b of an s x s matrix
    for j in range(n - 1, -1, -1):
        a, b = start[j], start[j + 1]
        if a == b:
            zd[j] = 1.0 / D[j]
            continue
        S, ell = rows[a:b], vals[a:b]
        s = b - a
        # Z[S, S]: the diagonal, and for p < q in S the entry (q, p), stored in column p
        ZSS = np.diag(zd[S])
        if s > 1:
            got = pairs.get(s)
            if got is None:
                got = pairs[s] = np.triu_indices(s, 1)  # positions a < b: rows S[b] > cols S[a]
            iu, ju = got
            want = S[iu] * n + S[ju]
            pos = np.searchsorted(keys, want)
            if pos[-1] >= len(keys) or not np.array_equal(keys[pos], want):
                return None  # the stored pattern is not closed under elimination (entries were dropped)
            v = Z[pos]
            ZSS[iu, ju] = v
            ZSS[ju, iu] = v
        zj = -ZSS @ ell
        Z[a:b] = zj
        zd[j] = 1.0 / D[j] - ell @ zj
    return keys, Z, zd


class ReducedSystem:
    """One reduced system, with the interface of :class:`fgraph.inference.exact._System`'s answers."""

    def __init__(self, offsets, expand, y, lu, logZ, targets, graph_name, ydims):
        self.offsets, self.expand, self.y, self.lu = offsets, expand, y, lu
        self.logZ, self.targets, self.graph_name = logZ, targets, graph_name
        self.n = len(y)
        self.inv_perm = np.asarray(lu.perm_c)  # original index i sits at position perm_c[i]
        self.ydims = ydims  # y position -> dimension of the block there
        self._sel = None
        self._blocks = None

    def _pairs(self, yo, n1, yo2, n2):
        """The block ``Lambda^-1[yo:yo+n1, yo2:yo2+n2]``, or None where a pair is off the pattern."""
        if self._sel is None:
            self._sel = selected_inverse(self.lu) or ()
        if not self._sel:
            return None
        keys, Z, zd = self._sel
        i = self.inv_perm[np.arange(yo, yo + n1)][:, None]
        k = self.inv_perm[np.arange(yo2, yo2 + n2)][None, :]
        i, k = np.broadcast_arrays(i, k)
        lo, hi = np.minimum(i, k), np.maximum(i, k)
        key = lo * self.n + hi
        pos = np.searchsorted(keys, key.ravel()).reshape(key.shape)
        pos = np.minimum(pos, max(len(keys) - 1, 0))
        out = np.where(lo == hi, zd[lo], Z[pos] if len(keys) else 0.0)
        off = (lo != hi) & ((keys[pos] if len(keys) else -1) != key)
        if off.any():
            return None
        return out

    def _column_block(self, yo2, n2):
        """``Lambda^-1[:, yo2:yo2+n2]`` by solves (for pairs off the pattern)."""
        B = np.zeros((self.n, n2))
        B[yo2 + np.arange(n2), np.arange(n2)] = 1.0
        return self.lu.solve(B)

    def _free_blocks(self) -> dict:
        """``{y position: Lambda^-1 block}`` of every block of ``y``, read off the selected inverse at once
        (empty where it is not available)."""
        if self._blocks is None:
            self._blocks = {}
            if self._sel is None:
                self._sel = selected_inverse(self.lu) or ()
            if self._sel:
                keys, Z, zd = self._sel
                by_dim: dict = {}
                for yo, n in self.ydims.items():
                    by_dim.setdefault(n, []).append(yo)
                for n, yos in by_dim.items():
                    idx = self.inv_perm[np.array(yos)[:, None] + np.arange(n)]  # (k, n)
                    i, k = idx[:, :, None], idx[:, None, :]
                    lo, hi = np.minimum(i, k), np.maximum(i, k)
                    key = lo * self.n + hi
                    pos = np.minimum(np.searchsorted(keys, key), max(len(keys) - 1, 0))
                    found = (lo == hi) | ((keys[pos] == key) if len(keys) else False)
                    vals = np.where(lo == hi, zd[lo], Z[pos] if len(keys) else 0.0)
                    for j, yo in enumerate(yos):
                        if found[j].all():
                            self._blocks[yo] = vals[j]
        return self._blocks

    def joint(self, edges):
        if len(edges) == 1:
            o, n = self.offsets[edges[0]]
            comb = self.expand(o)
            if len(comb) == 1:
                (yo, C), = comb.items()
                blk = self._free_blocks().get(yo)
                if C is None and blk is not None:
                    return self.y[yo:yo + n], 0.5 * (blk + blk.T)
        maps, sizes = [], []
        for e in edges:
            o, n = self.offsets[e]
            maps.append([(yo, np.eye(n) if C is None else C) for yo, C in self.expand(o).items()])
            sizes.append(n)
        mean = np.concatenate([sum((C @ self.y[yo:yo + C.shape[1]] for yo, C in m), np.zeros(n))
                               for m, n in zip(maps, sizes)])
        at = np.cumsum([0] + sizes)
        cov = np.zeros((at[-1], at[-1]))
        for a, ma in enumerate(maps):
            for bb, mb in enumerate(maps):
                blk = np.zeros((sizes[a], sizes[bb]))
                for yo, C in ma:
                    for yo2, C2 in mb:
                        S = self._pairs(yo, C.shape[1], yo2, C2.shape[1])
                        if S is None:
                            S = self._column_block(yo2, C2.shape[1])[yo:yo + C.shape[1]]
                        blk += C @ S @ C2.T
                cov[at[a]:at[a + 1], at[bb]:at[bb + 1]] = blk
        return mean, 0.5 * (cov + cov.T)

    def log_evidence(self) -> float:
        return self.logZ
