"""Scan elements: the sections of a chain as elements of an associative operator, and that operator
(:func:`combine`).

Every section of a linear-Gaussian chain is a factor ``f_t(x, x')`` between its carry-in ``x`` and carry-out
``x'`` that can be written as an *element* (Särkkä and García-Fernández, "Temporal parallelization of
Bayesian smoothers", IEEE TAC 2021, Lemma 7 and eqs. 12-13, with a log scale added for the evidence)::

    f_t(x, x') = exp(-x'Jx/2 + eta'x + c) N(x'; A x + b, C)

``(eta, J, c)`` is the section's backward message onto ``x`` when nothing comes from beyond ``x'``;
``(A, b, C)`` the forward message onto ``x'`` when ``x`` is a point mass (probed at ``0`` and the unit
vectors, all sections and probes in one batched run of the section's schedule). Two elements combine as

    A = A2 S^-1 A1,  b = A2 S^-1 (b1 + C1 eta2) + b2,  C = A2 S^-1 C1 A2' + C2,       S = I + C1 J2
    eta = A1' S^-T (eta2 - J2 b1) + eta1,  J = A1' S^-T J2 A1 + J1,

which inverts nothing singular (``C`` and ``J`` may be singular: deterministic transitions, uninformative
sections). The head's message becomes an element with ``A = 0`` and the tail's one with ``C = 0``; the
prefix scan then gives every forward message on the carry edge, the suffix scan every backward message, both
in ``O(T)`` work and ``O(log T)`` numpy calls over arrays vectorised along the chain. The answer equals the
sequential sweep to round-off; chains whose sections do not fit the element form (a carry message with no
moment or canonical form) run sequentially instead.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import numpy as np

from fgraph import linalg as la

if TYPE_CHECKING:
    from fgraph.messages.gaussian import Gaussian

__all__ = ["Elements", "combine", "sink_element", "source_element"]


class Elements:
    """A sequence of ``N`` elements ``(A, b, C, eta, J, c)``, stored with a leading axis over the sequence.

    A field whose leading axis has length 1 is the same for every element (a section whose matrices do not
    change along the chain): the scan then does that part of the work once instead of ``N`` times.
    """

    __slots__ = ("A", "b", "C", "eta", "J", "c", "N", "spans")

    def __init__(self, A, b, C, eta, J, c, N=None):
        self.A, self.b, self.C, self.eta, self.J, self.c = A, b, C, eta, J, c
        self.N = max(x.shape[0] for x in (A, b, C, eta, J, c)) if N is None else N
        self.spans = None  # the products of 1, 2, 4, ... sections that do not change (_span_products)

    def __len__(self):
        return self.N

    def fields(self):
        return (self.A, self.b, self.C, self.eta, self.J, self.c)

    def take(self, index: slice) -> "Elements":
        N = len(range(*index.indices(self.N)))
        return Elements(*(x if x.shape[0] == 1 else x[index] for x in self.fields()), N=N)

    def full(self, x):
        return np.broadcast_to(x, (self.N,) + x.shape[1:])

    @staticmethod
    def concat(parts, zero: tuple = ()) -> "Elements":
        """The sequences ``parts`` one after the other; ``zero``: fields known to vanish in all of them (kept
        as one zero block, see :func:`_interleave`)."""
        Ns = [p.N for p in parts]
        return Elements(*(_zero_block(parts[0].fields()[k], k) if k in zero else
                          _cat([p.fields()[k] for p in parts], Ns) for k in range(6)), N=sum(Ns))

    def interleave(self, other: "Elements", first: "Elements | None" = None, zero: tuple = ()) -> "Elements":
        """``self[0], other[0], self[1], other[1], ...`` (``self`` may be one longer); with ``first``,
        ``first[0], other[0], self[0], other[1], self[1], ...`` (written in place: no concatenation first).
        ``zero``: fields known to vanish in all of them (see :func:`_interleave`)."""
        fields = _interleave(self.fields(), other.fields(), self.N, other.N,
                             None if first is None else first.fields(), zero)
        return Elements(*fields, N=self.N + other.N + (first is not None))


_CORES = (2, 1, 2, 1, 2, 0)  # the own trailing axes of the fields A, b, C, eta, J, c
_SOURCE_ZERO, _SINK_ZERO = (0, 3, 4), (0, 1, 2)  # fields that vanish in products from a head / to a tail


def _interleave(evens, odds, n_evens: int, n_odds: int, first=None, zero=()) -> list:
    """Fields of ``evens`` (``n_evens`` steps) at the even positions and ``odds`` (``n_odds``) at the odd ones,
    a field of leading length 1 standing for all its steps; with ``first`` (one element), that one at
    position 0 and ``evens`` from position 2 on. Written into one array per field; the fields numbered in
    ``zero`` (zero in every part by construction) become one zero block."""
    out = []
    start = 0 if first is None else 2
    for k, (a, b) in enumerate(zip(evens, odds)):
        parts = [a, b] + ([] if first is None else [first[k]])
        if k in zero:  # zero by construction (the empty halves of source and sink products): one block
            out.append(_zero_block(a, k))
            continue
        inner = [x.shape[1:] for x in parts]
        res = np.empty((n_evens + n_odds + (first is not None),) + np.broadcast_shapes(*inner))
        if first is not None:
            res[0] = first[k][0]
        res[start::2] = a
        res[1::2] = b
        out.append(res)
    return out


def _zero_block(a: np.ndarray, k: int) -> np.ndarray:
    """A zero field ``k`` of the shape of ``a`` with length-1 step and batch axes."""
    core = _CORES[k]
    return np.zeros((1,) * (a.ndim - core) + a.shape[a.ndim - core:])


def _cat(arrays, Ns):
    """Concatenate along the step axis the fields of sequences of ``Ns`` steps (a field of leading length 1
    stands for all its sequence's steps; the other axes broadcast)."""
    inner = arrays[0].shape[1:]
    if all(a.shape[1:] == inner and a.shape[0] == N for a, N in zip(arrays, Ns)):
        return np.concatenate(arrays)
    inner = np.broadcast_shapes(*(a.shape[1:] for a in arrays))
    return np.concatenate([np.broadcast_to(a, (N,) + inner) for a, N in zip(arrays, Ns)])


_WHAT = "matrix I + C J (combining chain elements)"


def _scale_term(logdet, b1, eta2, Jb, r, Pr):
    """The log-scale term of combining a prefix ``(b1, C1)`` with what follows ``(eta2, J2)``:
    ``-log|S|/2 - b1'J2 b1/2 + eta2'b1 + r'S^-1 C1 r/2`` with ``Jb = J2 b1``, ``r = eta2 - Jb``, ``Pr = S^-1 C1 r``
    (the normaliser of the product of ``N(b1, C1)`` and ``exp(-x'J2 x/2 + eta2'x)``)."""
    return -0.5 * logdet + la.dot(b1, eta2 - 0.5 * Jb) + 0.5 * la.dot(r, Pr)


_NO_SCALE = np.zeros(1)  # the log-scale field of combines that skip it (scales=False)
_NO_SCALE.flags.writeable = False


def _scale(e1: Elements, e2: Elements, S, b1, eta2, Jb, r, Pr, scales: bool):
    """The combined log-scale ``c1 + c2 +`` :func:`_scale_term`, or a placeholder when ``scales`` is False."""
    if not scales:
        return _NO_SCALE
    return e1.c + e2.c + _scale_term(la.slogdet(S)[1], b1, eta2, Jb, r, Pr)


def _growth(A) -> float:
    """How far a combined element amplifies round-off: ``max |A|``, the size of the product of the
    transitions it spans (those of an unstable system grow like ``|eig|^span``)."""
    return float(np.abs(A).max()) if A.size else 0.0


def combine(e1: Elements, e2: Elements, *, source: bool = False, sink: bool = False,
            growth: list | None = None, scales: bool = True) -> Elements:
    """``e1`` followed by ``e2`` (elementwise along the leading axis).

    One linear solve with ``S = I + C1 J2`` serves every term: ``S^-T = I - J2 S^-1 C1`` (Woodbury) and
    ``S^-T J2 = J2 S^-1`` (push-through) give the information half from the same solution. ``source``
    says ``e1`` has ``A = 0`` (a prefix that starts at the head: only ``b, C, c`` remain), ``sink`` says ``e2``
    has ``A = 0, b = 0, C = 0`` (a suffix that ends at the tail: only ``eta, J, c`` remain).
    ``growth``, a list, receives the combined element's amplification (:func:`_growth`): products of
    unstable transitions over long spans grow like ``|A|^span`` and lose digits to cancellation.
    ``scales=False`` skips the log-scales (a determinant per combine): the result's ``c`` is then meaningless.
    """
    n = e1.C.shape[-1]
    C1, J2 = e1.C, e2.J
    if not (source or sink):
        mats = _single(e1.A, C1, e1.J, e2.A, e2.C, J2)
        if mats is not None:
            return _combine_shared(e1, e2, mats, growth, scales)
    if sink:
        return _combine_sink(e1, e2, _eye(n) + C1 @ J2, scales)
    S = _eye(n) + C1 @ J2
    v = e1.b + la.mv(C1, e2.eta)
    mats = [C1] if source else [e1.A, C1]
    joint = v.shape[:-1] == np.broadcast_shapes(S.shape[:-2], *(M.shape[:-2] for M in mats))
    if joint and not source:
        return _combine_fused(e1, e2, S, v, growth, scales)
    if joint:
        X = la.solve(S, np.concatenate([np.broadcast_to(M, S.shape[:-2] + M.shape[-2:]) for M in mats]
                                       + [v[..., None]], axis=-1), _WHAT)
        Siv = X[..., -1]
    else:  # the vectors carry data axes that the matrices do not: factor each matrix once (la.solve_vec)
        X = la.solve(S, np.concatenate(mats, axis=-1) if len(mats) > 1 else mats[0], _WHAT)
        Siv = la.solve_vec(S, v, _WHAT)
    if source:
        SiC1, SiA1 = X[..., :n], None
    else:
        SiA1, SiC1 = X[..., :n], X[..., n:2 * n]
    Jb = la.mv(J2, e1.b)
    r = e2.eta - Jb
    Pr = la.mv(SiC1, r)
    c = _scale(e1, e2, S, e1.b, e2.eta, Jb, r, Pr, scales)
    A2 = e2.A
    b = la.mv(A2, Siv) + e2.b
    C = la.sym(A2 @ SiC1 @ la.T(A2) + e2.C)
    N = max(len(e1), len(e2))
    if source:  # the vanishing fields are the same for every step and problem: length-1 axes
        return Elements(_zero_block(C, 0), b, C, _zero_block(b, 3), _zero_block(C, 4), c, N=N)
    A = A2 @ SiA1
    eta = la.mv(la.T(e1.A), r - la.mv(J2, Pr)) + e1.eta
    J = la.sym(la.T(e1.A) @ J2 @ SiA1 + e1.J)
    if growth is not None:
        growth.append(_growth(A))
    return Elements(A, b, C, eta, J, c, N=N)


def _combine_sink(e1: Elements, e2: Elements, S, scales: bool = True) -> Elements:
    """:func:`combine` into a sink (``e2`` has ``A = 0, b = 0, C = 0``): only ``eta, J, c`` remain, and they
    need ``S^-1 A1`` and ``S^-1 C1 r`` (a vector), not ``S^-1 C1``: one solve with ``n + 1`` columns, and one
    product ``J2 [S^-1 A1, S^-1 C1 r]``."""
    n = S.shape[-1]
    A1, J2 = e1.A, e2.J
    Jb = la.mv(J2, e1.b)
    r = e2.eta - Jb
    C1r = la.mv(e1.C, r)
    mats = np.broadcast_shapes(S.shape[:-2], A1.shape[:-2])
    A1f = A1 if A1.shape[:-2] == mats else np.broadcast_to(A1, mats + (n, n))
    if C1r.shape[:-1] == mats:
        X = la.solve(S, np.concatenate([A1f, C1r[..., None]], axis=-1), _WHAT)
        Z = J2 @ X  # [J2 S^-1 A1, J2 S^-1 C1 r]
        JSiA1, JPr, Pr = Z[..., :n], Z[..., n], X[..., n]
    else:  # the vectors carry data axes that the matrices do not
        JSiA1, Pr = J2 @ la.solve(S, A1f, _WHAT), la.solve_vec(S, C1r, _WHAT)
        JPr = la.mv(J2, Pr)
    c = _scale(e1, e2, S, e1.b, e2.eta, Jb, r, Pr, scales)
    eta = la.mv(la.T(A1), r - JPr) + e1.eta
    J = la.sym(la.T(A1) @ JSiA1 + e1.J)
    # the vanishing fields are the same for every step and problem: length-1 axes
    return Elements(_zero_block(J, 0), _zero_block(eta, 1), _zero_block(J, 2), eta, J, c, N=max(len(e1), len(e2)))


def _combine_fused(e1: Elements, e2: Elements, S, v, growth, scales: bool = True) -> Elements:
    """:func:`combine` of two general elements whose vectors carry no batch axes beyond the matrices': the
    same formulas, products sharing their factors fused into fewer numpy calls (short scans are bound by
    calls, not flops)."""
    n = S.shape[-1]
    A1, C1, J2 = e1.A, e1.C, e2.J
    A2 = e2.A
    full = v.shape[:-1] + (n, n)
    X = la.solve(S, np.concatenate([M if M.shape == full else np.broadcast_to(M, full) for M in (A1, C1)]
                                   + [v[..., None]], axis=-1), _WHAT)  # S^-1 [A1 C1 v]
    Y = A2 @ X  # [A2 S^-1 A1, A2 S^-1 C1, A2 S^-1 v]
    Jb = (J2 @ e1.b[..., None])[..., 0]
    r = e2.eta - Jb
    SiC1 = X[..., n:2 * n]
    Pr = (SiC1 @ r[..., None])[..., 0]
    Z = J2 @ np.concatenate([X[..., :n], Pr[..., None]], axis=-1)  # [J2 S^-1 A1, J2 Pr]
    W = la.T(A1) @ np.concatenate([Z[..., :n], (r - Z[..., n])[..., None]], axis=-1)
    c = _scale(e1, e2, S, e1.b, e2.eta, Jb, r, Pr, scales)
    A = Y[..., :n]
    if growth is not None:
        growth.append(_growth(A))
    return Elements(np.ascontiguousarray(A), Y[..., 2 * n] + e2.b, la.sym(Y[..., n:2 * n] @ la.T(A2) + e2.C),
                    W[..., n] + e1.eta, la.sym(W[..., :n] + e1.J), c, N=max(len(e1), len(e2)))


def _combine_shared(e1: Elements, e2: Elements, mats: tuple, growth, scales: bool = True) -> Elements:
    """:func:`combine` of two sequences whose matrices are one ``(n, n)`` each (sections that do not change,
    spans of equal length; ``mats``: ``A1, C1, J1, A2, C2, J2`` as 2-D arrays, from :func:`_single`): the
    matrix work done once on 2-D arrays, the vectors (per step, with any data axes) as rows multiplied from
    the right; one solve for the matrices and every vector."""
    n = e1.C.shape[-1]
    lead = (1,) * max(M.ndim - 2 for M in (e1.A, e1.C, e1.J, e2.A, e2.C, e2.J))
    A1, C1, J1, A2, C2, J2 = mats
    b1, eta1, b2, eta2 = e1.b, e1.eta, e2.b, e2.eta
    S = _eye(n) + C1 @ J2
    v = b1 + eta2 @ C1.T  # b1 + C1 eta2
    vs = v.shape
    X = la.solve(S, np.concatenate([A1, C1, v.reshape(-1, n).T], axis=1), _WHAT)  # S^-1 [A1 C1 v]
    SiA1, SiC1 = X[:, :n], X[:, n:2 * n]
    Siv = X[:, 2 * n:].T.reshape(vs)
    Jb = b1 @ J2.T  # J2 b1
    r = eta2 - Jb
    Pr = r @ SiC1.T  # S^-1 C1 r
    c = _scale(e1, e2, S, b1, eta2, Jb, r, Pr, scales)
    A = A2 @ SiA1
    if growth is not None:
        growth.append(_growth(A))
    return Elements(A.reshape(lead + (n, n)), Siv @ A2.T + b2, la.sym(A2 @ SiC1 @ A2.T + C2).reshape(lead + (n, n)),
                    (r - Pr @ J2.T) @ A1 + eta1, la.sym(A1.T @ J2 @ SiA1 + J1).reshape(lead + (n, n)), c,
                    N=max(len(e1), len(e2)))


@functools.lru_cache(maxsize=64)
def _eye(n: int) -> np.ndarray:
    """A read-only identity matrix (shared: the scans ask for it once per combine)."""
    eye = np.eye(n)
    eye.flags.writeable = False
    return eye


def _single(*mats):
    """The ``(n, n)`` matrices of fields stored once (no step or batch axes), or None if any has more."""
    n = mats[0].shape[-1]
    if all(M.size == n * n for M in mats):
        return tuple(M.reshape(n, n) for M in mats)
    return None


def _constant(el: Elements) -> bool:
    """The section's matrices do not change along the chain (only its data do)."""
    return el.A.shape[0] == 1 and el.C.shape[0] == 1 and el.J.shape[0] == 1


def source_element(msg: Gaussian, n: int) -> Elements:
    """The moment-form message ``msg`` entering a chain as a source element (``A = 0``, ``b, C`` its mean and
    covariance, ``c`` its scale), each field with a length-1 step axis and the message's own batch axes."""
    zero_nn, zero_n = np.zeros((1, n, n)), np.zeros((1, n))
    return Elements(zero_nn, np.asarray(msg.mean)[None], np.asarray(msg.cov)[None], zero_n, zero_nn,
                    np.asarray(msg.log_scale)[None])


def sink_element(msg: Gaussian, n: int) -> Elements:
    """The canonical message ``msg`` leaving a chain as a sink element (``A = 0, b = 0, C = 0``, ``eta, J`` its
    information vector and precision, ``c`` its scale), shaped as :func:`source_element`'s fields."""
    zero_nn, zero_n = np.zeros((1, n, n)), np.zeros((1, n))
    return Elements(zero_nn, zero_n, zero_nn, np.asarray(msg.xi)[None], np.asarray(msg.precision)[None],
                    np.asarray(msg.log_scale)[None])
