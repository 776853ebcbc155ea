"""The batched plan of a schedule: its entries compiled into levels of same-rule groups, each group one
vectorised rule call.

The schedule stays the source of truth: it fixes every message's rule, inbound forms and conversions; the
plan only decides the order of computation and what runs together.

Levels
    An entry's level is one more than the highest level of the entries whose messages it reads (the
    inbound messages of its rule, and for a conversion to the dual form the forward message on that edge
    where the schedule has computed it before; where it has not, that message's entry comes after this
    one); entries that read nothing are level 0. A level reads only messages of lower levels, so running the
    levels in turn computes every message from the same inputs as the schedule.
Groups
    Within a level, the entries with the same rule, node type, node signature, interface, inbound forms and
    conversions, edge dimensions and parameters' shapes form a group (:class:`PlanGroup`). A group runs as
    one call of its rule on a node whose parameters are stacked along a leading axis
    (:func:`fgraph.inference.batched.stacked_node`) with the inbound messages stacked the same way, through
    the same :func:`~fgraph.inference.compute.compute_entry` as the sequential run; its results are
    scattered into a :class:`~fgraph.inference.store.MessageStore` that keeps the log scales.
Checks, and the fallback per group
    The rules are written to broadcast over leading batch axes, but a user's rule may not: the first time a
    group runs stacked, its first and last members are also computed on their own, and the stacked results
    must agree with them to :data:`AGREE` (relative to the message's size), else the group runs message by
    message from then on. A group also runs message by message, with the reason recorded on the plan
    (:attr:`PlanGroup.reason`), where its nodes cannot be stacked (composites, whose rules run their inside
    graphs; parameters that differ other than as matrices or messages of one shape; parameters with batch
    axes), where it involves dual messages (which carry a reference to another message), where its
    inbound messages have batch axes, and where the stacked call fails (then each message fails or succeeds
    on its own, with its own error).

:func:`fgraph.run` takes ``plan="auto"`` (batched for schedules of at least :data:`AUTO_MIN` messages
whose plan makes at most half as many rule calls as there are messages: :func:`choose`), ``"batched"`` or
``"sequential"``; the posterior's :attr:`~fgraph.inference.engine.Posterior.plan` says
which ran, and for a batched run its groups, levels and fallbacks.
"""

from __future__ import annotations

import weakref
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from fgraph.bulk import paused_collector
from fgraph.exceptions import ScheduleError
from fgraph.inference.batched import shapes_of, stacked_node
from fgraph.inference.compute import compute_entry, vague_for
from fgraph.inference.path_runs import run_unit
from fgraph.inference import paths as _paths
from fgraph.inference.paths import Path, ends_of, find_paths, unit_levels
from fgraph.inference.store import FORMS, MessageStore
from fgraph.messages.gaussian import Gaussian
from fgraph.model.composites import Composite

__all__ = ["PlanGroup", "SchedulePlan", "compile_plan", "run_plan", "choose", "AGREE", "AUTO_MIN", "PLANS"]

#: The stacked result of a group and the rule run on one member alone must agree to this, relative to the
#: largest entry of the message (the batched run is claimed equal to the sequential one to this).
AGREE = 1e-12

#: Under ``plan="auto"``, schedules of at least this many messages run batched: below it the compilation
#: costs about as much as it saves.
AUTO_MIN = 64

#: The rule calls a path's unit is counted as when ``plan="auto"`` compares the plan with the schedule (its
#: element runs and the scan's combines, which do not grow with the path's length in number).
_UNIT_CALLS = 8

#: The generic rule of composites, which runs the inside graph (:mod:`fgraph.inference.composites`): its
#: groups run message by message; a composite's own rules stack as other nodes' do.
_INSIDE_RULE = "composite_inside"

#: The values of ``run(..., plan=)``.
PLANS = ("auto", "batched", "sequential")


