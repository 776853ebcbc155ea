"""A graph's wiring as arrays, kept while it is built: integer edge numbers per node interface, per node type.

:class:`~fgraph.Graph` keeps its wiring twice: as the named dictionaries of its public API (``conn``,
``edges``), and here as one table per node type and interface tuple, each row a node and each column one of
its interfaces, holding the integer number of the edge on it (edges are numbered in the order they were
created, the order of ``graph.edges``). Algorithms that read every node (the exact method's terms,
:mod:`fgraph.inference.terms`) read a table as one array instead of walking the dictionaries node by node.

A node gets its row when the tables are next read (:meth:`Wiring.touch`; a graph that is built and run
by message passing never reads them, and an equality node, which gains an interface on every connection to
its variable, gets one row, not one per growth), with the nodes' declared parameters stacked in columns
(:mod:`fgraph.model.columns`); the copies :meth:`fgraph.Graph.add_copies` adds get theirs at once, in bulk.
Dead rows (of replacements in a copy) are dropped when the tables are next read; a node moved to another
edge (the second end of an edge that an equality node splits) has its row rewritten in place where it has
one. :meth:`Wiring.valid` checks the tables against the
graph's: made for its ``nodes`` dictionary (not one a copy of the graph put in its place) and with as many
nodes and edges; :meth:`fgraph.Graph.wiring` rebuilds them from the dictionaries where they are not.
Node objects swapped in place in ``graph.nodes``, by-passing the builder, are not seen: give replacements
with :meth:`fgraph.Graph.copy`.

Examples
--------
>>> import fgraph as fg
>>> g = fg.Graph()
>>> g.source("x", [0.0], [[1.0]], name="prior")
'prior'
>>> g.observe("x", [1.0], [[1.0]], name="y")
'y'
>>> [(cls.__name__, ifaces, names, wires.tolist()) for cls, ifaces, names, nodes, wires in g.node_groups()]
[('Source', ('out',), ['prior'], [[0]]), ('Observation', ('in',), ['y'], [[0]])]
"""

from __future__ import annotations

import array

import numpy as np

from fgraph.model.columns import Column

__all__ = ["Wiring", "Table"]

class Table:
    """The nodes of one type and one interface tuple: their names, objects and edge numbers.

    Attributes
    ----------
    cls : type
    interfaces : tuple of str
        ``q`` interfaces, the columns.
    names, nodes : list
        One entry per row (dead rows included).
    wires : array.array of int64
        Row-major ``(rows, q)`` edge numbers.
    alive : bytearray
        1 for a live row, 0 for a dead one.
    dead : int
        Number of dead rows.
    columns : dict of str to Column
        The declared parameters (:attr:`fgraph.Node.params`) of the rows, stacked.
    """

    __slots__ = ("cls", "interfaces", "names", "nodes", "wires", "alive", "dead", "columns")

    def __init__(self, cls: type, interfaces: tuple):
        self.cls, self.interfaces = cls, interfaces
        self.names: list = []
        self.nodes: list = []
        self.wires = array.array("q")
        self.alive = bytearray()
        self.dead = 0
        self.columns = {attr: Column() for attr, _ in getattr(cls, "params", ())}

    def copy(self) -> "Table":
        new = Table(self.cls, self.interfaces)
        new.names, new.nodes = list(self.names), list(self.nodes)
        new.wires, new.alive, new.dead = array.array("q", self.wires), bytearray(self.alive), self.dead
        new.columns = {attr: col.copy() for attr, col in self.columns.items()}
        return new

    def append(self, name: str, node, wires: list) -> int:
        """Add a row for ``node``; returns its number."""
        self.wires.extend(wires)
        self.names.append(name)
        self.nodes.append(node)
        self.alive.append(1)
        for attr, col in self.columns.items():
            col.append(getattr(node, attr, None))
        return len(self.names) - 1

    def extend(self, names: list, nodes: list, wires: list) -> range:
        """Add rows for ``nodes`` (of this table's type, in no other table), ``wires`` their edge numbers;
        returns the rows' numbers."""
        start = len(self.names)
        for w in wires:
            self.wires.extend(w)
        self.names.extend(names)
        self.nodes.extend(nodes)
        self.alive.extend(b"\x01" * len(names))
        for attr, col in self.columns.items():
            col.extend([getattr(node, attr, None) for node in nodes])
        return range(start, len(self.names))

    def read(self) -> tuple:
        """``(names, nodes, wires (k, q))`` of the rows (the table's own lists: not to be changed)."""
        return self.names, self.nodes, np.frombuffer(self.wires, dtype=np.int64).reshape(-1, len(self.interfaces))

    def compact(self, where: dict) -> None:
        """Drop the dead rows, renumbering the live ones in ``where``."""
        if not self.dead:
            return
        pos = [j for j, a in enumerate(self.alive) if a]
        q = len(self.interfaces)
        wires = np.frombuffer(self.wires, dtype=np.int64).reshape(-1, q)[pos]
        self.names = [self.names[j] for j in pos]
        self.nodes = [self.nodes[j] for j in pos]
        for col in self.columns.values():
            col.keep(pos)
        self.wires = array.array("q", wires.tobytes())
        self.alive, self.dead = bytearray(b"\x01") * len(pos), 0
        for r, n in enumerate(self.names):
            where[n] = (self, r)


