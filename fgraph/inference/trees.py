"""A cycle-free graph as rooted trees over numbered nodes, read once: the traversal the path search
(:mod:`fgraph.inference.paths`) and the scheduler's closure sizes (:mod:`fgraph.inference.schedule`) share.

Nodes are numbered in the order of ``graph.nodes``; each component is rooted at its first node and
traversed from it, a node's parent being the node from which it was first reached. For a message out of a
node the graph splits at the message's edge: the messages the message needs (by sum-product) are those on
the edges of the node's side, each directed towards the node, so their number and kinds follow from subtree
sums (:func:`closure_sizes`) without a walk over messages.
"""

from __future__ import annotations

from fgraph.model.graph import Graph

__all__ = ["Rooted", "rooted", "closure_sizes"]


class Rooted:
    """The rooted trees of a cycle-free graph.

    Attributes
    ----------
    names : list of str
        The nodes, numbered in the order of ``graph.nodes``.
    number : dict of str to int
    nbrs : list of list of (str, int, str)
        Per node, its neighbours in interface order: ``(interface, neighbour, the neighbour's interface
        back)``.
    parent : list of int
        Per node, the node it was reached from (-1 for a root).
    up, down : list of str or None
        ``up[v]``: ``v``'s interface towards its parent; ``down[v]``: the parent's interface towards ``v``.
    order : list of int
        The nodes in traversal order (every node after its parent).
    root : list of int
        Per node, its component's root.
    """

    __slots__ = ("names", "number", "nbrs", "parent", "up", "down", "order", "root")

    def __init__(self, g: Graph):
        names = self.names = list(g.nodes)
        num = self.number = {n: k for k, n in enumerate(names)}
        edges, conns = g.edges, g.conn
        nbrs = self.nbrs = []
        for n, node in g.nodes.items():
            conn = conns[n]
            row = []
            for i in node.interfaces:
                ends = edges[conn[i]].ends
                if len(ends) == 2:
                    a, b = ends
                    m = b if a[0] == n and a[1] == i else a
                    row.append((i, num[m[0]], m[1]))
            nbrs.append(row)
        count = len(names)
        parent, up, down = [-2] * count, [None] * count, [None] * count
        root = [0] * count
        order = []
        for r in range(count):
            if parent[r] != -2:
                continue
            parent[r] = -1
            stack = [r]
            while stack:
                n = stack.pop()
                order.append(n)
                root[n] = r
                for i, m, back in nbrs[n]:
                    if parent[m] == -2:
                        parent[m], up[m], down[m] = n, back, i
                        stack.append(m)
        self.parent, self.up, self.down, self.order, self.root = parent, up, down, order, root

    def subtree_sizes(self) -> list:
        """Per node, the number of nodes in its subtree (itself included)."""
        size = [1] * len(self.names)
        parent = self.parent
        for n in reversed(self.order):
            if parent[n] >= 0:
                size[parent[n]] += size[n]
        return size


def rooted(g: Graph) -> Rooted:
    """:class:`Rooted` of a cycle-free graph."""
    return Rooted(g)


def closure_sizes(g: Graph, tree: Rooted, along, wanted) -> dict:
    """For each message of ``wanted``, ``(messages it needs, backward messages among them from nodes of
    more than one interface)``, itself included, as the scheduler's walk over sum-product dependencies
    counts them.

    Parameters
    ----------
    g : Graph
        Cycle-free.
    tree : Rooted
        ``rooted(g)``.
    along : container of (str, str)
        The messages that run along their edge (the others are backward).
    wanted : iterable of (str, str)

    Returns
    -------
    dict of (str, str) to (int, int)

    Notes
    -----
    A message out of ``n`` needs the message towards ``n`` on every edge of ``n``'s side of its own edge,
    one per edge: out to the parent, the ``sub[n] - 1`` edges of ``n``'s subtree; out to a child ``c``, the
    component's edges but those of ``c``'s subtree and the edge to ``c``; out of an open edge, all of the
    component's. Towards ``n`` an edge's message runs up (child to parent) except on the edges between
    ``n`` and its root, where it runs down; the second count sums each edge's flag for that direction.
    """
    nodes, names, parent, up, down = g.nodes, tree.names, tree.parent, tree.up, tree.down
    count = len(names)
    sub = tree.subtree_sizes()
    deg = [len(nodes[n].interfaces) for n in names]
    # flag of each node's edge to its parent, for the message up it and for the message down it
    up_flag, down_flag = [0] * count, [0] * count
    for v in range(count):
        p = parent[v]
        if p >= 0:
            up_flag[v] = int((names[v], up[v]) not in along and deg[v] > 1)
            down_flag[v] = int((names[p], down[v]) not in along and deg[p] > 1)
    inside = [0] * count  # the up flags of the edges inside each subtree
    for v in reversed(tree.order):
        p = parent[v]
        if p >= 0:
            inside[p] += inside[v] + up_flag[v]
    a_up, a_down = [0] * count, [0] * count  # the flags of the edges between each node and its root
    for v in tree.order:
        p = parent[v]
        if p >= 0:
            a_up[v], a_down[v] = a_up[p] + up_flag[v], a_down[p] + down_flag[v]
    root, number = tree.root, tree.number
    big = {}  # the children of nodes of many interfaces by interface (an equality node of many ends)
    out = {}
    for m in wanted:
        if m in out:
            continue
        n, i = m
        v = number[n]
        own = int(m not in along and deg[v] > 1)
        r = root[v]
        if parent[v] >= 0 and i == up[v]:
            out[m] = (sub[v], own + inside[v])
            continue
        if len(tree.nbrs[v]) > 8:
            kids = big.get(v)
            if kids is None:
                kids = big[v] = {j: c for j, c, _ in tree.nbrs[v]}
            child = kids.get(i)
        else:
            child = _child(tree, v, i)
        if child is None:  # out of an open edge: the whole component
            out[m] = (sub[r], own + inside[r] - a_up[v] + a_down[v])
        else:
            out[m] = (sub[r] - sub[child], own + inside[r] - inside[child] - up_flag[child] - a_up[v] + a_down[v])
    return out


def _child(tree: Rooted, v: int, iface: str):
    """The child of ``v`` on its interface ``iface``, or None for an open edge."""
    for i, m, _ in tree.nbrs[v]:
        if i == iface:
            return m
    return None