@dataclass(frozen=True)
class PlanGroup:
    """Entries of one level that run as one rule call (or, with a reason, one by one).

    Attributes
    ----------
    level : int
    rule : str
        The rule's name.
    kind : str
        The node type.
    interface : str
        The outgoing interface.
    entries : tuple of int
        The 0-based positions of the group's entries in the schedule.
    batched : bool
        Whether the group runs as one stacked call (a group of one message never does).
    reason : str
        Why a group of several messages runs message by message ("" when it does not).
    """

    level: int
    rule: str
    kind: str
    interface: str
    entries: tuple
    batched: bool
    reason: str = ""

    @property
    def size(self) -> int:
        return len(self.entries)

    def __str__(self) -> str:
        how = "stacked" if self.batched else ("one by one: " + self.reason if self.reason else "single")
        return f"{self.level:>6}  {self.size:>6}  {self.kind}.{self.interface}  [{self.rule}]  {how}"


@dataclass(frozen=True)
class SchedulePlan:
    """How a schedule ran: sequentially, or in levels of stacked groups.

    Attributes
    ----------
    strategy : {"batched", "sequential"}
    reason : str
        Why this strategy (the option, or what ``plan="auto"`` saw).
    groups : tuple of PlanGroup
        In the order they run (empty for a sequential run).
    levels : int
    messages : int
        Number of scheduled messages.
    """

    strategy: str
    reason: str
    groups: tuple = ()
    levels: int = 0
    messages: int = 0

    @property
    def stacked(self) -> int:
        """Number of messages computed by stacked calls."""
        return sum(grp.size for grp in self.groups if grp.batched)

    def fallbacks(self) -> tuple:
        """The groups of several messages that run message by message, each with its reason."""
        return tuple(grp for grp in self.groups if not grp.batched and grp.reason)

    def describe(self) -> str:
        """One line: strategy, messages, levels, groups, stacked messages."""
        if self.strategy == "sequential":
            return f"sequential: {self.messages} messages one by one ({self.reason})"
        calls = sum(1 if grp.batched else grp.size for grp in self.groups)
        return (f"batched: {self.messages} messages in {self.levels} levels of {len(self.groups)} groups, "
                f"{self.stacked} of them in stacked calls; {calls} rule calls ({self.reason})")

    def __str__(self) -> str:
        lines = [self.describe()]
        if self.groups:
            lines.append(f"{'level':>6}  {'size':>6}  message  [rule]  how")
            shown = [grp for grp in self.groups if grp.size > 1][:30]
            lines += [str(grp) for grp in shown]
            rest = len(self.groups) - len(shown)
            if rest:
                lines.append(f"        ... and {rest} more groups ({sum(g.size == 1 for g in self.groups)} "
                             f"of one message)")
            reasons: dict = {}
            for grp in self.fallbacks():
                reasons[grp.reason] = reasons.get(grp.reason, 0) + grp.size
            lines += [f"  one by one ({n} messages): {why}" for why, n in reasons.items()]
        return "\n".join(lines)


