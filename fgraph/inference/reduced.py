"""The exact system of a graph reduced to a positive definite precision, with marginals by selected
inversion: the fast path of :mod:`fgraph.inference.exact`.

The saddle-point system of :mod:`fgraph.inference.exact` keeps every relation and moment term as a
constraint, which handles point masses and vague messages but makes its matrix indefinite and its marginal
covariances cost one solve per column. Most graphs need none of that, and then the same posterior is a
positive definite precision over fewer unknowns. Every step runs on the grouped terms of
:mod:`fgraph.inference.terms`, one array operation per group:

Substitution
    A relation block in which one edge has the coefficient ``I`` or ``-I`` and appears in no other relation
    (the output of a matrix, sum or difference) defines that edge: ``z_e = -/+ sum_k M_k z_k``. The edges
    ``z_k`` on the right appear in two relations, so none is defined itself: ``z = T y`` over the remaining
    edges ``y`` in one step. The delta integrates to one (unit Jacobian), so nothing enters the evidence.
Moment terms
    A moment term ``N(z_e; m, V)`` whose covariance is definite and well conditioned (the test of
    :func:`fgraph.inference.store.statuses`) becomes the canonical term ``W = V^-1``, ``xi = V^-1 m`` (by
    Cholesky solves) with its normaliser ``-(n log 2 pi + log |V| + m' V^-1 m) / 2`` in the scale.
Point masses
    A moment term with a zero covariance (a clamp) on an edge that is not substituted fixes its unknowns,
    ``y_K = m``: the posterior is the precision conditioned on them, ``Lambda_RR y_R = b_R - Lambda_RK m``,
    with the clamped rows replaced by ``s I`` (``s`` the mean diagonal) so every unknown keeps its place,
    their spread read as zero, and ``b_K' m - m' Lambda_KK m / 2`` and ``|Lambda_RR|`` in the evidence
    (a delta has no normaliser).
Precision
    ``Lambda = sum_e T_e' W_e T_e`` and ``b = sum_e T_e' xi_e`` (assembled as COO triplets); the posterior
    of ``y`` is ``N(Lambda^-1 b, Lambda^-1)`` and ``log Z = c + n_y/2 log 2 pi - log |Lambda| / 2 +
    b' Lambda^-1 b / 2``.
Selected inversion
    ``Lambda`` is factored as ``P Lambda P' = L D L'`` (SuperLU in symmetric mode with a minimum-degree
    order, no pivoting) and the entries of ``Lambda^-1`` on the pattern of ``L + L'`` follow by the
    Takahashi recurrence (:mod:`fgraph.inference.takahashi`). Every pair of unknowns that share a factor
    is on that pattern, so the marginal of every edge, substituted or not, is read from it; a pair off it
    (an edge whose unknowns no factor couples) costs a solve.

Where any step does not apply (a relation without such an edge, a covariance that is neither definite
and well conditioned nor zero, a point mass on a substituted edge or two on one edge, batch axes, a
precision that is not positive definite in the factorisation or is near singular by the saddle-point
system's test, a symmetric factorisation that pivoted) :func:`reduce_system` returns None and the
saddle-point system runs instead.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from fgraph.inference import factorize
from fgraph.inference.store import STATUSES, statuses
from fgraph.inference.takahashi import selected_inverse
from fgraph.inference.terms import Terms, unit_signs

__all__ = ["reduce_system", "ReducedSystem", "selected_inverse", "conditioned"]

LOG2PI = math.log(2.0 * math.pi)


def reduce_system(terms: Terms, graph_name: str) -> "ReducedSystem | None":
    """The reduced system of a graph's terms (see the module docstring), or None where it does not apply.

    Parameters
    ----------
    terms : Terms
        The grouped terms (:func:`fgraph.inference.terms.collect`), without batch axes.
    graph_name : str
        For messages.
    """
    if terms.batch_shape:
        return None
    defs = _definitions(terms)
    if defs is None:
        return None
    c, canon, clamps = _canonical_terms(terms)
    if canon is None:
        return None
    nb = len(terms.bdims)
    free = defs.group < 0
    ypos = np.full(nb, -1, dtype=np.intp)
    fd = terms.bdims[free]
    ypos[free] = np.concatenate([[0], np.cumsum(fd)[:-1]]) if fd.size else []
    ny = int(fd.sum())
    if ny == 0:
        return None
    clamped = _clamped(clamps, defs, ypos, ny)
    if clamped is False:
        return None
    maps = _Maps(defs, ypos, terms.bdims)
    rows, cols, vals, bparts = [], [], [], []
    for blocks, W, xi in canon:
        n = W.shape[-1]
        for sel, parts in maps.of(blocks):
            Wg, xig = W[sel], xi[sel]
            Cs = [_eye_like(len(sel), n) if C is None else C for C, _ in parts]
            idx = [yo[:, None] + np.arange(C.shape[-1]) for C, (_, yo) in zip(Cs, parts)]  # (k, nq)
            for Cq, iq in zip(Cs, idx):
                bparts.append((iq.ravel(), np.einsum("kin,ki->kn", Cq, xig).ravel()))
                WC = Wg @ Cq
                for Cq2, iq2 in zip(Cs, idx):
                    blk = np.swapaxes(Cq2, -1, -2) @ WC  # (k, nq2, nq)
                    rows.append(np.broadcast_to(iq2[:, :, None], blk.shape).ravel())
                    cols.append(np.broadcast_to(iq[:, None, :], blk.shape).ravel())
                    vals.append(blk.ravel())
    b = np.zeros(ny)
    for iq, v in bparts:
        b += np.bincount(iq, v, minlength=ny)
    Lam = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(ny, ny))
    Lam = (0.5 * (Lam + Lam.T)).tocsc()
    if clamped is not None:
        Lam, b, extra, nfix, s_ = _condition(Lam, b, *clamped)
    lu = factorize.cholesky(Lam)
    if lu is None:
        return None
    dense = isinstance(lu, factorize.DenseCholesky)
    y = lu.solve(b)
    scale = abs(Lam).max() * (np.max(np.abs(y)) + 1.0) + np.max(np.abs(b), initial=0.0)
    if not np.all(np.isfinite(y)) or np.max(np.abs(Lam @ y - b), initial=0.0) > 1e-9 * scale:
        return None
    if not (lu.conditioned() if dense else conditioned(Lam, lu)):
        return None
    logdet = lu.logdet() if dense else float(np.log(lu.U.diagonal()).sum())
    if clamped is not None:  # the clamped unknowns' rows are s I (s y_K = s m): out of det, b'y and n_y
        fix = clamped[0]
        logdet -= nfix * math.log(s_)
        b, y_free = np.where(fix, 0.0, b), np.where(fix, 0.0, y)
        logZ = c + extra + 0.5 * (ny - nfix) * LOG2PI - 0.5 * logdet + 0.5 * float(b @ y_free)
    else:
        logZ = c + 0.5 * ny * LOG2PI - 0.5 * logdet + 0.5 * float(b @ y)
    return ReducedSystem(terms, maps, y, lu, logZ, graph_name, None if clamped is None else clamped[0])


def _clamped(clamps: list, defs, ypos: np.ndarray, ny: int):
    """``(mask (ny,), values (ny,))`` of the unknowns that point masses fix, None without any, or False
    where one sits on a substituted edge or two on one edge (the saddle-point system decides those)."""
    if not clamps:
        return None
    idx, vals = [], []
    for blocks, m in clamps:
        if (defs.group[blocks] >= 0).any():
            return False
        idx.append((ypos[blocks][:, None] + np.arange(m.shape[-1])).ravel())
        vals.append(m.ravel())
    idx, vals = np.concatenate(idx), np.concatenate(vals)
    if len(np.unique(idx)) < len(idx):
        return False
    mask, value = np.zeros(ny, dtype=bool), np.zeros(ny)
    mask[idx], value[idx] = True, vals
    return mask, value


def _condition(Lam, b, mask, value):
    """The precision and information of the free unknowns given the clamped ones (``y_K = m``), with the
    clamped rows replaced by ``s I`` and ``s m`` so that the unknowns keep their positions:
    ``Lam_RR y_R = b_R - Lam_RK m``; ``s`` is the free part's mean diagonal (so the factor stays well
    scaled). Also ``b_K' m - m' Lam_KK m / 2``, the clamped part of the exponent, the number of clamped
    unknowns and ``s``."""
    keep = sp.diags((~mask).astype(float))
    full = Lam @ value
    extra = float(value @ b - 0.5 * value @ full)
    free = (keep @ Lam @ keep).tocsc()
    s_ = float(free.diagonal().mean()) or 1.0
    out = (free + sp.diags(np.where(mask, s_, 0.0))).tocsc()
    return out, np.where(mask, s_ * value, b - full), extra, int(mask.sum()), s_


class _Definitions:
    """Which relation defines each block: ``group``, element ``elem``, position ``pos`` and ``sign`` of the
    defined block (``group = -1``: a free block), with the relations' blocks and coefficients."""

    def __init__(self, group, elem, pos, sign, rels):
        self.group, self.elem, self.pos, self.sign, self.rels = group, elem, pos, sign, rels


