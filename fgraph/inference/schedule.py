"""Message schedules: derived from the graph, inspectable as data, separate from execution.

:func:`schedule` computes, for a cycle-free graph and a set of target edges (default: all), the minimal list
of messages that gives every target both of its messages, each message after the messages it needs. For
each entry it then chooses a rule from the registry (:mod:`fgraph.rules`) and the parametrisation of every
inbound message, so that no singular matrix is inverted:

* every message carries a structural *status* (its covariance or precision is ``definite``, ``singular``
  or ``zero``; dual messages have status ``dual``), propagated by each rule's ``check``;
* a message may be converted to another form only when its matrix is definite (or, to the dual form, when
  the forward message on its edge is known);
* among the applicable rules the engine takes the cheapest: one unit per conversion plus the rule's
  priority (forward messages through matrices prefer moments, backward ones canonical, as in the seed
  paper's Figure 1), plus the caller's preferences (``prefer=``, ``backward="dual"``).

The result is a :class:`Schedule`: numbered :class:`ScheduleEntry` records naming the node, outgoing
interface, edge, direction, rule, inbound forms and conversions, printable as a table. Running it is
:func:`fgraph.run`. The schedule of a loopy graph is documented in :func:`fgraph.loopy_bp`.

Examples
--------
>>> import numpy as np, fgraph as fg
>>> g = fg.Graph("walk")
>>> g.source("x0", [0.0], [[1.0]], name="prior")
'prior'
>>> g.add(fg.MatMul([[1.0]], label="A"), "x1", "x0", name="A")
'A'
>>> g.observe("x1", [1.0], [[0.5]], name="y")
'y'
>>> s = fg.schedule(g)
>>> [(e.node, e.interface, e.direction, e.rule) for e in s]  # doctest: +NORMALIZE_WHITESPACE
[('prior', 'out', 'forward', 'source_out_moments'), ('A', 'out', 'forward', 'matmul_out_moments'),
 ('y', 'in', 'backward', 'observation_in_moments'), ('A', 'in', 'backward', 'matmul_in_canonical')]
"""

from __future__ import annotations

import dataclasses


from fgraph import rules as _rules
from fgraph.bulk import paused_collector
from fgraph.exceptions import DimensionError, FGraphError, GraphError, RuleNotFoundError, ScheduleError
from fgraph.inference.compute import compute_entry, vague_for
from fgraph.messages.gaussian import Gaussian
from fgraph.model.composites import Composite
from fgraph.model.graph import Graph
from fgraph.model.nodes import covariance_status
from fgraph.validate import edge_list

from . import trees as _trees
from .records import Inbound, Schedule, ScheduleEntry

__all__ = ["Schedule", "ScheduleEntry", "Inbound", "schedule"]

_CONVERSION_COST = 1.0
_RISKY_COST = 5.0
_PREFER_COST = 3.0
_DUAL_PREFER_COST = 1.5


def _numeric_status(msg) -> str:
    return "dual" if msg.form == "dual" else covariance_status(msg.native()[1])


_DEGENERACY = {"definite": 0, "singular": 1, "zero": 2, "dual": -1}


def _worse(structural: str, numeric: str) -> str:
    if "dual" in (structural, numeric):
        return structural
    return structural if _DEGENERACY[structural] >= _DEGENERACY[numeric] else numeric


#: (form, status, dual_ok) -> (its one Inbound, a small int standing for it in the rule choice's key)
_INTERNED: dict = {}


def _interned(form: str, status: str, dual_ok: bool) -> tuple:
    key = (form, status, dual_ok)
    got = _INTERNED.get(key)
    if got is None:
        got = _INTERNED[key] = (Inbound(form, status, dual_ok), len(_INTERNED))
    return got


_ENTRY_FIELDS = tuple(f.name for f in dataclasses.fields(ScheduleEntry))