class _Compiled:
    """A schedule's levels and groups, with what running them needs (slots, stacked nodes)."""

    def __init__(self, schedule):
        g = self.g = schedule.graph
        entries = self.entries = schedule.entries  # (not the schedule: the cache must not keep it alive)
        self.key_of = [(e.node, e.interface) for e in entries]
        slot_of = self.slot_of = {m: k for k, m in enumerate(self.key_of)}
        dims = [g.edges[e.edge].dim for e in entries]
        self.open_slot: dict = {}  # open edge -> its slot (boundary or vague message)
        level: list = []
        facts: dict = {}  # node -> (facts, node type, kind)
        static: dict = {}  # what decides a group besides the level -> its number
        keyed: dict = {}  # (level, static number) -> (member positions, their inbound slots)
        unread: dict = {}  # position -> the highest level that must not see its message yet
        reads: list = []  # position -> its inbound slots
        opens: list = []  # position -> which of its inbound messages enter from an open edge
        duals: list = []  # position -> whether it involves dual messages
        rules = schedule.rules
        other = ends_of(g)
        flags: dict = {}  # (inputs, conversions, form) -> (dual messages, conversions to dual)
        any_dual = False
        open_slot = self.open_slot
        closed = {1: (False,), 2: (False, False), 3: (False, False, False)}
        known = schedule.reads  # (the scheduler's record of what each entry reads, where it has one)
        for k, e in enumerate(entries):
            n = e.node
            ins, opened, lv = [], None, 0
            row = known[k] if known is not None else None
            for j, (iface, _) in enumerate(e.inputs):
                if row is not None:
                    s = row[j]
                else:
                    src = other.get((n, iface))
                    s = -1 if src is None else slot_of[src]
                if s < 0:
                    edge = g.conn[n][iface]
                    s = open_slot.get(edge)
                    if s is None:
                        s = open_slot[edge] = len(dims)
                        dims.append(g.edges[edge].dim)
                    if opened is None:
                        opened = [False] * len(e.inputs)
                    opened[j] = True
                else:
                    if level[s] >= lv:
                        lv = level[s] + 1
                ins.append(s)
            q = len(ins)
            opened = tuple(opened) if opened is not None else closed.get(q) or (False,) * q
            # (the choices' tuples are shared by the entries that made the same choice: looked at once)
            flag = flags.get((id(e.inputs), id(e.conversions), e.form))
            if flag is None:
                flag = flags[(id(e.inputs), id(e.conversions), e.form)] = (
                    e.form == "dual" or any(f == "dual" for _, f in e.inputs),
                    any(to == "dual" for *_, to in e.conversions))
            dual = flag[0]
            any_dual = any_dual or dual or flag[1]
            for iface, _, to in (e.conversions if flag[1] else ()):
                if to == "dual":  # reads the forward message on the edge, if the schedule has computed it
                    ref = slot_of.get((n, iface))
                    if ref is not None and ref < k:
                        lv = max(lv, level[ref] + 1)
                    elif ref is not None:  # it must not be computed before this entry either
                        unread[ref] = max(unread.get(ref, 0), lv)
            if k in unread:
                lv = max(lv, unread[k] + 1)
            level.append(lv)
            reads.append(ins)
            opens.append(opened)
            duals.append(dual)
        self.dims = dims
        self.units = []
        self.static: dict = {}  # what the paths' units keep from run to run (fgraph.inference.paths.run_unit)
        # a schedule with a path of paths.MIN_PATH nodes to scan is at least that many levels deep
        # (dual messages carry a reference to the forward message on their edge: left to the levels)
        deep = level and max(level) >= _paths.MIN_PATH and not any_dual
        paths = find_paths(g, entries, self.slot_of, other=other) if deep else []
        scanned = unit_levels(len(entries), reads, paths) if paths else None
        if scanned is not None:
            level, at = scanned
            for u, path in enumerate(paths):
                for forward, slots in ((True, path.forward), (False, path.backward)):
                    if slots:
                        self.units.append(_PathUnit(at[2 * u + (not forward)], path, forward,
                                                    sorted(slots)))
        numbers: dict = {}  # for _number
        fids: dict = {}  # what decides a node's stacking (type, signature, shapes, dimensions) -> its number
        member = np.zeros(len(entries), dtype=bool)
        for unit in self.units:
            member[unit.members] = True
        for k in np.flatnonzero(~member).tolist():  # (a path's messages need no group)
            e = entries[k]
            n = e.node
            f = facts.get(n)
            if f is None:
                node = g.nodes[n]
                conn = g.conn[n]
                fkey = (type(node), node.kind, node.signature(), shapes_of(node),
                        tuple(g.edges[conn[i]].dim for i in node.interfaces))
                fid = fids.get(fkey)
                if fid is None:
                    fid = fids[fkey] = len(fids)
                f = facts[n] = (fid, type(node), node.kind)
            skey = (id(rules[k]), f[0], e.interface, _number(e.inputs, numbers), _number(e.conversions, numbers),
                    e.form, opens[k])
            sid = static.get(skey)
            if sid is None:
                sid = static[skey] = len(static)
                static[sid] = (rules[k], f[1], f[2], e.interface, e.inputs, opens[k], duals[k])
            got = keyed.get((level[k], sid))
            if got is None:
                keyed[(level[k], sid)] = got = ([], [])
            got[0].append(k)
            got[1].append(reads[k])
        self.levels = max(level) + 1 if level else 0
        self.groups = []
        for (lv, sid), (members, ins) in sorted(keyed.items(), key=lambda kv: (kv[0][0], kv[1][0][0])):
            rule, cls, kind, iface, inputs, opened, dual = static[sid]
            grp = _Group(level=lv, rule=rule, kind=kind, iface=iface, inputs=inputs, opened=opened, members=members,
                         ins=ins)
            if len(members) > 1:
                if dual:
                    grp.reason = "dual messages (each carries a reference to the forward message)"
                elif issubclass(cls, Composite) and rule.name == _INSIDE_RULE:
                    grp.reason = "composite nodes (their rule runs their inside graphs)"
            self.groups.append(grp)
        self.calls = sum(1 if len(grp.members) > 1 and not grp.reason else len(grp.members) for grp in self.groups)
        self.calls += _UNIT_CALLS * len(self.units)
        if self.units:
            self.levels = max(self.levels, 1 + max(unit.level for unit in self.units))
            self.groups = sorted(self.groups + self.units, key=lambda grp: (grp.level, grp.members[0]))
        self._plan = None  # the plan's groups, until a group's reason changes

    def plan(self, reason: str) -> SchedulePlan:
        reasons = tuple(grp.reason + getattr(grp, "note", "") for grp in self.groups if len(grp.members) > 1)
        if self._plan is None or self._plan[0] != reasons:
            groups = tuple(grp.summary() if isinstance(grp, _PathUnit) else
                           PlanGroup(level=grp.level, rule=grp.rule.name, kind=grp.kind, interface=grp.iface,
                                     entries=tuple(grp.members), batched=len(grp.members) > 1 and not grp.reason,
                                     reason=grp.reason) for grp in self.groups)
            self._plan = (reasons, groups)
        return SchedulePlan("batched", reason, self._plan[1], self.levels, len(self.entries))