def _definitions(terms: Terms) -> "_Definitions | None":
    nb = len(terms.bdims)
    rels = []
    count = np.zeros(nb, dtype=np.intp)  # relation blocks each block of z appears in
    for rel in terms.relations:
        blocks = terms.block[rel.edges]
        k, q = blocks.shape
        coeffs = tuple(np.broadcast_to(M, (k,) + M.shape[1:]) for M in rel.coeffs)
        same = blocks[:, :, None] == blocks[:, None, :]
        dup = same.sum(axis=2) > 1  # a block on two interfaces of one node
        first = ~np.tril(same, -1).any(axis=2)  # its first occurrence in the row
        count += np.bincount(blocks[first], minlength=nb)
        rels.append((blocks, coeffs, dup))
    group = np.full(nb, -1, dtype=np.intp)
    elem = np.zeros(nb, dtype=np.intp)
    pos = np.zeros(nb, dtype=np.intp)
    sign = np.zeros(nb)
    for g, (blocks, coeffs, dup) in enumerate(rels):
        k, q = blocks.shape
        pick = np.full(k, -1, dtype=np.intp)
        sgn = np.zeros(k)
        for p in range(q):
            s = unit_signs(coeffs[p])
            cand = (pick < 0) & (s != 0) & (count[blocks[:, p]] == 1) & ~dup[:, p]
            pick[cand] = p
            sgn[cand] = s[cand]
        if (pick < 0).any():
            return None
        defined = blocks[np.arange(k), pick]
        group[defined], elem[defined], pos[defined], sign[defined] = g, np.arange(k), pick, sgn
    return _Definitions(group, elem, pos, sign, [(b, c) for b, c, _ in rels])


