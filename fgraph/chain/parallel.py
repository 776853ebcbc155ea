"""Time-parallel chains: sections as elements of an associative operator, combined by a parallel-prefix scan.

:func:`run_parallel` turns the sections into elements (:mod:`fgraph.chain.sections`; the element form and
the operator: :mod:`fgraph.chain.elements`) and scans them from the head and into the tail
(:mod:`fgraph.chain.carry`), or runs the sequential sweep where they do not fit the element form.

How a scan runs is chosen from the shapes, to spend numpy calls where they pay:

* short chains (``_SHORT_SCAN``) with narrow carries (``_SHORT_DIM``): doubling (Hillis-Steele), fewest
  calls, ``O(T log T)`` work; otherwise the work-efficient odd-even scan. The forward messages from the
  head and the backward ones into the tail need only the complete products, so a short scan splits into
  a doubling of the matrix half of the elements and one of the affine maps the vectors then obey
  (:func:`~fgraph.chain.carry._prefix_split`, :func:`~fgraph.chain.carry._suffix_split`: half the calls);
* sections whose matrices do not change: every product not yet complete at a doubling level spans as
  many sections as the others, so all share one set of matrices (:func:`~fgraph.chain.carry._complete_shared`
  in the split scans, :func:`~fgraph.chain.scans._shared_doubling` for long or wide chains: ``O(T)`` matrix
  work in ``O(log T)`` calls);
* every step holding a batch of at least ``_BATCH_LOOP`` problems: a sweep along the chain, one combine
  per step over the whole batch (``O(T)`` work; the batch already fills each call);
* sections whose matrices do not change (only their data do): the covariance recursion runs to its fixed
  point and the means follow linear recurrences (:func:`~fgraph.chain.steady.steady_state`); a batch of data
  sequences through the same matrices takes this path even when the covariances never settle;
* a filter or smoother of more than two blocks (``_BLOCK``) of sections whose matrices change: block by
  block (:func:`_run_blocked`), the forward scan from each block's end, then the RTS scan back from each
  block's first marginal, so that its memory is what it returns plus one block's work (the elements of a
  block are computed twice);
* element products that grow past ``_GROWTH_LIMIT`` (unstable transitions over long spans): the
  sequential sweep instead, reported in ``ChainPosterior.fallback``.
"""

from __future__ import annotations

import functools

import numpy as np

from fgraph.exceptions import FGraphError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.nodes import covariance_status
from fgraph.messages.products import product

from .carry import prefix_from, suffix_to
from .elements import Elements, _constant
from .posterior import ChainPosterior
from .scans import _BATCH_LOOP, _affine, _step_aligned, _suffix
from .schedule import _head_message, _tail_message
from .sections import _rts_marginals, _rts_sequence, _rts_with_filtered, _section_schedules, section_elements
from .sequential import _run_sequential
from .steady import _data_batch, steady_state

__all__ = ["run_parallel", "supports_parallel"]


_GROWTH_LIMIT = 1e4
_BLOCK = 4096  # sections per block when a long chain whose matrices change is smoothed block by block


def supports_parallel(chain, sched) -> bool:
    """Whether the chain's sections fit the element form (decided from the section schedules)."""
    try:
        bwd, fwd = _section_schedules(chain, sched)
    except FGraphError:
        return False
    b, f = bwd.entries[-1], fwd.entries[-1]
    return ((b.form == "canonical" or b.status == "definite") and (f.form == "moments" or f.status == "definite")
            and sched.backward == "canonical")


def run_parallel(chain, sched, smooth: bool = True, forward: bool = True, scales: bool = True):
    """Forward and backward messages on every carry edge by prefix and suffix scans (``forward=False``: the
    backward messages only, by the suffix scan alone; ``scales=False``: a backward-only run skips the
    messages' log-scales, which then are None)."""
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
    if covariance_status(el.J) == "definite" and covariance_status(tail.precision) == "definite":
        return "definite"
    return None


def _sequential_instead(chain, sched, smooth: bool, growth: float, forward: bool = True):
    """The sequential sweep, for a chain whose element products grow past what the scan resolves."""
    post = _run_sequential(chain, sched, smooth=smooth, forward=forward)
    post.fallback = (f"element products grew to {growth:.3g} (limit {_GROWTH_LIMIT:g}): unstable transitions "
                     "over long spans; ran sequentially to keep the sequential schedule's accuracy")
    return post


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
