"""The sequential run of a chain: a forward sweep then a backward sweep over ``t`` (or the backward sweep
alone), every section schedule bound once and the per-step nodes prepared once."""

from __future__ import annotations

from fgraph.exceptions import FGraphError
from fgraph.inference.schedule import Inbound

from .model import Chain, _open_end
from .posterior import ChainMessages
from .schedule import ChainSchedule, _head_message, _run_section, _sig, _tail_message


def run_sequential(chain: Chain, sched: ChainSchedule, smooth: bool = True, forward: bool = True,
                   keep=(), scales: bool = True) -> ChainMessages:
    """The messages on every carry edge by a forward sweep then a backward sweep (``smooth=False``: the
    forward sweep alone; ``forward=False``: the backward sweep alone).

    ``keep`` lists section messages ``(node, interface)`` to keep, step by step, as the backward sweep computes
    them (:attr:`ChainMessages.kept`): read afterwards they need no second run of the sections, which for wide
    carries costs about as much as the sweep itself. Only those listed are kept (memory grows with them).
    ``scales=False`` (with ``forward=False``): the backward sweep starts from the tail's message without its
    log-scale, so that no rule computes one (a determinant and a quadratic form per step, wasted where only
    the messages are wanted); the backward messages' scales are then None, as after the scan.
    """
    T = chain.length
    keep = [tuple(e) for e in keep]
    kept = {e: [None] * T for e in keep}

    def hold(t, msgs):  # the wanted messages of step t, where this step's schedule computed them
        for e in keep:
            kept[e][t] = msgs.get(e)

    def done():  # every step holds every wanted message, else none are kept (they are computed on request)
        return kept if all(m is not None for ms in kept.values() for m in ms) else None

    cin, cout = chain.carry
    sec = chain.section
    nodes_t = [{n: node.at(t) for n, node in sec.nodes.items()} for t in range(T)]
    if not forward:  # the backward sweep alone
        bwd = [None] * (T + 1)
        tail = _tail_message(chain, sched)
        bwd[T] = tail if scales else tail.with_scale(None)  # (the rules carry None on: no scale work)
        inner_end = _open_end(sec, cin)
        free = _status_free(sched, bwd[T].form)
        for t in range(T - 1, -1, -1):
            nxt = bwd[t + 1]
            s = free if free is not None and nxt.form == bwd[T].form and _nonzero(nxt) else \
                sched.backward_schedule(_sig(nxt))
            msgs = _run_section(s, nodes_t[t], {cout: bwd[t + 1]})
            bwd[t] = msgs[inner_end]
            hold(t, msgs)
        return ChainMessages(backward=bwd, tail=tail, kept=done() if keep else None)
    fwd = [_head_message(chain, sched)]
    for t in range(T):
        s = sched.forward_schedule(_sig(fwd[-1]))
        msgs = _run_section(s, nodes_t[t], {cin: fwd[-1]})
        fwd.append(msgs[s.entries[-1].message])
    bwd = [None] * (T + 1)
    tail = bwd[T] = _tail_message(chain, sched)
    if not smooth:
        return ChainMessages(forward=fwd, tail=tail)
    if sched.backward == "dual":
        bwd[T] = bwd[T].to("dual", ref=fwd[T])
    inner_end = _open_end(sec, cin)
    for t in range(T - 1, -1, -1):
        s = sched.full_schedule(_sig(fwd[t]), _sig(bwd[t + 1]))
        msgs = _run_section(s, nodes_t[t], {cin: fwd[t], cout: bwd[t + 1]})
        bwd[t] = msgs[inner_end]
        hold(t, msgs)
    return ChainMessages(forward=fwd, backward=bwd, tail=tail, kept=done() if keep else None)


def _nonzero(msg) -> bool:
    """Whether a message's precision (or covariance) has a nonzero entry: its status is then "singular" or
    "definite", never "zero"."""
    return bool(msg.native()[1].any())


def _status_free(sched: ChainSchedule, form: str):
    """The section's backward schedule from a nonzero carry-out message of ``form`` where it does not depend
    on whether that message is definite or singular (the same rules on the same inputs either way), else
    None. Where it does not, a sweep needs no factorisation of every step's message to choose it (the test
    that picks the schedule costs a Cholesky factorisation of the carry's size per step)."""
    try:
        a, b = (sched.backward_schedule(Inbound(form, st, False)) for st in ("definite", "singular"))
    except FGraphError:  # no schedule for one of them: the status matters (the sweep tests every step)
        return None
    same = len(a.entries) == len(b.entries) and all(
        (x.node, x.interface, x.rule, x.inputs, x.conversions, x.form) ==
        (y.node, y.interface, y.rule, y.inputs, y.conversions, y.form) and ra is rb
        for x, y, ra, rb in zip(a.entries, b.entries, a.rules, b.rules))
    return a if same else None
