"""The graph builder: variables are edges, factors are nodes (Forney-style factor graphs).

An edge joins at most two node interfaces; an edge with one end is a half (open) edge. When a variable is
connected to a third interface, an equality node is inserted automatically: the edge ``x`` keeps its first
end, and the equality node ``x.=`` joins it to the edges ``x#2``, ``x#3``, ... that lead to the other
interfaces. All of them carry the same marginal.

Each edge has a direction for drawings and for naming messages *forward* (along it) and *backward*: it
leaves the node that holds it on an output interface (``out`` of a source, matrix or sum), or else the
first node it was connected to. The networkx view (:meth:`Graph.to_networkx`) is a bipartite graph of
factor and variable vertices.

Examples
--------
>>> import numpy as np, fgraph as fg
>>> g = fg.Graph()
>>> g.source("x", mean=[0.0], cov=[[1.0]])
'source1'
>>> g.observe("x", [0.5], cov=[[1.0]], name="y1")
'y1'
>>> g.observe("x", [1.5], cov=[[1.0]], name="y2")
'y2'
>>> sorted(g.edges), g.nodes["x.="].degree
(['x', 'x#2', 'x#3'], 3)
"""

from __future__ import annotations

import copy
import weakref
from dataclasses import dataclass, field

import networkx as nx

from fgraph.exceptions import CycleError, DimensionError, GraphError
from fgraph.model import display
from fgraph.model.builders import GraphBuilders, _checked_dim
from fgraph.model.composites import Composite
from fgraph.model.copies import add_copies
from fgraph.model.nodes import Equality, Node
from fgraph.model.wiring import Wiring

__all__ = ["Graph", "Edge", "inside", "interface_dims"]


@dataclass
class Edge:
    """A variable: an edge of the factor graph.

    Attributes
    ----------
    name : str
    dim : int or None
        Dimension, fixed by the first node that implies it.
    ends : list of (node, interface)
        One end for a half edge, two for a full edge.
    tail : int
        Index into ``ends`` of the end the edge leaves (forward direction), or ``-1`` when a half edge
        enters its only node from the open side.
    """

    name: str
    dim: int | None = None
    ends: list = field(default_factory=list)
    tail: int = 0

    @property
    def is_half(self) -> bool:
        """True for a half (open) edge."""
        return len(self.ends) == 1

    def tail_end(self):
        """The ``(node, interface)`` the edge leaves, or None for the open side."""
        return None if self.tail < 0 else self.ends[self.tail]

    def head_end(self):
        """The ``(node, interface)`` the edge enters, or None for the open side."""
        if len(self.ends) == 1:
            return self.ends[0] if self.tail < 0 else None
        return self.ends[1 - self.tail]


def _end_score(node: Node, iface: str) -> int:
    """How strongly an interface points out of its node: 2 output, 1 neutral (equality), 0 input."""
    if iface in node.outputs:
        return 2
    return 1 if isinstance(node, Equality) else 0


