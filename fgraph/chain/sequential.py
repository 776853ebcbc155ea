"""The sequential run of a chain: a forward sweep then a backward sweep over ``t`` (or the backward sweep
alone), every section schedule bound once and the per-step nodes prepared once. Each message is computed
once: those no carry message reaches for all steps in one batched run (:class:`_Leaves`), and the
smoother's backward sweep takes the forward sweep's section messages where it would compute them again
from the same inputs."""

from __future__ import annotations

import itertools

import numpy as np

from fgraph.exceptions import FGraphError
from fgraph.inference.compute import compute_entry
from fgraph.inference.schedule import Inbound

from .guard import TOLERANCE
from .model import Chain, _open_end
from .posterior import ChainMessages
from .schedule import ChainSchedule, _head_message, _sig, _tail_message, chain_schedules


def run_sequential(chain: Chain, sched: ChainSchedule, smooth: bool = True, forward: bool = True,
                   keep=(), scales: bool = True, spread: list | None = None) -> ChainMessages:
    """The messages on every carry edge by a forward sweep then a backward sweep (``smooth=False``: the
    forward sweep alone; ``forward=False``: the backward sweep alone).

    ``keep`` lists section messages ``(node, interface)`` to keep, step by step, as the backward sweep computes
    them (:attr:`ChainMessages.kept`): read afterwards they need no second run of the sections, which for wide
    carries costs about as much as the sweep itself. Only those listed are kept (memory grows with them).
    ``scales=False`` (with ``forward=False``): the backward sweep starts from the tail's message without its
    log-scale, so that no rule computes one (a determinant and a quadratic form per step, wasted where only
    the messages are wanted); the backward messages' scales are then None, as after the scan.
    ``spread``: a list that receives, for each section of the smoother's backward sweep, how much sharper
    its sharpest leaf is than what the rest of the section predicts for it (:func:`_spread`).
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
    nodes_t = [_StepNodes(sec.nodes, t) for t in range(T)]
    leaves = _Leaves(chain)
    if not forward:  # the backward sweep alone
        bwd = [None] * (T + 1)
        tail = _tail_message(chain, sched)
        bwd[T] = tail if scales else tail.with_scale(None)  # (the rules carry None on: no scale work)
        inner_end = _open_end(sec, cin)
        memo: dict = {}
        for t in range(T - 1, -1, -1):
            s = _pick_schedule(memo, sched.backward_schedule, (bwd[t + 1],))
            msgs = _run_reusing(s, nodes_t[t], {cout: bwd[t + 1]}, leaves, t)
            bwd[t] = msgs[inner_end]
            hold(t, msgs)
        return ChainMessages(backward=bwd, tail=tail, kept=done() if keep else None)
    fwd = [_head_message(chain, sched)]
    ahead = [] if smooth else None  # the forward sweep's section messages, for the backward sweep
    memo_f: dict = {}
    for t in range(T):
        s = _pick_schedule(memo_f, sched.forward_schedule, (fwd[-1],))
        msgs = _run_reusing(s, nodes_t[t], {cin: fwd[-1]}, leaves, t)
        fwd.append(msgs[s.entries[-1].message])
        if ahead is not None:
            ahead.append((s, msgs))
            if t == 0 and _nbytes(msgs) * T > _KEEP_AHEAD:
                ahead = None
    bwd = [None] * (T + 1)
    tail = bwd[T] = _tail_message(chain, sched)
    if not smooth:
        return ChainMessages(forward=fwd, tail=tail)
    if sched.backward == "dual":
        bwd[T] = bwd[T].to("dual", ref=fwd[T])
    inner_end = _open_end(sec, cin)
    memo_full: dict = {}
    for t in range(T - 1, -1, -1):
        s = _pick_schedule(memo_full, sched.full_schedule, (fwd[t], bwd[t + 1]))
        before = None if ahead is None else ahead[t]
        msgs = _run_reusing(s, nodes_t[t], {cin: fwd[t], cout: bwd[t + 1]}, leaves, t, before, cin)
        if ahead is not None:
            ahead[t] = None
        bwd[t] = msgs[inner_end]
        hold(t, msgs)
        if spread is not None:
            spread.append(_spread(sec, s, msgs, leaves, t))
    return ChainMessages(forward=fwd, backward=bwd, tail=tail, kept=done() if keep else None)


class _StepNodes(dict):
    """The section's nodes at step ``t`` (:meth:`~fgraph.model.nodes.Node.at`), each taken on first use: the
    nodes whose messages are all leaves are never sliced per step."""

    def __init__(self, nodes: dict, t: int):
        super().__init__()
        self.nodes, self.t = nodes, t

    def __missing__(self, name):
        node = self[name] = self.nodes[name].at(self.t)
        return node


#: The most bytes of forward-sweep section messages a smoother keeps for its backward sweep (which
#: would otherwise compute them again); beyond it they are computed again.
_KEEP_AHEAD = 64 * 2 ** 20


def _nbytes(msgs: dict) -> int:
    return sum(a.nbytes for m in msgs.values() for a in m.native() if isinstance(a, np.ndarray))


class _Leaves:
    """The messages of a section's schedules that no carry message reaches (out of its sources and
    observations, and what they alone determine): each is computed once, for all steps in one batched run
    of its rule on the nodes' per-step parameters, and read per step, instead of once per step. The
    messages out of the nodes ``exclude`` names, and those that depend on them, are not leaves; ``fixed``
    gives the carry edges whose boundary message is the same at every step (the open carry-out of a
    filter's pass), which then count as leaves' inputs."""

    def __init__(self, chain: Chain, exclude=(), fixed=None):
        sec = chain.section
        self.fixed = dict(fixed or {})  # carry edges whose boundary message is the same at every step
        self.graph, self.exclude = sec, frozenset(exclude)
        self.carry = set(chain.carry) - set(self.fixed)
        self.nodes = {k: v.at(slice(0, chain.length)) for k, v in sec.nodes.items()}
        self.stepped = {k: v.steps() is not None for k, v in sec.nodes.items()}
        self.free: dict = {}  # id(schedule) -> the indices of its leaf entries
        self.values: dict = {}  # (message, form, rule) -> (Gaussian, whether it has a step axis)
        self.first: dict = {}  # message -> the first of its values computed
        self.leaf: set = set()  # the leaf messages of every schedule seen
        self.converted: dict = {}  # (message, form) -> (Gaussian in that form or None, step axis)
        self.sharp: dict = {}  # (message, form) -> (its _sharpness over the batch, step axis) or None

    def of(self, sched) -> frozenset:
        """The indices of ``sched``'s entries that no boundary (carry) message reaches."""
        got = self.free.get(id(sched))
        if got is None:
            g, leaf, idx = self.graph, set(), set()
            for k, e in enumerate(sched.entries):
                srcs = [g.other_end(e.node, i) for i, _ in e.inputs]
                if e.node in self.exclude or "dual" in (e.form, *(f for _, f in e.inputs)):
                    continue  # (a dual message is defined against a forward one)
                if all((src is None and g.conn[e.node][i] not in self.carry) or
                       (src is not None and tuple(src) in leaf) for src, (i, _) in zip(srcs, e.inputs)):
                    leaf.add(e.message)
                    idx.add(k)
            got = self.free[id(sched)] = (frozenset(idx), sched)  # (the schedule held: ids stay unique)
            self.leaf |= leaf
        return got[0]

    def sharpness(self, message, form: str, t: int):
        """:func:`_sharpness` of leaf ``message`` at step ``t``, computed once for all steps; None where no
        leaf of that name and form was computed."""
        key = (message, form)
        if key not in self.sharp:
            got = next(((v, st) for k, (v, st) in self.values.items() if k[0] == message and v.form == form), None)
            # (over the message's batch: its covariance may be one for all steps while its mean is not)
            self.sharp[key] = None if got is None else (
                np.broadcast_to(_sharpness(got[0]), got[0].batch_shape), got[1])
        got = self.sharp[key]
        if got is None:
            return None
        sharp, stepped = got
        return sharp[t] if stepped else sharp

    def in_forms(self, entry, msgs: dict, t: int) -> dict:
        """``msgs``, or a copy in which the leaf messages ``entry`` reads in another form than they were
        computed in are that form, converted once for all steps (instead of at every step's rule call)."""
        patched = None
        for i, form in entry.inputs:
            src = self.graph.other_end(entry.node, i)
            if src is None or form == "dual" or tuple(src) not in self.leaf:
                continue
            src = tuple(src)
            m = msgs.get(src)
            if m is None or m.form == form:
                continue
            got = self.converted.get((src, form))
            if got is None:
                base, stepped = self.first[src]
                try:
                    got = (base.to(form), stepped)
                except FGraphError:  # (left to the rule call, which names the edge)
                    got = (None, stepped)
                self.converted[(src, form)] = got
            conv, stepped = got
            if conv is not None:
                if patched is None:
                    patched = dict(msgs)
                patched[src] = conv[t] if stepped else conv
        return msgs if patched is None else patched

    def value(self, entry, rule, t: int):
        """Leaf message ``entry`` at step ``t`` (its batched run on first use)."""
        key = (entry.message, entry.form, entry.rule)
        got = self.values.get(key)
        if got is None:
            g = self.graph
            msgs, stepped = {}, self.stepped[entry.node]
            for i, _ in entry.inputs:
                src = g.other_end(entry.node, i)
                if src is None:  # an open edge: vague, or a fixed boundary message
                    continue
                src = tuple(src)
                # the inputs are leaves too, computed before this entry in every schedule
                msgs[src], s = self.first[src]
                stepped = stepped or s
            got = self.values[key] = (compute_entry(g, entry, rule, msgs, self.fixed, node=self.nodes[entry.node]),
                                      stepped)
            self.first.setdefault(entry.message, got)
        msg, stepped = got
        return msg[t] if stepped else msg


def _run_reusing(sched, nodes: dict, boundary: dict, leaves: _Leaves, t: int, before=None, carry_in=None):
    """:func:`_run_section` at step ``t`` with its leaf messages read from ``leaves``, and, with ``before``
    = ``(schedule, messages)`` of this step's forward sweep, every message that the forward sweep computed
    by the same rule from the same inputs (the carry-in message, leaves, or such messages) taken from it."""
    g = sched.graph
    free = leaves.of(sched)
    msgs: dict = {}
    same = set()
    if before is not None:
        fs, fmsgs = before
        done = {e.message: (e, r) for e, r in zip(fs.entries, fs.rules)}
    for k, (entry, rule) in enumerate(zip(sched.entries, sched.rules)):
        if k in free:
            msgs[entry.message] = leaves.value(entry, rule, t)
            same.add(entry.message)
            continue
        if before is not None:
            prior = done.get(entry.message)
            if prior is not None and prior[1] is rule and prior[0].inputs == entry.inputs and all(
                    _input_in(g, entry.node, i, same, carry_in) for i, _ in entry.inputs):
                msgs[entry.message] = fmsgs[entry.message]
                same.add(entry.message)
                continue
        msgs[entry.message] = compute_entry(g, entry, rule, leaves.in_forms(entry, msgs, t), boundary,
                                            node=nodes[entry.node])
    return msgs


def _input_in(g, node: str, iface: str, same: set, carry_in) -> bool:
    """Whether the message into ``node`` through ``iface`` is one of ``same`` or, from the open side, the
    carry-in's."""
    src = g.other_end(node, iface)
    return tuple(src) in same if src is not None else g.conn[node][iface] == carry_in


def _nonzero(msg) -> bool:
    """Whether a message's precision (or covariance) has a nonzero entry: its status is then "singular" or
    "definite", never "zero"."""
    return bool(msg.native()[1].any())


def _status_free(get, *forms):
    """The section schedule ``get(*inbound)`` from nonzero boundary messages of ``forms`` where it does not
    depend on whether each is definite or singular (the same rules on the same inputs either way), else
    None. Where it does not, a sweep needs no factorisation of every step's messages to choose it (the test
    that picks the schedule costs a Cholesky factorisation of the carry's size per message and step)."""
    try:
        scheds = [get(*(Inbound(f, st, False) for f, st in zip(forms, combo)))
                  for combo in itertools.product(("definite", "singular"), repeat=len(forms))]
    except FGraphError:  # no schedule for one of them: the status matters (the sweep tests every step)
        return None
    a = scheds[0]
    for b in scheds[1:]:
        if not (len(a.entries) == len(b.entries) and all(
                (x.node, x.interface, x.rule, x.inputs, x.conversions, x.form) ==
                (y.node, y.interface, y.rule, y.inputs, y.conversions, y.form) and ra is rb
                for x, y, ra, rb in zip(a.entries, b.entries, a.rules, b.rules))):
            return None
    return a


def _pick_schedule(memo: dict, get, msgs) -> "object":
    """The schedule ``get`` gives for the boundary messages ``msgs``: the status-free one of their forms
    where there is one (:func:`_status_free`, found once per forms), else by their signatures."""
    if all(_nonzero(m) for m in msgs):
        forms = tuple(m.form for m in msgs)
        if forms not in memo:
            memo[forms] = _status_free(get, *forms)
        free = memo[forms]
        if free is not None:
            return free
    return get(*(_sig(m) for m in msgs))


def _sharpness(m) -> np.ndarray:
    """``|W|`` of a leaf's message (``lambda_min(R)^-1`` for a moment-form one; NaN where ``R`` is not
    definite)."""
    if m.form == "canonical":
        return np.linalg.norm(m.precision, axis=(-2, -1))
    low = np.linalg.eigvalsh(m.cov)[..., 0]
    return np.where(low > 0, 1.0 / np.where(low > 0, low, 1.0), np.nan)


def _spread(sec, sched, msgs: dict, leaves: _Leaves | None = None, t: int | None = None) -> float:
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
        sharp = None if leaves is None else leaves.sharpness((name, iface), m.form, t)
        if sharp is None:  # (not a leaf computed for all steps)
            sharp = _sharpness(m)
        if np.any(np.isnan(sharp)):
            continue
        worst = max(worst, float(np.max(np.linalg.norm(into.cov, axis=(-2, -1)) * sharp)))
    return worst


def run_dual(chain: Chain, sched: ChainSchedule, plan, why: str, keep=()):
    """The sequential smoother with dual backward messages instead of the canonical ones of ``sched``, for
    the reason ``why``: ``(messages, plan, schedule)``, or None where the chain has no dual schedules.
    ``keep``: as in :func:`run_sequential`."""
    try:
        dual = chain_schedules(chain, backward="dual", prefer=sched.prefer)
        msgs = run_sequential(chain, dual, keep=keep)
    except FGraphError:
        return None
    dual.plan, dual.method, dual.block = sched.plan, sched.method, sched.block
    why += "; the backward messages in dual form, which need no precision of an observation on its own"
    return msgs, plan.instead("sequential", why), dual


def run_sequential_checked(chain: Chain, sched: ChainSchedule, plan, smooth: bool = True, forward: bool = True,
                           keep=(), scales: bool = True):
    """:func:`run_sequential`; a smoother whose canonical backward messages may cost more than
    :data:`~fgraph.chain.guard.TOLERANCE` of their accuracy runs with dual ones instead where the chain has
    dual schedules, and the plan says why. ``(messages, plan, schedule)``.

    The bound is ``eps`` times the largest ratio of :func:`_spread`: the condition of ``I + V W`` where a
    leaf's precision ``W`` meets the section's covariances ``V`` in the canonical backward rules (a sensor
    of noise ``1e-12`` beside a predicted spread of ``0.1`` cancels about 11 digits)."""
    checked = smooth and forward and sched.backward == "canonical"
    spread: list = []
    msgs = run_sequential(chain, sched, smooth=smooth, forward=forward, keep=keep, scales=scales,
                          spread=spread if checked else None)
    if checked:
        bound = float(np.finfo(float).eps) * max(spread, default=0.0)
        if bound > TOLERANCE:
            why = (f"canonical backward messages could lose up to {bound:.2g} of their accuracy (a leaf "
                   f"{bound / np.finfo(float).eps:.2g} times sharper than what its section predicts for it; "
                   f"tolerance {TOLERANCE:g})")
            got = run_dual(chain, sched, plan, why, keep)
            if got is not None:
                return got
    return msgs, plan, sched
