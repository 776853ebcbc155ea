"""Time-parallel chains: sections as elements of an associative operator, combined by a parallel-prefix scan.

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

How a scan runs is chosen from the shapes, to spend numpy calls where they pay:

* short chains (``_SHORT_SCAN``) with narrow carries (``_SHORT_DIM``): doubling (Hillis-Steele), fewest
  calls, ``O(T log T)`` work; otherwise the work-efficient odd-even scan. The forward messages from the
  head and the backward ones into the tail need only the complete products, so a short scan splits into
  a doubling of the matrix half of the elements and one of the affine maps the vectors then obey
  (:func:`_prefix_split`, :func:`_suffix_split`: half the calls);
* sections whose matrices do not change: every product not yet complete at a doubling level spans as
  many sections as the others, so all share one set of matrices (:func:`_complete_shared` in the split
  scans, :func:`_shared_doubling` for long or wide chains: ``O(T)`` matrix work in ``O(log T)`` calls);
* every step holding a batch of at least ``_BATCH_LOOP`` problems: a sweep along the chain, one combine
  per step over the whole batch (``O(T)`` work; the batch already fills each call);
* sections whose matrices do not change (only their data do): the covariance recursion runs to its fixed
  point and the means follow linear recurrences (:func:`steady_state`); a batch of data sequences through
  the same matrices takes this path even when the covariances never settle;
* a filter or smoother of more than two blocks (``_BLOCK``) of sections whose matrices change: block by
  block (:func:`_run_blocked`), the forward scan from each block's end, then the RTS scan back from each
  block's first marginal, so that its memory is what it returns plus one block's work (the elements of a
  block are computed twice);
* element products that grow past ``_GROWTH_LIMIT`` (unstable transitions over long spans): the
  sequential sweep instead, reported in ``ChainPosterior.fallback``.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from . import _linalg as la
from .exceptions import FGraphError
from .gaussian import Gaussian
from .schedule import Inbound, schedule as _schedule

__all__ = ["Elements", "combine", "prefix_scan", "suffix_scan", "section_elements", "run_parallel",
           "supports_parallel", "affine_recurrence"]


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


_GROWTH_LIMIT = 1e4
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


_SHORT_SCAN = 256  # up to this length the scans double (fewer, larger numpy calls) instead of odd-even,
_SHORT_DIM = 6  # for carry edges up to this dimension: beyond it the doubling's N log N work costs more


@functools.lru_cache(maxsize=64)
def _eye(n: int) -> np.ndarray:
    """A read-only identity matrix (shared: the scans ask for it once per combine)."""
    eye = np.eye(n)
    eye.flags.writeable = False
    return eye


def _doubles(N: int, n: int) -> bool:
    """Whether a scan of ``N`` blocks of size ``n`` should double: short, with small blocks (calls, not flops,
    dominate)."""
    return N <= _SHORT_SCAN and n <= _SHORT_DIM


def _doubling(e, op):
    """Inclusive prefix products by doubling (Hillis-Steele): ``y[j] <- op(y[j-d], y[j])`` for d = 1, 2, 4, ...
    One ``op`` per level, ``O(N log N)`` work: for short chains fewer numpy calls than the work-efficient
    scan. Suffix products: the reversed sequence with the operator's arguments swapped."""
    y = e
    d = 1
    N = len(e)
    cls = type(e)
    while d < N:
        z = op(y.take(slice(0, N - d)), y.take(slice(d, N)))
        y = cls(*(_after(a, d, b, N) for a, b in zip(y.fields(), z.fields())), N=N)
        d *= 2
    return y


def _after(a, d: int, b, N: int):
    """The field ``a[:d]`` followed by ``b`` (``N`` steps in all; a field of leading length 1 stands for all its
    steps): one concatenation when the shapes agree, as they do after the first level."""
    head = a[:d] if a.shape[0] > 1 else a
    if head.shape[0] == d and b.shape[0] == N - d and head.shape[1:] == b.shape[1:]:
        return np.concatenate((head, b))
    return _cat([head, b], [d, N - d])


def _shared_doubling(end, e, op_end, op, zero: tuple = ()):
    """Inclusive prefix products of ``[end] + e`` by doubling, for elements ``e`` whose matrices are the same
    at every step (their fields of leading length 1; only the vectors vary).

    At level ``d`` the products ``y[0:d]`` (from ``end``) are complete, and every later ``y[j]`` is the
    product of the ``d`` elements ending at ``j``: all of the same span, so with the same matrices. Each level
    extends the complete ones by ``op_end`` (``d`` rows) and doubles the common span by ``op`` on one set of
    matrices (the vectors still per step): ``O(T)`` matrix work over all levels instead of the general
    doubling's ``O(T log T)``, in ``O(log T)`` numpy calls. ``zero``: the fields that vanish in every product
    from ``end`` (:data:`_SOURCE_ZERO`, :data:`_SINK_ZERO`), kept as one block."""
    N = len(e) + 1
    done, rest = end, e  # y[0:d], and y[d:N] (all of span d)
    rows = [None] * 6  # the fields of y[0:N], written level by level (no concatenation)
    d = 1
    while d < N:
        k = min(d, N - d)
        fresh = op_end(done.take(slice(0, k)), rest.take(slice(0, k)))  # y[d:d+k]
        if N > 2 * d:
            rest = op(rest.take(slice(0, N - 2 * d)), rest.take(slice(d, N - d)))  # y[2d:N], span 2d
        fields = []
        for f, (a, b) in enumerate(zip(done.fields(), fresh.fields())):
            if f in zero:
                fields.append(_zero_block(a, f))
                continue
            rows[f] = _write_rows(rows[f], a, b, d, N)
            fields.append(rows[f][:d + k])
        done = type(e)(*fields, N=d + k)
        d *= 2
    return done


def _write_rows(buf, done, fresh, d: int, N: int) -> np.ndarray:
    """``fresh`` written into rows ``d:`` of the ``N``-row buffer ``buf`` (allocated, with ``done`` in rows
    ``0:d``, when None or when ``fresh`` has axes ``buf`` lacks)."""
    k = min(d, N - d)
    if buf is not None and np.broadcast_shapes(buf.shape[1:], fresh.shape[1:]) == buf.shape[1:]:
        buf[d:d + k] = _step_aligned(fresh, buf.ndim)
        return buf
    inner = np.broadcast_shapes(done.shape[1:], fresh.shape[1:])  # fresh carries axes the rows before lack
    new = np.empty((N,) + inner)
    new[:d] = _step_aligned(done, new.ndim)
    new[d:d + k] = _step_aligned(fresh, new.ndim)
    return new


def _step_aligned(x: np.ndarray, ndim: int) -> np.ndarray:
    """``x`` with length-1 axes inserted after its step axis up to ``ndim`` axes: its other axes broadcast
    from the right, as the fields' do, while the step axis stays first."""
    return x.reshape(x.shape[:1] + (1,) * (ndim - x.ndim) + x.shape[1:]) if x.ndim < ndim else x


def _shares(e: Elements) -> bool:
    """Whether a scan of ``e`` should take :func:`_shared_doubling`: the sections' matrices do not change and
    the chain is too long or its carry too wide for the short doubling, whose split scans share the
    matrices in the same way (:func:`_complete_shared`) at fewer calls."""
    return _constant(e) and not _doubles(len(e) + 1, e.C.shape[-1])


def prefix_from(head: Elements, e: Elements, *, growth: list | None = None,
                filtered: list | None = None) -> Elements:
    """Inclusive prefix products of ``[head] + e`` where ``head`` has ``A = 0`` (a source): the forward messages
    on the carry edges. Short narrow chains take the split scans (:func:`_prefix_split`), long or wide
    ones whose sections do not change :func:`_shared_doubling`, the others the element scans.

    ``filtered``, a list, receives the carry-in of every section after its own evidence (moment form) when
    the scan computed it on the way (:func:`_prefix_split`)."""
    if _elements_batch(e) < _BATCH_LOOP and _doubles(len(e) + 1, e.C.shape[-1]):
        return _prefix_split(head, e, growth, filtered)
    if _shares(e):
        return _shared_doubling(head, e, lambda a, b: combine(a, b, source=True),
                                lambda a, b: combine(a, b, growth=growth), zero=_SOURCE_ZERO)
    if _elements_batch(e) >= _BATCH_LOOP:
        return _sweep(e, lambda a, b: combine(a, b, source=True, growth=growth), start=head)
    return _prefix_odd_even(head, e, growth)


