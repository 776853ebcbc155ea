"""Time-parallel chains: sections as elements of an associative operator, combined by a parallel-prefix scan.

:func:`run_parallel` turns the sections into elements (:mod:`fgraph.chain.sections`; the element form and
the operator: :mod:`fgraph.scan.elements`) and scans them from the head and into the tail
(:mod:`fgraph.scan.carry`), or runs the sequential sweep where they do not fit the element form.

How a scan runs is chosen from the shapes, to spend numpy calls where they pay:

* short chains (``_SHORT_SCAN``) with narrow carries (``_SHORT_DIM``): doubling (Hillis-Steele), fewest
  calls, ``O(T log T)`` work; otherwise the work-efficient odd-even scan. The forward messages from the
  head and the backward ones into the tail need only the complete products, so a short scan splits into
  a doubling of the matrix half of the elements and one of the affine maps the vectors then obey
  (:func:`~fgraph.scan.carry._prefix_split`, :func:`~fgraph.scan.carry._suffix_split`: half the calls);
* sections whose matrices do not change: every product not yet complete at a doubling level spans as
  many sections as the others, so all share one set of matrices (:func:`~fgraph.scan.carry._complete_shared`
  in the split scans, :func:`~fgraph.scan.scans._shared_doubling` for long or wide chains: ``O(T)`` matrix
  work in ``O(log T)`` calls);
* every step holding a batch of at least ``_BATCH_LOOP`` problems: a sweep along the chain, one combine
  per step over the whole batch (``O(T)`` work; the batch already fills each call);
* element products that grow past ``_GROWTH_LIMIT`` (unstable transitions over long spans): the
  sequential sweep instead, reported in the posterior's plan (``post.plan.fallback``).

The run also takes the plan's other two scanning strategies (:mod:`fgraph.chain.plan`): the steady state of
sections whose matrices do not change (:func:`~fgraph.chain.steady.steady_state`), and a filter or smoother
block by block (:func:`_run_blocked`): the forward scan from each block's end, then the RTS scan back from
each block's first marginal, so that its memory is what it returns plus one block's work (the elements of a
block are computed twice).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from fgraph.exceptions import FGraphError, NumericalError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.nodes import covariance_status
from fgraph.messages.products import product

from fgraph.scan.carry import prefix_from, suffix_to
from fgraph.scan.elements import Elements, _constant, sink_element, source_element
from .guard import scan_inaccuracy
from .plan import ChainPlan, _why_not_scan
from .posterior import ChainMessages
from fgraph.scan.scans import _affine, _step_aligned, _suffix
from .schedule import ChainSchedule, _head_message, _tail_message
from .sections import _rts_marginals, _rts_sequence, _rts_with_filtered, section_elements
from .sequential import run_dual, run_sequential
from .steady import steady_state

__all__ = ["run_parallel", "supports_parallel"]


_GROWTH_LIMIT = 1e4
#: Sections per block of the blocked scans that run, in this order, where a scan over the whole chain lost
#: its accuracy: long blocks first (fewer Python steps), then short ones (less cancellation in a combine).
_SHORT_BLOCKS = (256, 32)
#: The largest size, in bytes, of all sections' elements a blocked run keeps (beyond it each block's are
#: computed again: the blocked strategy is also the one for chains too long to hold them).
_KEEP_ELEMENTS = 64 * 2 ** 20


def supports_parallel(chain, sched) -> bool:
    """Whether the chain's sections fit the element form (decided from the section schedules)."""
    return _why_not_scan(chain, sched) is None


