"""Graph.add_copies (fgraph/model/copies.py): copies added in bulk make the graph that adding their nodes one
by one with Graph.add makes — nodes, edges, ends, directions, dimensions, components, cycle record and the
wiring tables with their stacked parameters — and copies that need the builder's work still come out right."""

import numpy as np
import pytest

import fgraph as fg
from fgraph.model.copies import shallow_copy


def one_by_one(g, src, copies):
    """The reference: every copy's edges declared, then its nodes added with Graph.add."""
    for rename, suffix, nodes in copies:
        for e in src.edges.values():
            g.variable(rename.get(e.name, e.name + suffix), e.dim)
        for node, n in zip(nodes, src.nodes):
            g.add(node, name=n + suffix, **{i: rename.get(e, e + suffix) for i, e in src.conn[n].items()})


def clones(src, t=None):
    out = []
    for node in src.nodes.values():
        c = node.at(t) if t is not None and node.per_step else shallow_copy(node)
        if c is node:
            c = shallow_copy(node)
        c.name = None
        out.append(c)
    return out


def assert_same_graph(a, b):
    assert list(a.nodes) == list(b.nodes)
    assert list(a.edges) == list(b.edges)
    for k, ea in a.edges.items():
        eb = b.edges[k]
        assert (ea.dim, ea.ends, ea.tail) == (eb.dim, eb.ends, eb.tail), k
    assert a.conn == b.conn
    comp = {n: a._find(n) for n in a.nodes}
    comp_b = {n: b._find(n) for n in b.nodes}
    # the same partition into components (the roots' names may differ)
    assert {frozenset(m for m in comp if comp[m] == r) for r in set(comp.values())} == \
        {frozenset(m for m in comp_b if comp_b[m] == r) for r in set(comp_b.values())}
    assert a.has_cycle == b.has_cycle
    ta = {(t.cls, t.interfaces): t for t in a.wiring().live()}
    tb = {(t.cls, t.interfaces): t for t in b.wiring().live()}
    assert ta.keys() == tb.keys()
    for key, A in ta.items():
        B = tb[key]
        assert sorted(A.names) == sorted(B.names)
        ia, ib = np.argsort(A.names), np.argsort(B.names)
        assert np.array_equal(A.read()[2][ia], B.read()[2][ib])
        for attr, col in A.columns.items():
            va, vb = col.take(ia), B.columns[attr].take(ib)
            assert (va is None) == (vb is None), (key, attr)
            if isinstance(va, np.ndarray):
                assert np.array_equal(va, vb)
            elif va is not None:
                assert va.form == vb.form
                for x, y in zip(va.native(), vb.native()):
                    assert np.array_equal(x, y)