def _canonical_terms(terms: Terms):
    """``(c, [(blocks (k,), W (k, n, n), xi (k, n))], [(blocks (k,), m (k, n))])``: every Gaussian term in
    canonical form but the point masses (a zero covariance), which are listed apart; ``(0, None, None)``
    where a moment term's covariance is neither definite and well conditioned nor zero."""
    c = 0.0
    out, clamps = [], []
    for edges, msg in terms.gaussians:
        n = msg.dim
        blocks = terms.block[edges]
        if msg.log_scale is not None:
            c += float(np.sum(msg.log_scale))
        if msg.form == "canonical":
            out.append((blocks, np.asarray(msg.precision, float), np.asarray(msg.xi, float)))
            continue
        m, V = np.asarray(msg.mean, float), np.asarray(msg.cov, float)
        st = statuses(V)
        point = st == STATUSES.index("zero")
        if (~point & (st != STATUSES.index("definite"))).any():
            return 0.0, None, None
        if point.any():
            clamps.append((blocks[point], m[point]))
            if point.all():
                continue
            blocks, m, V = blocks[~point], m[~point], V[~point]
        if n == 1:
            W = 1.0 / V
            logdet = np.log(V[:, 0, 0])
        else:
            Lv = np.linalg.cholesky(V)
            W = np.linalg.solve(V, np.broadcast_to(np.eye(n), V.shape))  # V^-1 of definite, well-conditioned V
            W = 0.5 * (W + np.swapaxes(W, -1, -2))
            logdet = 2.0 * np.log(np.diagonal(Lv, axis1=-2, axis2=-1)).sum(axis=-1)
        xi = np.einsum("kij,kj->ki", W, m)
        c -= 0.5 * float(np.sum(n * LOG2PI + logdet + np.einsum("ki,ki->k", m, xi)))
        out.append((blocks, W, xi))
    return c, out, clamps


