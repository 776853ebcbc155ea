"""The scans from the head and into the tail: :func:`prefix_from` gives the forward messages on every carry
edge, :func:`suffix_to` the backward ones, each by the cheapest scan the elements allow (a matrix scan and
an affine one for short narrow chains, one set of matrices for sections that do not change, homogeneous
coordinates for sections that are all the same)."""

from __future__ import annotations

import numpy as np

from fgraph import linalg as la
from fgraph.messages.gaussian import Gaussian

from .elements import _CORES, _NO_SCALE, _SINK_ZERO, _SOURCE_ZERO, _WHAT, Elements, _constant, _eye, _growth
from .elements import _scale_term, _single, _zero_block, combine
from .scans import _BATCH_LOOP, Seq, _doubles, _doubling, _elements_batch, _prefix_odd_even, _shared_doubling
from .scans import _sweep, affine_recurrence, suffix_scan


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
