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
"""

from __future__ import annotations

import numpy as np

from . import _linalg as la
from .exceptions import FGraphError
from .gaussian import Gaussian
from .schedule import Inbound, schedule as _schedule

__all__ = ["Elements", "combine", "prefix_scan", "suffix_scan", "section_elements", "run_parallel",
           "supports_parallel"]


class Elements:
    """A sequence of ``N`` elements ``(A, b, C, eta, J, c)``, stored with a leading axis over the sequence.

    A field whose leading axis has length 1 is the same for every element (a section whose matrices do not
    change along the chain): the scan then does that part of the work once instead of ``N`` times.
    """

    __slots__ = ("A", "b", "C", "eta", "J", "c", "N")

    def __init__(self, A, b, C, eta, J, c, N=None):
        self.A, self.b, self.C, self.eta, self.J, self.c = A, b, C, eta, J, c
        self.N = max(x.shape[0] for x in (A, b, C, eta, J, c)) if N is None else N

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
    def concat(parts) -> "Elements":
        cols = []
        for k in range(6):
            cols.append(np.concatenate([p.full(p.fields()[k]) for p in parts]))
        return Elements(*cols, N=sum(p.N for p in parts))

    def interleave(self, other: "Elements") -> "Elements":
        """``self[0], other[0], self[1], other[1], ...`` (``self`` may be one longer)."""
        out = []
        for a, b in zip(self.fields(), other.fields()):
            shape = np.broadcast_shapes(a.shape[1:], b.shape[1:])
            res = np.empty((self.N + other.N,) + shape)
            res[0::2] = a
            res[1::2] = b
            out.append(res)
        return Elements(*out, N=self.N + other.N)


def combine(e1: Elements, e2: Elements, *, source: bool = False, sink: bool = False) -> Elements:
    """``e1`` followed by ``e2`` (elementwise along the leading axis).

    One linear solve with ``S = I + C1 J2`` serves every term: ``S^-T = I - J2 S^-1 C1`` (Woodbury) and
    ``S^-T J2 = J2 S^-1`` (push-through) give the information half from the same solution. ``source``
    says ``e1`` has ``A = 0`` (a prefix that starts at the head: only ``b, C, c`` remain), ``sink`` says ``e2``
    has ``A = 0, b = 0, C = 0`` (a suffix that ends at the tail: only ``eta, J, c`` remain).
    """
    n = e1.C.shape[-1]
    C1, J2 = e1.C, e2.J
    S = np.eye(n) + C1 @ J2
    what = "matrix I + C J (combining chain elements)"
    v = e1.b + la.mv(C1, e2.eta)
    if source:
        X = la.solve(S, np.concatenate([C1, v[..., None]], axis=-1), what)
        SiC1, Siv = X[..., :n], X[..., n]
        SiA1 = None
    else:
        X = la.solve(S, np.concatenate([e1.A, C1, v[..., None]], axis=-1), what)
        SiA1, SiC1, Siv = X[..., :n], X[..., n:2 * n], X[..., 2 * n]
    r = e2.eta - la.mv(J2, e1.b)
    Pr = la.mv(SiC1, r)
    c = (e1.c + e2.c - 0.5 * np.linalg.slogdet(S)[1] - 0.5 * la.quad(e1.b, J2) + np.sum(e2.eta * e1.b, -1)
         + 0.5 * np.sum(r * Pr, -1))
    if sink:
        eta = la.mv(la.T(e1.A), r - la.mv(J2, Pr)) + e1.eta
        J = la.sym(la.T(e1.A) @ J2 @ SiA1 + e1.J)
        zero = np.zeros((1,) + J.shape[1:])
        return Elements(zero, np.zeros((1,) + eta.shape[1:]), zero, eta, J, c, N=max(len(e1), len(e2)))
    A2 = e2.A
    b = la.mv(A2, Siv) + e2.b
    C = la.sym(A2 @ SiC1 @ la.T(A2) + e2.C)
    N = max(len(e1), len(e2))
    if source:
        zero = np.zeros((1,) + C.shape[1:])
        return Elements(zero, b, C, np.zeros((1,) + b.shape[1:]), zero, c, N=N)
    A = A2 @ SiA1
    eta = la.mv(la.T(e1.A), r - la.mv(J2, Pr)) + e1.eta
    J = la.sym(la.T(e1.A) @ J2 @ SiA1 + e1.J)
    return Elements(A, b, C, eta, J, c, N=N)


def prefix_scan(e: Elements, *, source: bool = False) -> Elements:
    """Inclusive prefix products ``e[0] * ... * e[k]`` for every ``k`` (work-efficient odd-even scan).

    With ``source``, ``e[0]`` has ``A = 0`` (the head), so every prefix does.
    """
    N = len(e)
    if N == 1:
        return e
    even, odd = e.take(slice(0, None, 2)), e.take(slice(1, None, 2))
    m = len(odd)
    if source:  # the first pair starts at the head, the others are ordinary
        first = combine(even.take(slice(0, 1)), odd.take(slice(0, 1)), source=True)
        pairs = first if m == 1 else Elements.concat(
            [first, combine(even.take(slice(1, m)), odd.take(slice(1, m)))])
    else:
        pairs = combine(even.take(slice(0, m)), odd)
    scanned = prefix_scan(pairs, source=source)  # prefixes ending at the odd positions
    if len(even) > 1:
        rest = combine(scanned.take(slice(0, len(even) - 1)), even.take(slice(1, None)), source=source)
        evens = Elements.concat([even.take(slice(0, 1)), rest])
    else:
        evens = even
    return evens.interleave(scanned)


def suffix_scan(e: Elements, *, sink: bool = False) -> Elements:
    """Inclusive suffix products ``e[k] * ... * e[N-1]`` for every ``k``.

    With ``sink``, ``e[N-1]`` has ``A = 0, b = 0, C = 0`` (the tail), so every suffix does.
    """
    if len(e) == 1:
        return e
    return _suffix_rev(e.take(slice(None, None, -1)), sink).take(slice(None, None, -1))


def _suffix_rev(r: Elements, sink: bool) -> Elements:
    """Prefix products of the reversed sequence ``r`` with the operator's arguments swapped."""
    N = len(r)
    if N == 1:
        return r
    even, odd = r.take(slice(0, None, 2)), r.take(slice(1, None, 2))
    m = len(odd)
    if sink:
        first = combine(odd.take(slice(0, 1)), even.take(slice(0, 1)), sink=True)
        pairs = first if m == 1 else Elements.concat(
            [first, combine(odd.take(slice(1, m)), even.take(slice(1, m)))])
    else:
        pairs = combine(odd, even.take(slice(0, m)))
    scanned = _suffix_rev(pairs, sink)
    if len(even) > 1:
        rest = combine(even.take(slice(1, None)), scanned.take(slice(0, len(even) - 1)), sink=sink)
        evens = Elements.concat([even.take(slice(0, 1)), rest])
    else:
        evens = even
    return evens.interleave(scanned)