def run_parallel(chain, sched, plan: ChainPlan, smooth: bool = True, forward: bool = True,
                 scales: bool = True, keep=()) -> tuple[ChainMessages, ChainPlan, ChainSchedule]:
    """Forward and backward messages on every carry edge by prefix and suffix scans (``forward=False``: the
    backward messages only, by the suffix scan alone; ``scales=False``: a backward-only run skips the
    messages' log-scales, which then are None), by the plan's strategy (``"parallel"``, ``"steady-state"``
    or ``"blocked"``). ``keep``: section messages a backward-only scan keeps from its accuracy check's run
    (:func:`fgraph.chain.guard.backward_mismatch`), where that run covered every section.

    Every scan's messages are checked against the section's own rules (:mod:`fgraph.chain.guard`); where
    they miss them, the sequential sweep runs instead, with dual backward messages where canonical ones were
    asked for (they do not form the large precisions that made the scan lose its accuracy).

    Returns
    -------
    (ChainMessages, ChainPlan, ChainSchedule)
        The messages, the plan as it ran (with its fallback where the run took another strategy) and the
        schedules they were computed with.
    """
    unfit = _why_not_scan(chain, sched)
    if unfit is not None:
        return _instead(chain, sched, plan, unfit, smooth, forward)
    try:
        return _run_scans(chain, sched, plan, smooth, forward, scales, keep)
    except NumericalError as err:  # a combine met a matrix singular to working precision
        return _instead(chain, sched, plan, f"the scan's combines failed: {err}", smooth, forward, accuracy=True)


def _run_scans(chain, sched, plan: ChainPlan, smooth: bool, forward: bool, scales: bool, keep=()):
    n = chain.dim
    head = _head_message(chain, sched) if forward else None
    tail = _tail_message(chain, sched)
    try:
        head = head.to("moments") if forward else None
        tail = tail.to("canonical")
    except FGraphError as err:
        return _instead(chain, sched, plan, f"the head's or tail's message has no element form ({err})", smooth,
                        forward)
    if plan.strategy == "blocked":
        try:
            msgs = _run_blocked(chain, sched, head, tail, plan.block, smooth)
        except _Declined as no:
            if no.sequential:
                return _instead(chain, sched, plan, str(no), smooth, forward)
            plan = plan.instead("parallel", str(no))
        else:
            return _checked(chain, sched, plan, msgs, msgs.forward, None, smooth, forward)
    el = section_elements(chain, sched)
    e_tail = sink_element(tail, n)
    growth = []
    if not forward:  # the backward messages alone
        suf = suffix_to(el, e_tail, growth=growth, scales=scales)
        if max(growth, default=0.0) > _GROWTH_LIMIT:
            return _instead(chain, sched, plan, _grew(max(growth)), smooth, forward)
        bwd = Gaussian("canonical", suf.eta, suf.J, suf.c if scales else None)
        msgs = ChainMessages(backward=bwd, tail=tail, elements=el,
                             backward_status=functools.partial(_suffix_status, el, tail))
        return _checked(chain, sched, plan, msgs, None, bwd, smooth, forward, keep)
    if plan.strategy == "steady-state":
        steady = steady_state(el, head, tail, smooth) if _constant(el) else None
        if steady is not None:
            fwd, marg, gains, filt = steady
            msgs = ChainMessages(forward=fwd, tail=tail, marginals=marg, elements=el, gains=gains,
                                 filtered=filt)
            return _checked(chain, sched, plan, msgs, fwd, None, smooth, forward)
        plan = plan.instead("parallel", "the covariance recursion did not reach its fixed point in time"
                            if _constant(el) else "the section's matrices change along the chain")
    done = []
    pre = prefix_from(source_element(head, n), el, growth=growth, filtered=done)  # forward on x[t]
    if max(growth, default=0.0) > _GROWTH_LIMIT:
        return _instead(chain, sched, plan, _grew(max(growth)), smooth, forward)
    fwd = Gaussian("moments", pre.b, pre.C, pre.c)
    del pre  # its other fields (zero for a prefix from the head) need not live through the smoother
    if not smooth:
        return _checked(chain, sched, plan, ChainMessages(forward=fwd, tail=tail, elements=el), fwd, None,
                        smooth, forward)
    why = scan_inaccuracy(chain, sched, fwd=fwd)  # before the smoother builds on the forward messages
    if why is not None:
        return _instead(chain, sched, plan, why, smooth, forward, accuracy=True, elements=el)
    marg, gains, here, last = _rts_marginals(el, fwd, tail, done[0] if done else None)
    if marg is not None:
        return ChainMessages(forward=fwd, tail=tail, marginals=marg, elements=el, gains=gains,
                             filtered=lambda: here, end=last), plan, sched
    suf = suffix_to(el, e_tail, growth=growth)  # backward on x[t]
    if max(growth, default=0.0) > _GROWTH_LIMIT:
        return _instead(chain, sched, plan, _grew(max(growth)), smooth, forward)
    bwd = Gaussian("canonical", suf.eta, suf.J, suf.c)
    msgs = ChainMessages(forward=fwd, backward=bwd, tail=tail, elements=el)
    return _checked(chain, sched, plan, msgs, None, bwd, smooth, forward)


