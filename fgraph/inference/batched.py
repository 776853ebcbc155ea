"""A sequence of message updates compiled into levels of same-rule groups, run as vectorised rule calls.

The source of truth is an ordered list of message updates (for :func:`fgraph.loopy_bp`, one iteration of
its schedule); this module compiles it without changing what it computes:

Levels
    Each update gets the lowest level that keeps the meaning of the sequence: after every update whose
    result it reads (a level above it), not before an earlier update of the same message (above it) and not
    before an earlier update that reads the old value of its message (the same level or above). A level
    reads all its inputs before it writes, so running the levels in turn gives exactly the results of
    running the updates one after another (Gauss-Seidel included).
Groups
    Within a level, the updates out of nodes of one type, signature and parameters' shapes through the same
    interface, with the same inbound forms and statuses, form a group. The rule is chosen once per group, as
    the exact scheduler would choose it (:class:`fgraph.inference.schedule._Planner`), from what the inbound
    messages are now: their forms and statuses. A stored message's status comes from its value (zero;
    definite: positive definite and well conditioned, :data:`fgraph.inference.store.WELL_CONDITIONED`;
    else singular), made more degenerate where the rule that computed it proves so from its own inputs'
    statuses, because round-off hides degeneracy (a covariance that cancelled to 1e-16 looks definite; a
    proved zero is stored as an exact zero, and so is a matrix a check cannot prove definite that is within
    :data:`ROUNDOFF` of the inbound ones' size); what a rule's check cannot tell (a sum of singular
    precisions may be definite) the value decides. The group runs as one call of that registered rule
    over the stacked messages and a node whose parameters are stacked along a leading axis (the rules
    broadcast over leading batch axes), through the same :func:`~fgraph.inference.compute.compute_entry`
    as every scheduled message.
Fallback
    Per message where a group cannot run stacked: composite nodes, parameters with batch axes of their own,
    messages with batch axes, a stacked call that fails (then each message fails or succeeds on its own,
    with its own error, except that messages with one node's parameters and equal inbound values share one
    computation). Where no closed-form rule applies to the statuses, or the chosen one fails on the values,
    the numeric rules of :mod:`fgraph.rules.local` compute the message from the actual values.
Skipping
    Rules are pure functions of the inbound messages and the node, so an update whose inbound messages have
    not changed since its message was last computed is skipped.
Store
    The messages live in a :class:`fgraph.inference.store.MessageStore` (arrays per edge dimension), so
    that gathering a group's inputs and scattering its outputs are array indexing. Messages carry no scale
    factors.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from fgraph.exceptions import FGraphError, NumericalError, RuleNotFoundError
from fgraph.inference.compute import compute_entry, vague_for
from fgraph.inference.schedule import Inbound, ScheduleEntry, _Planner
from fgraph.inference.store import FORMS, STATUSES, MessageStore, StoreView, code_of
from fgraph.messages.gaussian import Gaussian
from fgraph.model.composites import Composite
from fgraph.model.graph import Graph
from fgraph.rules.registry import missing_rule_error

__all__ = ["LevelPlan", "Group", "levels_of", "shapes_of", "stacked_node", "ROUNDOFF"]

#: Where a rule's check cannot prove a result definite, a matrix no larger than this times the largest
#: inbound matrix in its form is a zero that round-off left nonzero, and is stored as zero.
ROUNDOFF = 1e-10


def levels_of(writes, reads) -> list:
    """The level of each update of a sequence (see the module docstring).

    Parameters
    ----------
    writes : sequence of int
        The message (slot) each update writes.
    reads : sequence of sequence of int
        The messages each update reads.
    """
    written: dict = {}  # slot -> level of its latest update
    read_at: dict = {}  # slot -> highest level reading its current value
    out = []
    for w, rs in zip(writes, reads):
        level = max((written[r] + 1 for r in rs if r in written), default=0)
        if w in written:
            level = max(level, written[w] + 1)
        level = max(level, read_at.get(w, 0))
        out.append(level)
        written[w] = level
        read_at[w] = 0
        for r in rs:
            if read_at.get(r, -1) < level:
                read_at[r] = level
    return out


@dataclass
class Group:
    """Updates of one level out of nodes of one type and signature through one interface.

    Attributes
    ----------
    nodes : tuple of Node
    iface : str
        The outgoing interface.
    inputs : tuple of str
        The other interfaces, in the node's order (the columns of ``ins``).
    out : ndarray of int, shape (k,)
        The slots written.
    ins : ndarray of int, shape (k, len(inputs))
        The slots read (an open half edge reads a slot that stays vague).
    key : tuple
        What decides the rule besides the inbound codes: node type, kind, signature, interface, open inputs.
    backward : bool
        Whether the messages run against their edges' direction (all of them, or the group is split).
    constant : bool
        No inbound messages: the result never changes.
    """

    nodes: tuple
    iface: str
    inputs: tuple
    out: np.ndarray
    ins: np.ndarray
    key: tuple
    backward: bool
    constant: bool
    stacked: object = field(default=None, repr=False)
    seen: np.ndarray = field(default=None, repr=False)  # when each member last read its inputs (-1: never)


class _CurrentValues(_Planner):
    """The exact scheduler's rule choice, with the inbound values read from the store."""

    def __init__(self, graph: Graph, store: MessageStore, slot_of: dict):
        super().__init__(graph, prefer=None, backward="canonical", boundary={})
        self.store = store
        self.slot_of = slot_of

    def inbound_value(self, n, k):
        src = self.g.other_end(n, k)
        return vague_for(self.g, self.g.conn[n][k]) if src is None else self.store.message(self.slot_of[src])


