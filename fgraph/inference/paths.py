"""Long paths of a tree's schedule run as prefix and suffix scans: the batched plan's answer to depth.

A level of the batched plan (:mod:`fgraph.inference.plan`) holds the messages whose inputs are ready. Along
a path of ``N`` nodes the messages depend on each other one after another, so a long path (an unrolled
chain) makes ``N`` levels of one message each. Here such a path runs as a chain does: each node ``v`` on it,
with the messages that enter it from off the path (its *sides*, which in a tree do not depend on the path),
is one factor between its two path edges, written as a scan element (:mod:`fgraph.scan.elements`) from two
stacked rule calls per group of alike nodes: the forward message out of ``v`` from point masses at ``0`` and
at the unit vectors, and the backward message out of ``v`` with nothing from beyond. The prefix scan from
the message that enters the path at its head then gives every forward message on it, the suffix scan into
its tail every backward one, in ``O(log N)`` numpy calls.

Paths (:func:`find_paths`)
    The tree's heavy paths (each node continued through the neighbour with the largest subtree), cut where
    a node cannot be an element: an open side edge, path edges of two dimensions, a message the
    schedule does not hold. Runs of at least :data:`MIN_PATH` nodes are scanned; schedules with dual
    messages are left to the levels. Each direction of a path is a unit of the plan, at a level above its
    sides and the message entering its head (its tail).
Checks, and the fallback per unit (:func:`run_unit`)
    The elements come from the rules the scheduler picks for the node alone with these inbound messages, so
    where none applies, where the nodes do not stack, where the head's message has no moment form (the
    tail's no canonical one) or where the element products grow past :data:`GROWTH_LIMIT`, the unit runs
    its messages one by one and the plan says why. The scanned messages are checked as a chain's are:
    every one is recomputed by its own scheduled rule from the scanned message before it (one stacked call
    per rule and group of alike nodes) and must agree to :data:`TOLERANCE` of its own scale; else the unit
    runs one by one. A wrong element, a rule that does not broadcast or a scan that lost digits shows as
    such a one-step gap.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from fgraph.exceptions import FGraphError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.graph import Graph
from fgraph.scan.carry import prefix_from, suffix_to
from fgraph.scan.elements import Elements, sink_element, source_element

from .batched import shapes_of, stacked_node
from .compute import compute_entry
from .schedule import Inbound, schedule as _schedule

__all__ = ["Path", "find_paths", "run_unit", "MIN_PATH", "TOLERANCE", "GROWTH_LIMIT"]

#: Paths of fewer nodes run in the levels (a scan's fixed cost does not pay below it).
MIN_PATH = 16
#: The largest discrepancy of a recomputed message, relative to the scanned message's own scale (the
#: chains' figure, :data:`fgraph.chain.guard.TOLERANCE`).
TOLERANCE = 1e-8
#: A group's stacked elements and those of its first and last nodes alone must agree to this, relative to
#: the element's size (the batched plan's figure, :data:`fgraph.inference.plan.AGREE`).
AGREE = 1e-12
#: Element products beyond this size (unstable maps over long spans) send the unit to the levels.
GROWTH_LIMIT = 1e4


@dataclass(frozen=True)
class Path:
    """A run of nodes along one tree path, each between two edges of dimension ``dim``.

    Attributes
    ----------
    nodes : tuple of str
        The nodes, from the head's side.
    ins, outs : tuple of str
        Each node's interface towards the head and towards the tail.
    dim : int
    head, tail : int
        The plan's slots of the message into ``nodes[0]`` through ``ins[0]`` and of the one into
        ``nodes[-1]`` through ``outs[-1]`` (-1 where the schedule does not hold it).
    forward, backward : tuple of int
        The slots of the messages out of each node through ``outs`` and through ``ins`` (empty where the
        schedule holds the messages of the other direction only: a schedule of some edges' messages).
    sides : tuple of tuple of (str, int)
        Per node, its other interfaces with the slots of the messages entering through them.
    """

    nodes: tuple
    ins: tuple
    outs: tuple
    dim: int
    head: int
    tail: int
    forward: tuple
    backward: tuple
    sides: tuple

    def __len__(self) -> int:
        return len(self.nodes)


def find_paths(g: Graph, entries, slot_of: dict, min_len: int = MIN_PATH) -> list:
    """The paths of a tree schedule worth scanning (see the module's notes); none for a schedule with dual
    messages.

    Parameters
    ----------
    g : Graph
    entries : sequence of ScheduleEntry
    slot_of : dict of (str, str) to int
        The slot of each scheduled message ``(node, interface)``.
    min_len : int

    Returns
    -------
    list of Path
    """
    other: dict = {}  # (node, interface) -> (node, interface) at the other end of its edge
    for edge in g.edges.values():
        if len(edge.ends) == 2:
            a, b = edge.ends
            other[tuple(a)], other[tuple(b)] = tuple(b), tuple(a)
    nbrs = {n: [(i, other[(n, i)][0]) for i in node.interfaces if (n, i) in other] for n, node in g.nodes.items()}
    order, parent = [], {}
    for root in g.nodes:
        if root in parent:
            continue
        parent[root] = None
        stack = [root]
        while stack:
            n = stack.pop()
            order.append(n)
            for _, m in nbrs[n]:
                if m not in parent:
                    parent[m] = n
                    stack.append(m)
    size = dict.fromkeys(order, 1)
    heavy: dict = {}
    for n in reversed(order):
        p = parent[n]
        if p is not None:
            size[p] += size[n]
            h = heavy.get(p)
            if h is None or size[n] > size[h]:
                heavy[p] = n
    toward = {(n, m): i for n, ns in nbrs.items() for i, m in ns}  # (node, neighbour) -> its interface
    found = []
    for top in order:
        if parent[top] is not None and heavy.get(parent[top]) == top:
            continue  # inside the heavy path of its parent
        chain = [top]
        while chain[-1] in heavy:
            chain.append(heavy[chain[-1]])
        if len(chain) >= min_len + 2:
            found += _runs(g, chain, toward, other, slot_of, entries, min_len)
    return found


def _runs(g, chain, toward, other, slot_of, entries, min_len) -> list:
    """The paths among the interior nodes of one heavy path ``chain``."""
    out, run = [], []

    def close():
        if len(run) >= min_len:
            path = _path(g, chain, run, toward, other, slot_of)
            if path.forward or path.backward:
                out.append(path)
        run.clear()

    for k in range(1, len(chain) - 1):
        ok = _element_node(g, chain[k], toward[(chain[k], chain[k - 1])], toward[(chain[k], chain[k + 1])],
                           other, slot_of, entries)
        if ok is None or (run and ok != run[-1][1]):
            close()
        if ok is not None:
            run.append((k, ok))
    close()
    return out


def _element_node(g, n, i, o, other, slot_of, entries):
    """``(dimension of the path edges, whether the forward message out through o is scheduled, whether the
    backward one out through i is)`` where ``n`` can be an element between interfaces ``i`` and ``o``, else
    None."""
    node = g.nodes[n]
    conn = g.conn[n]
    d = g.edges[conn[i]].dim
    if g.edges[conn[o]].dim != d:
        return None
    fs, bs = slot_of.get((n, o)), slot_of.get((n, i))
    if fs is None and bs is None:
        return None
    ifaces = node.interfaces
    for s, skip in ((fs, o), (bs, i)):
        if s is not None:
            ins = entries[s].inputs
            if len(ins) != len(ifaces) - 1 or any(iface == skip for iface, _ in ins):
                return None
    for s in ifaces:
        if s != i and s != o:
            src = other.get((n, s))
            if src is None or src not in slot_of:
                return None
    return d, fs is not None, bs is not None


def _path(g, chain, run, toward, other, slot_of) -> Path:
    ks = [k for k, _ in run]
    d, has_f, has_b = run[0][1]
    nodes = tuple(chain[k] for k in ks)
    ins = tuple(toward[(chain[k], chain[k - 1])] for k in ks)
    outs = tuple(toward[(chain[k], chain[k + 1])] for k in ks)
    a, b = ks[0], ks[-1]
    head = slot_of.get((chain[a - 1], toward[(chain[a - 1], chain[a])]), -1) if has_f else -1
    tail = slot_of.get((chain[b + 1], toward[(chain[b + 1], chain[b])]), -1) if has_b else -1
    sides = tuple(tuple((s, slot_of[other[(n, s)]]) for s in g.nodes[n].interfaces if s not in (i, o))
                  for n, i, o in zip(nodes, ins, outs))
    forward = tuple(slot_of[(n, o)] for n, o in zip(nodes, outs)) if has_f and head >= 0 else ()
    backward = tuple(slot_of[(n, i)] for n, i in zip(nodes, ins)) if has_b and tail >= 0 else ()
    return Path(nodes, ins, outs, d, head, tail, forward, backward, sides)


def run_unit(path: Path, forward: bool, g: Graph, entries, rules, key_of, msgs, gather, boundary, cache: dict,
             static: dict):
    """The messages of one direction of ``path`` by a scan: ``(slots, messages)`` per form of the schedule's
    entries, or the reason the unit must run its messages one by one (a str).

    ``msgs`` holds the messages computed so far (``(node, interface) -> Gaussian``), ``gather(slots)`` stacks
    the stored ones, ``cache`` keeps the path's elements for its other direction within a run, ``static``
    what does not change from run to run (the groups of alike nodes and their one-node schedules).
    """
    known = static.get(id(path))
    if known is None:
        known = static[id(path)] = _Static(path, g, entries, rules)
    el = cache.get(id(path))
    if el is None:
        el = cache[id(path)] = known.groups if isinstance(known.groups, str) else _elements(
            path, known.groups, gather, g, known.verified)
    if isinstance(el, str):
        return el
    n = path.dim
    growth: list = []
    try:
        if forward:
            end = msgs[key_of[path.head]].to("moments")
            pre = prefix_from(source_element(end, n), el, growth=growth)
            scanned = Gaussian("moments", pre.b[1:], pre.C[1:], _scales(pre.c[1:], el))
        else:
            end = msgs[key_of[path.tail]].to("canonical")
            suf = suffix_to(el, sink_element(end, n), growth=growth)
            scanned = Gaussian("canonical", suf.eta[:-1], suf.J[:-1], _scales(suf.c[:-1], el))
    except FGraphError as exc:
        return f"the message entering the path has no element form ({exc})"
    if max(growth, default=0.0) > GROWTH_LIMIT:
        return f"element products grew to {max(growth):.3g} (limit {GROWTH_LIMIT:g})"
    if end.log_scale is None or scanned.log_scale is None:
        scanned = Gaussian(scanned.form, *scanned.native(), None)
        end = Gaussian(end.form, *end.native(), None)
    # the path message entering each node: the scanned one before it, the end's at the path's end
    first, rest = (end, _rows(scanned, slice(0, -1))) if forward else (_rows(scanned, slice(1, None)), end)
    entering = _stack(first, rest)
    slots = np.asarray(path.forward if forward else path.backward, dtype=np.intp)
    out = []
    for rows, j0, node in known.checks[forward]:
        entry = entries[j0]
        try:
            mine = _rows(scanned, rows).to(entry.form)
        except FGraphError as exc:
            return f"a scanned message has no {entry.form} form ({exc})"
        v = path.nodes[rows[0]]
        into = path.ins[rows[0]] if forward else path.outs[rows[0]]
        args = {g.other_end(v, into): _rows(entering, rows)}
        for col, (s, _) in enumerate(path.sides[rows[0]]):
            got = gather(np.array([path.sides[k][col][1] for k in rows.tolist()], dtype=np.intp))
            if got is None:
                return "side messages with batch axes"
            args[g.other_end(v, s)] = got
        try:
            alone = compute_entry(g, entry, rules[j0], args, boundary, node=node)
        except Exception as exc:  # noqa: BLE001 - any failure of the stacked check: the messages run one by
            # one, where a message's own error (if any) is raised with its context
            return f"the rule of {entry.node!r}'s message failed on the scanned messages ({exc})"
        gap = _gap(alone, mine, len(rows))
        if not gap <= TOLERANCE:
            return (f"the scanned messages missed their own rules by {gap:.2g} of their scale (tolerance "
                    f"{TOLERANCE:g})")
        out.append((slots[rows], mine))
    return out


def _stack(a: Gaussian, b: Gaussian) -> Gaussian:
    """One message ``a`` (no batch axes) before the stacked ones ``b``, or the stacked ``a`` before one ``b``."""
    (x, X), (y, Y) = a.native(), b.native()
    one_first = x.ndim == 1
    x, X = (x[None], X[None]) if one_first else (x, X)
    y, Y = (y, Y) if one_first else (y[None], Y[None])
    la, lb = a.log_scale, b.log_scale
    ls = None
    if la is not None and lb is not None:
        ls = np.concatenate([np.atleast_1d(la), np.atleast_1d(lb)])
    return Gaussian(a.form, np.concatenate([x, y]), np.concatenate([X, Y]), ls)


def _gap(alone: Gaussian, mine: Gaussian, k: int) -> float:
    """The largest gap of the recomputed messages to the scanned ones, each relative to the scanned
    message's own scale (a path's messages lie on edges of different sizes): the vector against ``max
    |vector| + sqrt(max |matrix|)``, the matrix against ``max |matrix|``, the log scale against ``1 + |log
    scale|``."""
    if alone.form != mine.form or alone.batch_shape != (k,):
        return np.inf
    (a, B), (x, Y) = alone.native(), mine.native()
    vec = np.abs(x).reshape(k, -1).max(axis=1)
    mat = np.abs(Y).reshape(k, -1).max(axis=1)
    dv = np.abs(np.broadcast_to(a, x.shape) - x).reshape(k, -1).max(axis=1)
    dm = np.abs(np.broadcast_to(B, Y.shape) - Y).reshape(k, -1).max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.maximum(np.where(dv == 0, 0.0, dv / (vec + np.sqrt(mat))), np.where(dm == 0, 0.0, dm / mat))
    worst = float(r.max(initial=0.0))
    if alone.log_scale is not None and mine.log_scale is not None:
        lx = np.broadcast_to(mine.log_scale, (k,))
        worst = max(worst, float((np.abs(alone.log_scale - lx) / (1.0 + np.abs(lx))).max(initial=0.0)))
    return worst


class _Static:
    """What a path's units keep from run to run: its groups of alike nodes (or why it has no elements),
    the stacked calls of each direction's check, and the groups whose stacked elements have been compared
    with their nodes alone."""

    __slots__ = ("groups", "checks", "verified")

    def __init__(self, path: Path, g: Graph, entries, rules):
        self.groups = _groups(path, g, entries)
        self.checks = {} if isinstance(self.groups, str) else {
            forward: _checks(path, forward, self.groups, g, entries, rules) for forward in (True, False)}
        self.verified: set = set()


def _scales(c, el):
    return None if el.c is None else c


def _rows(msg: Gaussian, rows) -> Gaussian:
    a, B = msg.native()
    return Gaussian(msg.form, a[rows], B[rows], None if msg.log_scale is None else msg.log_scale[rows])


def _groups(path: Path, g: Graph, entries):
    """The path's nodes in groups of alike ones: per group its positions on the path, the stacked node, the
    one-node graph and its forward and backward schedules, the path interfaces and the sides' interfaces;
    or why the path has no elements (a str)."""
    keyed: dict = {}
    for k, (v, i, o, sides) in enumerate(zip(path.nodes, path.ins, path.outs, path.sides)):
        node = g.nodes[v]
        sig = tuple((s, entries[slot].form, entries[slot].status) for s, slot in sides)
        keyed.setdefault((type(node), node.signature(), shapes_of(node), i, o, sig), []).append(k)
    out = []
    for (_, _, _, i, o, sig), ks in keyed.items():
        nodes = [g.nodes[path.nodes[k]] for k in ks]
        stacked = stacked_node(nodes, composites=True)
        if stacked is None:
            return f"nodes {nodes[0].name!r}, ...: parameters that do not stack"
        try:
            fwd, bwd, h = _one_node_schedules(g, path.nodes[ks[0]], i, o, sig)
        except FGraphError as exc:
            return f"node {nodes[0].name!r} has no element form between {i!r} and {o!r} ({exc})"
        sides = [np.array([path.sides[k][col][1] for k in ks], dtype=np.intp) for col in range(len(sig))]
        out.append((np.array(ks, dtype=np.intp), stacked, h, fwd, bwd, i, o, [s for s, _, _ in sig], sides))
    return out


def _checks(path: Path, forward: bool, groups: list, g: Graph, entries, rules) -> list:
    """The stacked rule calls that recompute every scanned message of one direction from the scanned
    message before it: per group of alike nodes, per rule the schedule chose in it, ``(positions, entry,
    stacked node)``."""
    slots = path.forward if forward else path.backward
    if not slots:
        return []
    out = []
    for sel, stacked, *_ in groups:
        keyed: dict = {}
        for k in sel.tolist():
            e = entries[slots[k]]
            keyed.setdefault((id(rules[slots[k]]), e.inputs, e.conversions, e.form), []).append(k)
        for ks in keyed.values():
            rows = np.array(ks, dtype=np.intp)
            node = stacked if len(ks) == len(sel) else stacked_node([g.nodes[path.nodes[k]] for k in ks],
                                                                     composites=True)
            out.append((rows, slots[ks[0]], node))
    return out


def _elements(path: Path, groups: list, gather, g: Graph, verified: set):
    """The path's nodes as scan elements, two stacked runs per group of alike nodes, or why not (a str).

    The first time a group runs (``verified`` holds the groups that have), the elements of its first and
    last nodes are also computed with each node alone and must agree with the stacked rows to
    :data:`AGREE`: a rule that does not broadcast over a leading axis would give every node the first's
    element, and the scan's own check, which recomputes the messages by the same stacked rules, would
    not see it."""
    N, n = len(path), path.dim
    A, b, C = np.zeros((N, n, n)), np.zeros((N, n)), np.zeros((N, n, n))
    eta, J, c = np.zeros((N, n)), np.zeros((N, n, n)), np.zeros(N)
    scaled = True
    for gi, (sel, stacked, h, fwd, bwd, i, o, side_ifaces, side_slots) in enumerate(groups):
        side_msgs = {s: gather(slots) for s, slots in zip(side_ifaces, side_slots)}
        if any(m is None for m in side_msgs.values()):
            return "side messages with batch axes"
        try:
            rows = _element_rows(h, fwd, bwd, stacked, side_msgs, i, o, n, len(sel))
            if len(sel) > 1 and gi not in verified:
                for r in (0, len(sel) - 1):
                    one = {s: _rows(msg, slice(r, r + 1)) for s, msg in side_msgs.items()}
                    alone = _element_rows(h, fwd, bwd, g.nodes[path.nodes[sel[r]]], one, i, o, n, 1)
                    for x, y in zip(rows, alone):
                        if (x is None) != (y is None) or x is not None and np.abs(x[r] - y[0]).max(
                                initial=0.0) > AGREE * (1.0 + np.abs(y).max(initial=0.0)):
                            return (f"the stacked element of node {path.nodes[sel[0]]!r}'s group disagreed with "
                                    f"a node alone (its rule does not broadcast over a leading axis)")
                verified.add(gi)
        except Exception as exc:  # noqa: BLE001 - as the check's: the messages then run one by one
            return f"the element of node {path.nodes[sel[0]]!r} failed ({type(exc).__name__}: {exc})"
        A[sel], b[sel], C[sel], eta[sel], J[sel], cs = rows
        if cs is None:
            scaled = False
        else:
            c[sel] = cs
    el = Elements(A, b, C, eta, J, c, N=N)
    if not scaled:
        el.c = None
    return el


def _element_rows(h, fwd, bwd, node, side_msgs: dict, i: str, o: str, n: int, m: int) -> tuple:
    """``(A, b, C, eta, J, c)`` of ``m`` stacked nodes (``c`` None where the rules keep no scale): the
    backward message out through ``i`` with nothing entering through ``o``, and the forward message out
    through ``o`` from point masses at 0 and the unit vectors entering through ``i``."""
    vague = Gaussian("canonical", np.zeros((1, n)), np.zeros((1, n, n)), np.zeros(1))
    mb = _run_one(h, bwd, node, {**side_msgs, o: vague}).to("canonical")
    probes = np.concatenate([np.zeros((1, n)), np.eye(n)]).reshape(n + 1, 1, n)
    mf = _run_one(h, fwd, node, {**side_msgs, i: Gaussian("moments", probes, np.zeros((n, n)), None)})
    mf = mf.to("moments")
    mean = np.broadcast_to(mf.mean, (n + 1, m, n))
    cov = mf.cov if mf.cov.ndim == 3 else mf.cov[0]
    c = None if mb.log_scale is None else np.broadcast_to(mb.log_scale, (m,))
    return (np.moveaxis(mean[1:] - mean[0][None], 0, -1), mean[0], np.broadcast_to(cov, (m, n, n)),
            np.broadcast_to(mb.xi, (m, n)), np.broadcast_to(mb.precision, (m, n, n)), c)


def _one_node_schedules(g: Graph, v: str, i: str, o: str, sig: tuple):
    """The node ``v`` alone in a graph whose edges are named by its interfaces, and its schedules of the
    forward message (out through ``o``, a point mass entering through ``i``) and the backward one (out
    through ``i``, nothing entering through ``o``), the sides entering as ``sig`` says."""
    node = g.nodes[v]
    h = Graph(f"element of {v}")
    for s in node.interfaces:
        h.variable(s, g.edges[g.conn[v][s]].dim)
    alone = copy.copy(node)
    alone.name = None
    name = h.add(alone, name="v", **{s: s for s in node.interfaces})
    sides = {s: Inbound(form, status, False) for s, form, status in sig}
    fwd = _schedule(h, messages=[(name, o)], boundary={**sides, i: Inbound("moments", "zero", False)})
    bwd = _schedule(h, messages=[(name, i)], boundary={**sides, o: Inbound("canonical", "zero", False)})
    return fwd, bwd, h


def _run_one(h: Graph, sched, node, boundary: dict) -> Gaussian:
    """The last message of a one-node schedule run with ``node`` in place of the graph's."""
    msgs: dict = {}
    for entry, rule in zip(sched.entries, sched.rules):
        msgs[entry.message] = compute_entry(h, entry, rule, msgs, boundary, node=node)
    return msgs[sched.entries[-1].message]