# --------------------------------------------------------------------------- chains
def _inner_end(g, edge):
    (end,) = g.edges[edge].ends
    return end


def _section_schedules(chain, sched):
    """The two extraction schedules on one section (cached on the chain schedule)."""
    cache = sched.__dict__.setdefault("_scan", {})
    if not cache:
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


def section_elements(chain, sched) -> Elements:
    """The elements of all sections of a chain, from two batched runs of the section's schedules."""
    from .chain import _run_section

    bwd, fwd = _section_schedules(chain, sched)
    sec = chain.section
    cin, cout = chain.carry
    n = chain.dim
    T = chain.length
    nodes = dict(sec.nodes)  # per-step parameters carry the leading axis over sections
    vague = Gaussian.vague(n)
    mb = _run_section(bwd, nodes, {cout: vague})[bwd.entries[-1].message].to("canonical")
    lead = (1,) * (1 + chain.batch_ndim)  # the step axis and the batch axes
    probes = np.concatenate([np.zeros((1, n)), np.eye(n)]).reshape((n + 1,) + lead + (n,))
    # the probes differ in their means only: covariance work is done once per section, not per probe
    probe = Gaussian("moments", probes, np.zeros((n, n)), np.zeros((n + 1,) + lead))
    mf = _run_section(fwd, nodes, {cin: probe})[fwd.entries[-1].message].to("moments")
    mean = mf.mean  # (n + 1, T or 1, ...)
    b = mean[0]
    A = np.moveaxis(mean[1:] - b[None], 0, -1)  # column i is the response to unit vector i
    cov = mf.cov
    C = cov[0] if cov.ndim == mean.ndim + 1 and cov.shape[0] == n + 1 and n + 1 > 1 and cov.shape[0] != T else cov
    C = _lead(C, T)
    eta, J = _lead(mb.xi, T), _lead(mb.precision, T)
    c = _lead(np.asarray(mb.log_scale if mb.log_scale is not None else 0.0), T, vector=False)
    return Elements(_lead(A, T), _lead(b, T), C, eta, J, c, N=T)


def _lead(x, T, vector=None):
    """Give ``x`` a leading axis over the sections: kept at length 1 where ``x`` does not depend on it."""
    x = np.asarray(x)
    return x if x.ndim and x.shape[0] in (1, T) and _has_time_axis(x, T) else x[None]


def _has_time_axis(x, T):
    return x.shape[0] == T or x.shape[0] == 1