_OPEN = Inbound("canonical", "zero", False)  # what enters through an open half edge
_INBOUND = {code_of(f, s): Inbound(f, s, False) for f in FORMS for s in STATUSES}


class LevelPlan:
    """A sequence of updates ``(node, interface)`` compiled into levels of groups, over a message store.

    Parameters
    ----------
    graph : Graph
    messages : sequence of (str, str)
        Every message of the graph, once: the store's slots.
    updates : sequence of (str, str)
        The sequence to compile (messages may repeat).
    """

    def __init__(self, graph: Graph, messages, updates):
        g = self.g = graph
        self.messages = list(messages)
        self.slot_of = {m: s for s, m in enumerate(self.messages)}
        dims = [g.edges[g.conn[n][i]].dim for n, i in self.messages]
        inbound: dict = {}  # (node, interface) -> the slot of the message into the node there
        opened: set = set()
        for n, i in self.messages:
            src = g.other_end(n, i)
            if src is None:  # an open half edge: a slot that stays vague
                inbound[(n, i)] = len(dims)
                opened.add((n, i))
                dims.append(dims[self.slot_of[(n, i)]])
            else:
                inbound[(n, i)] = self.slot_of[src]
        self.store = MessageStore(dims)
        self.planner = _CurrentValues(g, self.store, self.slot_of)
        self.memo: dict = {}
        self.entries: dict = {}
        self.failed: dict = {}  # slot -> the exception of its latest, failed update
        self.clock = 0  # levels run so far
        self.computed = 0  # messages computed so far
        writes = [self.slot_of[m] for m in updates]
        reads, keys = [], []
        about: dict = {}  # node -> what the group key takes from it
        for n, i in updates:
            node = g.nodes[n]
            facts = about.get(n)
            if facts is None:
                facts = about[n] = (type(node), node.kind, node.signature(),
                                    tuple(dims[self.slot_of[(n, k)]] for k in node.interfaces))
            ins = tuple(k for k in node.interfaces if k != i)
            reads.append([inbound[(n, k)] for k in ins])
            keys.append(facts[:3] + (i, ins, tuple((n, k) in opened for k in ins), not g.is_forward(n, i),
                                     facts[3]))
        self.levels: list = []
        for level, w, r, key, (n, i) in zip(levels_of(writes, reads), writes, reads, keys, updates):
            while len(self.levels) <= level:
                self.levels.append({})
            self.levels[level].setdefault(key, []).append((g.nodes[n], w, r))
        self.levels = [[self._group(key, part) for key, part in lv.items()] for lv in self.levels]
        self.where: dict = {}  # slot -> (group, member) of its last update
        for lv in self.levels:
            for grp in lv:
                self.where.update((s, (grp, j)) for j, s in enumerate(grp.out.tolist()))

    def _group(self, key, part) -> Group:
        nodes = tuple(node for node, _, _ in part)
        grp = Group(nodes=nodes, iface=key[3], inputs=key[4],
                    out=np.array([w for _, w, _ in part], dtype=np.intp),
                    ins=np.array([r for _, _, r in part], dtype=np.intp).reshape(len(part), len(key[4])),
                    key=key[:7], backward=key[6], constant=not key[4])
        grp.stacked = stacked_node(nodes)
        grp.seen = np.full(len(nodes), -1, dtype=np.int64)
        return grp

    def __len__(self) -> int:
        return len(self.levels)

    def describe(self) -> str:
        """One line: levels, groups and updates."""
        groups = sum(len(lv) for lv in self.levels)
        updates = sum(len(grp.out) for lv in self.levels for grp in lv)
        levels = len(self.levels)
        return f"{updates} updates in {levels} level{'s' * (levels != 1)} of {groups} groups"

    # ------------------------------------------------------------------ running
    def run_level(self, level: int, *, mix=None) -> None:
        """Run one level: every group's messages from the store as it was before the level, then write them.

        A message is computed when one of its inbound messages has changed since it was last computed (or
        it never was): rules are pure functions of the inbound messages and the node. ``mix(slots, new) ->
        [(slots, message), ...]`` (optional; then every message with inbound messages is computed) combines
        new messages (stacked along a leading axis) with the stored ones before they are written
        (damping)."""
        self.clock += 1
        read, write = 2 * self.clock, 2 * self.clock + 1
        results = []
        for grp in self.levels[level]:
            if mix is None:
                need = (grp.seen < 0) | (self.store.stamp[grp.ins] > grp.seen[:, None]).any(axis=1)
            else:
                need = (grp.seen < 0) | (not grp.constant)
            if not need.any():
                continue
            members = None if need.all() else np.flatnonzero(need)
            grp.seen[need] = read
            self.computed += len(grp.out) if members is None else len(members)
            for rows, msg, proved in self._run_group(grp, members):
                slots = grp.out if rows is None else grp.out[rows]
                ins = grp.ins if rows is None else grp.ins[rows]
                results.append((grp, slots, msg, proved, self._cancelled(ins, msg, proved)))
        for grp, slots, msg, proved, cancelled in results:
            parts = [(slots, msg)] if mix is None or grp.constant else mix(slots, msg)
            for s, m in parts:
                if m is not msg:  # a mix with the old messages: their values
                    proved, cancelled = None, None
                self.store.put(s, m, write, proved=proved, zero=cancelled)
            if self.failed:
                for s in slots.tolist():
                    self.failed.pop(s, None)

    def _cancelled(self, ins, msg, proved):
        """Where the rule's check cannot prove the result definite (``proved`` not None, ``"definite"`` or
        ``"zero"``): which new matrices are no larger than :data:`ROUNDOFF` times the largest inbound matrix
        in their form, a zero that round-off left nonzero (a precision of 1e-16 computed from ones of size 1);
        else None."""
        if proved in (None, "zero", "definite"):
            return None
        st = self.store
        form = FORMS.index(msg.form)
        k = ins.shape[0]
        size = np.abs(msg.native()[1]).reshape(k, -1).max(axis=1, initial=0.0)
        scale = np.zeros(k)
        for col in range(ins.shape[1]):
            slots = ins[:, col]
            d, j = int(st.dims[slots[0]]), st.index[slots]
            m = np.abs(st.mat[d][j]).reshape(k, -1).max(axis=1, initial=0.0)
            scale = np.maximum(scale, np.where(st.code[slots] // 3 == form, m, 0.0))
        return size <= ROUNDOFF * scale

    def _run_group(self, grp: Group, members=None):
        """``(rows, messages stacked along a leading axis, status)`` of the computed messages of the group's
        members ``members`` (default: all; rows None: all of them); the status is the one the chosen rule's
        check gives, None for a message the numeric rules computed."""
        ins = grp.ins if members is None else grp.ins[members]
        codes = self.store.code[ins]
        if len(ins) == 1 or (codes == codes[0]).all():
            parts = [(members, codes[0])]
        else:
            keys, inverse = np.unique(codes, axis=0, return_inverse=True)
            every = np.arange(len(grp.out)) if members is None else members
            parts = [(every[inverse.reshape(-1) == u], keys[u]) for u in range(len(keys))]
        for rows, row in parts:
            choice, proved = self._choice(grp, row)
            members = np.arange(len(grp.out)) if rows is None else rows
            node = None
            if len(members) > 1 and not self.store.batch_shape:
                node = grp.stacked if rows is None else stacked_node([grp.nodes[j] for j in members])
            if node is not None and not isinstance(choice, RuleNotFoundError):
                got = self._stacked(grp, members, node, choice)
                if got is not None:
                    yield rows, got, proved
                    continue
            if node is not None and self._identical(grp, members, node):
                # one node's parameters and the same inbound values: one computation answers for all
                got = self._one(grp, int(members[0]), row, choice)
                if got is None:
                    exc = self.failed[int(grp.out[members[0]])]
                    self.failed.update((s, exc) for s in grp.out[members].tolist())
                else:
                    a, B = _lift(got[0]).native()
                    yield rows, Gaussian(got[0].form, np.repeat(a, len(members), axis=0),
                                         np.repeat(B, len(members), axis=0), None), proved if got[1] else None
                continue
            for j in members.tolist():
                got = self._one(grp, j, row, choice)
                if got is not None:
                    yield np.array([j]), _lift(got[0]), proved if got[1] else None

    def _identical(self, grp, members, node) -> bool:
        """Whether the members share one node's parameters and have the same inbound values."""
        if node is not grp.nodes[members[0]]:
            return False
        st = self.store
        for col in range(len(grp.inputs)):
            slots = grp.ins[members, col]
            d, j = int(st.dims[slots[0]]), st.index[slots]
            v, M = st.vec[d][j], st.mat[d][j]
            if not ((v == v[:1]).all() and (M == M[:1]).all()):
                return False
        return True

    def explain(self, slot: int):
        """The error of computing the message in ``slot`` on its own from the store now, or None."""
        grp, j = self.where[slot]
        row = self.store.code[grp.ins[j]]
        try:
            self._compute_one(grp, j, row, self._choice(grp, row)[0])
        except (FGraphError, np.linalg.LinAlgError) as exc:
            return exc
        return None

    def _choice(self, grp, row):
        """The rule choice for the group's messages with inbound codes ``row`` (or the RuleNotFoundError),
        and the status its check gives the result (``"?..."`` where the check cannot tell)."""
        key = grp.key + (row.tobytes(),)
        got = self.memo.get(key)
        if got is None:
            node = grp.nodes[0]
            avail = self._avail(grp, row)
            try:
                choice = self.planner.choose(node, grp.iface, avail, grp.backward)
            except RuleNotFoundError as exc:
                got = (exc, False)
            else:
                raw = self.planner.evaluate(choice[0], node, grp.iface, avail, raw=True)
                got = (choice, "?" if raw is None else raw[3])
            self.memo[key] = got
        return got

    def _avail(self, grp, row) -> dict:
        open_ = grp.key[5]
        return {k: _OPEN if o else _INBOUND[int(c)] for k, o, c in zip(grp.inputs, open_, row)}

    def _entry(self, grp, j, choice, keep: bool = True) -> ScheduleEntry:
        key = (int(grp.out[j]), id(choice))
        got = self.entries.get(key) if keep else None
        if got is None:
            rule, inputs, conversions, st, form = choice
            n, i = grp.nodes[j].name, grp.iface
            got = ScheduleEntry(
                index=int(grp.out[j]) + 1, node=n, interface=i, edge=self.g.conn[n][i],
                kind=grp.nodes[j].kind,
                direction="backward" if grp.backward else "forward", rule=rule.name, inputs=inputs,
                conversions=conversions, form=form, status=st)
            if keep:
                self.entries[key] = got
        return got

    def _stacked(self, grp, members, node, choice):
        """The members' messages by one rule call on the stacked node and messages, or None (then each
        message on its own, with its own error)."""
        first = int(members[0])
        n0 = grp.nodes[first].name
        msgs = {}
        for col, iface in enumerate(grp.inputs):
            if not grp.key[5][col]:
                msgs[self.g.other_end(n0, iface)] = self.store.gather(grp.ins[members, col])
        try:
            out = compute_entry(self.g, self._entry(grp, first, choice), choice[0], msgs, {}, node=node)
        except (FGraphError, np.linalg.LinAlgError, ValueError):
            return None
        return out if out.batch_shape == (len(members),) else None

    def _one(self, grp, j, row, choice):
        """Member ``j``'s message on its own and whether the chosen rule computed it, or None when it fails
        (recorded in :attr:`failed`)."""
        try:
            return self._compute_one(grp, j, row, choice)
        except (FGraphError, np.linalg.LinAlgError) as exc:
            self.failed[int(grp.out[j])] = exc
            return None

    def _compute_one(self, grp, j, row, choice):
        """Member ``j``'s message and whether the chosen rule computed it: by the chosen rule; where no
        closed-form rule applies to the statuses, by the planner's numeric choice from the values; where the
        chosen rule fails on these values, by the numeric fallback rules."""
        node, view = grp.nodes[j], StoreView(self.store, self.slot_of)
        if isinstance(choice, RuleNotFoundError):  # (the group's error names its first node: this one's)
            avail = self._avail(grp, row)
            exc = missing_rule_error(node, grp.iface, self.g.conn[node.name][grp.iface], avail)
            numeric = self.planner.choose_numeric(node, grp.iface, avail, grp.backward, exc)
        else:
            if isinstance(node, Composite):
                # the generic composite rule runs the inside schedule its check derived last for these
                # forms, maybe for other statuses (another row of this group): derive it for this row's
                self.planner.evaluate(choice[0], node, grp.iface, self._avail(grp, row))
            try:
                return compute_entry(self.g, self._entry(grp, j, choice), choice[0], view, {}), True
            except NumericalError as exc:
                values = {k: self.planner.inbound_value(node.name, k) for k in grp.inputs}
                numeric = self.planner.local_rule(node, grp.iface, values)
                if numeric is None:
                    raise exc from None
        # chosen from the values: the entry is not kept
        return compute_entry(self.g, self._entry(grp, j, numeric, keep=False), numeric[0], view, {}), False


def _lift(msg: Gaussian) -> Gaussian:
    """One message as a stack of one (a leading axis of length 1)."""
    a, B = msg.native()
    if a.shape[:-1] == B.shape[:-2]:
        return Gaussian(msg.form, a[None], B[None], None)
    bs = np.broadcast_shapes(a.shape[:-1], B.shape[:-2])
    return Gaussian(msg.form, np.broadcast_to(a, bs + a.shape[-1:])[None],
                    np.broadcast_to(B, bs + B.shape[-2:])[None], None)


def shapes_of(node) -> tuple:
    """The shapes of a node's array and message parameters (nodes stack only where they agree)."""
    out = []
    for attr, v in vars(node).items():
        if isinstance(v, np.ndarray):
            out.append((attr, v.shape))
        elif isinstance(v, Gaussian):
            a, B = v.native()
            out.append((attr, v.form, a.shape, B.shape, v.log_scale is None))
    return tuple(out)


def stacked_node(nodes, composites: bool = False):
    """One node standing for ``nodes`` (of one type) in a stacked rule call, or None.

    Attributes equal across the nodes (or strings: names, labels) are kept; arrays of one shape with two
    axes (matrices), arrays of one shape with exactly the core rank their node type declares for them
    (:attr:`fgraph.Node.params`: a user node's scalar), and messages without batch axes are stacked along
    a new leading axis. Anything else that differs, parameters that carry batch axes, and composites give
    None; with ``composites=True`` composites stack as other nodes do (for rules of their own that read
    their parameters, not their insides: the stacked node's inside is built from the stacked parameters).
    """
    first = nodes[0]
    if len(nodes) == 1:
        return first
    if isinstance(first, Composite) and not composites:
        return None
    ranks = dict(type(first).params)
    stacked = {}
    for attr, v in vars(first).items():
        if isinstance(v, str):
            continue
        vals = [vars(nd).get(attr) for nd in nodes]
        if isinstance(v, np.ndarray) or isinstance(v, Gaussian):
            if all(x is v for x in vals):
                if (isinstance(v, np.ndarray) and v.ndim > ranks.get(attr, 2)
                        or isinstance(v, Gaussian) and v.batch_shape):
                    return None
                continue
            if isinstance(v, np.ndarray):
                if v.ndim != ranks.get(attr, 2) or any(not isinstance(x, np.ndarray) or x.shape != v.shape
                                                       for x in vals):
                    return None
                stacked[attr] = np.stack(vals)
            else:
                if v.batch_shape or any(not isinstance(x, Gaussian) or x.form != v.form or x.batch_shape
                                        for x in vals):
                    return None
                a, B = zip(*(x.native() for x in vals))
                ls = None if any(x.log_scale is None for x in vals) else np.stack([x.log_scale for x in vals])
                stacked[attr] = Gaussian(v.form, np.stack(a), np.stack(B), ls)
            continue
        try:
            if all(x is v or x == v for x in vals):
                continue
        except (ValueError, TypeError):
            pass
        return None
    if not stacked:
        return first
    new = copy.copy(first)
    for attr, value in stacked.items():
        setattr(new, attr, value)
    return new
