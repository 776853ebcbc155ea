"""Time-invariant sections: when the sections' matrices do not change along the chain (only their data
do), the covariance recursion runs to its fixed point and the means follow linear recurrences with
constant matrices (:func:`steady_state`)."""

from __future__ import annotations

import numpy as np

from fgraph import linalg as la
from fgraph.exceptions import FGraphError
from fgraph.messages.gaussian import Gaussian
from fgraph.messages.products import product

from fgraph.scan.elements import Elements, _scale_term
from fgraph.scan.scans import _BATCH_LOOP


_STEADY_RTOL = 1e-13
_TRANSIENT_BUDGET = 1024
_RATE_SPAN = 8  # steps over which the recursion's rate of contraction is measured


def transient_budget(T: int) -> int:
    """The covariance steps the steady state spends before the scans would have been cheaper."""
    return min(T, _TRANSIENT_BUDGET, max(32, T // 8))


def _converged(new, old) -> bool:
    return _change(new, old) <= _STEADY_RTOL


def _change(new, old) -> float:
    """The largest change of the covariances, relative to their size."""
    return float(np.max(np.abs(new - old))) / max(float(np.max(np.abs(old))), 1e-300)


def _too_slow(changes: list, budget: int) -> bool:
    """Whether the covariance recursion, contracting as its last :data:`_RATE_SPAN` steps did, would reach
    :data:`_STEADY_RTOL` only after its budget of steps: then the scans run at once instead of after the
    whole budget. The rate is read from the second span of steps on (the first ones are transient), and a
    recursion that is not yet contracting is given its budget."""
    t = len(changes)
    if t < 2 * _RATE_SPAN or changes[-1 - _RATE_SPAN] <= 0.0:
        return False
    rate = (changes[-1] / changes[-1 - _RATE_SPAN]) ** (1.0 / _RATE_SPAN)
    if not 0.0 < rate < 1.0:  # (settled exactly, or not contracting)
        return False
    return t + np.log(_STEADY_RTOL / changes[-1]) / np.log(rate) > budget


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
    Cs, Ms, Ks, lds, changes = [], [], [], [], []
    C = np.broadcast_to(head.cov, bc + (n, n))
    k = None
    budget = T if whole else transient_budget(T)
    for t in range(min(T, budget)):
        S = I + C @ J
        M = la.sym(la.solve(S, C, "matrix I + C J"))  # (I + C J)^-1 C
        K = la.T(la.solve(la.T(S), np.broadcast_to(At, S.shape), "matrix I + C J"))  # A S^-1
        Cs.append(C)
        Ms.append(M)
        Ks.append(K)
        lds.append(la.slogdet(S)[1])
        C_next = la.sym(A @ M @ At + Ce)
        changes.append(_change(C_next, C))
        if changes[-1] <= _STEADY_RTOL:
            k = t
            break
        if not whole and _too_slow(changes, budget):
            return None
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

    def forward(index: slice | None = None):
        """The forward messages on ``x[0..T]``, or on ``x[index]`` alone (without building the rest)."""
        if index is None:
            return Gaussian("moments", b, full_C(), c)
        ts = np.arange(T + 1)[index]
        C = np.empty((len(ts),) + np.broadcast_shapes(np.shape(Cs[last]), np.shape(Cc)))
        for i in np.flatnonzero(ts < kk):  # the transient steps' own covariances
            C[i] = Cs[ts[i]]
        C[(ts >= kk) & (ts < T)] = Cs[last]
        C[ts == T] = Cc
        return Gaussian("moments", b[index], C, c[index])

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
