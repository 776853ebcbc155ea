"""Bad input raises the toolkit's own exceptions, naming the node, the edge and what was expected."""

import numpy as np
import pytest

import fgraph as fg
from fgraph.exceptions import (
    CycleError,
    DimensionError,
    FGraphError,
    GraphError,
    NumericalError,
    ParameterError,
    RuleNotFoundError,
    ScheduleError,
)


def test_hierarchy():
    for exc in (DimensionError, ParameterError, GraphError, CycleError, ScheduleError, RuleNotFoundError,
                NumericalError):
        assert issubclass(exc, FGraphError)
    assert issubclass(DimensionError, ValueError) and issubclass(ParameterError, ValueError)
    assert issubclass(RuleNotFoundError, LookupError) and issubclass(NumericalError, ArithmeticError)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(mean=[0.0, 0.0], cov=[[1.0, 0.5], [0.4, 1.0]]), "symmetric"),
        (dict(mean=[0.0, 0.0], cov=[[1.0, 2.0], [2.0, 1.0]]), "indefinite"),
        (dict(mean=[0.0, np.nan], cov=np.eye(2)), "NaN or inf"),
        (dict(mean=[0.0, 0.0], cov=[[np.inf, 0.0], [0.0, 1.0]]), "NaN or inf"),
        (dict(mean=[0.0, 1j], cov=np.eye(2)), "complex"),
        (dict(mean=np.array([0, "a"], dtype=object), cov=np.eye(2)), "object"),
        (dict(mean=[0.0, 0.0], cov=np.eye(3)), "3"),
        (dict(mean=[0.0], precision=[[-1.0]]), "indefinite"),
        (dict(mean=[0.0]), "exactly one of cov= or precision="),
    ],
    ids=["asymmetric", "indefinite", "nan", "inf", "complex", "object", "shape", "neg-precision", "no-cov"],
)
def test_bad_source_parameters(kwargs, match):
    with pytest.raises((ParameterError, DimensionError), match=match):
        fg.Source(**kwargs)


def test_bad_observation_and_matrix():
    with pytest.raises(ParameterError, match="symmetric"):
        fg.Observation([1.0, 2.0], [[1.0, 0.2], [0.0, 1.0]])
    with pytest.raises(ParameterError, match="NaN"):
        fg.MatMul([[1.0, np.nan]])
    with pytest.raises(ParameterError, match="complex"):
        fg.MatMul([[1.0, 2j]])
    with pytest.raises(ParameterError, match="real numeric"):
        fg.MatMul([["a", "b"]])


def test_dimension_mismatch_names_node_and_edge():
    g = fg.Graph()
    g.source("x", np.zeros(3), np.eye(3), name="prior")
    with pytest.raises(DimensionError, match=r"node 'A'.*'in'.*dimension 2.*dimension 3"):
        g.matmul(np.eye(2), "y", "x", name="A")
    with pytest.raises(DimensionError, match="'sum'"):
        g.source("z", np.zeros(2), np.eye(2), name="pz")
        g.addition("s", "x", "z", name="sum")


def test_duplicate_and_unknown_names():
    g = fg.Graph()
    g.source("x", [0.0], [[1.0]], name="p")
    with pytest.raises(GraphError, match="duplicate node name 'p'"):
        g.source("y", [0.0], [[1.0]], name="p")
    with pytest.raises(GraphError, match="no interface 'bogus'"):
        g.add(fg.MatMul([[1.0]]), out="y", bogus="x")
    with pytest.raises(GraphError, match=r"interface\(s\) \['in'\] not connected"):
        g.add(fg.MatMul([[1.0]]), "y", name="M")
    node = fg.Source([0.0], [[1.0]])
    g.add(node, "q", name="q")
    with pytest.raises(GraphError, match="already part of a graph"):
        g.add(node, "r")
    with pytest.raises(GraphError, match="target edge 'nope'"):
        fg.schedule(g, ["nope"])


def test_dangling_edge_and_unknown_dimension():
    g = fg.Graph("dangling")
    g.source("x", [0.0], [[1.0]], name="p")
    g.variable("lonely", 2)
    with pytest.raises(GraphError, match="edge 'lonely' is not connected to any node"):
        fg.schedule(g)
    h = fg.Graph("nodim")
    h.addition("a", "b", "c", name="sum")
    with pytest.raises(DimensionError, match="edge 'a' .*no known dimension"):
        fg.schedule(h)


def test_cycle_is_named():
    g = fg.Graph("loop")
    g.source("a", [0.0], [[1.0]], name="pa")
    g.matmul([[0.5]], "b", "a", name="M1")
    g.matmul([[0.5]], "c", "b", name="M2")
    g.equality("c", "d", "e", name="eq")
    g.addition("a", "d", "f", name="plus")  # closes the cycle a - M1 - b - M2 - c - eq - d - plus - a
    g.source("f", [0.0], [[1.0]], name="pf")
    g.observe("e", [1.0], [[1.0]], name="obs")
    with pytest.raises(CycleError, match="has a cycle") as info:
        fg.schedule(g)
    cycle = info.value.cycle
    assert {"M1", "M2", "eq", "plus"} <= set(cycle) and {"b", "c", "d"} <= set(cycle)


def test_missing_rule_names_key_node_edge_and_lists_rules():
    g = fg.Graph()
    g.vague("x", 2, name="flat")
    g.matmul(np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]) @ np.array([[1.0, 0.0], [0.0, 0.0]]), "y", "x",
             name="singular")
    g.clamp("y", [1.0, 1.0, 0.0], name="c")
    with pytest.raises(RuleNotFoundError) as info:
        fg.schedule(g)
    text = str(info.value)
    assert "node 'singular' (matmul) through interface 'out' onto edge 'y'" in text
    assert "rules registered for (matmul, out)" in text and "matmul_out_moments" in text
    assert "looked up key (matmul, out," in text and "@fgraph.rules.register" in text
    assert "def matmul_out_custom(node, in_):" in text  # a stub that parses


def test_improper_marginal_is_an_error_not_nan():
    g = fg.Graph()
    g.vague("x", 1, name="flat")
    g.matmul([[2.0]], "y", "x", name="A")
    post = fg.infer(g)
    with pytest.raises(NumericalError, match="edge 'x' is improper"):
        post.marginal("x")


def test_schedule_for_changed_graph_refused():
    g = fg.Graph()
    g.source("x", [0.0], [[1.0]], name="p")
    s = fg.schedule(g)
    g.observe("x", [1.0], [[1.0]], name="o")
    with pytest.raises(ScheduleError, match="changed"):
        fg.run(g, s)


def test_partial_schedule_order_violation():
    g = fg.Graph()
    g.source("x0", [0.0], [[1.0]], name="p")
    g.matmul([[1.0]], "x1", "x0", name="A")
    g.observe("x1", [1.0], [[1.0]], name="o")
    with pytest.raises(ScheduleError, match="after a message that needs it"):
        fg.schedule(g, partial=[("A", "out"), ("p", "out")])
    with pytest.raises(ScheduleError, match="no interface 'nope'"):
        fg.schedule(g, partial=[("A", "nope")])
    with pytest.raises(ScheduleError, match="twice"):
        fg.schedule(g, partial=[("p", "out"), ("p", "out")])