def _entry(*values) -> ScheduleEntry:
    """A ScheduleEntry of ``values`` in field order, made without the frozen dataclass's per-field
    ``object.__setattr__`` (its ``__init__`` checks nothing: the same object)."""
    entry = object.__new__(ScheduleEntry)
    entry.__dict__.update(zip(_ENTRY_FIELDS, values))
    return entry


def _inbound_of_message(msg) -> Inbound:
    return Inbound(msg.form, _numeric_status(msg), False)


class _Planner:
    """Derives a schedule; holds the per-derivation state."""

    def __init__(self, graph: Graph, *, prefer, backward, boundary, memo=None):
        if prefer not in (None, "moments", "canonical"):
            raise ScheduleError(f"prefer must be None, 'moments' or 'canonical', got {prefer!r}")
        if backward not in ("canonical", "dual"):
            raise ScheduleError(f"backward must be 'canonical' or 'dual', got {backward!r}")
        self.g = graph
        self.prefer = prefer
        self.backward = backward
        self.boundary = boundary
        self.done: dict = {}  # message -> entry position
        self.entries: list = []
        self.rules: list = []
        self.reads: list = []  # per entry, the positions of the entries its inputs read (-1: an open edge)
        self.memo = {} if memo is None else memo
        self._dual_cache: dict = {}
        self.values: dict = {}
        self._probed = 0
        self.boundary_values: dict = {}
        # the graph's wiring as lookups, read once: each end's other end, the ends whose messages run
        # along their edge, the plain dependencies of each message and each node's signature
        self._other: dict = {}
        self._along: set = set()
        for edge in graph.edges.values():
            ends = edge.ends
            if len(ends) == 2:
                a, b = ends
                self._other[a], self._other[b] = b, a
            if edge.tail >= 0:
                self._along.add(ends[edge.tail])
        self._deps: dict = {}
        self._signature: dict = {}

    # dependencies ------------------------------------------------------------
    def deps(self, msg, extras: bool):
        """Messages ``msg`` needs: the inbound messages on the node's other interfaces (sum-product) and,
        for a backward message in dual mode (``extras``), the forward messages its dual rules read."""
        if not extras:
            got = self._deps.get(msg)
            if got is not None:
                return got
        n, i = msg
        g = self.g
        other = self._other
        out = []
        for k in g.nodes[n].interfaces:
            if k == i:
                continue
            src = other.get((n, k))
            if src is not None:
                out.append(src)
        if not extras:
            self._deps[msg] = out
            return out
        if self.has_dual(g.nodes[n], i):
            conn = g.conn[n]
            ref = other.get(msg)
            if ref is not None:
                out.append(ref)
            for k in g.nodes[n].interfaces:
                if k != i and (n, k) in self._along and conn[k] != conn[i]:
                    out.append((n, k))
        return out

    def closure_sizes(self, roots) -> dict:
        """For each message of ``roots``, ``(messages it needs, backward messages among them from inner
        nodes)`` by sum-product dependencies (the second count is zero for the filter's forward messages),
        from the graph's rooted trees (:func:`fgraph.inference.trees.closure_sizes`)."""
        return _trees.closure_sizes(self.g, _trees.rooted(self.g), self._along, roots)

    def has_dual(self, node, iface) -> bool:
        """Whether a dual-form rule exists for this message (then it reads forward messages too)."""
        key = (node.kind, iface)
        got = self._dual_cache.get(key)
        if got is None:
            got = any(r.out == "dual" for r in _rules.candidates(node.kind, iface))
            self._dual_cache[key] = got
        return got

    def _extras(self, msg, parent_extras: bool) -> bool:
        # In dual mode, backward messages reached from backward messages read the forward messages on
        # their edges; forward messages, and everything they need, are plain sum-product (the filter).
        return self.backward == "dual" and parent_extras and msg not in self._along

    def visit(self, root, forbidden=frozenset()):
        done = self.done
        if root in done:
            return
        deps, extras, finalize = self.deps, self._extras, self.finalize
        ex = extras(root, True)
        stack = [(root, iter(deps(root, ex)), ex)]
        onpath = {root}
        while stack:
            msg, it, ex = stack[-1]
            for d in it:
                if d in done:
                    continue
                if d in onpath:
                    raise ScheduleError(f"messages depend on each other in a cycle at {d[0]}.{d[1]}")
                if d in forbidden:
                    raise ScheduleError(
                        f"the partial schedule computes {d[0]}.{d[1]} after a message that needs it "
                        f"({msg[0]}.{msg[1]})"
                    )
                dex = extras(d, ex)
                stack.append((d, iter(deps(d, dex)), dex))
                onpath.add(d)
                break
            else:
                stack.pop()
                onpath.discard(msg)
                finalize(msg)

    # rule choice ---------------------------------------------------------------
    def finalize(self, msg):
        n, i = msg
        g = self.g
        node = g.nodes[n]
        done, entries, other = self.done, self.entries, self._other
        avail = {}
        read = {}  # interface -> the position of the entry read there (-1: through an open edge)
        codes = []  # the inbound messages' interned codes: the rule choice's key (as avail, cheaper to hash)
        for k in node.interfaces:  # what is known of each inbound message (this runs for every message)
            ref = done.get((n, k))  # the forward message a dual form on this edge is expressed against
            dual_ok = ref is not None and (entries[ref].form == "moments" or entries[ref].status == "definite")
            src = other.get((n, k))
            if src is None:
                b = self.boundary.get(g.conn[n][k])
                info, code = (_interned("canonical", "zero", dual_ok) if b is None else
                              _interned(b.form, b.status, dual_ok))
                read[k] = -1
            else:
                pos = done.get(src)
                if pos is None:
                    continue
                e = entries[pos]
                info, code = _interned(e.form, e.status, dual_ok)
                read[k] = pos
            avail[k] = info
            codes.append(k)
            codes.append(code)
        backward = msg not in self._along
        sig = self._signature.get(n)
        if sig is None:
            sig = self._signature[n] = node.signature()
        key = (type(node), node.kind, sig, i, tuple(codes), backward)
        choice = self.memo.get(key)
        if choice is None:
            try:
                choice = self.choose(node, i, avail, backward)
                self.memo[key] = choice
            except RuleNotFoundError as exc:
                choice = self.choose_numeric(node, i, avail, backward, exc)
        rule, inputs, conversions, status, form = choice
        entry = _entry(len(entries) + 1, n, i, g.conn[n][i], node.kind, "backward" if backward else "forward",
                       rule.name, inputs, conversions, form, status)
        done[msg] = len(entries)
        entries.append(entry)
        self.rules.append(rule)
        self.reads.append(tuple([read[iface] for iface, _ in inputs]))

    def value(self, msg):
        """The numeric value of a scheduled message (computing the schedule's prefix once, on demand)."""
        pos = self.done[msg]
        while self._probed <= pos:
            e, r = self.entries[self._probed], self.rules[self._probed]
            self.values[e.message] = compute_entry(self.g, e, r, self.values, self.boundary_values)
            self._probed += 1
        return self.values[msg]

    def inbound_value(self, n, k):
        src = self.g.other_end(n, k)
        if src is None:
            edge = self.g.conn[n][k]
            if edge in self.boundary_values:
                return self.boundary_values[edge]
            if edge in self.boundary:
                raise KeyError(edge)  # only the form of this boundary message is known
            return vague_for(self.g, edge)
        return self.value(src)

    def choose_numeric(self, node, out, avail, backward, exc):
        """When no rule applies by structure: look at the actual inbound messages (their exact statuses),
        then try the numeric fallback rules. Raises ``exc`` when nothing works."""
        try:
            values = {k: self.inbound_value(node.name, k) for k in avail}
        except (KeyError, FGraphError):
            raise exc from None
        # the numbers may only make a status more degenerate: a structurally singular message whose matrix
        # looks definite is round-off around an exact zero (a tiny variance of a clamped direction)
        num = {k: Inbound(v.form, _worse(avail[k].status, _numeric_status(v)), avail[k].dual_ok)
               for k, v in values.items()}
        try:
            return self.choose(node, out, num, backward)
        except RuleNotFoundError:
            pass
        got = self.local_rule(node, out, values)
        if got is None:
            raise exc
        return got

    def local_rule(self, node, out, values):
        """The first numeric fallback rule (:mod:`fgraph.rules.local`) that computes the message from the
        inbound ``values`` (every other interface's), as a choice, or None."""
        others = {k: values[k] for k in node.interfaces if k != out and k in values}
        if len(others) != len(node.interfaces) - 1:
            return None
        for rule in _rules.candidates("local", "*"):
            status = rule.check(node, out, others)
            if status is not None:
                inputs = tuple((k, values[k].form) for k in node.interfaces if k != out)
                return rule, inputs, (), status, rule.out
        return None

    def choose(self, node, out, avail, backward):
        cands = _rules.candidates(node.kind, out)
        if isinstance(node, Composite):
            cands += _rules.candidates("composite", "*")
        best = None
        for order, rule in enumerate(cands):
            if rule.numeric:
                continue
            if best is not None and best[0][0] <= rule.priority:
                continue  # its cost is at least its priority, and a later rule loses a tie: no need to check it
            res = self.evaluate(rule, node, out, avail)
            if res is None:
                continue
            cost, inputs, conversions, status, form = res
            cost += rule.priority
            if self.prefer is not None and form != self.prefer and form != "dual":
                cost += _PREFER_COST
            if self.backward == "dual" and backward and form != "dual":
                cost += _DUAL_PREFER_COST
            if self.backward != "dual" and form == "dual":
                continue
            if best is None or (cost, order) < best[0]:
                best = ((cost, order), (rule, inputs, conversions, status, form))
        if best is None:
            raise _rules.missing_rule_error(node, out, self.g.conn[node.name][out], avail)
        return best[1]

    def evaluate(self, rule, node, out, avail, *, raw: bool = False):
        """``(cost, inputs, conversions, status, form)`` of ``rule`` for this message, or None where it does
        not apply; ``raw`` keeps a risky status's ``"?"`` (the check cannot tell) instead of costing it."""
        spec = rule.inputs
        pairs = list(spec) if isinstance(spec, tuple) else spec.assign(node, out, avail)
        if pairs is None:
            return None
        cost = 0.0
        conversions = []
        statuses = []
        for iface, form in pairs:
            info = avail.get(iface)
            if info is None:
                return None
            c = _rules.conversion(info, form)
            if c is None:
                return None
            cost += c[0] * _CONVERSION_COST
            statuses.append(c[1])
            if c[0]:
                conversions.append((iface, info.form, form))
        if rule.out == "*":
            res = rule.check(node, (out, [(i, avail[i]) for i, _ in pairs]))
        else:
            res = rule.check(node, statuses)
        if res is None:
            return None
        if isinstance(res, tuple):
            status, form = res
        else:
            status, form = res, rule.out
        if status.startswith("?") and not raw:
            status = status[1:]
            cost += _RISKY_COST
        return cost, tuple(pairs), tuple(conversions), status, form