class Graph(GraphBuilders):
    """A Forney-style factor graph under construction.

    Parameters
    ----------
    name : str
        Shown in drawings and error messages.

    Attributes
    ----------
    nodes : dict of str to Node
    edges : dict of str to Edge
    conn : dict of str to dict of str to str
        ``conn[node][interface]`` is the edge on that interface.
    """

    def __init__(self, name: str = "graph"):
        self.name = name
        self.nodes: dict[str, Node] = {}
        self.edges: dict[str, Edge] = {}
        self.conn: dict[str, dict[str, str]] = {}
        self.version = 0
        self._counters: dict[str, int] = {}
        self._parent: dict[str, str] = {}  # union-find over nodes, to know about cycles while building
        self._cycle_edge: str | None = None
        self._wiring = Wiring(self.nodes)

    def wiring(self) -> Wiring:
        """The wiring as arrays, one table of edge numbers per node type (:mod:`fgraph.model.wiring`),
        checked against the graph's dictionaries (rebuilt from them where they disagree)."""
        if not self._wiring.valid(self):
            self._wiring = Wiring.of(self)
        return self._wiring

    def node_groups(self) -> list:
        """The nodes by type and interfaces, with the edge numbers on their interfaces.

        Returns
        -------
        list of (type, tuple of str, list of str, list of Node, ndarray of int)
            ``(type, interfaces, names, nodes, wires)`` for each group of ``k`` nodes, ``wires`` of shape
            ``(k, q)`` holding the number of the edge on each of the ``q`` interfaces: its position in
            :attr:`edges` (:meth:`wiring` numbers them).
        """
        return [(t.cls, t.interfaces, *t.read()) for t in self.wiring().live()]

    def copy(self, nodes: dict | None = None) -> "Graph":
        """A copy of the graph with its own edges and wiring, sharing the node objects.

        Parameters
        ----------
        nodes : dict of str to Node, optional
            Nodes (by name) to hold in place of this graph's own, e.g. copies with other parameters; each
            must have the interfaces of the node it replaces.

        Raises
        ------
        GraphError
            When a replacement names no node of the graph or has other interfaces.
        """
        nodes = dict(nodes or {})
        for n, node in nodes.items():
            if n not in self.nodes or node.interfaces != self.nodes[n].interfaces:
                raise GraphError(f"graph {self.name!r}: cannot put {node!r} in place of node {n!r}")
        new = copy.copy(self)
        new.nodes = {**self.nodes, **nodes}
        new.conn = {n: dict(w) for n, w in self.conn.items()}
        new.edges = {k: Edge(e.name, e.dim, list(e.ends), e.tail) for k, e in self.edges.items()}
        new._parent, new._counters = dict(self._parent), dict(self._counters)
        new._wiring = self.wiring().copy(new.nodes)  # (checked: this graph may be a copy with other nodes)
        for n, node in nodes.items():
            new._wiring.put(n, node, new.conn[n])
        return new

    # ------------------------------------------------------------------ building
    def variable(self, name: str, dim: int | None = None) -> str:
        """Declare an edge (variable) ``name`` with an optional dimension; returns the name.

        Giving a dimension to an edge already connected to nodes spreads it through the nodes that imply
        dimensions (equality, sums), as :meth:`add` does.

        Parameters
        ----------
        name : str
            The edge (created if new).
        dim : int, optional
            Its dimension ``n``.

        Returns
        -------
        str
            ``name``.

        Raises
        ------
        DimensionError
            When ``dim`` is not a positive integer, or conflicts with the edge's dimension or with a node the
            edge reaches (then no edge's dimension changes).
        """
        if not isinstance(name, str) or not name:
            raise GraphError(f"edge names must be non-empty strings, got {name!r}")
        if dim is not None:
            dim = _checked_dim(name, dim)
        edge = self.edges.get(name)
        if edge is None:
            self.edges[name] = Edge(name, dim)
            self._wiring.new_edge(name)
        elif dim is not None and edge.dim is not None and edge.dim != dim:
            raise DimensionError(f"edge {name!r} has dimension {edge.dim}, cannot redeclare it with {dim}")
        elif dim is not None and edge.dim is None:
            before = {e.name: e.dim for e in self.edges.values()}
            edge.dim = dim
            try:
                self._propagate_dims([name])
            except DimensionError as exc:
                for e, d in before.items():
                    self.edges[e].dim = d
                raise DimensionError(f"cannot give edge {name!r} dimension {dim}: {exc}") from None
            self.version += 1
        return name

    def add(self, node: Node, *edges: str, name: str | None = None, **by_interface: str) -> str:
        """Add ``node`` with its interfaces connected to edges; returns the node's name.

        Edges are given positionally in the order of ``node.interfaces``, or by interface name (a trailing
        underscore is dropped, so ``in_="x"`` names the ``in`` interface). Unknown edge names create edges.

        Parameters
        ----------
        node : Node
            A node not yet in a graph.
        *edges : str
            Edge names for the node's interfaces, in order (``out`` first where it has one).
        name : str, optional
            The node's name (default ``"<kind><k>"``).
        **by_interface : str
            Edge names by interface name, for interfaces not given positionally.

        Returns
        -------
        str
            The node's name.

        Raises
        ------
        GraphError
            For a duplicate node name, an unknown or unconnected interface, or a node already in a graph.
        DimensionError
            When an edge's dimension conflicts with the node's parameters.
        """
        if not isinstance(node, Node):
            raise GraphError(f"expected a Node, got {type(node).__name__}")
        if node.name is not None:
            raise GraphError(f"node {node.name!r} is already part of a graph; create a new node")
        name = self._new_name(node.kind) if name is None else name
        if not isinstance(name, str) or not name:
            raise GraphError(f"node names must be non-empty strings, got {name!r}")
        if name in self.nodes:
            raise GraphError(f"duplicate node name {name!r}")
        ifaces = node.interfaces
        if len(edges) > len(ifaces):
            raise GraphError(
                f"node {name!r} ({node.kind}) has {len(ifaces)} interfaces {ifaces}, got {len(edges)} edges"
            )
        wiring = dict(zip(ifaces, edges))
        for key, edge in by_interface.items():
            iface = key[:-1] if key.endswith("_") and key[:-1] in ifaces else key
            if iface not in ifaces:
                raise GraphError(f"node {name!r} ({node.kind}) has no interface {iface!r}; it has {ifaces}")
            if iface in wiring:
                raise GraphError(f"node {name!r}: interface {iface!r} connected twice")
            wiring[iface] = edge
        missing = [i for i in ifaces if i not in wiring]
        if missing:
            raise GraphError(
                f"node {name!r} ({node.kind}): interface(s) {missing} not connected; every interface needs "
                f"an edge (use a new edge name for an open half edge)"
            )
        for iface, edge in wiring.items():
            if not isinstance(edge, str) or not edge:
                raise GraphError(f"node {name!r}: interface {iface!r} needs an edge name, got {edge!r}")
        if len(set(wiring.values())) != len(wiring):
            raise GraphError(f"node {name!r}: the same edge is connected to two of its interfaces {wiring}")
        node.name = name
        try:
            dims = _check_dims(node, {i: self.edges[e].dim if e in self.edges else None
                                      for i, e in wiring.items()})
        except DimensionError:
            node.name = None
            raise
        fresh = []
        edges_ = self.edges
        for iface, edge in wiring.items():  # (the names are checked above: new edges need no more)
            e = edges_.get(edge)
            if e is None:
                e = edges_[edge] = Edge(edge)
                self._wiring.new_edge(edge)
            if e.dim is None and dims.get(iface) is not None:
                e.dim = dims[iface]
                fresh.append(edge)
        self.nodes[name] = node
        self.conn[name] = {}
        self._parent[name] = name
        for iface in ifaces:
            self._attach(name, iface, wiring[iface])
        self._wiring.touch(name, node, self.conn[name])
        self._propagate_dims(fresh)
        self.version += 1
        return name

    def add_copies(self, src: "Graph", copies) -> int:
        """Add copies of the graph ``src``, as :meth:`add` for each of its nodes would, but in bulk.

        Parameters
        ----------
        src : Graph
            The graph to copy (unchanged).
        copies : sequence of (dict, str, list)
            Per copy ``(rename, suffix, nodes)``: edge ``e`` of ``src`` becomes ``rename.get(e, e + suffix)``
            (an edge this graph has joins it), node ``n`` becomes ``n + suffix`` and holds ``nodes[k]``, a new
            node object for the ``k``-th node of ``src``.

        Returns
        -------
        int
            How many copies went in bulk; a copy that needs the builder's work (an equality node to insert,
            a dimension to spread, a name taken) is added node by node (:mod:`fgraph.model.copies`).
        """
        return add_copies(self, src, copies, Edge)

    def _propagate_dims(self, fresh: list) -> None:
        """Spread newly known edge dimensions through nodes that imply them (equality, sums)."""
        queue = list(fresh)
        while queue:
            edge = self.edges[queue.pop()]
            for n, _ in edge.ends:
                node = self.nodes[n]
                wiring = self.conn[n]
                known = {i: self.edges[e].dim for i, e in wiring.items()}
                dims = _check_dims(node, known)
                for i, e in wiring.items():
                    if self.edges[e].dim is None and dims.get(i) is not None:
                        self.edges[e].dim = dims[i]
                        queue.append(e)

    def _new_name(self, kind: str) -> str:
        k = self._counters.get(kind, 0)
        while True:
            k += 1
            cand = f"{kind}{k}"
            if cand not in self.nodes:
                self._counters[kind] = k
                return cand

    def _find(self, a: str) -> str:
        parent = self._parent
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    def _union(self, a: str, b: str, edge: str) -> None:
        ra, rb = self._find(a), self._find(b)
        if ra == rb:
            if self._cycle_edge is None:
                self._cycle_edge = edge
        else:
            self._parent[ra] = rb

    def _attach(self, node: str, iface: str, edge_name: str) -> None:
        edge = self.edges[edge_name]
        if len(edge.ends) == 2:
            self._insert_equality(edge)
            eq = f"{edge_name}.="
            k = self.nodes[eq].degree + 1
            self.nodes[eq].degree = k  # (its interface names follow the degree)
            new = f"{edge_name}#{k}"
            self.edges[new] = Edge(new, edge.dim)
            self._wiring.new_edge(new)
            self._connect(eq, f"x{k}", new)
            self._wiring.touch(eq, self.nodes[eq], self.conn[eq])
            self._connect(node, iface, new)
            return
        self._connect(node, iface, edge_name)

    def _connect(self, node: str, iface: str, edge_name: str) -> None:
        edge = self.edges[edge_name]
        edge.ends.append((node, iface))
        self.conn[node][iface] = edge_name
        if len(edge.ends) == 2:
            self._union(edge.ends[0][0], node, edge_name)
        self._set_tail(edge)

    def _set_tail(self, edge: Edge) -> None:
        ends = edge.ends
        first = _end_score(self.nodes[ends[0][0]], ends[0][1])
        if len(ends) == 1:
            edge.tail = 0 if first >= 1 else -1
        else:
            edge.tail = 0 if first >= _end_score(self.nodes[ends[1][0]], ends[1][1]) else 1

    def _insert_equality(self, edge: Edge) -> None:
        """Turn the full edge ``x`` into ``x -- (x.=) -- x#2`` so that a third interface can join."""
        eq_name = f"{edge.name}.="
        if eq_name in self.nodes:
            return
        if eq_name in self.nodes or f"{edge.name}#2" in self.edges:
            raise GraphError(f"cannot insert an equality node for {edge.name!r}: names already taken")
        (a, ia), (b, ib) = edge.ends
        eq = Equality(2)
        eq.name = eq_name
        self.nodes[eq_name] = eq
        self.conn[eq_name] = {}
        self._parent[eq_name] = eq_name
        self._union(eq_name, a, edge.name)
        second = f"{edge.name}#2"
        self.edges[second] = Edge(second, edge.dim)
        self._wiring.new_edge(second)
        edge.ends = [(a, ia)]
        self.conn[eq_name]["x1"] = edge.name
        edge.ends.append((eq_name, "x1"))
        self._set_tail(edge)
        # the second interface moves to x#2
        self.edges[second].ends = [(eq_name, "x2"), (b, ib)]
        self.conn[eq_name]["x2"] = second
        self.conn[b][ib] = second
        self._wiring.rewire(b, ib, second)
        self._wiring.touch(eq_name, eq, self.conn[eq_name])
        self._set_tail(self.edges[second])

    # ------------------------------------------------------------------ queries
    def other_end(self, node: str, iface: str):
        """The ``(node, interface)`` at the other end of the edge on ``node.iface``, or None (open).

        Parameters
        ----------
        node : str
        iface : str
            One of the node's interfaces.
        """
        ends = self.edges[self.conn[node][iface]].ends
        if len(ends) == 1:
            return None
        a = ends[0]
        return ends[1] if a[1] == iface and a[0] == node else a

    def is_forward(self, node: str, iface: str) -> bool:
        """True when the message leaving ``node`` through ``iface`` runs along its edge's direction.

        Parameters
        ----------
        node : str
        iface : str
            One of the node's interfaces.
        """
        edge = self.edges[self.conn[node][iface]]
        return edge.tail >= 0 and edge.ends[edge.tail] == (node, iface)

    def describe_edges(self) -> dict:
        """``{edge: dimension}`` for all edges."""
        return {e.name: e.dim for e in self.edges.values()}

    @property
    def has_cycle(self) -> bool:
        """True when the graph has a cycle (tracked while building)."""
        return self._cycle_edge is not None

    def find_cycle(self) -> list[str] | None:
        """One cycle as an alternating list of node and edge names, or None for a cycle-free graph."""
        if self._cycle_edge is None:
            return None
        G = self.to_networkx()
        try:
            cyc = nx.find_cycle(G)
        except nx.NetworkXNoCycle:  # pragma: no cover - the union-find says there is one
            return None
        path = [u for u, _ in cyc]
        return [G.nodes[v]["name"] for v in path]

    def check_acyclic(self) -> None:
        """Raise :class:`CycleError` naming one cycle when the graph has a cycle."""
        cyc = self.find_cycle()
        if cyc:
            text = " - ".join(cyc + [cyc[0]])
            raise CycleError(
                f"graph {self.name!r} has a cycle ({text}); message passing needs a cycle-free graph: use "
                f"fgraph.infer(graph, method='exact') for the exact posterior, or fgraph.loopy_bp for loopy "
                f"belief propagation",
                cyc,
            )

    def check_complete(self) -> None:
        """Raise when an edge has no node or no known dimension."""
        for e in self.edges.values():
            if not e.ends:
                raise GraphError(f"edge {e.name!r} is not connected to any node (dangling)")
            if e.dim is None:
                ends = ", ".join(f"{n}.{i}" for n, i in e.ends)
                raise DimensionError(f"edge {e.name!r} (at {ends}) has no known dimension; declare it with "
                                     f"graph.variable({e.name!r}, dim)")

    def to_networkx(self) -> nx.Graph:
        """Bipartite networkx view: vertices ``('node', name)`` and ``('edge', name)``.

        Vertex attributes: ``kind`` (``"factor"`` or ``"variable"``), ``name``, and ``node`` or ``dim``;
        graph edges carry ``interface``.
        """
        G = nx.Graph(name=self.name)
        for name, node in self.nodes.items():
            G.add_node(("node", name), kind="factor", name=name, node=node)
        for e in self.edges.values():
            G.add_node(("edge", e.name), kind="variable", name=e.name, dim=e.dim, half=e.is_half)
            for n, i in e.ends:
                G.add_edge(("node", n), ("edge", e.name), interface=i)
        return G

    def components(self) -> list[set[str]]:
        """Connected components as sets of edge names."""
        groups: dict[str, set[str]] = {}
        for e in self.edges.values():
            if e.ends:
                groups.setdefault(self._find(e.ends[0][0]), set()).add(e.name)
        return list(groups.values())

    def flatten(self) -> "Graph":
        """A copy with every composite node replaced by its inside (recursively).

        Inside nodes and edges are renamed ``composite/inner``; terminal edges become the outer edges.
        """
        flat = Graph(name=self.name)
        _copy_into(self, flat, prefix="", rename={})
        return flat

    def _repr_svg_(self) -> str:
        """Notebook display: the graph drawn with Graphviz (see :mod:`fgraph.view`)."""
        return display.svg(self)

    def __repr__(self) -> str:
        return f"<Graph {self.name!r}: {len(self.nodes)} nodes, {len(self.edges)} edges>"


