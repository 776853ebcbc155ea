"""Running the long paths of a tree's schedule (:mod:`fgraph.inference.paths`): elements, scans, checks.

Elements
    Each node with its side messages, as a scan element (:mod:`fgraph.scan.elements`): two stacked rule
    calls per group of alike nodes, of the rules the scheduler picks for the node alone (the forward
    message from point masses at 0 and the unit vectors, the backward one with nothing from beyond). The
    first time a group runs, its stacked elements are compared with those of its first and last nodes
    alone, to :data:`AGREE` (a rule that does not broadcast over a leading axis).
Walks
    A direction is walked from its end: each run of nodes with elements by one prefix (suffix) scan from
    the message entering it; a node without an element (its group's failed: a clamped side, a rule that
    does not broadcast) or reached by a message without the scan's form (vague going forward, a point mass
    going backward) by its own rule, its message then entering the next run. The plan's note counts them.
Checks, and the fallback per unit (:func:`run_unit`)
    Every scanned message is recomputed by its own scheduled rule from the scanned message before it (one
    stacked call per rule and group; the first of each run from the message that entered it) and must
    agree to :data:`TOLERANCE` of its own scale: a wrong element, a rule that does not broadcast or a scan
    that lost digits shows as such a one-step gap. Where the check misses, the element products grow past
    :data:`GROWTH_LIMIT` or no node could be scanned, the unit runs its messages one by one and the plan
    says why.
"""

from __future__ import annotations

import copy

import numpy as np

from fgraph.exceptions import FGraphError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.graph import Graph
from fgraph.scan.carry import prefix_from, suffix_to
from fgraph.scan.elements import Elements, sink_element, source_element

from .batched import shapes_of, stacked_node
from .compute import compute_entry
from .paths import Path
from .schedule import Inbound, schedule as _schedule

__all__ = ["run_unit", "TOLERANCE", "AGREE", "GROWTH_LIMIT"]

#: The largest discrepancy of a recomputed message, relative to the scanned message's own scale (the
#: chains' figure, :data:`fgraph.chain.guard.TOLERANCE`).
TOLERANCE = 1e-8
#: A group's stacked elements and those of its first and last nodes alone must agree to this, relative to
#: the element's size (the batched plan's figure, :data:`fgraph.inference.plan.AGREE`).
AGREE = 1e-12
#: The generic rule of composites, which runs the inside graph: such nodes are not stacked (as in the
#: batched plan's levels, :data:`fgraph.inference.plan._INSIDE_RULE`).
_INSIDE_RULE = "composite_inside"
#: Element products beyond this size (unstable maps over long spans) send the unit to the levels.
GROWTH_LIMIT = 1e4


def run_unit(path: Path, forward: bool, g: Graph, entries, rules, key_of, msgs, gather, boundary, cache: dict,
             static: dict):
    """The messages of one direction of ``path`` by scans: ``(parts, note)`` with ``parts`` a list of
    ``(slots, stacked messages)`` in the schedule's forms and ``note`` why some nodes were computed by
    their own rules between the scans (empty where none were); or the reason the unit must run its
    messages one by one (a str).

    ``msgs`` holds the messages computed so far (``(node, interface) -> Gaussian``), ``gather(slots)`` stacks
    the stored ones, ``cache`` keeps the path's elements for its other direction within a run, ``static``
    what does not change from run to run (:class:`_Static`).
    """
    known = static.get(id(path))
    if known is None:
        known = static[id(path)] = _Static(path, g, entries, rules)
    got = cache.get(id(path))
    if got is None:
        got = cache[id(path)] = _elements(path, known.groups, gather, g, known.verified)
    el, bad, why = got
    if bad.all():
        return why
    end = msgs[key_of[path.head if forward else path.tail]]
    if end.batch_shape:
        return f"the message entering the path has batch axes {end.batch_shape}"
    walk = _Walk(path, forward, el, bad, g, entries, rules, msgs, boundary)
    try:
        walk.run(end)
    except _Refused as exc:
        return str(exc)
    if walk.growth > GROWTH_LIMIT:
        return f"element products grew to {walk.growth:.3g} (limit {GROWTH_LIMIT:g})"
    parts = walk.parts()
    if isinstance(parts, str):
        return parts
    gap = walk.check(known.checks[forward], gather)
    if isinstance(gap, str):
        return gap
    if not gap <= TOLERANCE:
        return f"the scanned messages missed their own rules by {gap:.2g} of their scale (tolerance {TOLERANCE:g})"
    if not walk.scanned.any():
        return f"no message entering the path's nodes has a {walk.form} form (vague messages or point masses)"
    unformed = len(walk.ruled) - int(bad[[k for k, _ in walk.ruled]].sum()) if walk.ruled else 0
    notes = [f"{len(walk.ruled) - unformed} nodes without an element ({why})"] if len(walk.ruled) > unformed else []
    if unformed:
        notes.append(f"{unformed} reached by a message without a {walk.form} form")
    return parts, ("computed by their rules between scans: " + "; ".join(notes)) if notes else ""