def _matrices(a: "Seq", b: "Seq", growth: list | None) -> "Seq":
    """The matrix half ``(A, C, J)`` of :func:`combine` (the vectors and scales left out)."""
    A1, C1, J1 = a.f
    A2, C2, J2 = b.f
    n = C1.shape[-1]
    S = _eye(n) + C1 @ J2
    full = np.broadcast_shapes(S.shape[:-2], A1.shape[:-2])
    X = la.solve(S, np.concatenate([M if M.shape[:-2] == full else np.broadcast_to(M, full + (n, n))
                                    for M in (A1, C1)], axis=-1), _WHAT)
    Y = A2 @ X  # [A2 S^-1 A1, A2 S^-1 C1]
    A = Y[..., :n]
    if growth is not None:
        growth.append(_growth(A))
    # J2 S^-1 = S^-T J2 (push-through): J = A1' S^-T J2 A1 + J1
    return Seq(A, la.sym(Y[..., n:] @ la.T(A2) + C2), la.sym(la.T(A1) @ (J2 @ X[..., :n]) + J1),
               N=max(a.N, b.N))


def _single(*mats):
    """The ``(n, n)`` matrices of fields stored once (no step or batch axes), or None if any has more."""
    n = mats[0].shape[-1]
    if all(M.size == n * n for M in mats):
        return tuple(M.reshape(n, n) for M in mats)
    return None


def _span_products(e: Elements, N: int, growth: list | None) -> list:
    """``(A, C, J)`` of the product of ``d = 1, 2, 4, ...`` sections (``d < N``) of a sequence whose sections
    do not change: each doubles the last on 2-D matrices (:func:`_matrices` with equal arguments). Kept on
    ``e``, since the forward and the backward split scans of one chain need the same products."""
    if e.spans is None:
        e.spans = [_single(e.A, e.C, e.J)]
    spans = e.spans
    while 2 ** len(spans) < N:  # the product of 2d sections from that of d
        span = Seq(*spans[-1], N=1)
        spans.append(_matrices(span, span, growth).f)
    return spans


def _complete_shared(done: np.ndarray, spans: list, N: int, forward: bool) -> np.ndarray:
    """The matrix half of the complete products of a doubling over ``N`` steps whose sections do not change:
    forward covariances from the head's ``done = C_0`` (``forward``), or backward precisions from the tail's
    ``done = J_T`` (reversed order). At level ``d`` the complete products ``done`` extend by one source (or
    sink) combine with the product of ``d`` sections, the same for all of them (``spans``, from
    :func:`_span_products`): ``O(N)`` matrix rows, ``O(log N)`` calls."""
    eye = _eye(done.shape[-1])
    d = 1
    for A, C, J in spans:
        if d >= N:
            break
        k = min(d, N - d)
        ends = done[:k]
        if forward:  # C = A S^-1 C1 A' + C,  S = I + C1 J
            fresh = la.sym(A @ la.solve(eye + ends @ J, ends, _WHAT) @ A.T + C)
        else:  # J = A' J2 S^-1 A + J,  S = I + C J2
            S = eye + C @ ends
            fresh = la.sym(A.T @ ends @ la.solve(S, np.broadcast_to(A, S.shape), _WHAT) + J)
        done = np.concatenate([done, fresh])
        d *= 2
    return done


def _affine_maps(a: "Seq", b: "Seq") -> "Seq":
    """``x -> K x + u`` of ``a`` followed by that of ``b``: ``(K2 K1, K2 u1 + u2)``."""
    K1, u1 = a.f
    K2, u2 = b.f
    return Seq(K2 @ K1, la.mv(K2, u1) + u2, N=max(a.N, b.N))