_INSIDES: "weakref.WeakKeyDictionary[Composite, Graph]" = weakref.WeakKeyDictionary()


def inside(node: Composite) -> Graph:
    """The inside graph of a composite node: its :meth:`~fgraph.model.composites.Composite.build` run on a
    new graph whose terminal edges are the node's interfaces (built once per node, kept off the node).

    Raises
    ------
    GraphError
        When ``build`` leaves a terminal edge missing or not a half edge.
    """
    g = _INSIDES.get(node)
    if g is None:
        g = Graph(name=f"{node.kind} inside")
        node.build(g)
        for iface in node.interfaces:
            if iface not in g.edges:
                raise GraphError(f"composite {node.kind!r}: build() did not create terminal edge {iface!r}")
            if len(g.edges[iface].ends) != 1:
                raise GraphError(
                    f"composite {node.kind!r}: terminal edge {iface!r} must be a half edge inside, "
                    f"it has {len(g.edges[iface].ends)} ends"
                )
        _INSIDES[node] = g
    return g


def interface_dims(node: Node) -> dict:
    """Edge dimensions ``{interface: n}`` a node implies: its parameters', or for a composite without
    parameters of its own, those of its inside's terminal edges."""
    own = node.dims()
    if isinstance(node, Composite) and not own:
        g = inside(node)
        own = {i: g.edges[i].dim for i in node.interfaces if g.edges[i].dim is not None}
    return own