def walk_section(T, rng):
    sec = fg.Graph("section")
    sec.measurement(fg.per_step(rng.standard_normal((T, 2, 2))), "xf", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step(rng.standard_normal((T, 2))), np.eye(2), name="y")
    sec.matmul([[0.9, 0.1], [0.0, 0.8]], "xa", "xf", name="a")
    sec.source("w", [0.0, 0.0], np.eye(2), name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    sec.observe("xf", [0.5, 0.1], np.eye(2), name="extra")  # (a third end on xf: an equality in the section)
    return sec


def build_both(src, copies_of, start=None):
    a, b = fg.Graph("bulk"), fg.Graph("reference")
    for g in (a, b):
        if start is not None:
            start(g)
    bulk = a.add_copies(src, copies_of())
    one_by_one(b, src, copies_of())
    return a, b, bulk


def test_an_unrolled_section_with_per_step_parameters_and_an_equality_node_is_the_node_by_node_graph():
    rng = np.random.default_rng(0)
    T = 30
    sec = walk_section(T, rng)
    assert "xf.=" in sec.nodes

    def copies():
        return [({"x": f"x[{t}]", "x_next": f"x[{t + 1}]"}, f"[{t}]", clones(sec, t)) for t in range(T)]

    a, b, bulk = build_both(sec, copies, start=lambda g: g.source("x[0]", [0.0, 0.0], np.eye(2), name="prior"))
    assert bulk == T
    assert_same_graph(a, b)
    assert [len(a.edges[f"x[{t}]"].ends) for t in range(T + 1)] == [2] * T + [1]


def test_the_unrolled_chain_runs_to_the_marginals_of_a_chain_run():
    rng = np.random.default_rng(1)
    sec = walk_section(12, rng)
    head = fg.Graph("prior")
    head.source("x", [0.0, 0.0], np.eye(2), name="prior")
    chain = fg.Chain(sec, 12, carry=("x", "x_next"), head=head)
    post, flat = fg.run(chain), fg.run(chain.unroll())
    for t in range(13):
        m = flat.marginal(f"x[{t}]")
        np.testing.assert_allclose(m.mean, post.marginal("x").mean[t], atol=1e-10)
        np.testing.assert_allclose(m.cov, post.marginal("x").cov[t], atol=1e-10)


def test_a_copy_reaching_a_third_interface_goes_node_by_node_and_gets_its_equality_node():
    src = fg.Graph("leaf")
    src.observe("x", [1.0], [[1.0]], name="y")

    def copies():  # every copy observes the same edge: from the third end on it needs an equality node
        return [({"x": "x"}, f"[{k}]", clones(src)) for k in range(4)]

    a, b, bulk = build_both(src, copies, start=lambda g: g.source("x", [0.0], [[1.0]], name="prior"))
    assert bulk == 1  # only the first copy fits beside the prior
    assert "x.=" in a.nodes and a.nodes["x.="].degree == 5
    assert_same_graph(a, b)


def test_a_copy_whose_names_are_taken_or_whose_dimension_differs_is_refused_as_graph_add_refuses_it():
    src = fg.Graph("leaf")
    src.observe("x", [1.0], [[1.0]], name="y")
    g = fg.Graph()
    g.add_copies(src, [({}, "[0]", clones(src))])
    with pytest.raises(fg.GraphError, match="duplicate node name"):
        g.add_copies(src, [({}, "[0]", clones(src))])
    g.variable("z", 2)
    with pytest.raises(fg.DimensionError):
        g.add_copies(src, [({"x": "z"}, "[1]", clones(src))])


def test_a_section_with_a_cycle_is_copied_node_by_node_and_the_copies_have_the_cycle():
    src = fg.Graph("loop")
    src.source("a", [0.0], [[1.0]], name="s")
    src.matmul([[2.0]], "b", "a", name="m1")
    src.matmul([[3.0]], "b", "a", name="m2")  # (a second path from a to b)
    assert src.has_cycle

    def copies():
        return [({}, f"[{k}]", clones(src)) for k in range(3)]

    a, b, bulk = build_both(src, copies)
    assert bulk == 0 and a.has_cycle
    assert_same_graph(a, b)


def test_copies_joined_end_to_end_into_a_ring_record_the_cycle():
    src = fg.Graph("link")
    src.matmul([[1.0]], "o", "i", name="m")
    n = 5
    copies = [({"i": f"e{k}", "o": f"e{(k + 1) % n}"}, f"[{k}]", clones(src)) for k in range(n)]
    g = fg.Graph()
    g.add_copies(src, copies)
    assert g.has_cycle and len(g.find_cycle()) == 2 * n


def test_stacked_parameters_of_mixed_kinds_read_back_as_appended_one_by_one():
    from fgraph.model.columns import Column
    from fgraph.messages.gaussian import Gaussian

    g1 = Gaussian.moments([1.0, 2.0], np.eye(2))
    values = [g1, g1, Gaussian.moments([0.0, 1.0], 2 * np.eye(2)), Gaussian.canonical([1.0, 0.0], np.eye(2)),
              np.ones(2), "text"]
    for chunk in (values, values[:3], [np.ones(2), np.zeros(2)], [np.ones(2), np.ones(3)]):
        a, b = Column(), Column()
        a.extend(chunk)
        for v in chunk:
            b.append(v)
        rows = np.arange(len(chunk))
        for r in rows:
            va, vb = a.take(np.array([r])), b.take(np.array([r]))
            assert (va is None) == (vb is None)
            if isinstance(va, np.ndarray):
                assert np.array_equal(va, vb)
            elif va is not None:
                assert va.form == vb.form and all(np.array_equal(x, y) for x, y in zip(va.native(), vb.native()))
        whole_a, whole_b = a.take(rows), b.take(rows)
        assert (whole_a is None) == (whole_b is None)
