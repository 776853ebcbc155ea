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
    :data:`CHECKS` of them, evenly spaced, recomputed by their own scheduled rules from the scanned messages
    before them, must agree to :data:`TOLERANCE` of each one's own scale; else the unit runs one by one.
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

__all__ = ["Path", "find_paths", "run_unit", "MIN_PATH", "CHECKS", "TOLERANCE", "GROWTH_LIMIT"]

#: Paths of fewer nodes run in the levels (a scan's fixed cost does not pay below it).
MIN_PATH = 16
#: Scanned messages per unit recomputed by their own rules.
CHECKS = 64
#: The largest discrepancy of a recomputed message, relative to the scale of the unit's messages (the
#: chains' figure, :data:`fgraph.chain.guard.TOLERANCE`).
TOLERANCE = 1e-8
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


class _Overlay:
    """Messages computed so far with some of them replaced (a check's scanned inputs)."""

    def __init__(self, top: dict, below):
        self.top, self.below = top, below

    def __getitem__(self, key):
        got = self.top.get(key)
        return self.below[key] if got is None else got

    def get(self, key, default=None):
        got = self.top.get(key)
        return self.below.get(key, default) if got is None else got


def run_unit(path: Path, forward: bool, g: Graph, entries, rules, key_of, msgs, gather, boundary, cache: dict,
             static: dict):
    """The messages of one direction of ``path`` by a scan: ``(slots, messages)`` per form of the schedule's
    entries, or the reason the unit must run its messages one by one (a str).

    ``msgs`` holds the messages computed so far (``(node, interface) -> Gaussian``), ``gather(slots)`` stacks
    the stored ones, ``cache`` keeps the path's elements for its other direction within a run, ``static``
    what does not change from run to run (the groups of alike nodes and their one-node schedules).
    """
    el = cache.get(id(path))
    if el is None:
        groups = static.get(id(path))
        if groups is None:
            groups = static[id(path)] = _groups(path, g, entries)
        el = cache[id(path)] = groups if isinstance(groups, str) else _elements(path, groups, gather)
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
    slots = path.forward if forward else path.backward
    out, where = [], np.zeros((len(slots), 2), dtype=np.intp)  # per node: its part and row in it
    for form in sorted({entries[s].form for s in slots}):
        rows = np.array([k for k, s in enumerate(slots) if entries[s].form == form], dtype=np.intp)
        try:
            part = _rows(scanned, rows).to(form)
        except FGraphError as exc:
            return f"a scanned message has no {form} form ({exc})"
        where[rows, 0], where[rows, 1] = len(out), np.arange(len(rows))
        out.append((np.asarray(slots, dtype=np.intp)[rows], part))
    why = _check(path, forward, g, entries, rules, key_of, msgs, boundary,
                 lambda k: _row(out[where[k, 0]][1], where[k, 1]))
    if why is not None:
        return why
    return out


def _scales(c, el):
    return None if el.c is None else c


def _rows(msg: Gaussian, rows) -> Gaussian:
    a, B = msg.native()
    return Gaussian(msg.form, a[rows], B[rows], None if msg.log_scale is None else msg.log_scale[rows])


def _row(msg: Gaussian, j: int) -> Gaussian:
    a, B = msg.native()
    return Gaussian(msg.form, a[j], B[j], None if msg.log_scale is None else msg.log_scale[j])


def _check(path, forward, g, entries, rules, key_of, msgs, boundary, msg_of) -> str | None:
    """Why the scanned messages (``msg_of(k)``: node ``k``'s) miss their own rules, or None.

    The gap of a recomputed message is measured against the scanned message's own scale (the messages of a
    path lie on edges of different sizes): its vector against ``max |vector| + sqrt(max |matrix|)``, its
    matrix against ``max |matrix|``, its log scale against ``1 + |log scale|``."""
    N = len(path)
    slots = path.forward if forward else path.backward
    rows = np.unique(np.linspace(0, N - 1, min(CHECKS, N)).round().astype(int)).tolist()
    pairs = []
    for p in rows:
        q = p - 1 if forward else p + 1
        top = {} if q < 0 or q >= N else {key_of[slots[q]]: msg_of(q)}
        j = slots[p]
        try:
            alone = compute_entry(g, entries[j], rules[j], _Overlay(top, msgs), boundary)
        except FGraphError as exc:
            return f"a scanned message's rule failed on the scanned input ({exc})"
        mine = msg_of(p)
        if alone.form != mine.form:
            return f"a scanned message came in {mine.form} form, its rule gives {alone.form}"
        pairs.append((alone, mine))
    worst = 0.0
    for alone, m in pairs:
        (a, B), (x, Y) = alone.native(), m.native()
        vec, mat = float(np.abs(x).max(initial=0.0)), float(np.abs(Y).max(initial=0.0))
        worst = max(worst, float(np.abs(a - x).max(initial=0.0)) / max(vec + np.sqrt(mat), 1e-300),
                    float(np.abs(B - Y).max(initial=0.0)) / max(mat, 1e-300))
        if alone.log_scale is not None and m.log_scale is not None:
            worst = max(worst, abs(float(alone.log_scale) - float(m.log_scale)) / (1.0 + abs(float(m.log_scale))))
    if not worst <= TOLERANCE:
        return f"the scanned messages missed their own rules by {worst:.2g} of their scale (tolerance {TOLERANCE:g})"
    return None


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


def _elements(path: Path, groups: list, gather):
    """The path's nodes as scan elements, two stacked runs per group of alike nodes, or why not (a str)."""
    N, n = len(path), path.dim
    A, b, C = np.zeros((N, n, n)), np.zeros((N, n)), np.zeros((N, n, n))
    eta, J, c = np.zeros((N, n)), np.zeros((N, n, n)), np.zeros(N)
    scaled = True
    for sel, stacked, h, fwd, bwd, i, o, side_ifaces, side_slots in groups:
        side_msgs = {s: gather(slots) for s, slots in zip(side_ifaces, side_slots)}
        if any(m is None for m in side_msgs.values()):
            return "side messages with batch axes"
        m = len(sel)
        try:
            vague = Gaussian("canonical", np.zeros((1, n)), np.zeros((1, n, n)), np.zeros(1))
            mb = _run_one(h, bwd, stacked, {**side_msgs, o: vague}).to("canonical")
            probes = np.concatenate([np.zeros((1, n)), np.eye(n)]).reshape(n + 1, 1, n)
            mf = _run_one(h, fwd, stacked, {**side_msgs, i: Gaussian("moments", probes, np.zeros((n, n)), None)})
            mf = mf.to("moments")
        except FGraphError as exc:
            return f"the element of node {path.nodes[sel[0]]!r} failed ({exc})"
        mean = np.broadcast_to(mf.mean, (n + 1, m, n))
        cov = mf.cov if mf.cov.ndim == 3 else mf.cov[0]
        b[sel] = mean[0]
        A[sel] = np.moveaxis(mean[1:] - mean[0][None], 0, -1)
        C[sel] = np.broadcast_to(cov, (m, n, n))
        eta[sel] = np.broadcast_to(mb.xi, (m, n))
        J[sel] = np.broadcast_to(mb.precision, (m, n, n))
        if mb.log_scale is None:
            scaled = False
        else:
            c[sel] = np.broadcast_to(mb.log_scale, (m,))
    el = Elements(A, b, C, eta, J, c, N=N)
    if not scaled:
        el.c = None
    return el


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