def _number(value: tuple, numbers: dict) -> int:
    """A small int for a tuple of an entry's choice, equal for equal tuples: looked up by the object's id
    first (the entries that made one choice share its tuples; the entries hold them, so ids stay theirs
    while a plan compiles), by value the first time an object is seen."""
    got = numbers.get(id(value))
    if got is None:
        got = numbers[id(value)] = numbers.setdefault(value, len(numbers))
    return got


class _PathUnit:
    """One direction of a long path, run as a scan (:mod:`fgraph.inference.paths`), or where it cannot, its
    messages one by one in the schedule's order (``reason`` says why)."""

    __slots__ = ("level", "path", "forward", "members", "reason", "note")

    def __init__(self, level: int, path: Path, forward: bool, members: list):
        self.level, self.path, self.forward, self.members = level, path, forward, members
        self.reason = ""
        self.note = ""  # which nodes a scanned run computed by their rules between its scans, and why

    def summary(self) -> PlanGroup:
        return PlanGroup(level=self.level, rule="scan", kind="path", interface="forward" if self.forward else
                         "backward", entries=tuple(self.members), batched=not self.reason,
                         reason=self.reason or self.note)


class _Group:
    """A group while it runs: its members (schedule positions), and as arrays for a stacked call their
    slots ``out (k,)`` and inbound slots ``ins (k, len(inputs))``."""

    __slots__ = ("level", "rule", "kind", "iface", "inputs", "opened", "members", "out", "ins", "reason", "node",
                 "checked")

    def __init__(self, *, level, rule, kind, iface, inputs, opened, members, ins):
        self.level, self.rule, self.kind, self.iface = level, rule, kind, iface
        self.inputs, self.opened, self.members = inputs, opened, members
        self.out = self.ins = None
        if len(members) > 1:
            self.out = np.array(members, dtype=np.intp)
            self.ins = np.array(ins, dtype=np.intp).reshape(len(members), len(inputs))
        self.reason = ""
        self.node = None  # the stacked node, once built
        self.checked = False  # whether a stacked run has been compared with runs of single members


# per schedule: its compiled plan (schedules are immutable; the entry goes with the schedule)
_COMPILED: dict = {}


@paused_collector
def _compiled(schedule) -> _Compiled:
    key = id(schedule)
    got = _COMPILED.get(key)
    if got is not None and got[0]() is schedule:
        return got[1]
    comp = _Compiled(schedule)
    _COMPILED[key] = (weakref.ref(schedule, lambda _, k=key: _COMPILED.pop(k, None)), comp)
    return comp


