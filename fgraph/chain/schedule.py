"""Chain schedules: the handful of section schedules of a chain, derived once on one section
(:func:`schedule_chain`, see :mod:`fgraph.chain`), and the helpers that run one of them with a section's
(per-step) nodes and boundary messages, or the head's or the tail's plan onto its carry edge."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

from fgraph.inference.compute import compute_entry, vague_for as _vague_for
from fgraph.messages.gaussian import Gaussian
from fgraph.model.graph import Graph
from fgraph.inference.schedule import Inbound, Schedule, _inbound_of_message, schedule as _schedule

from .model import Chain, _open_end


@dataclass
class ChainSchedule:
    """The schedules of a chain, derived on one section (independent of the chain's length).

    Attributes
    ----------
    chain : Chain
    backward : str
        Form of backward messages, as in :func:`fgraph.schedule`.
    forward : dict
        Section forward schedules keyed by the (form, status) of the carry-in message.
    full : dict
        Section full schedules keyed by the carry-in and carry-out message signatures.
    head, tail : Schedule or None
        Schedules of the head (its message onto ``x[0]``) and tail (its message onto ``x[T]``).
    method : str
        The strategy asked for (``"auto"``: chosen from the chain's shape), see :mod:`fgraph.chain.plan`.
    block : int or None
        Sections per block of the blocked strategy, where given.
    plan : ChainPlan or None
        The plan of a full run (forward and backward messages) with these options.
    """

    chain: Chain
    backward: str = "canonical"
    prefer: str | None = None
    forward: dict = field(default_factory=dict)
    full: dict = field(default_factory=dict)
    head_forward: Schedule | None = None
    tail_backward: Schedule | None = None
    head_full: dict = field(default_factory=dict)
    tail_full: dict = field(default_factory=dict)
    extract: dict = field(default_factory=dict)
    method: str = "auto"
    block: int | None = None
    plan: object = None

    def _opts(self):
        return dict(backward=self.backward, prefer=self.prefer)

    def forward_schedule(self, inbound: Inbound) -> Schedule:
        """The section schedule of the message out through the carry-out from the carry-in message."""
        cin, cout = self.chain.carry
        return self._one_way(self.forward, inbound, cout, cin, inbound)

    def backward_schedule(self, inbound: Inbound) -> Schedule:
        """The section schedule of the message out through the carry-in from the carry-out message alone
        (a backward-only run)."""
        cin, cout = self.chain.carry
        return self._one_way(self.extract, ("backward", inbound), cin, cout, inbound)

    def _one_way(self, cache: dict, key, out_edge: str, in_edge: str, inbound: Inbound) -> Schedule:
        sched = cache.get(key)
        if sched is None:
            sec = self.chain.section
            sched = _schedule(sec, messages=[_open_end(sec, out_edge)], boundary={in_edge: inbound}, **self._opts())
            cache[key] = sched
        return sched

    def full_schedule(self, fwd: Inbound, bwd: Inbound) -> Schedule:
        key = (fwd, bwd)
        sched = self.full.get(key)
        if sched is None:
            sec = self.chain.section
            cin, cout = self.chain.carry
            sched = _schedule(sec, boundary={cin: fwd, cout: bwd}, **self._opts())
            self.full[key] = sched
        return sched

    def __str__(self) -> str:
        parts = [f"Chain schedule for {self.chain.name!r} ({self.chain.length} sections), backward "
                 f"messages {self.backward}"]
        if self.plan is not None:
            parts.append(str(self.plan))
        for k, s in self.forward.items():
            parts.append(f"-- section forward schedule (carry-in {k.form}, {k.status}):")
            parts.append("\n".join(str(e) for e in s))
        for (a, b), s in self.full.items():
            parts.append(f"-- section full schedule (carry-in {a.form}, carry-out {b.form}):")
            parts.append("\n".join(str(e) for e in s))
        return "\n".join(parts)

    def __len__(self) -> int:
        return sum(len(s) for s in self.forward.values()) + sum(len(s) for s in self.full.values())


_SCHEDULE_CACHE: dict = {}


def _structure(g: Graph | None) -> tuple | None:
    """What a schedule depends on: node types, parameter facts, wiring, dimensions (not the values)."""
    if g is None:
        return None
    nodes = tuple((n, type(node), node.kind, node.signature(), node.interfaces, tuple(sorted(g.conn[n].items())))
                  for n, node in g.nodes.items())
    edges = tuple((e.name, e.dim, tuple(e.ends), e.tail) for e in g.edges.values())
    return nodes, edges


def chain_schedules(chain: Chain, backward: str = "canonical", prefer: str | None = None) -> ChainSchedule:
    """The schedules of a chain on one section (see :mod:`fgraph.chain`), not yet planned
    (:func:`fgraph.chain.schedule_chain` plans them).

    Chains with the same structure (node types, parameter facts, wiring) share their schedules: derived once,
    they are looked up afterwards (repeated smoothing, EM iterations, I2C iterations)."""
    key = (_structure(chain.section), _structure(chain.head), _structure(chain.tail), chain.carry,
           chain.batch_ndim, backward, prefer)
    try:
        hash(key)
    except TypeError:
        key = None
    cached = _SCHEDULE_CACHE.get(key) if key is not None else None
    if cached is None:
        cached = _derive_chain_schedules(chain, backward, prefer)
        if key is not None:
            if len(_SCHEDULE_CACHE) > 256:
                _SCHEDULE_CACHE.clear()
            _SCHEDULE_CACHE[key] = cached
    cs = copy.copy(cached)
    cs.chain = chain
    return cs


def clear_cache() -> None:
    """Forget the chain schedules derived so far (the next chain of each structure derives its own)."""
    _SCHEDULE_CACHE.clear()


def _derive_chain_schedules(chain: Chain, backward: str, prefer) -> ChainSchedule:
    cs = ChainSchedule(chain, backward=backward, prefer=prefer)
    cin, cout = chain.carry
    if chain.head is not None:
        cs.head_forward = _schedule(chain.head, messages=[_open_end(chain.head, cin)], prefer=prefer)
    if chain.tail is not None:
        cs.tail_backward = _schedule(chain.tail, messages=[_open_end(chain.tail, cout)], prefer=prefer)
    # the steady-state section schedules, planned from the structural statuses of the carry messages
    fwd = _head_inbound(cs)
    for _ in range(3):  # the carry message's form settles after a step or two
        s = cs.forward_schedule(fwd)
        last = s.entries[-1]
        nxt = Inbound(last.form, last.status, False)
        if nxt == fwd:
            break
        fwd = nxt
    return cs


def _head_inbound(cs: ChainSchedule) -> Inbound:
    if cs.head_forward is None:
        return Inbound("canonical", "zero", False)
    last = cs.head_forward.entries[-1]
    return Inbound(last.form, last.status, False)


def _run_section(sched: Schedule, nodes: dict, boundary: dict) -> dict:
    """Run a section schedule with the given (per-step) nodes and boundary messages."""
    g = sched.graph
    msgs: dict = {}
    for entry, rule in zip(sched.entries, sched.rules):
        msgs[entry.message] = _compute(g, nodes, entry, rule, msgs, boundary)
    return msgs


def _compute(g, nodes, entry, rule, msgs, boundary):
    return compute_entry(g, entry, rule, msgs, boundary, node=nodes[entry.node])


def _sig(msg: Gaussian, status: str | None = None) -> Inbound:
    """The schedule's view of a boundary message; ``status`` where the run already knows it."""
    return Inbound(msg.form, status, False) if status else _inbound_of_message(msg)


def _end_message(chain: Chain, part: Graph | None, plan, edge: str) -> Gaussian:
    """The message the head (or the tail) sends onto its carry ``edge``: vague where the chain has none."""
    if part is None:
        return _vague_for(chain.section, edge)
    return _run_section(plan, dict(part.nodes), {})[plan.entries[-1].message]


def _head_message(chain: Chain, sched: ChainSchedule) -> Gaussian:
    return _end_message(chain, chain.head, sched.head_forward, chain.carry[0])


def _tail_message(chain: Chain, sched: ChainSchedule) -> Gaussian:
    return _end_message(chain, chain.tail, sched.tail_backward, chain.carry[1])