def affine_recurrence(K: np.ndarray, u: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """All states of ``x[t+1] = K[t] x[t] + u[t]`` from ``x[0] = x0`` at once: e.g. a closed-loop rollout
    ``K = A + B K_fb``. Short narrow problems double the affine maps (``O(log T)`` numpy calls instead of
    ``T``); where every call is already full (at least ``_BATCH_LOOP`` problems per step) or the matrices are
    wide (``n > _SHORT_DIM``, where the doubling's ``O(T log T)`` matrix products cost more than ``T``
    calls) it sweeps along ``t``.

    Parameters
    ----------
    K : ndarray, shape (T, ..., n, n)
    u : ndarray, shape (T, ..., n)
    x0 : ndarray, shape (..., n)

    Returns
    -------
    ndarray, shape (T + 1, ..., n)
        The leading batch axes are those of ``K``, ``u`` and ``x0`` broadcast.
    """
    K, u, x0 = (np.asarray(a, dtype=float) for a in (K, u, x0))
    T, n = K.shape[0], x0.shape[-1]
    if K.shape[-2:] != (n, n) or u.shape[0] != T or u.shape[-1] != n:
        raise ValueError(f"affine_recurrence: K {K.shape}, u {u.shape} and x0 {x0.shape} do not fit")
    if T == 0:
        return x0[None]
    batch = np.broadcast_shapes(K.shape[1:-2], u.shape[1:-1], x0.shape[:-1])
    if math.prod(batch) >= _BATCH_LOOP or n > _SHORT_DIM:  # one sweep, O(T) work
        xs = np.empty((T + 1,) + batch + (n,))
        xs[0] = x0
        if not batch:  # one problem: matrix-vector products on the rows, no broadcasting
            x = xs[0]
            for t, (Kt, ut) in enumerate(zip(K, u)):
                x = Kt.dot(x)
                x += ut
                xs[t + 1] = x
            return xs
        small = n <= _SHORT_DIM  # small blocks: einsum beats matmul with a unit axis (la.mv)
        for t in range(T):
            if small:
                np.einsum("...ij,...j->...i", K[t], xs[t], out=xs[t + 1])
                xs[t + 1] += u[t]
            else:
                xs[t + 1] = (K[t] @ xs[t][..., None])[..., 0] + u[t]
        return xs
    maps = Seq.concat([Seq(np.zeros((1, n, n)), x0[None]), Seq(K, u, N=T)])
    return _doubling(maps, _affine_maps).f[1]


def _prefix_split(head: Elements, e: Elements, growth: list | None, filtered: list | None = None) -> Elements:
    """:func:`prefix_from` in two light scans: the forward covariances ``C_t`` by doubling the matrix half of
    the elements alone, then the means as the linear recurrence they obey once the covariances are known,

        b[t+1] = K_t b[t] + u_t,   K_t = A_t (I - M_t J_t),   u_t = A_t M_t eta_t + b_t,   M_t = (I + C_t J_t)^-1 C_t,

    by doubling affine maps, and the log scales by one cumulative sum (each step's term of the source
    combine). The same numbers as the element scan with about half its numpy calls: short chains are
    bound by calls, not flops."""
    T, n = len(e), e.C.shape[-1]
    one = _single(head.C, e.A, e.C, e.J)
    if one is not None:  # sections that do not change: the products not yet complete share their matrices
        C = _complete_shared(one[0][None], _span_products(e, T + 1, growth), T + 1, forward=True)
        C = C.reshape((T + 1,) + e.C.shape[1:-2] + (n, n))  # the elements' (length-1) batch axes
    else:
        mats = Seq.concat([Seq(head.A, head.C, head.J), Seq(e.A, e.C, e.J, N=T)])
        C = _doubling(mats, lambda a, b: _matrices(a, b, growth)).f[1]  # (T + 1, ..., n, n): forward covariances
    Ct = C[:T]
    S = _eye(n) + Ct @ e.J
    M = la.sym(la.solve(S, Ct, _WHAT))
    AM = e.A @ M
    K = e.A - AM @ e.J
    u = la.mv(AM, e.eta) + e.b
    b = affine_recurrence(K, u, head.b[0])  # (T + 1, ..., n): forward means
    bt = b[:T]
    Jb = la.mv(e.J, bt)
    r = e.eta - Jb
    Mr = la.mv(M, r)
    delta = e.c + _scale_term(la.slogdet(S)[1], bt, e.eta, Jb, r, Mr)
    if filtered is not None:  # x[t] after section t's evidence: N(b_t + M_t r_t, M_t)
        filtered.append(Gaussian("moments", bt + Mr, M, None))
    c0 = np.asarray(head.c)
    c = np.concatenate([np.broadcast_to(c0, (1,) + delta.shape[1:]), c0 + np.cumsum(delta, axis=0)])
    return Elements(_zero_block(C, 0), b, C, _zero_block(b, 3), _zero_block(C, 4), c, N=T + 1)


def suffix_to(e: Elements, tail: Elements, *, growth: list | None = None, scales: bool = True) -> Elements:
    """Inclusive suffix products of ``e + [tail]`` where ``tail`` has ``A = 0, b = 0, C = 0`` (a sink): the
    backward messages on the carry edges. Short narrow chains take the split scans (:func:`_suffix_split`),
    long or wide ones whose sections do not change :func:`_shared_doubling` on the reversed sequence, the
    others the element scans. ``scales=False``: the log-scales ``c`` may be skipped (then meaningless)."""
    if _elements_batch(e) < _BATCH_LOOP and _doubles(len(e) + 1, e.C.shape[-1]):
        return _suffix_split(e, tail, growth, scales)
    if _shares(e) and _fixed(e):
        return _fixed_suffix(e, tail, growth, scales)
    if _shares(e):
        rev = _shared_doubling(tail, e.take(slice(None, None, -1)),
                               lambda a, b: combine(b, a, sink=True, scales=scales),
                               lambda a, b: combine(b, a, growth=growth, scales=scales), zero=_SINK_ZERO)
        return rev.take(slice(None, None, -1))
    if _elements_batch(e) >= _BATCH_LOOP:
        return _sweep(e, lambda a, b: combine(a, b, sink=True, growth=growth, scales=scales), reverse=True,
                      start=tail)
    return suffix_scan(Elements.concat([e, tail]), sink=True, growth=growth)


def _fixed(e: Elements) -> bool:
    """Every section the same, data included: all fields of ``e`` have one step."""
    return all(x.shape[0] == 1 for x in e.fields())


def _homogeneous(e: Elements, n: int, shape: tuple) -> tuple:
    """``(A~, C~, J~)`` of elements in homogeneous coordinates ``[x; 1]``, shape ``shape + (n + 1, n + 1)``:
    ``A~ = [[A, b], [0, 1]]`` and ``C~ = [[C, 0], [0, 0]]``, so that ``x~_next = A~ x~`` plus noise ``C~``,
    and ``J~`` of :func:`_homogeneous_info`."""
    A = np.zeros(shape + (n + 1, n + 1))
    A[..., :n, :n], A[..., :n, n], A[..., n, n] = e.A, e.b, 1.0
    C = np.zeros(shape + (n + 1, n + 1))
    C[..., :n, :n] = e.C
    return A, C, _homogeneous_info(e.eta, e.J, n, shape)


def _homogeneous_info(eta, J, n: int, shape: tuple) -> np.ndarray:
    """``J~ = [[J, -eta], [-eta', 0]]``: ``-x~' J~ x~ / 2 = -x' J x / 2 + eta' x`` on ``x~ = [x; 1]``."""
    H = np.zeros(shape + (n + 1, n + 1))
    H[..., :n, :n], H[..., :n, n], H[..., n, :n] = J, -eta, -eta
    return H


def _fixed_suffix(e: Elements, tail: Elements, growth: list | None, scales: bool = True) -> Elements:
    """:func:`suffix_to` for sections that are all the same, data included (:func:`_fixed`): the products
    ``E^d`` of ``d = 1, 2, 4, ...`` sections, each level extending the complete backward messages by ``E^d``,
    all in homogeneous coordinates (:func:`_homogeneous`), where the affine element is a linear one of
    dimension ``n + 1`` and :func:`combine`'s vector terms are columns of its matrix products: one solve
    and a few products a combine instead of a dozen calls on vectors beside them.

    The log-scale: with ``J~``'s corner ``kappa``, a message is ``exp(c' - x~' J~ x~ / 2)`` with
    ``c = c' - kappa / 2``, and a combine adds only ``-log|I + C J| / 2`` to ``c'`` (the quadratic terms
    collect in the corner)."""
    n = e.C.shape[-1]
    N = len(e) + 1
    # the step axis (length 1) and the batch axes of every field
    batch = np.broadcast_shapes(*(f.shape[:f.ndim - core] for part in (e, tail)
                                  for f, core in zip(part.fields(), _CORES)))
    A, C, Je = _homogeneous(e, n, batch)
    Jd = _homogeneous_info(tail.eta, tail.J, n, batch)
    ce, cd = (np.broadcast_to(x.c, batch) if scales else None for x in (e, tail))
    At = la.T(A)
    eye = _eye(n + 1)
    rows = np.empty((N,) + batch[1:] + (n + 1, n + 1))
    rows[0] = Jd[0]
    crow = np.empty((N,) + batch[1:]) if scales else None
    if scales:
        crow[0] = cd[0]
    d = 1
    while d < N:
        k = min(d, N - d)
        Jk = rows[:k]  # the complete messages y[0:d] (from the tail), extended by E^d
        S = eye + C @ Jk
        X = la.solve(S, np.broadcast_to(A, S.shape), _WHAT)  # S^-1 A~
        rows[d:d + k] = la.sym(At @ (Jk @ X) + Je)
        if scales:
            crow[d:d + k] = ce + crow[:k] - 0.5 * la.slogdet(S[..., :n, :n])[1]  # |S~| = |I + C J|
        if N > 2 * d:  # E^2d = E^d E^d
            S = eye + C @ Je
            X = la.solve(S, np.concatenate([A, C], axis=-1), _WHAT)  # S^-1 [A~ C~]
            X1 = X[..., :n + 1]
            A, C, Je = A @ X1, la.sym(A @ X[..., n + 1:] @ At + C), la.sym(At @ Je @ X1 + Je)
            At = la.T(A)
            if scales:
                ce = 2.0 * ce - 0.5 * la.slogdet(S[..., :n, :n])[1]
            if growth is not None:
                growth.append(_growth(A[..., :n, :n]))
        d *= 2
    rows = rows[::-1]
    J = np.ascontiguousarray(rows[..., :n, :n])
    eta = -rows[..., :n, n]
    c = crow[::-1] - 0.5 * rows[..., n, n] if scales else _NO_SCALE
    return Elements(_zero_block(J, 0), _zero_block(eta, 1), _zero_block(J, 2), eta, J, c, N=N)


def _suffix_split(e: Elements, tail: Elements, growth: list | None, scales: bool = True) -> Elements:
    """:func:`suffix_to` in two light scans, as :func:`_prefix_split` forward: the backward precisions
    ``J_t`` by doubling the matrix half of the reversed elements, then the information vectors by the
    linear recurrence of the sink combine,

        eta[t] = G_t eta[t+1] + h_t,   G_t = A_t' (I - J_{t+1} M_t),   h_t = eta_t - G_t J_{t+1} b_t,
        M_t = (I + C_t J_{t+1})^-1 C_t,

    doubled as affine maps from the tail, and the log scales by one cumulative sum from the tail."""
    T, n = len(e), e.C.shape[-1]
    one = _single(tail.J, e.A, e.C, e.J)
    if one is not None:  # sections that do not change: the products not yet complete share their matrices
        J = _complete_shared(one[0][None], _span_products(e, T + 1, growth), T + 1, forward=False)[::-1]
        J = J.reshape((T + 1,) + e.J.shape[1:-2] + (n, n))  # the elements' (length-1) batch axes
    else:
        rev = Seq.concat([Seq(tail.A, tail.C, tail.J), Seq(e.A, e.C, e.J, N=T).take(slice(None, None, -1))])
        J = _doubling(rev, lambda a, b: _matrices(b, a, growth)).f[2][::-1]  # (T + 1, ..., n, n)
    Jn = J[1:]  # J_{t+1}, the backward precision after section t
    S = _eye(n) + e.C @ Jn
    M = la.sym(la.solve(S, np.broadcast_to(e.C, S.shape), _WHAT))
    G = la.T(e.A) - la.T(e.A) @ Jn @ M
    GJ = G @ Jn
    h = e.eta - la.mv(GJ, e.b)
    eta = affine_recurrence(G[::-1], h[::-1], tail.eta[0])[::-1]  # (T + 1, ..., n), from the tail
    if scales:
        en = eta[1:]
        Jb = la.mv(Jn, e.b)
        r = en - Jb
        delta = e.c + _scale_term(la.slogdet(S)[1], e.b, en, Jb, r, la.mv(M, r))
        cT = np.asarray(tail.c)
        c = np.concatenate([cT + np.cumsum(delta[::-1], axis=0)[::-1], np.broadcast_to(cT, (1,) + delta.shape[1:])])
    else:
        c = _NO_SCALE
    return Elements(_zero_block(J, 0), _zero_block(eta, 1), _zero_block(J, 2), eta, J, c, N=T + 1)


def _step_batch(fields, cores) -> int:
    """The number of problems each step of a sequence holds: the size of the broadcast batch axes of its
    fields (``cores``: each field's own trailing axes)."""
    shape = np.broadcast_shapes(*(x.shape[1:x.ndim - k] for x, k in zip(fields, cores)))
    return math.prod(shape)


def _elements_batch(e: Elements) -> int:
    return _step_batch(e.fields(), _CORES)


def _sweep(e, op, reverse: bool = False, start=None):
    """Inclusive prefix (``reverse``: suffix) products one element at a time, ``N - 1`` applications of
    ``op``, each over the whole batch: ``O(N)`` work where the scans' ``O(log N)`` rounds of larger calls
    no longer pay, because a batch of problems already fills every numpy call (``_BATCH_LOOP``).

    ``start``: an end element before ``e`` (after it with ``reverse``), kept apart from ``e`` so that its
    fields keep their own (small) shapes, e.g. the zero matrices of a chain's head or tail."""
    N = len(e)
    parts = [None] * N
    acc = start
    for j in (range(N - 1, -1, -1) if reverse else range(N)):
        x = e.take(slice(j, j + 1))
        acc = x if acc is None else (op(x, acc) if reverse else op(acc, x))
        parts[j] = acc
    if start is not None:
        parts = parts + [start] if reverse else [start] + parts
    return type(e).concat(parts)


def _prefix_odd_even(head: Elements, e: Elements, growth: list | None) -> Elements:
    """The odd-even prefix products of ``[head] + e`` where ``head`` has ``A = 0`` (``prefix_scan`` with
    ``source``), on views of ``e``: the sequence with the head in front is never formed (for a long chain
    with per-step matrices, a copy of all its elements). The first pair starts at the head (a source
    combine), the others are ordinary; every product has zero ``A, eta, J``."""
    odd = e.take(slice(0, None, 2))  # positions 1, 3, ... of [head] + e
    even_rest = e.take(slice(1, None, 2))  # positions 2, 4, ...
    m = len(odd)
    first = combine(head, odd.take(slice(0, 1)), source=True, growth=growth)
    pairs = first if m == 1 else Elements.concat(
        [first, combine(even_rest.take(slice(0, m - 1)), odd.take(slice(1, m)), growth=growth)])
    scanned = prefix_scan(pairs, source=True, growth=growth)  # prefixes ending at the odd positions
    del pairs
    if len(even_rest):
        rest = combine(scanned.take(slice(0, len(even_rest))), even_rest, source=True, growth=growth)
        return rest.interleave(scanned, first=head, zero=_SOURCE_ZERO)
    return head.interleave(scanned, zero=_SOURCE_ZERO)


def prefix_scan(e: Elements, *, source: bool = False, growth: list | None = None) -> Elements:
    """Inclusive prefix products ``e[0] * ... * e[k]`` for every ``k`` (work-efficient odd-even scan, or a
    sweep along the sequence when each step holds a batch of at least ``_BATCH_LOOP`` problems).

    With ``source``, ``e[0]`` has ``A = 0`` (the head), so every prefix does. ``growth``: see :func:`combine`.
    """
    N = len(e)
    if N == 1:
        return e
    if _elements_batch(e) >= _BATCH_LOOP:
        return _sweep(e, lambda a, b: combine(a, b, source=source, growth=growth))
    if _doubles(N, e.C.shape[-1]):
        return _doubling(e, lambda a, b: combine(a, b, growth=growth))
    if source:  # the first pair starts at the head, the others are ordinary
        return _prefix_odd_even(e.take(slice(0, 1)), e.take(slice(1, None)), growth)
    even, odd = e.take(slice(0, None, 2)), e.take(slice(1, None, 2))
    pairs = combine(even.take(slice(0, len(odd))), odd, growth=growth)
    scanned = prefix_scan(pairs, growth=growth)  # prefixes ending at the odd positions
    del pairs  # (memory: every level's pairs would otherwise live until the top level returns)
    if len(even) > 1:
        rest = combine(scanned.take(slice(0, len(even) - 1)), even.take(slice(1, None)), growth=growth)
        return rest.interleave(scanned, first=even.take(slice(0, 1)))
    return even.interleave(scanned)


def suffix_scan(e: Elements, *, sink: bool = False, growth: list | None = None) -> Elements:
    """Inclusive suffix products ``e[k] * ... * e[N-1]`` for every ``k``.

    With ``sink``, ``e[N-1]`` has ``A = 0, b = 0, C = 0`` (the tail), so every suffix does. ``growth``: see
    :func:`combine`.
    """
    if len(e) == 1:
        return e
    if _elements_batch(e) >= _BATCH_LOOP:
        return _sweep(e, lambda a, b: combine(a, b, sink=sink, growth=growth), reverse=True)
    return _suffix_rev(e.take(slice(None, None, -1)), sink, growth).take(slice(None, None, -1))


def _suffix_rev(r: Elements, sink: bool, growth: list | None = None) -> Elements:
    """Prefix products of the reversed sequence ``r`` with the operator's arguments swapped."""
    N = len(r)
    if N == 1:
        return r
    if _doubles(N, r.C.shape[-1]):
        return _doubling(r, lambda a, b: combine(b, a, growth=growth))
    even, odd = r.take(slice(0, None, 2)), r.take(slice(1, None, 2))
    m = len(odd)
    if sink:
        first = combine(odd.take(slice(0, 1)), even.take(slice(0, 1)), sink=True, growth=growth)
        pairs = first if m == 1 else Elements.concat(
            [first, combine(odd.take(slice(1, m)), even.take(slice(1, m)), growth=growth)])
    else:
        pairs = combine(odd, even.take(slice(0, m)), growth=growth)
    scanned = _suffix_rev(pairs, sink, growth)
    del pairs
    if len(even) > 1:
        rest = combine(even.take(slice(1, None)), scanned.take(slice(0, len(even) - 1)), sink=sink,
                       growth=growth)
        return rest.interleave(scanned, first=even.take(slice(0, 1)), zero=_SINK_ZERO if sink else ())
    return even.interleave(scanned, zero=_SINK_ZERO if sink else ())


# --------------------------------------------------------------------------- chains
def _inner_end(g, edge):
    (end,) = g.edges[edge].ends
    return end


def _section_schedules(chain, sched):
    """The two extraction schedules on one section (cached on the chain schedule)."""
    cache = sched.extract
    if "bwd" not in cache:
        sec = chain.section
        cin, cout = chain.carry
        opts = dict(prefer=sched.prefer)
        cache["bwd"] = _schedule(sec, messages=[_inner_end(sec, cin)],
                                 boundary={cout: Inbound("canonical", "zero", False)}, **opts)
        cache["fwd"] = _schedule(sec, messages=[_inner_end(sec, cout)],
                                 boundary={cin: Inbound("moments", "zero", False)}, **opts)
    return cache["bwd"], cache["fwd"]


def supports_parallel(chain, sched) -> bool:
    """Whether the chain's sections fit the element form (decided from the section schedules)."""
    try:
        bwd, fwd = _section_schedules(chain, sched)
    except FGraphError:
        return False
    b, f = bwd.entries[-1], fwd.entries[-1]
    return ((b.form == "canonical" or b.status == "definite") and (f.form == "moments" or f.status == "definite")
            and sched.backward == "canonical")


def section_elements(chain, sched, steps: slice | None = None) -> Elements:
    """The elements of all sections of a chain (``steps``: of the sections ``steps.start`` to
    ``steps.stop - 1``), from two batched runs of the section's schedules."""
    from .chain.schedule import _run_section

    bwd, fwd = _section_schedules(chain, sched)
    sec = chain.section
    cin, cout = chain.carry
    n = chain.dim
    if steps is None:
        T = chain.length
        nodes = dict(sec.nodes)  # per-step parameters carry the leading axis over sections
    else:
        T = len(range(*steps.indices(chain.length)))
        nodes = {k: node.at(steps) for k, node in sec.nodes.items()}
    lead = (1,) * (1 + chain.batch_ndim)  # the step axis and the batch axes
    nb = chain.batch_ndim
    # the boundary messages carry (length-1) step and batch axes, so that every result has them and its
    # leading axis is the step axis even where no parameter varies along the chain
    vague = Gaussian("canonical", np.zeros(lead + (n,)), np.zeros(lead + (n, n)), np.zeros(lead))
    mb = _run_section(bwd, nodes, {cout: vague})[bwd.entries[-1].message].to("canonical")
    bare = {k: node.without_offsets() for k, node in nodes.items()}
    if all(v is not None for v in bare.values()) and not _constant_offsets(nodes, bare):
        # the linear part (A, C) does not depend on the offsets (data, source means): probe it on the nodes
        # without offsets, so that it carries data axes only where matrices vary; the offsets b come from
        # one run from x = 0 on the real nodes
        units = Gaussian("moments", np.eye(n).reshape((n,) + lead + (n,)), np.zeros((n, n)), None)
        lin = _run_section(fwd, bare, {cin: units})[fwd.entries[-1].message].to("moments")
        A = _right(np.moveaxis(lin.mean, 0, -1), 2, nb)
        C = _right(lin.cov[0] if lin.cov.ndim == lin.mean.ndim + 1 else lin.cov, 2, nb)
        zero = Gaussian("moments", np.zeros(lead + (n,)), np.zeros(lead + (n, n)), None)
        b = _run_section(fwd, nodes, {cin: zero})[fwd.entries[-1].message].to("moments").mean
    else:
        # offsets that do not vary (or nodes the engine cannot strip of them): one run, the probes at 0 and the
        # unit vectors, which differ in their means only (covariance work is done once, not per probe)
        probes = np.concatenate([np.zeros((1, n)), np.eye(n)]).reshape((n + 1,) + lead + (n,))
        probe = Gaussian("moments", probes, np.zeros((n, n)), None)
        mf = _run_section(fwd, nodes, {cin: probe})[fwd.entries[-1].message].to("moments")
        mean = mf.mean  # (n + 1, T or 1, ...)
        b = mean[0]
        A = _lead(np.moveaxis(mean[1:] - b[None], 0, -1), 2, nb)  # column i is the response to unit vector i
        cov = mf.cov  # the covariance does not depend on the probe: it has no probe axis unless broadcast
        C = _lead(cov[0] if cov.ndim == mean.ndim + 1 else cov, 2, nb)
    c = np.asarray(mb.log_scale if mb.log_scale is not None else 0.0)
    # a matrix that came out with a step axis only by broadcasting against the data is kept once
    return Elements(_same(A), _lead(b, 1, nb), _same(C), _lead(mb.xi, 1, nb),
                    _same(_lead(mb.precision, 2, nb)), _lead(c, 0, nb), N=T)


def _constant_offsets(nodes: dict, bare: dict) -> bool:
    """Whether no node's offsets (source means, observed values) carry step or batch axes: the offset probe
    and the unit probes of :func:`section_elements` then share one run without giving the linear part
    axes it does not have."""
    for k, node in nodes.items():
        if bare[k] is not node:
            msg = getattr(node, "message", None)  # sources and observations; other nodes: do not know
            if msg is None or msg.native()[0].size != msg.dim:
                return False
    return True


def _same(x):
    """``x`` with its step axis reduced to length 1 when every step holds the same values."""
    if x.shape[0] > 1 and (x == x[:1]).all():
        return x[:1].copy()  # a copy: a view would keep every step's copy of the values alive
    return x


def _right(x, core, nb):
    """Shape ``x`` as ``(steps, *batch, *core)`` by numpy's right-aligned broadcasting (missing leading
    axes become length 1): for results of runs whose inputs carry no axes beyond those of the parameters."""
    x = np.asarray(x)
    return x.reshape((1,) * (1 + nb + core - x.ndim) + x.shape)


def _lead(x, core, nb):
    """Shape ``x`` as ``(steps, *batch, *core)`` with length-1 axes where it does not depend on them.

    ``x`` has ``core`` axes of its own; a section's messages carry the step axis first, then the batch axes,
    so a value with more axes than its core has the step axis.
    """
    x = np.asarray(x)
    if x.ndim <= core:
        x = x[None]
    missing = 1 + nb + core - x.ndim
    return x.reshape(x.shape[:1] + (1,) * missing + x.shape[1:]) if missing > 0 else x


def run_parallel(chain, sched, smooth: bool = True, forward: bool = True, scales: bool = True):
    """Forward and backward messages on every carry edge by prefix and suffix scans (``forward=False``: the
    backward messages only, by the suffix scan alone; ``scales=False``: a backward-only run skips the
    messages' log-scales, which then are None)."""
    from .chain.posterior import ChainPosterior
    from .chain.schedule import _head_message, _tail_message
    from .chain.sequential import _run_sequential

    if not supports_parallel(chain, sched):
        return _run_sequential(chain, sched, smooth=smooth, forward=forward)
    n = chain.dim
    head = _head_message(chain, sched) if forward else None
    tail = _tail_message(chain, sched)
    try:
        head = head.to("moments") if forward else None
        tail = tail.to("canonical")
    except FGraphError:
        return _run_sequential(chain, sched, smooth=smooth, forward=forward)
    if forward and chain.length > 2 * _BLOCK and _matrices_change(chain):
        post = _run_blocked(chain, sched, head, tail, smooth)  # long, sections that change: block by block
        if post is not None:
            return post
    el = section_elements(chain, sched)
    # the head and tail as elements, each field at its own batch shape (a batch of data sequences keeps
    # its matrices shared)
    e_tail = _sink_element(tail, n)
    growth = []
    if not forward:  # the backward messages alone
        suf = suffix_to(el, e_tail, growth=growth, scales=scales)
        if max(growth, default=0.0) > _GROWTH_LIMIT:
            return _sequential_instead(chain, sched, smooth, max(growth), forward=False)
        bwd = Gaussian("canonical", suf.eta, suf.J, suf.c if scales else None)
        post = ChainPosterior(chain, sched, None, bwd, "parallel", tail=tail)
        post._elements = el
        post._bwd_status = functools.partial(_suffix_status, el, tail)
        return post
    e_head = _source_element(head, n)
    if _constant(el) and (len(el) >= 256 or _data_batch(el, head) >= _BATCH_LOOP):
        steady = steady_state(el, head, tail, smooth)
        if steady is not None:
            fwd, marg, gains, filt = steady
            post = ChainPosterior(chain, sched, fwd, None, "parallel", tail=tail, marginals=marg)
            post._elements = el
            post._gains = gains
            post._filtered = filt
            return post
    done = []
    pre = prefix_from(e_head, el, growth=growth, filtered=done)  # forward on x[t]
    if max(growth, default=0.0) > _GROWTH_LIMIT:
        return _sequential_instead(chain, sched, smooth, max(growth))
    fwd = Gaussian("moments", pre.b, pre.C, pre.c)
    del pre  # its other fields (zero for a prefix from the head) need not live through the smoother
    if not smooth:
        post = ChainPosterior(chain, sched, fwd, None, "parallel", tail=tail)
        post._elements = el
        return post
    marg, gains, here, last = _rts_marginals(el, fwd, tail, done[0] if done else None)
    if marg is not None:
        post = ChainPosterior(chain, sched, fwd, None, "parallel", tail=tail, marginals=marg)
        post._gains = gains
        post._filtered = lambda: here
        post._end = last
    else:
        suf = suffix_to(el, e_tail, growth=growth)  # backward on x[t]
        if max(growth, default=0.0) > _GROWTH_LIMIT:
            return _sequential_instead(chain, sched, smooth, max(growth))
        bwd = Gaussian("canonical", suf.eta, suf.J, suf.c)
        post = ChainPosterior(chain, sched, fwd, bwd, "parallel", tail=tail)
    post._elements = el
    return post


def _source_element(msg: Gaussian, n: int) -> Elements:
    """The moment-form message ``msg`` entering a chain as a source element (``A = 0``, ``b, C`` its mean and
    covariance, ``c`` its scale), each field with a length-1 step axis and the message's own batch axes."""
    zero_nn, zero_n = np.zeros((1, n, n)), np.zeros((1, n))
    return Elements(zero_nn, np.asarray(msg.mean)[None], np.asarray(msg.cov)[None], zero_n, zero_nn,
                    np.asarray(msg.log_scale)[None])


def _sink_element(msg: Gaussian, n: int) -> Elements:
    """The canonical message ``msg`` leaving a chain as a sink element (``A = 0, b = 0, C = 0``, ``eta, J`` its
    information vector and precision, ``c`` its scale), shaped as :func:`_source_element`'s fields."""
    zero_nn, zero_n = np.zeros((1, n, n)), np.zeros((1, n))
    return Elements(zero_nn, zero_n, zero_nn, np.asarray(msg.xi)[None], np.asarray(msg.precision)[None],
                    np.asarray(msg.log_scale)[None])


def _suffix_status(el: Elements, tail: Gaussian) -> str | None:
    """``"definite"`` when every backward carry message ``x[1..T]`` is known to have a definite precision
    without testing them: the tail's is, and every section's own ``J`` is (tested on the elements, often one
    matrix for all steps), since each product into the sink adds a semidefinite term to the own ``J`` of
    its first section (``J = A' J2 (I + C J2)^-1 A + J1``); else None (the messages are then tested where a
    schedule needs their status)."""
    from .nodes import covariance_status

    if covariance_status(el.J) == "definite" and covariance_status(tail.precision) == "definite":
        return "definite"
    return None


def _sequential_instead(chain, sched, smooth: bool, growth: float, forward: bool = True):
    """The sequential sweep, for a chain whose element products grow past what the scan resolves."""
    from .chain.sequential import _run_sequential

    post = _run_sequential(chain, sched, smooth=smooth, forward=forward)
    post.fallback = (f"element products grew to {growth:.3g} (limit {_GROWTH_LIMIT:g}): unstable transitions "
                     "over long spans; ran sequentially to keep the sequential schedule's accuracy")
    return post


def _rts_marginals(el: Elements, fwd: Gaussian, tail: Gaussian, here: Gaussian | None = None):
    """Smoothed marginals on the carry edges by a scan of Rauch-Tung-Striebel elements (matrix products
    only, Särkkä and García-Fernández 2021, Lemma 10), or None when a predicted covariance is singular (then
    the information-form suffix scan is used). Also returns the RTS elements, the filtered messages and
    the moment-form product of the last forward message with the tail's (scale included)."""
    from .rules.equality import product

    gains, here = _rts_with_filtered(el, fwd, here)
    if gains is None:
        return None, None, None, None
    T = len(el)
    last = product(fwd[T], tail).to("moments")

    seq = _rts_sequence(gains, last.mean, last.cov)
    gains = tuple(x[:T] for x in seq.f)  # views: the RTS elements are kept once, not twice
    out = _suffix(seq, _affine)
    return Gaussian("moments", out.f[1], out.f[2], None), gains, here, last


def _rts_sequence(gains: tuple, mean, cov) -> "Seq":
    """The RTS elements ``(E, g, L)`` of ``T`` sections followed by the marginal ``N(mean, cov)`` of the
    carry edge after them (as the element ``(0, mean, cov)``), one array per field: its suffix products
    under :func:`_affine` are the smoothed marginals."""
    T = gains[0].shape[0]
    fields = []
    for x, end in zip(gains, (0.0, mean, cov)):
        out = np.empty((T + 1,) + np.broadcast_shapes(x.shape[1:], np.shape(end)))
        out[:T], out[T] = x, end
        fields.append(out)
    return Seq(*fields, N=T + 1)


_BLOCK = 4096  # sections per block when a long chain whose matrices change is smoothed block by block


def _matrices_change(chain) -> bool:
    """Whether a section's matrices can change along the chain: a node has a per-section matrix (a
    transition, or a covariance or precision of its message), not only per-section data."""
    for node in chain.section.nodes.values():
        for attr in node.per_step:
            value = getattr(node, attr)
            mat = value.native()[1] if isinstance(value, Gaussian) else np.asarray(value)
            if mat.ndim > 2 and mat.shape[0] > 1:  # (a message's one covariance beside its data: 2-D)
                return True
    return False


def _run_blocked(chain, sched, head: Gaussian, tail: Gaussian, smooth: bool = True):
    """The smoother of a long chain whose sections change, in blocks of ``_BLOCK`` sections, so that its
    peak memory is the forward messages and the marginals it returns plus one block's work, not every
    section's elements, RTS elements and filtered messages at once: the forward scan block after block from
    the last block's end, then the RTS scan backward block after block from the next block's first marginal
    (each block's elements computed again). The posterior keeps the forward messages and the marginals;
    the rest is computed on demand from them (the backward messages as dual pairs, the elements, the
    gains). None where a predicted covariance is singular (the information-form scan of the unblocked run
    then smooths). ``smooth=False``: the forward scan alone (a filter keeps its forward messages only)."""
    from .chain.posterior import ChainPosterior
    from .rules.equality import product

    T, n = chain.length, chain.dim
    starts = list(range(0, T, _BLOCK))
    carry, mean, cov, c = head, None, None, None
    for t0 in starts:
        t1 = min(t0 + _BLOCK, T)
        el = section_elements(chain, sched, slice(t0, t1))
        growth = []
        pre = prefix_from(_source_element(carry, n), el, growth=growth)
        if max(growth, default=0.0) > _GROWTH_LIMIT:
            return _sequential_instead(chain, sched, True, max(growth))
        if mean is None:
            mean = np.empty((T + 1,) + pre.b.shape[1:])
            cov = np.empty((T + 1,) + pre.C.shape[1:])
            c = np.empty((T + 1,) + np.broadcast_shapes(pre.c.shape[1:], pre.b.shape[1:-1]))
        mean[t0:t1 + 1], cov[t0:t1 + 1], c[t0:t1 + 1] = pre.b, pre.C, _step_aligned(pre.c, c.ndim)
        carry = Gaussian("moments", mean[t1], cov[t1], c[t1])
        del pre
    fwd = Gaussian("moments", mean, cov, c)
    if not smooth:
        return ChainPosterior(chain, sched, fwd, None, "parallel", tail=tail)
    last = product(fwd[T], tail).to("moments")
    # (the tail may carry batch axes the forward messages lack)
    sm = np.empty((T + 1,) + np.broadcast_shapes(mean.shape[1:], np.shape(last.mean)))
    sv = np.empty((T + 1,) + np.broadcast_shapes(cov.shape[1:], np.shape(last.cov)))
    sm[T], sv[T] = last.mean, last.cov
    for t0 in reversed(starts):  # the last block's elements are still those of the forward scan
        t1 = min(t0 + _BLOCK, T)
        if t0 != starts[-1]:
            el = section_elements(chain, sched, slice(t0, t1))
        gains, _ = _rts_with_filtered(el, fwd[t0:t1 + 1])
        if gains is None:
            return None
        out = _suffix(_rts_sequence(gains, sm[t1], sv[t1]), _affine)
        sm[t0:t1], sv[t0:t1] = out.f[1][:t1 - t0], out.f[2][:t1 - t0]
        del gains, out
    post = ChainPosterior(chain, sched, fwd, None, "parallel", tail=tail,
                          marginals=Gaussian("moments", sm, sv, None))
    post._end = last
    return post


def rts_gains(el: Elements, fwd: Gaussian):
    """RTS elements ``(E, g, L)`` of every section: ``x[t] | x[t+1] ~ N(E x[t+1] + g, L)`` given the data up to
    and including section ``t``, or None when a predicted covariance is singular."""
    return _rts_with_filtered(el, fwd)[0]


def _rts_with_filtered(el: Elements, fwd: Gaussian, here: Gaussian | None = None):
    """:func:`rts_gains` and the filtered messages they are made from (``(None, None)`` when a predicted
    covariance is singular): a smoother's filter read-out needs not compute them again. ``here``: the
    filtered messages when the forward scan already has them."""
    Vf, mf = fwd.cov, fwd.mean
    Vnext = Vf[1:]
    try:
        la.chol(Vnext, "predicted covariance")
    except FGraphError:
        return None, None
    here = filtered(el, fwd) if here is None else here  # the state after its own section's evidence
    AV = el.A @ here.cov
    E = la.T(la.solve(Vnext, AV, "predicted covariance"))  # V~ A' V_pred^-1
    g = here.mean - la.mv(E, mf[1:])
    L = la.sym(here.cov - E @ AV)
    return (E, g, L), here


def filtered(el: Elements, fwd: Gaussian) -> Gaussian:
    """The carry-in of every section after that section's own evidence: ``fwd[t] x exp(-x'J x/2 + eta'x)``."""
    from .rules.equality import product_mixed

    T = len(el)
    return product_mixed(Gaussian("moments", fwd.mean[:T], fwd.cov[:T], None),
                         Gaussian("canonical", el.full(el.eta), el.full(el.J), None))


class Seq:
    """A sequence of ``N`` tuples of arrays with a leading axis over the sequence (affine smoothing maps)."""

    __slots__ = ("f", "N")

    def __init__(self, *fields, N=None):
        self.f = fields
        self.N = max(x.shape[0] for x in fields) if N is None else N

    def __len__(self):
        return self.N

    def take(self, index):
        return Seq(*(x if x.shape[0] == 1 else x[index] for x in self.f), N=len(range(*index.indices(self.N))))

    def fields(self):
        return self.f

    @staticmethod
    def concat(parts):
        Ns = [p.N for p in parts]
        return Seq(*(_cat([p.f[k] for p in parts], Ns) for k in range(len(parts[0].f))), N=sum(Ns))

    def interleave(self, other, first=None):
        """As :meth:`Elements.interleave`."""
        fields = _interleave(self.f, other.f, self.N, other.N, None if first is None else first.f)
        return Seq(*fields, N=self.N + other.N + (first is not None))


def _affine(a: Seq, b: Seq) -> Seq:
    """``x = E1 (E2 y + g2 + w2) + g1 + w1``: ``(E1 E2, E1 g2 + g1, E1 L2 E1' + L1)``."""
    E1, g1, L1 = a.f
    E2, g2, L2 = b.f
    return Seq(E1 @ E2, la.mv(E1, g2) + g1, la.sym(E1 @ L2 @ la.T(E1) + L1), N=max(a.N, b.N))


def _suffix(e: Seq, op) -> Seq:
    """Inclusive suffix products ``e[k] o ... o e[N-1]`` (odd-even scan on the reversed sequence, or a sweep
    for batches, as in :func:`prefix_scan`)."""
    if len(e) == 1:
        return e
    if _step_batch(e.f, (2, 1, 2)) >= _BATCH_LOOP:
        return _sweep(e, op, reverse=True)
    if _doubles(len(e), e.f[0].shape[-1]):
        return _doubling(e.take(slice(None, None, -1)), lambda a, b: op(b, a)).take(slice(None, None, -1))

    def rec(r):
        if len(r) == 1:
            return r
        even, odd = r.take(slice(0, None, 2)), r.take(slice(1, None, 2))
        m = len(odd)
        pairs = op(odd, even.take(slice(0, m)))
        scanned = rec(pairs)
        del pairs
        if len(even) > 1:
            rest = op(even.take(slice(1, None)), scanned.take(slice(0, len(even) - 1)))
            return rest.interleave(scanned, first=even.take(slice(0, 1)))
        return even.interleave(scanned)

    return rec(e.take(slice(None, None, -1))).take(slice(None, None, -1))


# --------------------------------------------------------------------------- time-invariant sections
_STEADY_RTOL = 1e-13
_BATCH_LOOP = 32  # vectors per step from which a recurrence loops over the steps instead of doubling
_TRANSIENT_BUDGET = 1024


def _constant(el: Elements) -> bool:
    """The section's matrices do not change along the chain (only its data do)."""
    return el.A.shape[0] == 1 and el.C.shape[0] == 1 and el.J.shape[0] == 1


def _converged(new, old) -> bool:
    scale = np.max(np.abs(old))
    return bool(np.max(np.abs(new - old)) <= _STEADY_RTOL * max(scale, 1e-300))


def _linear_recurrence(v: np.ndarray, K: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``y[j] = sum_{s <= j} K^(j - s) v[s]`` for a constant ``K``: the solution of ``y[j] = K y[j-1] + v[j]``.

    Doubling (Hillis-Steele, one matrix product per level, ``O(L log L)`` work in ``O(log L)`` numpy calls)
    when each step holds few vectors; a loop over the steps, each one product over the whole batch
    (``O(L)`` work), when a batch of sequences already fills every call. ``out`` (which may be ``v``
    itself) receives the result instead of a new array.
    """
    if out is None:
        y = np.array(v, copy=True)
    else:
        y = out
        if out is not v:
            y[...] = v
    L = y.shape[0]
    if int(np.prod(y.shape[1:-1], dtype=np.int64)) >= _BATCH_LOOP:
        for j in range(1, L):
            y[j] += la.mv(K, y[j - 1])
        return y
    P = K
    d = 1
    while d < L:
        shifted = la.mv(P, y[:-d])
        y[d:] += shifted
        P = P @ P
        d *= 2
    return y


def _stable(K) -> bool:
    return bool(np.all(np.max(np.abs(np.linalg.eigvals(K)), axis=-1) < 1.0 - 1e-9))


def _batch_shapes(el: Elements, head: Gaussian):
    """The batch shapes of the vectors (``b``, ``eta``, the head's mean) and of the matrices (``A``, ``C``,
    ``J``, the head's covariance) of a chain's elements."""
    bs = np.broadcast_shapes(el.b.shape[1:-1], el.eta.shape[1:-1], np.shape(head.mean)[:-1])
    bc = np.broadcast_shapes(el.A.shape[1:-2], el.C.shape[1:-2], el.J.shape[1:-2], np.shape(head.cov)[:-2])
    return bs, bc


def _data_batch(el: Elements, head: Gaussian) -> int:
    """How many vectors share each step's matrices: the size of the batch axes that only the data (the
    vectors of the elements and of the head) carry, 1 for a single sequence."""
    return _per_matrix(*_batch_shapes(el, head))


def _per_matrix(bs: tuple, bc: tuple) -> int:
    """How many vectors of batch shape ``bs`` share each matrix of batch shape ``bc``."""
    return int(np.prod(bs, dtype=np.int64)) // max(1, int(np.prod(bc, dtype=np.int64)))


def steady_state(el: Elements, head: Gaussian, tail: Gaussian, smooth: bool = True):
    """Forward messages (and smoothed marginals and RTS gains) of a chain whose sections' matrices do not
    change: the covariance recursion is iterated until it reaches its fixed point, after which the means
    follow a linear recurrence with constant matrices, solved by doubling. Returns None when the covariances
    do not settle within the budget or the recurrence is not stable (then the general scans run).

    When a batch of data sequences shares the matrices (:func:`_data_batch` at least ``_BATCH_LOOP``), the
    covariance recursion may run the whole chain without settling: its matrices are computed once for
    the batch and every mean recurrence loops over the steps with the batch in each product (``O(T)``
    work, against the scans' ``O(T)`` work on the vectors with twice the products).

    The forward messages and the RTS gains come back as functions that build the per-step arrays when
    first asked for: a smoother that reads only the marginals never holds them (memory ~ the output)."""
    from .rules.equality import product

    T = len(el)
    A, Ce, J = el.A[0], el.C[0], el.J[0]
    n = A.shape[-1]
    I = np.eye(n)
    # of the means, and of the covariances: data axes (a batch of sequences through one model) leave them
    bs, bc = _batch_shapes(el, head)
    # a batch of data sequences: the matrices' recursion is cheap next to the batch's
    whole = _per_matrix(bs, bc) >= _BATCH_LOOP
    bs = np.broadcast_shapes(bs, bc)
    b_e = el.full(el.b)
    eta = el.full(el.eta)
    c_e = el.full(el.c)
    At = la.T(A)
    # ---- the covariance recursion C_{t+1} = A (I + C_t J)^-1 C_t A' + Ce until its fixed point
    Cs, Ms, Ks, lds = [], [], [], []
    C = np.broadcast_to(head.cov, bc + (n, n))
    k = None
    budget = T if whole else min(_TRANSIENT_BUDGET, max(32, T // 8))  # beyond it the scans are cheaper
    for t in range(min(T, budget)):
        S = I + C @ J
        M = la.sym(la.solve(S, C, "matrix I + C J"))  # (I + C J)^-1 C
        K = la.T(la.solve(la.T(S), np.broadcast_to(At, S.shape), "matrix I + C J"))  # A S^-1
        Cs.append(C)
        Ms.append(M)
        Ks.append(K)
        lds.append(la.slogdet(S)[1])
        C_next = la.sym(A @ M @ At + Ce)
        if _converged(C_next, C):
            k = t
            break
        C = C_next
    if k is None:
        if not whole:
            return None
        k = T  # every step is transient
    if k < T and not _stable(Ks[k]):
        return None
    # per-step matrices: transient then constant
    last = min(k, len(Ms) - 1)
    kk = min(k, T)  # steps 0..kk-1 have their own matrices, steps kk..T-1 share the fixed point's
    Mc, Kc, ldc = Ms[last], Ks[last], lds[last]

    def steps(lst, const, count):
        """Per-step matrices for ``count`` steps: the transient ones, then the constant one broadcast."""
        part = [np.broadcast_to(x, np.shape(const)) for x in lst[: min(kk, count)]]
        head_part = np.stack(part) if part else np.zeros((0,) + np.shape(const))
        rest = count - head_part.shape[0]
        return np.concatenate([head_part, np.broadcast_to(const, (rest,) + np.shape(const))]) if rest else head_part

    Cc = la.sym(A @ Mc @ At + Ce)
    def C_at(t):  # the forward covariance on x[t]: transient, then the fixed point, then one more step
        return Cs[t] if t < kk else (Cs[last] if t < T else Cc)

    def full_C():  # all of them, (T + 1, ..., n, n): built only when asked for (the filter's read-out)
        return np.concatenate([steps(Cs, Cs[last], T), np.broadcast_to(Cc, (1,) + Cc.shape)])
    # ---- means: b_{t+1} = K_t b_t + A M_t eta_t + b_e[t] (matrix-vector products; constant part in one go)
    u = np.empty((T,) + bs + (n,))
    if kk:
        u[:kk] = la.mv(A, la.mv(steps(Ms, Mc, kk), eta[:kk])) + b_e[:kk]
    if kk < T:
        u[kk:] = la.mv(A @ Mc, eta[kk:]) + b_e[kk:]
    b = np.zeros((T + 1,) + bs + (n,))
    b[0] = np.broadcast_to(head.mean, bs + (n,))
    for t in range(kk):
        b[t + 1] = la.mv(Ks[t], b[t]) + u[t]
    if kk < T:
        b[kk:] = _linear_recurrence(np.concatenate([b[kk][None], u[kk:]]), Kc)
    # ---- log scales: c_{t+1} = c_t + delta_t
    bt = b[:T]
    Jb = la.mv(J, bt)
    r = eta - Jb
    Mr = np.empty_like(r)
    ld = np.empty((T,) + bc)
    if kk:
        Mr[:kk] = la.mv(steps(Ms, Mc, kk), r[:kk])
        ld[:kk] = np.stack(lds[:kk])
    if kk < T:
        Mr[kk:] = la.mv(Mc, r[kk:])
        ld[kk:] = ldc
    delta = c_e + _scale_term(ld, bt, eta, Jb, r, Mr)
    c0 = np.broadcast_to(head.log_scale, bs)
    c = np.concatenate([c0[None], c0[None] + np.cumsum(delta, axis=0)])
    del Jb, r, ld, delta  # the smoother below needs memory more than these

    def forward():
        return Gaussian("moments", b, full_C(), c)

    def filtered_inner():  # x[t] after its own section's evidence, t < T: M_t and b_t + M_t (eta_t - J b_t)
        mean = np.empty((T,) + bs + (n,))
        for lo, hi, M in ((0, kk, steps(Ms, Mc, kk) if kk else None), (kk, T, Mc)):
            if hi > lo:
                bt_ = b[lo:hi]
                mean[lo:hi] = bt_ + la.mv(M, eta[lo:hi] - la.mv(J, bt_))
        return Gaussian("moments", mean, steps(Ms, Mc, T), None)

    if not smooth:
        return forward, None, None, filtered_inner
    # ---- RTS: E_t = M_t A' C_{t+1}^-1, constant once the forward covariances are; smoothed by doubling
    nE = min(kk + 1, T)  # gains of steps 0..nE-1 computed one by one, the rest equal the last of them
    Cn = np.stack([np.broadcast_to(C_at(t), np.shape(Cs[last])) for t in range(1, nE + 1)])
    try:
        la.chol(Cn, "predicted covariance")
    except FGraphError:
        return None
    Mh = steps(Ms, Mc, nE)
    AMh = A @ Mh
    Eh = la.T(la.solve(Cn, AMh, "predicted covariance"))
    Lh = la.sym(Mh - Eh @ Cn @ la.T(Eh))
    Ec, Lc = Eh[-1], Lh[-1]
    # filtered means (I + C J)^-1 (b + C eta) = b + M (eta - J b) = b + M r, and g_t = filtered - E_t b_{t+1}
    g = Mr  # g_t is computed in place of M r (the filtered means minus the predicted ones)
    g += bt
    g[:nE] -= la.mv(Eh, b[1:nE + 1])
    if nE < T:
        g[nE:] -= la.mv(Ec, b[nE + 1:])
    lastm = product(Gaussian("moments", b[T], C_at(T), c[T]), tail).to("moments")
    bv = np.broadcast_shapes(bc, np.shape(lastm.cov)[:-2])
    Vs = np.zeros((T + 1,) + bv + (n, n))
    ms = np.zeros((T + 1,) + bs + (n,))
    Vs[T] = np.broadcast_to(lastm.cov, bv + (n, n))
    ms[T] = np.broadcast_to(lastm.mean, bs + (n,))
    # covariances backward: V_s[t] = E V_s[t+1] E' + L, to its fixed point, then constant, then the transient
    t = T - 1
    while t >= nE:
        Vs[t] = la.sym(Ec @ Vs[t + 1] @ la.T(Ec) + Lc)
        if t > nE and _converged(Vs[t], Vs[t + 1]):
            Vs[nE:t] = Vs[t]
            t = nE - 1
            break
        t -= 1
        if T - 1 - t > budget + 1:
            return None
    for s_ in range(min(t, nE - 1), -1, -1):
        Vs[s_] = la.sym(Eh[s_] @ Vs[s_ + 1] @ la.T(Eh[s_]) + Lh[s_])
    # means backward: m_s[t] = E_t m_s[t+1] + g_t, constant E on [nE, T-1]
    if nE < T:
        if not _stable(Ec):
            return None
        back = ms[nE:][::-1]  # ms[T], ms[T-1], ..., ms[nE] (a view): the recurrence runs in place
        back[1:] = g[nE:][::-1]
        _linear_recurrence(back, Ec, out=back)
    for s_ in range(nE - 1, -1, -1):
        ms[s_] = la.mv(Eh[s_], ms[s_ + 1]) + g[s_]

    def gains():  # per-step RTS elements, built only when asked for (cross-covariances, sampling)
        E = np.concatenate([Eh, np.broadcast_to(Ec, (T - nE,) + Ec.shape)]) if nE < T else Eh
        L = np.concatenate([Lh, np.broadcast_to(Lc, (T - nE,) + Lc.shape)]) if nE < T else Lh
        return E, g, L

    marg = Gaussian("moments", ms, Vs, None)
    return forward, marg, gains, filtered_inner