class _Refused(Exception):
    """Why a unit's walk cannot finish (its messages then run one by one)."""


class _Walk:
    """One direction of a path, walked from its end: runs of nodes with elements by one scan each, the
    others, and those the message reaching them has no scan form for, by their own rules.

    The scanned messages are kept in the scan's form (moments forward, canonical backward) in arrays over
    the path's nodes (``vec (N, n)``, ``mat (N, n, n)``, ``ls (N,)``); ``scanned`` marks them, ``first`` the
    first node of each scanned run (whose entering message ``entering`` holds), ``ruled`` the nodes
    computed by their rules with their messages."""

    def __init__(self, path, forward, el, bad, g, entries, rules, msgs, boundary):
        self.path, self.forward, self.el, self.bad = path, forward, el, bad
        self.g, self.entries, self.rules, self.msgs, self.boundary = g, entries, rules, msgs, boundary
        N, n = len(path), path.dim
        self.form = "moments" if forward else "canonical"
        self.slots = np.asarray(path.forward if forward else path.backward, dtype=np.intp)
        self.vec, self.mat, self.ls = np.zeros((N, n)), np.zeros((N, n, n)), np.zeros(N)
        self.scaled = el.c is not None
        self.scanned, self.first = np.zeros(N, dtype=bool), np.zeros(N, dtype=bool)
        self.entering: dict = {}
        self.ruled: list = []
        self.growth = 0.0

    def _into(self, k: int):
        """The key of the path message entering node ``k``."""
        v = self.path.nodes[k]
        return self.g.other_end(v, self.path.ins[k] if self.forward else self.path.outs[k])

    def _by_rule(self, k: int, entering: Gaussian) -> Gaussian:
        j = self.slots[k]
        try:
            return compute_entry(self.g, self.entries[j], self.rules[j], _Overlay({self._into(k): entering}, self.msgs),
                                 self.boundary)
        except Exception as exc:  # noqa: BLE001 - the messages then run one by one, with their own errors
            raise _Refused(f"the rule of {self.path.nodes[k]!r} failed between scans ({exc})") from None

    def run(self, end: Gaussian) -> None:
        N, n = len(self.path), self.path.dim
        order = np.arange(N) if self.forward else np.arange(N - 1, -1, -1)
        cur, pos = end, 0
        while pos < N:
            k = int(order[pos])
            if cur.batch_shape:  # (a side with batch axes passed them on through a node's rule)
                raise _Refused(f"a message on the path has batch axes {cur.batch_shape}")
            try:
                start = None if self.bad[k] else cur.to(self.form)
            except FGraphError:
                start = None  # (a point mass has no canonical form: the next node by its rule)
            if start is None:
                cur = self._by_rule(k, cur)
                self.ruled.append((k, cur))
                pos += 1
                continue
            stop = pos
            while stop < N and not self.bad[order[stop]]:
                stop += 1
            a, b = (k, int(order[stop - 1]) + 1) if self.forward else (int(order[stop - 1]), k + 1)
            part, growth = self.el.take(slice(a, b)), []
            if start.log_scale is None:
                self.scaled = False
                start = Gaussian(start.form, *start.native(), 0.0)
            if self.forward:
                pre = prefix_from(source_element(start, n), part, growth=growth)
                self.vec[a:b], self.mat[a:b], c = pre.b[1:], pre.C[1:], pre.c[1:]
            else:
                suf = suffix_to(part, sink_element(start, n), growth=growth)
                self.vec[a:b], self.mat[a:b], c = suf.eta[:-1], suf.J[:-1], suf.c[:-1]
            if self.scaled:
                self.ls[a:b] = c
            self.growth = max(self.growth, max(growth, default=0.0))
            self.scanned[a:b], self.first[k] = True, True
            self.entering[k] = cur
            last = int(order[stop - 1])
            cur = self._message(last)
            pos = stop

    def _message(self, k: int) -> Gaussian:
        return Gaussian(self.form, self.vec[k], self.mat[k], self.ls[k] if self.scaled else None)

    def _stacked(self, rows) -> Gaussian:
        return Gaussian(self.form, self.vec[rows], self.mat[rows], self.ls[rows] if self.scaled else None)

    def parts(self):
        """The messages as ``(slots, stacked)`` in the schedule's forms, or why not (a str)."""
        out, self.converted = [], {}
        rows_all = np.flatnonzero(self.scanned)
        forms = np.array([self.entries[j].form for j in self.slots[rows_all].tolist()])
        for form in sorted(set(forms.tolist())):
            rows = rows_all[forms == form]
            try:
                part = self._stacked(rows).to(form)
            except FGraphError as exc:
                return f"a scanned message has no {form} form ({exc})"
            self.converted[form] = (rows, part)
            out.append((self.slots[rows], part))
        for k, msg in self.ruled:
            out.append((self.slots[[k]], _lift(msg)))
        return out

    def check(self, checks: list, gather):
        """The largest one-step gap of the scanned messages to their rules (see :func:`_gap`), or why the
        check could not run (a str): the messages inside scanned runs by one stacked call per rule and
        group, the first of each run from the message that entered it."""
        worst = 0.0
        step = -1 if self.forward else 1
        pred_scanned = np.zeros_like(self.scanned)
        if self.forward:
            pred_scanned[1:] = self.scanned[:-1]
        else:
            pred_scanned[:-1] = self.scanned[1:]
        inside = self.scanned & ~self.first & pred_scanned
        for rows, j0, node in checks:
            ok = inside[rows]
            if not ok.any():
                continue
            pred = np.where(ok, rows + step, int(rows[ok][0]) + step)  # (rows not checked read a valid one)
            entry = self.entries[j0]
            v = self.path.nodes[rows[0]]
            args = {self._into(int(rows[0])): self._stacked(pred)}
            for col, (s, _) in enumerate(self.path.sides[rows[0]]):
                got = gather(np.array([self.path.sides[k][col][1] for k in rows.tolist()], dtype=np.intp))
                if got is None:
                    return "side messages with batch axes"
                args[self.g.other_end(v, s)] = got
            try:
                alone = compute_entry(self.g, entry, self.rules[j0], args, self.boundary, node=node)
            except Exception as exc:  # noqa: BLE001 - any failure of the stacked check: one by one
                return f"the rule of {entry.node!r}'s message failed on the scanned messages ({exc})"
            if alone.batch_shape != (len(rows),):
                return f"the check of {entry.node!r}'s messages returned batch shape {alone.batch_shape}"
            crow, conv = self.converted[entry.form]
            at = np.searchsorted(crow, rows[ok])
            worst = max(worst, _gap(_rows(alone, np.flatnonzero(ok)), _rows(conv, at), int(ok.sum())))
        for k, msg in self.entering.items():  # the first node of each run, from the message that entered it
            j = self.slots[k]
            try:
                alone = compute_entry(self.g, self.entries[j], self.rules[j], _Overlay({self._into(k): msg}, self.msgs),
                                      self.boundary)
            except Exception as exc:  # noqa: BLE001 - as above
                return f"the rule of {self.path.nodes[k]!r}'s message failed on the entering message ({exc})"
            crow, conv = self.converted[self.entries[j].form]
            worst = max(worst, _gap(_lift(alone), _rows(conv, np.searchsorted(crow, [k])), 1))
        return worst