def _eye_like(k: int, n: int) -> np.ndarray:
    return np.broadcast_to(np.eye(n), (k, n, n))


class _Maps:
    """``z_block = sum_q C_q y_q`` for any blocks, grouped by the relation that defines them."""

    def __init__(self, defs: _Definitions, ypos: np.ndarray, bdims: np.ndarray):
        self.defs, self.ypos, self.bdims = defs, ypos, bdims

    def of(self, blocks: np.ndarray) -> list:
        """``[(positions, [(C (m, n, n_q) or None for I, y offsets (m,))])]`` covering ``blocks (k,)``."""
        d = self.defs
        out = []
        yo = self.ypos[blocks]
        free = yo >= 0
        if free.all():
            return [(np.arange(len(blocks)), [(None, yo)])]
        if free.any():
            out.append((np.flatnonzero(free), [(None, yo[free])]))
        dfn = np.flatnonzero(~free)
        b = blocks[dfn]
        key = d.group[b] * 64 + d.pos[b]  # (a node has fewer than 64 interfaces)
        for kv in np.unique(key).tolist():
            sel = dfn[key == kv]
            g, p = divmod(kv, 64)
            bb = blocks[sel]
            j, s = d.elem[bb], d.sign[bb]
            rb, coeffs = d.rels[g]
            out.append((sel, [(-s[:, None, None] * coeffs[q][j], self.ypos[rb[j, q]])
                              for q in range(rb.shape[1]) if q != p]))
        return out


def conditioned(A, lu) -> bool:
    """Whether ``A`` is far enough from singular for its SuperLU factorisation ``lu`` to mean something
    (the test of :class:`fgraph.inference.factorize.SparseLU`)."""
    return factorize.SparseLU(A, lu).conditioned()