def compile_plan(schedule) -> SchedulePlan:
    """The batched plan of a schedule, before it runs (a run may move groups to the fallback).

    Parameters
    ----------
    schedule : Schedule

    Returns
    -------
    SchedulePlan
    """
    return _compiled(schedule).plan("compiled")


class _Computed(dict):
    """The messages computed so far, ``(node, interface) -> Gaussian``: those computed on their own are held,
    the stacked ones are read from the store on first access (a plain dict lookup once there)."""

    def __init__(self, slot_of, store, in_store):
        super().__init__()
        self.slot_of, self.store, self.in_store = slot_of, store, in_store

    def __missing__(self, key) -> Gaussian:
        s = self.slot_of[key]
        if not self.in_store[s]:
            raise KeyError(key)
        got = self[key] = self.store.message(s)
        return got

    def get(self, key, default=None):
        try:
            return self[key]
        except KeyError:
            return default


class _Messages(Mapping):
    """A batched run's messages as a read-only mapping ``(node, interface) -> Gaussian``."""

    __slots__ = ("_computed",)

    def __init__(self, computed: _Computed):
        self._computed = computed

    def __getitem__(self, key) -> Gaussian:
        return self._computed[key]

    def __iter__(self):
        return iter(self._computed.slot_of)

    def __len__(self) -> int:
        return len(self._computed.slot_of)

    def __contains__(self, key) -> bool:
        return key in self._computed.slot_of


@paused_collector
def run_plan(schedule, boundary: dict, reason: str) -> tuple:
    """Run a schedule by its batched plan: ``(messages, plan)``.

    Parameters
    ----------
    schedule : Schedule
    boundary : dict of str to Gaussian
        The boundary messages, checked against the schedule.
    reason : str
        Why the batched plan runs (recorded on the plan).

    Returns
    -------
    messages : Mapping of (node, interface) to Gaussian
    plan : SchedulePlan
        With the groups that fell back during the run and why.
    """
    comp = _compiled(schedule)
    g, entries, rules = comp.g, schedule.entries, schedule.rules
    store = MessageStore(comp.dims, scales=True)
    in_store = np.zeros(len(comp.dims), dtype=bool)
    msgs = _Computed(comp.slot_of, store, in_store)
    for edge, s in comp.open_slot.items():
        msg = boundary.get(edge) or vague_for(g, edge)
        if not msg.batch_shape and msg.form in FORMS:
            store.put(np.array([s]), _lift(msg), classify=False)
            in_store[s] = True
    cache: dict = {}  # the paths' elements, from the first of their two units to run
    for grp in comp.groups:
        if isinstance(grp, _PathUnit):
            got = run_unit(grp.path, grp.forward, g, entries, rules, comp.key_of, msgs,
                           lambda slots: _gather(comp, store, msgs, slots), boundary, cache, comp.static)
            grp.reason = got if isinstance(got, str) else ""
            if grp.reason:
                grp.note = ""
                for j in grp.members:
                    e = entries[j]
                    msgs[(e.node, e.interface)] = compute_entry(g, e, rules[j], msgs, boundary)
            else:
                parts, grp.note = got
                for slots, part in parts:
                    store.put(slots, part, classify=False)
                    in_store[slots] = True
            continue
        out = None
        if grp.out is not None and not grp.reason:
            out = _stacked(comp, grp, store, msgs, boundary)
        if out is None:
            for j in grp.members:
                e = entries[j]
                msgs[(e.node, e.interface)] = compute_entry(g, e, rules[j], msgs, boundary)
        else:
            store.put(grp.out, out, classify=False)
            in_store[grp.out] = True
    return _Messages(msgs), comp.plan(reason)