class Wiring:
    """Edge numbers and the node tables of one graph (see the module docstring).

    Attributes
    ----------
    index : dict of str to int
        The number of every edge, in the order of creation.
    tables : dict of tuple to Table
        By ``(type, interfaces)``, a node with per-section parameters in a table of its own (its id third).
    where : dict of str to (Table, int)
        Each node's table and row.
    stale : dict of str to (Node, dict)
        Nodes waiting for their row (:meth:`touch`).
    owner : dict
        The ``nodes`` dictionary of the graph the tables describe.
    """

    __slots__ = ("index", "tables", "where", "owner", "stale")

    def __init__(self, owner: dict):
        self.index: dict = {}
        self.tables: dict = {}
        self.where: dict = {}
        self.owner = owner
        self.stale: dict = {}

    def copy(self, owner: dict) -> "Wiring":
        """A copy for the graph whose node dictionary is ``owner``."""
        self.flush()
        new = Wiring(owner)
        new.index = dict(self.index)
        new.tables = {k: t.copy() for k, t in self.tables.items()}
        by_id = {id(t): new.tables[k] for k, t in self.tables.items()}
        new.where = {n: (by_id[id(t)], r) for n, (t, r) in self.where.items()}
        return new

    def new_edge(self, name: str) -> None:
        """Number a new edge."""
        self.index[name] = len(self.index)

    def put(self, name: str, node, wiring: dict) -> None:
        """Give node ``name`` a row with the edges ``wiring[interface]`` (its old row, if any, dies)."""
        self.stale.pop(name, None)
        if name in self.where:
            self.drop(name)
        ifaces = node.interfaces
        key = (type(node), ifaces, id(node)) if node.per_step else (type(node), ifaces)
        table = self.tables.get(key)
        if table is None:
            table = self.tables[key] = Table(type(node), ifaces)
        index = self.index
        self.where[name] = (table, table.append(name, node, [index[wiring[i]] for i in ifaces]))

    def put_many(self, rows: list) -> None:
        """Rows ``(name, node, edge numbers)`` for new nodes of one type and interfaces, none per-step."""
        node = rows[0][1]
        key = (type(node), node.interfaces)
        table = self.tables.get(key)
        if table is None:
            table = self.tables[key] = Table(type(node), node.interfaces)
        names = [r[0] for r in rows]
        where = self.where
        for name, r in zip(names, table.extend(names, [r[1] for r in rows], [r[2] for r in rows])):
            where[name] = (table, r)

    def touch(self, name: str, node, wiring: dict) -> None:
        """Give node ``name`` a row with the edges ``wiring[interface]`` when the tables are next read
        (``wiring`` is read then: a node that still grows or moves to other edges gets one row)."""
        self.stale[name] = (node, wiring)

    def flush(self) -> None:
        """Rows for the nodes :meth:`touch` left waiting."""
        if self.stale:
            waiting = list(self.stale.items())
            self.stale.clear()
            for name, (node, wiring) in waiting:
                self.put(name, node, wiring)

    def drop(self, name: str) -> None:
        """Mark the row of node ``name`` dead (nothing for a node without one)."""
        got = self.where.pop(name, None)
        if got is not None:
            table, row = got
            table.alive[row] = 0
            table.dead += 1

    def rewire(self, name: str, iface: str, edge: str) -> None:
        """Node ``name``'s interface ``iface`` now holds ``edge`` (nothing for a node without a row yet)."""
        got = self.where.get(name)
        if got is not None:
            table, row = got
            table.wires[row * len(table.interfaces) + table.interfaces.index(iface)] = self.index[edge]

    @classmethod
    def of(cls, graph) -> "Wiring":
        """The wiring rebuilt from the graph's dictionaries."""
        new = cls(graph.nodes)
        for name in graph.edges:
            new.new_edge(name)
        for name, node in graph.nodes.items():
            new.put(name, node, graph.conn[name])
        return new

    def valid(self, graph) -> bool:
        """Whether the tables are the graph's: made for its ``nodes`` dictionary (not for a copy of the
        graph that put another in place), with as many nodes and edges."""
        self.flush()
        return (self.owner is graph.nodes and len(self.where) == len(graph.nodes)
                and len(self.index) == len(graph.edges))

    def live(self) -> list:
        """The tables that have live rows, dead rows dropped first."""
        self.flush()
        out = []
        for t in self.tables.values():
            t.compact(self.where)
            if t.names:
                out.append(t)
        return out