class ReducedSystem:
    """One reduced system, with the interface of :class:`fgraph.inference.exact._System`'s answers."""

    def __init__(self, terms: Terms, maps: _Maps, y, lu, logZ, graph_name, clamped=None):
        self.terms, self.maps, self.y, self.lu = terms, maps, y, lu
        self.clamped = clamped  # (ny,) the unknowns point masses fix (no spread), or None
        self.logZ, self.graph_name = logZ, graph_name
        self.index = terms.index
        self.n = len(y)
        self.dense = isinstance(lu, factorize.DenseCholesky)
        # (SuperLU: original index i sits at position perm_c[i])
        self.perm = None if self.dense else np.asarray(lu.perm_c)
        self._sel = None

    def _selected(self):
        if self._sel is None:
            self._sel = self.lu.inverse() if self.dense else selected_inverse(self.lu) or ()
        return self._sel

    def _sigma(self, r: np.ndarray, c: np.ndarray):
        """``Lambda^-1[r[m], c[m]]`` for index arrays ``r (m, a)``, ``c (m, b)``: ``(m, a, b)``, by the
        selected inverse where the pairs are on its pattern and by solves elsewhere."""
        out = self._sigma_all(r, c)
        if self.clamped is not None:  # (their rows stand in the factor as s I: no spread, no covariance)
            out = np.where(self.clamped[r][:, :, None] | self.clamped[c][:, None, :], 0.0, out)
        return out

    def _sigma_all(self, r: np.ndarray, c: np.ndarray):
        sel = self._selected()
        if self.dense:  # the whole inverse
            return sel[r[:, :, None], c[:, None, :]]
        out = np.zeros((len(r), r.shape[1], c.shape[1]))
        found = np.zeros(len(r), dtype=bool)
        if sel:
            keys, Z, zd = sel
            i, k = self.perm[r][:, :, None], self.perm[c][:, None, :]
            lo, hi = np.minimum(i, k), np.maximum(i, k)
            key = lo.astype(np.int64) * self.n + hi
            at = np.minimum(np.searchsorted(keys, key), max(len(keys) - 1, 0))
            on = (lo == hi) | ((keys[at] == key) if len(keys) else False)
            out = np.where(lo == hi, zd[lo], Z[at] if len(keys) else 0.0)
            found = on.all(axis=(1, 2))
        for m in np.flatnonzero(~found).tolist():  # pairs no factor couples
            B = np.zeros((self.n, c.shape[1]))
            B[c[m], np.arange(c.shape[1])] = 1.0
            out[m] = self.lu.solve(B)[r[m]]
        return out

    def marginal_stack(self, edges) -> tuple:
        """Means ``(k, n)`` and covariances ``(k, n, n)`` of ``edges`` (all of dimension ``n``)."""
        blocks = self.terms.block[[self.index[e] for e in edges]]
        n = int(self.terms.bdims[blocks[0]]) if len(blocks) else 0
        mean, cov = np.zeros((len(blocks), n)), np.zeros((len(blocks), n, n))
        for sel, parts in self.maps.of(blocks):
            Cs = [_eye_like(len(sel), n) if C is None else C for C, _ in parts]
            idx = [yo[:, None] + np.arange(C.shape[-1]) for C, (_, yo) in zip(Cs, parts)]
            mean[sel] = sum(np.einsum("kij,kj->ki", C, self.y[i]) for C, i in zip(Cs, idx))
            acc = np.zeros((len(sel), n, n))
            for C, i in zip(Cs, idx):
                for C2, i2 in zip(Cs, idx):
                    acc += C @ self._sigma(i, i2) @ np.swapaxes(C2, -1, -2)
            cov[sel] = 0.5 * (acc + np.swapaxes(acc, -1, -2))
        return mean, cov

    def joint(self, edges):
        parts = []
        for e in edges:
            b = self.terms.block[self.index[e]]
            (_, p), = self.maps.of(np.array([b]))
            n = int(self.terms.bdims[b])
            parts.append([(np.eye(n) if C is None else C[0], yo[0] + np.arange(n if C is None else C.shape[-1]))
                          for C, yo in p])
        sizes = [int(self.terms.bdims[self.terms.block[self.index[e]]]) for e in edges]
        at = np.cumsum([0] + sizes)
        mean = np.concatenate([sum((C @ self.y[i] for C, i in p), np.zeros(n)) for p, n in zip(parts, sizes)])
        cov = np.zeros((at[-1], at[-1]))
        for a, pa in enumerate(parts):
            for bb, pb in enumerate(parts):
                for C, i in pa:
                    for C2, i2 in pb:
                        cov[at[a]:at[a + 1], at[bb]:at[bb + 1]] += C @ self._sigma(i[None], i2[None])[0] @ C2.T
        return mean, 0.5 * (cov + cov.T)

    def log_evidence(self) -> float:
        return self.logZ