def _stacked(comp, grp, store, msgs, boundary):
    """The group's messages by one stacked rule call, or None (then it runs message by message, and its
    reason says why)."""
    g, entries = comp.g, comp.entries
    first = int(grp.out[0])
    entry = entries[first]
    n0 = entry.node
    args, bound = {}, {}
    for col, (iface, _) in enumerate(grp.inputs):
        got = _gather(comp, store, msgs, grp.ins[:, col])
        if got is None:
            grp.reason = "inbound messages with batch axes or from the open side"
            return None
        if grp.opened[col]:
            bound[g.conn[n0][iface]] = got
        else:
            args[g.other_end(n0, iface)] = got
    if grp.node is None:
        grp.node = stacked_node([g.nodes[entries[j].node] for j in grp.out.tolist()], composites=True)
        if grp.node is None:
            grp.reason = ("parameters that differ other than as matrices or messages of one shape, or have "
                          "batch axes")
            return None
    try:
        out = compute_entry(g, entry, grp.rule, args, bound, node=grp.node)
    except Exception as exc:  # noqa: BLE001 - any failure of a stacked call: each message runs on its own,
        # where its own error (if any) is raised
        grp.reason = f"the stacked call failed ({type(exc).__name__}: {exc})"
        return None
    if out.batch_shape != (len(grp.out),):
        grp.reason = f"the stacked call returned batch shape {out.batch_shape} for {len(grp.out)} messages"
        return None
    if not grp.checked:
        for row in (0, len(grp.out) - 1):
            j = int(grp.out[row])
            try:
                alone = compute_entry(g, entries[j], grp.rule, msgs, boundary)
            except Exception:  # noqa: BLE001 - the message-by-message run raises it with its own context
                alone = None
            if alone is None or not _agree(out, row, alone):
                grp.reason = ("the stacked call disagreed with the rule run on one message (the rule does not "
                              "broadcast over a leading axis)")
                return None
        grp.checked = True
    return out


def _agree(stacked: Gaussian, row: int, alone: Gaussian) -> bool:
    """Whether row ``row`` of ``stacked`` is ``alone`` to :data:`AGREE` of its size (and so is its log
    scale)."""
    if alone.form != stacked.form or alone.batch_shape:
        return False
    for x, y in zip(stacked.native(), alone.native()):
        x = np.broadcast_to(x, stacked.batch_shape + x.shape[x.ndim - y.ndim:])[row]
        if x.shape != y.shape or np.abs(x - y).max(initial=0.0) > AGREE * (1.0 + np.abs(y).max(initial=0.0)):
            return False
    a, b = stacked.log_scale, alone.log_scale
    if (a is None) != (b is None):
        return False
    return a is None or abs(float(a[row]) - float(b)) <= AGREE * (1.0 + abs(float(b)))


def _gather(comp, store: MessageStore, msgs: _Computed, slots: np.ndarray):
    """The messages in ``slots`` (one form, one dimension) stacked along a leading axis, or None where one
    of them has batch axes or enters from the open side without being stored."""
    if msgs.in_store[slots].all():
        return store.gather(slots)
    if (slots >= len(comp.key_of)).any():
        return None
    got = [msgs[comp.key_of[s]] for s in slots.tolist()]
    if any(m.batch_shape for m in got):
        return None
    a, B = zip(*(m.native() for m in got))
    ls = None if any(m.log_scale is None for m in got) else np.array([float(m.log_scale) for m in got])
    return Gaussian(got[0].form, np.stack(a), np.stack(B), ls)


def _lift(msg: Gaussian) -> Gaussian:
    """One message without batch axes as a stack of one."""
    a, B = msg.native()
    ls = None if msg.log_scale is None else np.asarray(msg.log_scale)[None]
    return Gaussian(msg.form, a[None], B[None], ls)


def choose(plan, schedule) -> tuple:
    """``(strategy, reason)`` for a run's ``plan=`` option and its schedule.

    ``"auto"`` takes the batched plan for a schedule of at least :data:`AUTO_MIN` messages whose plan makes
    at most half as many rule calls as there are messages: a deep, narrow schedule (a long chain, whose
    messages depend on each other one after another) gains nothing from it.
    """
    if plan not in PLANS:
        raise ScheduleError(f"plan must be one of {PLANS}, got {plan!r}")
    n = len(schedule.entries)
    if plan != "auto":
        return plan, f"plan={plan!r}"
    if n < AUTO_MIN:
        return "sequential", f"auto: {n} messages, under {AUTO_MIN}"
    calls = _compiled(schedule).calls
    if 2 * calls > n:
        return "sequential", (f"auto: the batched plan would make {calls} rule calls for {n} messages (a deep, "
                              f"narrow schedule)")
    return "batched", f"auto: {n} messages in {calls} rule calls"