class _Declined(Exception):
    """A strategy that cannot run this chain, and why; ``sequential``: only the sequential sweep can."""

    def __init__(self, why: str, sequential: bool):
        super().__init__(why)
        self.sequential = sequential


def _grew(growth: float) -> str:
    return (f"element products grew to {growth:.3g} (limit {_GROWTH_LIMIT:g}): unstable transitions over long "
            "spans, which the sequential sweep resolves to its accuracy")


def _checked(chain, sched, plan: ChainPlan, msgs: ChainMessages, fwd, bwd, smooth: bool, forward: bool,
             keep=()):
    """``msgs`` when the scan's messages ``fwd``/``bwd`` pass the accuracy check, else the sequential sweep;
    with the section messages ``keep`` lists that the check computed (:attr:`ChainMessages.kept`)."""
    kept = {} if keep else None
    why = scan_inaccuracy(chain, sched, fwd=fwd, bwd=bwd, keep=keep, kept=kept)
    if why is None:
        return (dataclasses.replace(msgs, kept=kept) if kept else msgs), plan, sched
    return _instead(chain, sched, plan, why, smooth, forward, accuracy=True, elements=msgs.elements)


def _instead(chain, sched, plan: ChainPlan, why: str, smooth: bool, forward: bool, accuracy: bool = False,
             elements: Elements | None = None):
    """Another strategy instead of the plan's, for the reason ``why``. After a loss of accuracy in a scan over
    the whole chain, the blocked scans first (their combines span at most a block, which bounds the
    cancellation; the block lengths of :data:`_SHORT_BLOCKS` in turn), checked like every scan; then, or
    for any other reason, the sequential sweep, where a smoother's canonical backward messages become dual
    ones if the chain has dual schedules. ``elements``: the sections' elements where the failed scan
    computed them (the blocked scans slice them)."""
    for block in _SHORT_BLOCKS if accuracy and forward and plan.strategy != "blocked" else ():
        if chain.length <= 2 * block:
            continue
        got, failed = _short_blocks(chain, sched, plan, why, smooth, elements, block)
        if got is not None:
            return got
        why += f"; the scan in blocks of {block} sections {failed}"
    if accuracy and smooth and forward and sched.backward == "canonical":
        got = run_dual(chain, sched, plan, why)
        if got is not None:
            return got
    return run_sequential(chain, sched, smooth=smooth, forward=forward), plan.instead("sequential", why), sched


def _short_blocks(chain, sched, plan: ChainPlan, why: str, smooth: bool, elements: Elements | None, block: int):
    """The blocked scan in blocks of ``block`` sections, checked like every scan but falling back to
    nothing: ``(result, None)``, or ``(None, what went wrong)``."""
    try:
        head = _head_message(chain, sched).to("moments")
        tail = _tail_message(chain, sched).to("canonical")
        msgs = _run_blocked(chain, sched, head, tail, block, smooth, elements)
    except _Declined as no:
        return None, f"could not run ({no})"
    except FGraphError as err:
        return None, f"failed ({err})"
    missed = scan_inaccuracy(chain, sched, fwd=msgs.forward)
    if missed is not None:
        return None, f"missed too ({missed})"
    ran = dataclasses.replace(plan.instead("blocked", f"{why}; blocks of {block} sections keep the "
                                                      "combines short"), block=block)
    return (msgs, ran, sched), None


def _suffix_status(el: Elements, tail: Gaussian) -> str | None:
    """``"definite"`` when every backward carry message ``x[1..T]`` is known to have a definite precision
    without testing them: the tail's is, and every section's own ``J`` is (tested on the elements, often one
    matrix for all steps), since each product into the sink adds a semidefinite term to the own ``J`` of
    its first section (``J = A' J2 (I + C J2)^-1 A + J1``); else None (the messages are then tested where a
    schedule needs their status)."""
    if covariance_status(el.J) == "definite" and covariance_status(tail.precision) == "definite":
        return "definite"
    return None


