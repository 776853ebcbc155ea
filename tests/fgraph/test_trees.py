"""The rooted trees of a cycle-free graph (fgraph/inference/trees.py): the closure sizes the scheduler sorts
its messages by, from subtree sums, equal the sets of messages each message needs, enumerated here by a walk
over the graph's ends; the traversal roots every component and visits each node after its parent."""

import networkx as nx
import numpy as np
import pytest

import fgraph as fg
from fgraph.inference.trees import closure_sizes, rooted

from .randgraph import random_tree


def needed(g, msg):
    """Every message ``msg`` needs (itself included), by sum-product: the messages into its node on the
    node's other interfaces, and theirs in turn."""
    seen, todo = set(), [msg]
    while todo:
        n, i = todo.pop()
        if (n, i) in seen:
            continue
        seen.add((n, i))
        for k in g.nodes[n].interfaces:
            if k != i:
                src = g.other_end(n, k)
                if src is not None:
                    todo.append(tuple(src))
    return seen


def counts(g, msg):
    along = {tuple(e.ends[e.tail]) for e in g.edges.values() if e.tail >= 0}
    got = needed(g, msg)
    inner = sum(1 for m in got if m not in along and len(g.nodes[m[0]].interfaces) > 1)
    return len(got), inner


def every_message(g):
    return [(n, i) for n, node in g.nodes.items() for i in node.interfaces]


@pytest.mark.parametrize("seed", range(12))
def test_closure_sizes_of_random_forests_count_the_messages_each_message_needs(seed):
    rng = np.random.default_rng(seed)
    g = random_tree(rng, int(rng.integers(3, 25)))
    if seed % 3 == 0:  # a second component
        g.source("lone", [0.0], [[1.0]], name="lone_prior")
        g.observe("lone", [1.0], [[2.0]], name="lone_obs")
    along = {tuple(e.ends[e.tail]) for e in g.edges.values() if e.tail >= 0}
    msgs = every_message(g)
    got = closure_sizes(g, rooted(g), along, msgs)
    assert got == {m: counts(g, m) for m in msgs}


def test_an_equality_node_of_many_ends_and_open_edges_count_alike():
    g = fg.Graph("star")
    g.source("x", [0.0], [[1.0]], name="prior")
    for k in range(20):  # x gets an equality node of 21 interfaces
        g.observe("x", [float(k)], [[1.0]], name=f"y{k}")
    g.matmul([[2.0]], "z", "x", name="A")  # z is an open edge
    along = {tuple(e.ends[e.tail]) for e in g.edges.values() if e.tail >= 0}
    msgs = every_message(g)
    assert g.nodes["x.="].degree == 22
    assert closure_sizes(g, rooted(g), along, msgs) == {m: counts(g, m) for m in msgs}


def test_the_traversal_roots_each_component_and_reaches_every_node_after_its_parent():
    rng = np.random.default_rng(3)
    g = random_tree(rng, 30)
    g.source("lone", [0.0], [[1.0]], name="lone_prior")
    tree = rooted(g)
    pos = {v: k for k, v in enumerate(tree.order)}
    assert sorted(tree.order) == list(range(len(g.nodes)))
    for v, p in enumerate(tree.parent):
        if p < 0:
            assert tree.root[v] == v
            continue
        assert pos[p] < pos[v] and tree.root[v] == tree.root[p]
        name, parent = tree.names[v], tree.names[p]
        assert g.other_end(name, tree.up[v]) == (parent, tree.down[v])
    sizes = tree.subtree_sizes()
    roots = [v for v, p in enumerate(tree.parent) if p < 0]
    assert len(roots) == nx.number_connected_components(g.to_networkx()) >= 2
    assert sum(sizes[r] for r in roots) == len(g.nodes)
