"""The graph builder: edges, dimensions, automatic equality nodes, directions, flattening, networkx view."""

import copy

import networkx as nx
import numpy as np
import pytest

import fgraph as fg
from fgraph.messages.gaussian import Gaussian
from tests.dense import DenseModel


def test_automatic_equality_nodes_and_marginals():
    g = fg.Graph()
    g.source("x", [0.0, 0.0], np.eye(2), name="prior")
    for k in range(4):
        g.observe("x", [k * 0.5, 1.0], (k + 1) * np.eye(2), name=f"s{k}")
    eq = g.nodes["x.="]
    assert isinstance(eq, fg.Equality) and eq.degree == 5
    assert sorted(g.edges) == ["x", "x#2", "x#3", "x#4", "x#5"]
    assert all(len(e.ends) == 2 for e in g.edges.values())
    post = fg.infer(g)
    ref = DenseModel(g)
    ref.solve()
    for e in g.edges:  # every copy carries the same marginal
        np.testing.assert_allclose(post.marginal(e).mean, ref.marginal("x")[0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(post.marginal(e).cov, ref.marginal("x")[1], rtol=1e-10, atol=1e-12)


def test_dimension_inference_and_propagation():
    g = fg.Graph()
    g.addition("z", "x", "y", name="sum")  # no dimensions known yet
    assert g.edges["z"].dim is None
    g.matmul(np.ones((3, 2)), "x", "u", name="B")  # fixes x, and through the sum, y and z
    assert (g.edges["x"].dim, g.edges["y"].dim, g.edges["z"].dim, g.edges["u"].dim) == (3, 3, 3, 2)


def test_directions_follow_outputs():
    g = fg.Graph()
    g.source("x0", [0.0], [[1.0]], name="prior")
    g.matmul([[1.0]], "x1", "x0", name="A")
    g.observe("x1", [1.0], [[1.0]], name="y")
    assert g.is_forward("prior", "out") and not g.is_forward("A", "in")
    assert g.is_forward("A", "out") and not g.is_forward("y", "in")
    assert g.edges["x1"].tail_end() == ("A", "out") and g.edges["x1"].head_end() == ("y", "in")
    h = fg.Graph()
    h.matmul([[2.0]], "out", "open_in", name="M")  # a half edge entering its node from the open side
    assert h.edges["open_in"].tail == -1 and h.edges["open_in"].head_end() == ("M", "in")


def test_networkx_view_is_bipartite_and_cycle_tracking():
    g = fg.Graph()
    g.source("a", [0.0], [[1.0]], name="pa")
    g.matmul([[1.0]], "b", "a", name="M")
    g.observe("b", [0.0], [[1.0]], name="o")
    G = g.to_networkx()
    assert nx.is_bipartite(G) and nx.is_tree(G)
    assert {d["kind"] for _, d in G.nodes(data=True)} == {"factor", "variable"}
    assert not g.has_cycle and g.find_cycle() is None
    g.observe("a", [0.0], [[1.0]], name="o2")
    g.addition("b", "a", "w", name="closing")  # b and a already connected through M: a cycle
    assert g.has_cycle and "closing" in g.find_cycle()


def test_flatten_expands_composites_with_prefixed_names():
    g = fg.Graph()
    g.source("x", [0.0, 0.0], np.eye(2), name="prior")
    g.measurement(np.array([[1.0, 0.0]]), "xf", "x", "y", name="meas")
    g.observe("y", [1.0], [[0.5]], name="obs")
    flat = g.flatten()
    assert "meas" not in flat.nodes and {"meas/eq", "meas/C"} <= set(flat.nodes)
    assert "meas/c_in" in flat.edges and {"x", "xf", "y"} <= set(flat.edges)
    a = fg.infer(g).marginal("xf")
    b = fg.infer(flat).marginal("xf")
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-12)
    np.testing.assert_allclose(a.cov, b.cov, atol=1e-12)


def test_components_and_evidence_of_a_forest():
    g = fg.Graph()
    g.source("a", [0.0], [[1.0]], name="pa")
    g.observe("a", [1.0], [[1.0]], name="oa")
    g.source("b", [0.0], [[2.0]], name="pb")
    g.observe("b", [-1.0], [[1.0]], name="ob")
    assert len(g.components()) == 2
    post = fg.infer(g)
    ref = DenseModel(g)
    ref.solve()
    np.testing.assert_allclose(post.log_evidence, ref.logZ, rtol=1e-12)


def test_copy_has_its_own_wiring_and_takes_replacement_nodes():
    g = fg.Graph("original")
    g.source("x", [0.0], [[1.0]], name="prior")
    g.matmul([[2.0]], "y", "x", name="A")
    other = fg.MatMul([[3.0]])
    other.name = "A"
    c = g.copy(nodes={"A": other})
    assert c.nodes["A"] is other and g.nodes["A"] is not other and c.nodes["prior"] is g.nodes["prior"]
    c.observe("y", [1.0], [[0.5]], name="obs")
    assert "obs" not in g.nodes and len(g.edges["y"].ends) == 1 and "y" not in g.conn.get("obs", {})
    np.testing.assert_allclose(fg.infer(c).marginal("y").mean, [3.0 * (1.0 * 3.0) / (9.0 + 0.5)])
    with pytest.raises(fg.GraphError, match="in place of node 'prior'"):
        g.copy(nodes={"prior": fg.Addition()})
    with pytest.raises(fg.GraphError, match="in place of node 'B'"):
        g.copy(nodes={"B": fg.MatMul([[1.0]])})


def _groups_from_dicts(g):
    """The node groups read from the graph's dictionaries, the independent reference for the tables."""
    number = {e: k for k, e in enumerate(g.edges)}
    out = {}
    for name, node in g.nodes.items():
        out.setdefault((type(node), node.interfaces), []).append(
            (name, node, [number[g.conn[name][i]] for i in node.interfaces]))
    return out


def _assert_groups_match(g):
    ref = _groups_from_dicts(g)
    got = g.node_groups()
    assert sum(len(names) for _, _, names, _, _ in got) == len(g.nodes)
    for cls, ifaces, names, nodes, wires in got:
        assert wires.shape == (len(names), len(ifaces))
        rows = {n: (o, w) for n, o, w in ref[(cls, ifaces)]}
        for name, node, row in zip(names, nodes, wires.tolist()):
            assert rows[name][0] is node and rows[name][1] == row


def test_wiring_tables_follow_equality_nodes_and_copies():
    g = fg.Graph()
    g.source("x", [0.0], [[1.0]], name="prior")
    g.matmul([[2.0]], "y", "x", name="A")
    for k in range(3):  # x gains an equality node that grows, y one of its own
        g.observe("x", [float(k)], [[1.0]], name=f"ox{k}")
        g.observe("y", [float(k)], [[1.0]], name=f"oy{k}")
    g.addition("z", "x", "y", name="sum")
    g.source("w", [0.0], [[1.0]], name="pw")
    for k in range(12):  # an equality node that grows to 13 interfaces
        g.observe("w", [float(k)], [[1.0]], name=f"ow{k}")
    assert g.nodes["w.="].degree == 13
    assert g.nodes["x.="].interfaces == ("x1", "x2", "x3", "x4", "x5", "x6") == tuple(g.conn["x.="])
    _assert_groups_match(g)
    g.observe("w", [12.0], [[1.0]], name="ow12")  # (after the tables were read: the grown node's row again)
    _assert_groups_match(g)
    h = g.copy(nodes={"A": fg.MatMul([[3.0]]), "ox1": fg.Observation([5.0], [[2.0]])})
    _assert_groups_match(h)
    _assert_groups_match(g)  # the original keeps its own tables
    h.observe("z", [0.0], [[1.0]], name="oz")
    _assert_groups_match(h)
    assert "oz" not in g.nodes and len(g.node_groups()) == len(_groups_from_dicts(g))
    # a shallow copy that puts another node dictionary in place is read from its dictionaries
    c = copy.copy(g)
    c.nodes = {**g.nodes, "A": fg.MatMul([[4.0]])}
    _assert_groups_match(c)
    d = copy.copy(g)  # ... and so is a copy of one such copy
    d.nodes = {**g.nodes, "A": fg.MatMul([[5.0]])}
    e = d.copy()
    assert e.nodes["A"] is d.nodes["A"]
    _assert_groups_match(e)


def test_wiring_columns_stack_the_nodes_parameters():
    g = fg.Graph()
    g.source("x", [0.0, 1.0], np.eye(2), name="prior")
    g.vague("v", 2, name="flat")  # canonical form: a kind of its own
    for k in range(3):
        g.observe("x", [float(k), 1.0], (k + 1) * np.eye(2), name=f"o{k}")
        g.matmul(np.full((1, 2), k + 1.0), f"y{k}", "x", name=f"A{k}")
    g.observe("y0", [2.0], [[1.0]], name="o1d")  # another shape among the observations
    h = g.copy(nodes={"o1": fg.Observation([7.0, 7.0], 2.0)})
    for graph in (g, h):
        for table in graph.wiring().live():
            for attr, col in table.columns.items():
                vals = [getattr(n, attr) for n in table.nodes]
                kinds = {(type(v), v.form, v.native()[0].shape) if isinstance(v, Gaussian) else np.shape(v)
                         for v in vals}
                got = col.take(np.arange(len(vals)))
                assert (got is None) == (len(kinds) > 1)
                for j in range(len(vals) if got is not None else 0):
                    if isinstance(got, Gaussian):
                        a, B = got.native()
                        np.testing.assert_array_equal(a[j], vals[j].native()[0])
                        np.testing.assert_array_equal(B[j], vals[j].native()[1])
                    else:
                        np.testing.assert_array_equal(got[j], vals[j])