class _Overlay:
    """The messages computed so far with some replaced (a walk's messages entering a node)."""

    def __init__(self, top: dict, below):
        self.top, self.below = top, below

    def __getitem__(self, key):
        got = self.top.get(key)
        return self.below[key] if got is None else got

    def get(self, key, default=None):
        got = self.top.get(key)
        return self.below.get(key, default) if got is None else got


def _lift(msg: Gaussian) -> Gaussian:
    """One message as a stack of one."""
    a, B = msg.native()
    return Gaussian(msg.form, a[None], B[None], None if msg.log_scale is None else np.atleast_1d(msg.log_scale))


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


def _rows(msg: Gaussian, rows) -> Gaussian:
    a, B = msg.native()
    return Gaussian(msg.form, a[rows], B[rows], None if msg.log_scale is None else msg.log_scale[rows])


def _groups(path: Path, g: Graph, entries) -> list:
    """The path's nodes in groups of alike ones (:class:`_Group`)."""
    keyed: dict = {}
    for k, (v, i, o, sides) in enumerate(zip(path.nodes, path.ins, path.outs, path.sides)):
        node = g.nodes[v]
        sig = tuple((s, entries[slot].form, entries[slot].status) for s, slot in sides)
        keyed.setdefault((type(node), node.signature(), shapes_of(node), i, o, sig), []).append(k)
    out = []
    for (_, _, _, i, o, sig), ks in keyed.items():
        nodes = [g.nodes[path.nodes[k]] for k in ks]
        sides = [np.array([path.sides[k][col][1] for k in ks], dtype=np.intp) for col in range(len(sig))]
        why, stacked, h, fwd, bwd = "", stacked_node(nodes, composites=True), None, None, None
        if stacked is None:
            why = f"nodes {nodes[0].name!r}, ...: parameters that do not stack"
        else:
            try:
                fwd, bwd, h = _one_node_schedules(g, path.nodes[ks[0]], i, o, sig)
            except FGraphError as exc:
                why = f"node {nodes[0].name!r} has no element form between {i!r} and {o!r} ({exc})"
            else:
                if any(rule.name == _INSIDE_RULE for rule in fwd.rules + bwd.rules):
                    why = f"composite nodes {nodes[0].name!r}, ...: their rule runs their inside graphs"
        out.append(_Group(np.array(ks, dtype=np.intp), stacked, h, fwd, bwd, i, o, [s for s, _, _ in sig], sides,
                          why))
    return out


