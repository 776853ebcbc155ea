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
Running them
    :mod:`fgraph.inference.path_runs` (the elements, the scans, their check and the fallback per unit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgraph.model.graph import Graph

from .trees import rooted

__all__ = ["Path", "ends_of", "find_paths", "unit_levels", "MIN_PATH"]

#: Paths of fewer nodes run in the levels. A unit's fixed cost (its groups' element and check calls, the
#: scan's levels) is about that of 150-200 levels of one message: on a random tree of 4,000 variables, whose
#: heavy paths are 16-20 nodes long, scanning them made the batched run 0.57 s instead of 0.27 s.
MIN_PATH = 128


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


def ends_of(g: Graph) -> dict:
    """``(node, interface) -> (node, interface)`` at the other end of its edge, for every end of an edge
    with two (open ends are not keys)."""
    other: dict = {}
    for edge in g.edges.values():
        if len(edge.ends) == 2:
            a, b = edge.ends
            other[tuple(a)], other[tuple(b)] = tuple(b), tuple(a)
    return other


def find_paths(g: Graph, entries, slot_of: dict, min_len: int | None = None, other: dict | None = None) -> list:
    """The paths of a tree schedule worth scanning (see the module's notes; the plan does not look for them
    in a schedule with dual messages).

    Parameters
    ----------
    g : Graph
    entries : sequence of ScheduleEntry
    slot_of : dict of (str, str) to int
        The slot of each scheduled message ``(node, interface)``.
    min_len : int, optional
        The shortest path to scan (default :data:`MIN_PATH`).
    other : dict, optional
        :func:`ends_of` the graph, where the caller has it.

    Returns
    -------
    list of Path
    """
    other = ends_of(g) if other is None else other
    min_len = MIN_PATH if min_len is None else min_len
    # the tree's nodes by number, rooted (a node's parent the node it was first reached from), then each
    # node's subtree size and heavy child; up[v] is v's interface towards its parent, down[v] the parent's
    # towards v
    tree = rooted(g)
    names, parent, up, down, order = tree.names, tree.parent, tree.up, tree.down, tree.order
    count = len(names)
    size = [1] * count
    heavy = [-1] * count
    for n in reversed(order):
        p = parent[n]
        if p >= 0:
            size[p] += size[n]
            h = heavy[p]
            if h < 0 or size[n] > size[h]:
                heavy[p] = n
    found = []
    for top in order:
        if parent[top] >= 0 and heavy[parent[top]] == top:
            continue  # inside the heavy path of its parent
        chain = [top]
        while heavy[chain[-1]] >= 0:
            chain.append(heavy[chain[-1]])
        if len(chain) >= min_len + 2:
            found += _runs(g, [names[k] for k in chain], [up[k] for k in chain], [down[k] for k in chain],
                           other, slot_of, entries, min_len)
    return found


def _runs(g, chain, up, down, other, slot_of, entries, min_len) -> list:
    """The paths among the interior nodes of one heavy path ``chain`` (node names, top first; ``up[k]`` the
    interface of ``chain[k]`` towards ``chain[k - 1]``, ``down[k]`` that of ``chain[k - 1]`` towards
    ``chain[k]``)."""
    out, run = [], []

    def close():
        if len(run) >= min_len:
            path = _path(g, chain, run, up, down, other, slot_of)
            if path.forward or path.backward:
                out.append(path)
        run.clear()

    for k in range(1, len(chain) - 1):
        ok = _element_node(g, chain[k], up[k], down[k + 1], other, slot_of, entries)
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


def _path(g, chain, run, up, down, other, slot_of) -> Path:
    ks = [k for k, _ in run]
    d, has_f, has_b = run[0][1]
    nodes = tuple(chain[k] for k in ks)
    ins = tuple(up[k] for k in ks)
    outs = tuple(down[k + 1] for k in ks)
    a, b = ks[0], ks[-1]
    head = slot_of.get((chain[a - 1], down[a]), -1) if has_f else -1
    tail = slot_of.get((chain[b + 1], up[b + 1]), -1) if has_b else -1
    sides = tuple(tuple((s, slot_of[other[(n, s)]]) for s in g.nodes[n].interfaces if s not in (i, o))
                  for n, i, o in zip(nodes, ins, outs))
    forward = tuple(slot_of[(n, o)] for n, o in zip(nodes, outs)) if has_f and head >= 0 else ()
    backward = tuple(slot_of[(n, i)] for n, i in zip(nodes, ins)) if has_b and tail >= 0 else ()
    return Path(nodes, ins, outs, d, head, tail, forward, backward, sides)


def unit_levels(n: int, reads: list, paths: list):
    """Levels when each direction of each path is one unit: ``(entry levels, unit levels)``, or None where
    the units would read each other in a cycle (then the paths run in the levels).

    Unit ``n + 2 u`` holds path ``u``'s forward messages, ``n + 2 u + 1`` its backward ones; every other entry
    is a unit of its own. A unit's level is one above the highest level among the units it reads (found
    level by level: the units whose readings are all placed)."""
    units = n + 2 * len(paths)
    unit = np.arange(units)
    for u, path in enumerate(paths):
        unit[list(path.forward)] = n + 2 * u
        unit[list(path.backward)] = n + 2 * u + 1
    dst = np.repeat(np.arange(n), [len(ins) for ins in reads])
    src = np.fromiter((s for ins in reads for s in ins), dtype=np.intp, count=dst.size)
    keep = src < n  # (open edges' slots come after the entries')
    src, dst = unit[src[keep]], unit[dst[keep]]
    keep = src != dst
    pairs = np.unique(np.stack([src[keep], dst[keep]], axis=1), axis=0)
    src, dst = pairs[:, 0], pairs[:, 1]
    waiting = np.bincount(dst, minlength=units)
    alive = np.zeros(units, dtype=bool)
    alive[unit] = True  # the units that exist (an entry inside a path is no unit of its own)
    lv = np.zeros(units, dtype=np.intp)
    front = alive & (waiting == 0)
    placed, level = 0, 0
    while front.any():
        lv[front] = level
        placed += int(front.sum())
        reach = dst[front[src]]
        np.subtract.at(waiting, reach, 1)
        front = np.zeros(units, dtype=bool)
        front[reach[waiting[reach] == 0]] = True
        level += 1
    if placed != int(alive.sum()):
        return None
    return lv[unit[:n]].tolist(), lv[n:].tolist()
