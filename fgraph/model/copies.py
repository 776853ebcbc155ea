"""Many copies of one graph added to another in bulk: what :meth:`fgraph.Graph.add_copies` runs.

Adding the ``T`` sections of an unrolled chain node by node with :meth:`fgraph.Graph.add` checks every
node's wiring and dimensions again although each copy repeats the same section. Here the section is read
once: its nodes in the order they were added and, for each, its interfaces and edges. Each copy then gets
its edges (renamed), its nodes' ends, the edges' directions, the union-find of components and the wiring
tables (:mod:`fgraph.model.wiring`, one bulk append per section node, its declared parameters stacked at
once) without any per-node check. The result is the graph that adding the copies node by node would build:
the same nodes, edges, ends, directions, dimensions and cycle record (tested against that).

Only copies that need none of the builder's work are added in bulk: no equality node to insert (no edge
reaching a third interface), no dimension to spread (an edge the copy shares with the graph has the
section's dimension), no name taken, no cycle in the section. Any other copy is added node by node.
"""

from __future__ import annotations


from fgraph.bulk import paused_collector

__all__ = ["add_copies", "shallow_copy"]


class _Section:
    """A source graph read once: node order, interfaces, edges and the components of its nodes."""

    __slots__ = ("edges", "dims", "nodes", "wires", "ends", "roots")

    def __init__(self, src):
        self.edges = list(src.edges)  # in creation order: the order the copies create theirs
        self.dims = [src.edges[e].dim for e in self.edges]
        self.nodes = list(src.nodes)
        pos = {e: k for k, e in enumerate(self.edges)}
        # per node, (interface, edge number) in interface order: the order Graph.add attaches them
        self.wires = [[(i, pos[src.conn[n][i]]) for i in src.nodes[n].interfaces] for n in self.nodes]
        self.ends = [0] * len(self.edges)
        for wires in self.wires:
            for _, e in wires:
                self.ends[e] += 1
        self.roots = [src._find(n) for n in self.nodes]


@paused_collector
def add_copies(g, src, copies, edge_type) -> int:
    """Add copies of ``src`` to ``g``; returns how many went in bulk (the rest node by node).

    Parameters
    ----------
    g : Graph
        The graph that grows.
    src : Graph
        The graph to copy; it does not change.
    copies : sequence of (dict, str, list)
        Per copy ``(rename, suffix, nodes)``: edge ``e`` of ``src`` becomes ``rename.get(e, e + suffix)``,
        node ``n`` becomes ``n + suffix`` and holds ``nodes[k]`` for the ``k``-th node of ``src`` (in the
        order of ``src.nodes``; new objects, not in any graph).
    edge_type : type
        The graph's edge record (:class:`fgraph.model.graph.Edge`, which imports this module).
    """
    Edge = edge_type

    if src._cycle_edge is not None:
        for rename, suffix, nodes in copies:
            _one_by_one(g, src, rename, suffix, nodes)
        return 0
    sec = _Section(src)
    edges, gnodes, conn, parent, wiring = g.edges, g.nodes, g.conn, g._parent, g._wiring
    rows: list = [[] for _ in sec.nodes]  # per section node, (name, node, edge numbers) of its copies
    bulk = 0
    tails = [None] * len(sec.edges)
    for rename, suffix, nodes in copies:
        names = [rename.get(e, e + suffix) for e in sec.edges]
        if not _fits(g, sec, names, suffix, nodes):
            _flush(wiring, rows)  # (the builder may rewire the earlier copies' rows)
            _one_by_one(g, src, rename, suffix, nodes)
            continue
        bulk += 1
        objs = []
        shared = []  # edges the graph had before this copy, with the ends they had then
        fresh = set()  # the numbers of the edges this copy creates
        for k, (name, dim) in enumerate(zip(names, sec.dims)):
            e = edges.get(name)
            if e is None:
                e = edges[name] = Edge(name, dim)
                wiring.new_edge(name)
                fresh.add(k)
            else:
                shared.append((e, len(e.ends)))
            objs.append(e)
        index = wiring.index
        for k, (n, wires) in enumerate(zip(sec.nodes, sec.wires)):
            name = n + suffix
            node = nodes[k]
            node.name = name
            gnodes[name] = node
            parent[name] = sec.roots[k] + suffix
            c = conn[name] = {}
            for iface, e in wires:
                c[iface] = names[e]
                objs[e].ends.append((name, iface))
            rows[k].append((name, node, [index[names[e]] for _, e in wires]))
        for e, before in shared:
            if before == 1 and len(e.ends) == 2:
                g._union(e.ends[0][0], e.ends[1][0], e.name)
        # an edge's direction follows its ends' interfaces: the same in every copy that creates the edge
        # (one the copy shares with the graph has an end of an earlier copy, so it is found again)
        for k, e in enumerate(objs):
            if not e.ends:
                continue
            if k in fresh and tails[k] is not None:
                e.tail = tails[k]
            else:
                g._set_tail(e)
                if k in fresh:
                    tails[k] = e.tail
        g.version += len(sec.nodes)
    _flush(wiring, rows)
    return bulk


def _flush(wiring, rows: list) -> None:
    """The wiring rows of the copies added in bulk so far, one bulk append per section node."""
    for got in rows:
        if got:
            wiring.put_many(got)
            got.clear()


def _fits(g, sec, names: list, suffix: str, nodes: list) -> bool:
    """Whether a copy needs none of the builder's work (see the module docstring)."""
    if len(set(names)) != len(names) or any(node.per_step or node.name is not None for node in nodes):
        return False
    nodes = g.nodes
    for n in sec.nodes:
        if n + suffix in nodes:
            return False
    for name, dim, ends in zip(names, sec.dims, sec.ends):
        e = g.edges.get(name)
        if e is not None and (len(e.ends) + ends > 2 or e.dim != dim):
            return False
    return True


def _one_by_one(g, src, rename: dict, suffix: str, nodes: list) -> None:
    for e in src.edges.values():
        g.variable(rename.get(e.name, e.name + suffix), e.dim)
    for node, n in zip(nodes, src.nodes):
        g.add(node, name=n + suffix, **{i: rename.get(e, e + suffix) for i, e in src.conn[n].items()})


def shallow_copy(node):
    """A new node object sharing ``node``'s attribute values (as ``copy.copy``; the plain attribute
    dictionary copied directly where the type has no copy protocol or slots of its own, which is several
    times faster for the thousands of clones of an unrolled chain)."""
    cls = type(node)
    plain = _PLAIN.get(cls)
    if plain is None:
        plain = _PLAIN[cls] = (getattr(cls, "__copy__", None) is None and getattr(cls, "__reduce_ex__", None)
                               is object.__reduce_ex__ and getattr(cls, "__reduce__", None) is object.__reduce__
                               and not any("__slots__" in k.__dict__ for k in cls.__mro__))
    if not plain:
        import copy

        return copy.copy(node)
    new = cls.__new__(cls)
    new.__dict__.update(node.__dict__)
    return new


_PLAIN: dict = {}
