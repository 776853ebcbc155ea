"""Scans: inclusive prefix and suffix products of a sequence of elements
(:class:`~fgraph.scan.elements.Elements`) or of affine maps (:class:`Seq`), by doubling (Hillis-Steele), by
the work-efficient odd-even scan or by a sweep along the sequence; and :func:`affine_recurrence`, the states
of a linear recurrence at once.

Which one runs is chosen from the shapes (see :mod:`fgraph.chain.parallel`): short sequences
(``_SHORT_SCAN``) of narrow blocks (``_SHORT_DIM``) double, steps that hold a batch of at least
``_BATCH_LOOP`` problems are swept, the others take the odd-even scan.
"""

from __future__ import annotations

import math

import numpy as np

from fgraph import linalg as la

from .elements import _CORES, _SINK_ZERO, _SOURCE_ZERO, Elements, _cat, _interleave, _zero_block, combine

__all__ = ["prefix_scan", "suffix_scan", "affine_recurrence"]


_SHORT_SCAN = 256  # up to this length the scans double (fewer, larger numpy calls) instead of odd-even,
_SHORT_DIM = 6  # for carry edges up to this dimension: beyond it the doubling's N log N work costs more
_BATCH_LOOP = 32  # vectors per step from which a recurrence loops over the steps instead of doubling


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