def _check_dims(node: Node, dims: dict) -> dict:
    """:meth:`Node.check_dims`, with a generic composite's dimensions taken from its inside."""
    if isinstance(node, Composite) and not node.dims():
        for iface, n in interface_dims(node).items():
            if dims.get(iface) is not None and dims[iface] != n:
                raise DimensionError(
                    f"node {node.name!r} ({node.kind}): interface {iface!r} has dimension {n}, "
                    f"but its edge has dimension {dims[iface]}"
                )
        return {**dims, **interface_dims(node)}
    return node.check_dims(dims)


def _copy_into(src: Graph, dst: Graph, prefix: str, rename: dict) -> None:
    """Copy ``src`` into ``dst``, expanding composites; edges in ``rename`` map to outer edge names."""
    def ename(e):
        return rename.get(e, prefix + e)

    for e in src.edges.values():
        dst.variable(ename(e.name), e.dim)
    for name, node in src.nodes.items():  # insertion order keeps every edge at two ends or fewer
        wiring = {i: ename(e) for i, e in src.conn[name].items()}
        if isinstance(node, Composite):
            _copy_into(inside(node), dst, prefix + name + "/", {i: wiring[i] for i in node.interfaces})
            continue
        clone = copy.copy(node)
        clone.name = None
        if isinstance(node, Equality):
            clone.interfaces = node.interfaces
        dst.add(clone, name=prefix + name, **wiring)
