"""A chain's sections as scan elements (:func:`section_elements`, from two batched runs of the section's
schedules), and what the elements and the forward messages give: the filtered messages (:func:`filtered`),
the Rauch-Tung-Striebel elements (:func:`rts_gains`) and the smoothed marginals by their scan."""

from __future__ import annotations

import numpy as np

from fgraph import linalg as la
from fgraph.exceptions import FGraphError
from fgraph.messages.gaussian import Gaussian
from fgraph.messages.products import product, product_mixed
from fgraph.inference.schedule import Inbound, schedule as _schedule

from fgraph.scan.elements import Elements
from .model import batch_shapes, matrices_change
from fgraph.scan.scans import Seq, _affine, _suffix
from .schedule import _run_section

__all__ = ["section_elements"]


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


def section_elements(chain, sched, steps: slice | None = None) -> Elements:
    """The elements of all sections of a chain (``steps``: of the sections ``steps.start`` to
    ``steps.stop - 1``), from two batched runs of the section's schedules."""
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
    bare = None if _offsets_within_matrices(chain) else {k: node.without_offsets() for k, node in nodes.items()}
    if bare is not None and all(v is not None for v in bare.values()) and not _constant_offsets(nodes, bare):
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
        # offsets that do not vary, or vary only where the matrices do (or nodes the engine cannot strip of
        # them): one run, the probes at 0 and the unit vectors, which differ in their means only (covariance
        # work is done once, not per probe)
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


def _offsets_within_matrices(chain) -> bool:
    """Whether the section's matrices change along the chain and its offsets carry no axis the matrices
    lack (no batch of data sequences through shared matrices): the linear part then has every axis of the
    offsets anyway, and one run gives it with the offsets (:func:`section_elements`)."""
    vec, mat = batch_shapes(chain)
    return vec == mat and matrices_change(chain)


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
    T = len(el)
    return product_mixed(Gaussian("moments", fwd.mean[:T], fwd.cov[:T], None),
                         Gaussian("canonical", el.full(el.eta), el.full(el.J), None))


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


def _rts_marginals(el: Elements, fwd: Gaussian, tail: Gaussian, here: Gaussian | None = None):
    """Smoothed marginals on the carry edges by a scan of Rauch-Tung-Striebel elements (matrix products
    only, Särkkä and García-Fernández 2021, Lemma 10), or None when a predicted covariance is singular (then
    the information-form suffix scan is used). Also returns the RTS elements, the filtered messages and
    the moment-form product of the last forward message with the tail's (scale included)."""
    gains, here = _rts_with_filtered(el, fwd, here)
    if gains is None:
        return None, None, None, None
    T = len(el)
    last = product(fwd[T], tail).to("moments")

    seq = _rts_sequence(gains, last.mean, last.cov)
    gains = tuple(x[:T] for x in seq.f)  # views: the RTS elements are kept once, not twice
    out = _suffix(seq, _affine)
    return Gaussian("moments", out.f[1], out.f[2], None), gains, here, last
