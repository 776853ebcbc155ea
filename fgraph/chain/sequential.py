"""The sequential run of a chain: a forward sweep then a backward sweep over ``t`` (or the backward sweep
alone), every section schedule bound once and the per-step nodes prepared once."""

from __future__ import annotations

import numpy as np

from fgraph.exceptions import FGraphError

from .guard import TOLERANCE
from .model import Chain, _open_end
from .posterior import ChainMessages
from .schedule import ChainSchedule, _head_message, _run_section, _sig, _tail_message, chain_schedules


def run_sequential(chain: Chain, sched: ChainSchedule, smooth: bool = True, forward: bool = True,
                   spread: list | None = None) -> ChainMessages:
    """The messages on every carry edge by a forward sweep then a backward sweep (``smooth=False``: the
    forward sweep alone; ``forward=False``: the backward sweep alone). ``spread``: a list that receives,
    for each section of the smoother's backward sweep, how much sharper its sharpest leaf is than what the
    rest of the section predicts for it (:func:`_spread`)."""
    T = chain.length
    cin, cout = chain.carry
    sec = chain.section
    nodes_t = [{n: node.at(t) for n, node in sec.nodes.items()} for t in range(T)]
    if not forward:  # the backward sweep alone
        bwd = [None] * (T + 1)
        tail = bwd[T] = _tail_message(chain, sched)
        inner_end = _open_end(sec, cin)
        for t in range(T - 1, -1, -1):
            s = sched.backward_schedule(_sig(bwd[t + 1]))
            bwd[t] = _run_section(s, nodes_t[t], {cout: bwd[t + 1]})[inner_end]
        return ChainMessages(backward=bwd, tail=tail)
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
        if spread is not None:
            spread.append(_spread(sec, s, msgs))
    return ChainMessages(forward=fwd, backward=bwd, tail=tail)


def _spread(sec, sched, msgs: dict) -> float:
    """The sharpest leaf of a section against what the rest of it predicts: over the single-interface nodes
    (observations, sources), the largest ``|S| |W|`` where ``W`` is the precision of the node's message
    (``lambda_min(R)^-1`` for a definite covariance ``R`` in moment form) and ``S`` the covariance of the
    forward message into the node (Frobenius norms; over the batch too). A sensor of noise ``1e-12``
    whose measurement is predicted with spread ``0.1`` gives ``1e11``: the canonical backward messages then
    carry precisions that large into rules that add covariances of size ``0.1``."""
    worst = 0.0
    forward = {e.message for e in sched.entries if e.direction == "forward"}
    for (name, iface), m in msgs.items():
        if m.form not in ("moments", "canonical") or len(sec.nodes[name].interfaces) != 1:
            continue
        other = sec.other_end(name, iface)
        into = msgs.get(other) if other in forward else None
        if into is None or into.form != "moments":
            continue
        if m.form == "canonical":
            sharp = np.linalg.norm(m.precision, axis=(-2, -1))
        else:
            low = np.linalg.eigvalsh(m.cov)[..., 0]
            if not np.all(low > 0):
                continue
            sharp = 1.0 / low
        worst = max(worst, float(np.max(np.linalg.norm(into.cov, axis=(-2, -1)) * sharp)))
    return worst


def run_dual(chain: Chain, sched: ChainSchedule, plan, why: str):
    """The sequential smoother with dual backward messages instead of the canonical ones of ``sched``, for
    the reason ``why``: ``(messages, plan, schedule)``, or None where the chain has no dual schedules."""
    try:
        dual = chain_schedules(chain, backward="dual", prefer=sched.prefer)
        msgs = run_sequential(chain, dual)
    except FGraphError:
        return None
    dual.plan, dual.method, dual.block = sched.plan, sched.method, sched.block
    why += "; the backward messages in dual form, which need no precision of an observation on its own"
    return msgs, plan.instead("sequential", why), dual


def run_sequential_checked(chain: Chain, sched: ChainSchedule, plan, smooth: bool = True, forward: bool = True):
    """:func:`run_sequential`; a smoother whose canonical backward messages may cost more than
    :data:`~fgraph.chain.guard.TOLERANCE` of their accuracy runs with dual ones instead where the chain has
    dual schedules, and the plan says why. ``(messages, plan, schedule)``.

    The bound is ``eps`` times the largest ratio of :func:`_spread`: the condition of ``I + V W`` where a
    leaf's precision ``W`` meets the section's covariances ``V`` in the canonical backward rules (a sensor
    of noise ``1e-12`` beside a predicted spread of ``0.1`` cancels about 11 digits)."""
    checked = smooth and forward and sched.backward == "canonical"
    spread: list = []
    msgs = run_sequential(chain, sched, smooth=smooth, forward=forward, spread=spread if checked else None)
    if checked:
        bound = float(np.finfo(float).eps) * max(spread, default=0.0)
        if bound > TOLERANCE:
            why = (f"canonical backward messages could lose up to {bound:.2g} of their accuracy (a leaf "
                   f"{bound / np.finfo(float).eps:.2g} times sharper than what its section predicts for it; "
                   f"tolerance {TOLERANCE:g})")
            got = run_dual(chain, sched, plan, why)
            if got is not None:
                return got
    return msgs, plan, sched