def _run_blocked(chain, sched, head: Gaussian, tail: Gaussian, block: int, smooth: bool = True,
                 elements: Elements | None = None):
    """The smoother of a long chain whose sections change, in blocks of ``block`` sections, so that its
    peak memory is the forward messages and the marginals it returns plus one block's work, not every
    section's elements, RTS elements and filtered messages at once: the forward scan block after block from
    the last block's end, then the RTS scan backward block after block from the next block's first marginal
    (each block's elements computed again). The posterior keeps the forward messages and the marginals;
    the rest is computed on demand from them (the backward messages as dual pairs, the elements, the
    gains). Raises :class:`_Declined` where a predicted covariance is singular (the information-form scan of
    the unblocked run then smooths) or the element products grow. ``smooth=False``: the forward scan alone
    (a filter keeps its forward messages only). ``elements``: every section's elements where they are at hand
    (each block then takes its slice instead of computing its own). Where all blocks' elements take at most
    :data:`_KEEP_ELEMENTS` bytes (judged from the first block's), they are computed in two batched runs
    of the section's schedule (the first block, then the rest) and kept for the backward scan and the
    posterior's read-outs (which would otherwise compute them again)."""
    T, n = chain.length, chain.dim
    starts = list(range(0, T, block))
    if elements is None and len(starts) > 1:
        first = section_elements(chain, sched, slice(0, block))
        if sum(f.nbytes for f in first.fields()) * len(starts) <= _KEEP_ELEMENTS:
            # all of them at once: one batched run of the section's schedule instead of one per block
            elements = Elements.concat([first, section_elements(chain, sched, slice(block, T))])
        del first

    def block_elements(t0, t1):
        if elements is not None:
            return elements.take(slice(t0, t1))
        return section_elements(chain, sched, slice(t0, t1))

    carry, mean, cov, c = head, None, None, None
    for t0 in starts:
        t1 = min(t0 + block, T)
        el = block_elements(t0, t1)
        growth = []
        pre = prefix_from(source_element(carry, n), el, growth=growth)
        if max(growth, default=0.0) > _GROWTH_LIMIT:
            raise _Declined(_grew(max(growth)), sequential=True)
        if mean is None:
            mean = np.empty((T + 1,) + pre.b.shape[1:])
            cov = np.empty((T + 1,) + pre.C.shape[1:])
            c = np.empty((T + 1,) + np.broadcast_shapes(pre.c.shape[1:], pre.b.shape[1:-1]))
        mean[t0:t1 + 1], cov[t0:t1 + 1], c[t0:t1 + 1] = pre.b, pre.C, _step_aligned(pre.c, c.ndim)
        carry = Gaussian("moments", mean[t1], cov[t1], c[t1])
        del pre
    fwd = Gaussian("moments", mean, cov, c)
    if elements is None and len(starts) == 1:
        elements = el
    if not smooth:
        return ChainMessages(forward=fwd, tail=tail, elements=elements)
    last = product(fwd[T], tail).to("moments")
    # (the tail may carry batch axes the forward messages lack)
    sm = np.empty((T + 1,) + np.broadcast_shapes(mean.shape[1:], np.shape(last.mean)))
    sv = np.empty((T + 1,) + np.broadcast_shapes(cov.shape[1:], np.shape(last.cov)))
    sm[T], sv[T] = last.mean, last.cov
    for t0 in reversed(starts):  # the last block's elements are still those of the forward scan
        t1 = min(t0 + block, T)
        if t0 != starts[-1]:
            el = block_elements(t0, t1)
        gains, _ = _rts_with_filtered(el, fwd[t0:t1 + 1])
        if gains is None:
            raise _Declined("a predicted covariance is singular, which the blocked RTS smoother cannot divide "
                            "by: the information-form scan over the whole chain", sequential=False)
        out = _suffix(_rts_sequence(gains, sm[t1], sv[t1]), _affine)
        sm[t0:t1], sv[t0:t1] = out.f[1][:t1 - t0], out.f[2][:t1 - t0]
        del gains, out
    return ChainMessages(forward=fwd, tail=tail, marginals=Gaussian("moments", sm, sv, None), end=last,
                         elements=elements)