class _Group:
    """Alike nodes of a path: their positions, the stacked node, the one-node graph and its forward and
    backward schedules, the path interfaces, the sides' interfaces and slots; ``why``: the reason they
    are computed by their own rules instead of as elements (empty where they are elements)."""

    __slots__ = ("sel", "stacked", "h", "fwd", "bwd", "i", "o", "side_ifaces", "side_slots", "why")

    def __init__(self, sel, stacked, h, fwd, bwd, i, o, side_ifaces, side_slots, why):
        self.sel, self.stacked, self.h, self.fwd, self.bwd = sel, stacked, h, fwd, bwd
        self.i, self.o, self.side_ifaces, self.side_slots, self.why = i, o, side_ifaces, side_slots, why


def _checks(path: Path, forward: bool, groups: list, g: Graph, entries, rules) -> list:
    """The stacked rule calls that recompute every scanned message of one direction from the scanned
    message before it: per group of alike nodes, per rule the schedule chose in it, ``(positions, entry,
    stacked node)``."""
    slots = path.forward if forward else path.backward
    if not slots:
        return []
    out = []
    for grp in groups:
        sel, stacked = grp.sel, grp.stacked
        if grp.why:
            continue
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


def _elements(path: Path, groups: list, gather, g: Graph, verified: set) -> tuple:
    """The path's nodes as scan elements, two stacked runs per group of alike nodes: ``(elements, bad,
    why)``, ``bad (N,)`` marking the nodes without one (their groups' elements failed: they are computed by
    their own rules between scans), ``why`` the first group's reason.

    The first time a group runs (``verified`` holds the groups that have), the elements of its first and
    last nodes are also computed with each node alone and must agree with the stacked rows to
    :data:`AGREE`: a rule that does not broadcast over a leading axis would give every node the first's
    element, and the scan's own check, which recomputes the messages by the same stacked rules, would
    not see it."""
    N, n = len(path), path.dim
    A, b, C = np.zeros((N, n, n)), np.zeros((N, n)), np.zeros((N, n, n))
    eta, J, c = np.zeros((N, n)), np.zeros((N, n, n)), np.zeros(N)
    bad = np.zeros(N, dtype=bool)
    scaled, why = True, ""
    for gi, grp in enumerate(groups):
        sel, i, o = grp.sel, grp.i, grp.o
        rows, fail = None, grp.why
        if not fail:
            side_msgs = {s: gather(slots) for s, slots in zip(grp.side_ifaces, grp.side_slots)}
            if any(m is None for m in side_msgs.values()):
                fail = "side messages with batch axes"
        if not fail:
            try:
                rows = _element_rows(grp.h, grp.fwd, grp.bwd, grp.stacked, side_msgs, i, o, n, len(sel))
                if len(sel) > 1 and gi not in verified:
                    for r in (0, len(sel) - 1):
                        one = {s: _rows(msg, slice(r, r + 1)) for s, msg in side_msgs.items()}
                        alone = _element_rows(grp.h, grp.fwd, grp.bwd, g.nodes[path.nodes[sel[r]]], one, i, o, n, 1)
                        for x, y in zip(rows, alone):
                            if (x is None) != (y is None) or x is not None and np.abs(x[r] - y[0]).max(
                                    initial=0.0) > AGREE * (1.0 + np.abs(y).max(initial=0.0)):
                                fail = (f"the stacked element of node {path.nodes[sel[0]]!r}'s group disagreed "
                                        f"with a node alone (its rule does not broadcast over a leading axis)")
                    verified.add(gi)
            except Exception as exc:  # noqa: BLE001 - as the check's: these nodes then run by their rules
                fail = f"the element of node {path.nodes[sel[0]]!r} failed ({type(exc).__name__}: {exc})"
        if fail:
            bad[sel] = True
            why = why or fail
            continue
        A[sel], b[sel], C[sel], eta[sel], J[sel], cs = rows
        if cs is None:
            scaled = False
        else:
            c[sel] = cs
    el = Elements(A, b, C, eta, J, c, N=N)
    if not scaled:
        el.c = None
    return el, bad, why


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