@paused_collector
def schedule(graph: Graph, targets=None, *, messages=None, partial=None, prefer: str | None = None,
             backward: str = "canonical", expand: bool = False, boundary=None) -> Schedule:
    """Derive the message schedule of a cycle-free graph.

    Parameters
    ----------
    graph : Graph
    targets : iterable of str, optional
        Edges whose marginals are wanted (default: every edge). Both messages of each are scheduled.
    messages : iterable of (str, str), optional
        Further single messages ``(node, interface)`` to compute.
    partial : iterable of (str, str), optional
        A partial schedule: these messages come first, in this order; the schedule is validated (each
        message may only need messages computed before it) and completed.
    prefer : {None, "moments", "canonical"}
        Favour rules whose output is in this form wherever the inputs allow (the marginals do not change).
    backward : {"canonical", "dual"}
        Form of backward messages: canonical (information filter / RTS-style) or the dual pair
        ``(xi_tilde, W_tilde)`` of Loeliger et al. (modified Bryson-Frazier; safe for unobservable systems).
    expand : bool
        Flatten composite nodes into their insides instead of using their (shortcut) rules.
    boundary : dict of str to Gaussian, optional
        Messages entering the graph on the open side of half edges (default: vague).

    Returns
    -------
    Schedule

    Raises
    ------
    CycleError
        If the graph has a cycle (use :func:`fgraph.loopy_bp`).
    GraphError
        For unknown target edges or a dangling edge.
    RuleNotFoundError
        When no registered rule computes a message from the available forms.
    """
    if not isinstance(graph, Graph):
        raise GraphError(f"schedule() takes a Graph first, got {type(graph).__name__}")
    source = graph
    if expand:
        graph = graph.flatten()
    graph.check_complete()
    graph.check_acyclic()
    binfo = {}
    for edge, msg in (boundary or {}).items():
        if edge not in graph.edges:
            raise GraphError(f"boundary message for unknown edge {edge!r}")
        if not graph.edges[edge].is_half:
            raise GraphError(f"boundary message for edge {edge!r}, which is not a half edge")
        if not isinstance(msg, (Gaussian, Inbound)):
            raise ScheduleError(f"boundary message on edge {edge!r}: expected a Gaussian, got {type(msg).__name__}")
        if isinstance(msg, Gaussian) and msg.dim != graph.edges[edge].dim:
            raise DimensionError(f"boundary message on edge {edge!r} has dimension {msg.dim}, but the edge has "
                                 f"dimension {graph.edges[edge].dim}")
        binfo[edge] = msg if isinstance(msg, Inbound) else _inbound_of_message(msg)
    planner = _Planner(graph, prefer=prefer, backward=backward, boundary=binfo)
    planner.boundary_values = {e: m for e, m in (boundary or {}).items() if not isinstance(m, Inbound)}
    if targets is None:
        targets = list(graph.edges) if messages is None else []
    targets = edge_list(targets, "targets")
    for t in targets:
        if t not in graph.edges:
            raise GraphError(f"target edge {t!r} is not in graph {graph.name!r}")
    wanted = []
    for t in targets:
        for end in graph.edges[t].ends:
            wanted.append(end)
    for m in messages or ():
        m = tuple(m)
        _check_message(graph, m)
        wanted.append(m)
    if partial is not None:
        partial = [tuple(m) for m in partial]
        seen = set()
        for m in partial:
            _check_message(graph, m)
            if m in seen:
                raise ScheduleError(f"the partial schedule lists {m[0]}.{m[1]} twice")
            seen.add(m)
        for k, m in enumerate(partial):
            planner.visit(m, forbidden=frozenset(partial[k + 1:]))
    # forward messages first, each group by the size of what it needs: for chains this is the forward
    # pass, then the backward pass (forward messages into side branches need the backward pass first)
    sizes = planner.closure_sizes(wanted)
    wanted.sort(key=lambda m: (m not in planner._along, sizes[m][1], sizes[m][0]))
    for m in wanted:
        planner.visit(m)
    return Schedule(graph=graph, entries=tuple(planner.entries), targets=tuple(targets), backward=backward,
                    boundary=binfo, version=graph.version, rules=tuple(planner.rules), reads=tuple(planner.reads),
                    source=source, source_version=source.version)


def _check_message(graph: Graph, m) -> None:
    if len(m) != 2 or m[0] not in graph.nodes:
        raise ScheduleError(f"unknown message {m!r}: expected (node, interface) with a node of the graph")
    if m[1] not in graph.nodes[m[0]].interfaces:
        raise ScheduleError(
            f"node {m[0]!r} has no interface {m[1]!r}; its interfaces are {graph.nodes[m[0]].interfaces}"
        )