def run_parallel(chain, sched):
    """Forward and backward messages on every carry edge by prefix and suffix scans."""
    from .chain import ChainPosterior, _head_message, _tail_message

    if not supports_parallel(chain, sched):
        from .chain import _run_sequential

        return _run_sequential(chain, sched)
    n = chain.dim
    el = section_elements(chain, sched)
    bs = el.b.shape[1:-1]
    head = _head_message(chain, sched)
    tail = _tail_message(chain, sched)
    try:
        head = head.to("moments")
        tail = tail.to("canonical")
    except FGraphError:
        from .chain import _run_sequential

        return _run_sequential(chain, sched)
    zero_nn = np.zeros(bs + (n, n))
    zero_n = np.zeros(bs + (n,))
    hb = np.broadcast_to(head.mean, bs + (n,))
    hC = np.broadcast_to(head.cov, bs + (n, n))
    hc = np.broadcast_to(head.log_scale, bs)
    e_head = Elements(zero_nn[None], hb[None], hC[None], zero_n[None], zero_nn[None], hc[None])
    e_tail = Elements(zero_nn[None], zero_n[None], zero_nn[None], np.broadcast_to(tail.xi, bs + (n,))[None],
                      np.broadcast_to(tail.precision, bs + (n, n))[None], np.broadcast_to(tail.log_scale, bs)[None])
    pre = prefix_scan(Elements.concat([e_head, el]), source=True)  # head e_0 .. e_{t-1}: forward on x[t]
    fwd = Gaussian("moments", pre.b, pre.C, pre.c)
    marg = _rts_marginals(el, fwd, tail)
    if marg is not None:
        return ChainPosterior(chain, sched, fwd, None, "parallel", tail=tail, marginals=marg)
    suf = suffix_scan(Elements.concat([el, e_tail]), sink=True)  # e_t .. e_{T-1} tail: backward on x[t]
    bwd = Gaussian("canonical", suf.eta, suf.J, suf.c)
    return ChainPosterior(chain, sched, fwd, bwd, "parallel", tail=tail)


def _rts_marginals(el: Elements, fwd: Gaussian, tail: Gaussian):
    """Smoothed marginals on the carry edges by a scan of Rauch-Tung-Striebel elements (matrix products
    only, Särkkä and García-Fernández 2021, Lemma 10), or None when a predicted covariance is singular (then
    the information-form suffix scan is used)."""
    from .rules.equality import product, product_mixed

    T = len(el)
    Vf, mf = fwd.cov, fwd.mean
    Vnext = Vf[1:]
    try:
        la.chol(Vnext, "predicted covariance")
    except FGraphError:
        return None
    # the state after its own section's evidence, and the section's transition
    here = product_mixed(Gaussian("moments", mf[:T], Vf[:T], None),
                         Gaussian("canonical", el.full(el.eta), el.full(el.J), None))
    A = el.A
    AV = A @ here.cov
    E = la.T(la.solve(Vnext, AV, "predicted covariance"))  # V~ A' V_pred^-1
    g = here.mean - la.mv(E, mf[1:])
    L = la.sym(here.cov - E @ AV)
    last = product(fwd[T], tail)
    last = last if last.form == "moments" else last.to("moments")
    n = mf.shape[-1]
    bs = mf.shape[1:-1]
    term = Seq(np.zeros((1,) + bs + (n, n)), last.mean[None], last.cov[None])
    out = _suffix(Seq.concat([Seq(E, g, L), term]), _affine)
    return Gaussian("moments", out.f[1], out.f[2], None)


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

    @staticmethod
    def concat(parts):
        return Seq(*(np.concatenate([np.broadcast_to(p.f[k], (p.N,) + p.f[k].shape[1:]) for p in parts])
                     for k in range(len(parts[0].f))), N=sum(p.N for p in parts))

    def interleave(self, other):
        out = []
        for a, b in zip(self.f, other.f):
            res = np.empty((self.N + other.N,) + np.broadcast_shapes(a.shape[1:], b.shape[1:]))
            res[0::2], res[1::2] = a, b
            out.append(res)
        return Seq(*out, N=self.N + other.N)


def _affine(a: Seq, b: Seq) -> Seq:
    """``x = E1 (E2 y + g2 + w2) + g1 + w1``: ``(E1 E2, E1 g2 + g1, E1 L2 E1' + L1)``."""
    E1, g1, L1 = a.f
    E2, g2, L2 = b.f
    return Seq(E1 @ E2, la.mv(E1, g2) + g1, la.sym(E1 @ L2 @ la.T(E1) + L1), N=max(a.N, b.N))


def _suffix(e: Seq, op) -> Seq:
    """Inclusive suffix products ``e[k] o ... o e[N-1]`` (odd-even scan on the reversed sequence)."""
    if len(e) == 1:
        return e

    def rec(r):
        if len(r) == 1:
            return r
        even, odd = r.take(slice(0, None, 2)), r.take(slice(1, None, 2))
        m = len(odd)
        pairs = op(odd, even.take(slice(0, m)))
        scanned = rec(pairs)
        if len(even) > 1:
            evens = Seq.concat([even.take(slice(0, 1)), op(even.take(slice(1, None)),
                                                           scanned.take(slice(0, len(even) - 1)))])
        else:
            evens = even
        return evens.interleave(scanned)

    return rec(e.take(slice(None, None, -1))).take(slice(None, None, -1))
