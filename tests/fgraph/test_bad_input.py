"""Input that used to be silently wrong, or to fail with a raw numpy/Python error, raises a named error of the
toolkit's hierarchy naming the node, the edge and what was expected (issue "never silently wrong")."""

import numpy as np
import pytest

import fgraph as fg
from fgraph.exceptions import DimensionError, ScheduleError


def _open_equality(dim_x=1):
    """``x`` is a half edge into an equality node whose other two edges are observed."""
    g = fg.Graph("open")
    g.equality("x", "y", "z", name="eq")
    g.variable("x", dim_x)
    g.observe("y", np.ones(dim_x), np.eye(dim_x), name="oy")
    g.observe("z", np.ones(dim_x), np.eye(dim_x), name="oz")
    return g


# ---------------------------------------------------------------- boundary messages (item 5)
def test_schedule_with_boundary_run_without_it_is_refused_naming_the_edge():
    g = _open_equality()
    b = {"x": fg.Gaussian.canonical([0.0], [[1.0]])}
    sched = fg.schedule(g, boundary=b)
    with pytest.raises(ScheduleError, match=r"boundary messages on \['x'\], but run\(\) got none for \['x'\]"):
        fg.run(g, sched)
    post = fg.run(g, sched, boundary=b)  # with it, the boundary message counts
    assert post.marginal("y").cov[0, 0] == pytest.approx(1.0 / 3.0)


def test_boundary_message_for_an_edge_the_schedule_does_not_know_is_refused():
    g = _open_equality()
    b = {"x": fg.Gaussian.moments([0.0], [[1.0]])}
    sched = fg.schedule(g, boundary=b)
    with pytest.raises(ScheduleError, match=r"edge 'q', which the schedule does not know: graph 'open' has no edge"):
        fg.run(g, sched, boundary={**b, "q": b["x"]})
    plain = fg.schedule(g)
    with pytest.raises(ScheduleError, match=r"edge 'x' has no boundary message in the schedule.*on \[\]"):
        fg.run(g, plain, boundary=b)


def test_boundary_message_of_the_wrong_dimension_is_refused():
    g = _open_equality()
    wrong = {"x": fg.Gaussian.moments([0.0, 0.0], np.eye(2))}
    with pytest.raises(DimensionError, match="boundary message on edge 'x' has dimension 2, but the edge has dimension 1"):
        fg.schedule(g, boundary=wrong)
    sched = fg.schedule(g, boundary={"x": fg.Gaussian.moments([0.0], [[1.0]])})
    with pytest.raises(DimensionError, match="boundary message on edge 'x' has dimension 2"):
        fg.run(g, sched, boundary=wrong)


def test_boundary_message_that_is_not_a_gaussian_is_refused():
    g = _open_equality()
    with pytest.raises(ScheduleError, match="boundary message on edge 'x': expected a Gaussian, got list"):
        fg.schedule(g, boundary={"x": [0.0]})


def test_boundary_message_in_another_form_than_scheduled_is_refused():
    g = _open_equality()
    sched = fg.schedule(g, boundary={"x": fg.Gaussian.moments([0.0], [[1.0]])})
    with pytest.raises(ScheduleError, match="edge 'x' is in canonical form, but the schedule was derived for a moments"):
        fg.run(g, sched, boundary={"x": fg.Gaussian.canonical([0.0], [[1.0]])})


# ---------------------------------------------------------------- Graph.variable (item 7)
def test_variable_dimension_on_a_connected_edge_reaches_its_neighbours():
    g = fg.Graph()
    g.equality("x", "y", "z", name="eq")
    g.addition("z", "a", "b", name="sum")
    g.variable("x", 2)
    assert g.describe_edges() == {"x": 2, "y": 2, "z": 2, "a": 2, "b": 2}
    g.source("a", np.zeros(2), np.eye(2), name="pa")
    g.source("b", np.zeros(2), np.eye(2), name="pb")
    g.observe("y", np.ones(2), np.eye(2), name="oy")
    assert fg.infer(g).marginal("x").mean.shape == (2,)


def test_variable_dimension_conflicting_with_the_edge_is_refused():
    g = fg.Graph()
    g.source("x", np.zeros(2), np.eye(2), name="p")
    with pytest.raises(DimensionError, match="edge 'x' has dimension 2, cannot redeclare it with 3"):
        g.variable("x", 3)


class _Pair(fg.Node):
    """A two-interface node that wants ``b`` twice as long as ``a`` (to provoke a conflict downstream)."""

    interfaces, kind = ("a", "b"), "pair"

    def check_dims(self, dims):
        if dims.get("a") is not None and dims.get("b") is not None and dims["b"] != 2 * dims["a"]:
            raise DimensionError(f"node {self.name!r}: edge b must be twice as long as edge a, got {dims}")
        return dict(dims)


def test_variable_dimension_conflicting_with_a_neighbour_is_refused_and_changes_nothing():
    g = fg.Graph()
    g.equality("x", "y", "z", name="eq")
    g.add(_Pair(), "u", "z", name="pair")
    g.variable("u", 1)
    with pytest.raises(DimensionError, match=r"cannot give edge 'x' dimension 3: node 'pair'"):
        g.variable("x", 3)
    assert g.describe_edges() == {"x": None, "y": None, "z": None, "u": 1}


@pytest.mark.parametrize("dim", [2.5, 0, -1, True, "2", [2], float("nan")],
                         ids=["fractional", "zero", "negative", "bool", "string", "list", "nan"])
def test_variable_dimension_must_be_a_positive_integer(dim):
    with pytest.raises(DimensionError, match=r"edge 'x': a dimension must be a positive integer, got"):
        fg.Graph().variable("x", dim)


def test_variable_dimension_may_be_an_integral_number():
    g = fg.Graph()
    g.variable("x", np.int64(2))
    g.variable("y", 3.0)
    assert g.describe_edges() == {"x": 2, "y": 3}
    assert type(g.edges["y"].dim) is int


def test_vague_prior_dimension_must_be_a_positive_integer():
    with pytest.raises(DimensionError, match=r"edge 'x': a dimension must be a positive integer, got 2.5"):
        fg.Graph().vague("x", 2.5)


# ---------------------------------------------------------------- batch shapes that do not broadcast (item 7)
@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: fg.Source(np.zeros((3, 1)), np.ones((4, 1, 1))), r"source's mean \(3,\) and cov \(4,\)"),
        (lambda: fg.Source(np.zeros((3, 1)), precision=np.ones((4, 1, 1))),
         r"source's mean \(3,\) and precision \(4,\)"),
        (lambda: fg.Source(xi=np.zeros((3, 1)), precision=np.ones((4, 1, 1))),
         r"source's xi \(3,\) and precision \(4,\)"),
        (lambda: fg.Observation(np.zeros((3, 1)), np.ones((4, 1, 1))), r"observation's value \(3,\) and cov \(4,\)"),
        (lambda: fg.Observation(np.zeros((3, 1)), precision=np.ones((4, 1, 1))),
         r"observation's value \(3,\) and precision \(4,\)"),
    ],
    ids=["source-cov", "source-precision", "source-xi", "observation-cov", "observation-precision"],
)
def test_node_parameters_whose_batch_shapes_do_not_broadcast_are_refused(make, match):
    with pytest.raises(DimensionError, match="the batch shapes of the " + match + " do not broadcast"):
        make()


def test_graph_builder_names_the_node_and_edge_of_bad_parameters():
    g = fg.Graph()
    with pytest.raises(DimensionError, match=r"node 'prior' \(source\) on edge 'x': the batch shapes .*\(3,\).*\(4,\)"):
        g.source("x", np.zeros((3, 1)), np.ones((4, 1, 1)), name="prior")
    with pytest.raises(DimensionError, match=r"observation on edge 'x': the batch shapes"):
        g.observe("x", np.zeros((3, 1)), np.ones((4, 1, 1)))
    assert not g.nodes and not g.edges


def test_two_nodes_on_one_edge_with_clashing_batches_name_the_edge_and_both_shapes():
    g = fg.Graph()
    g.source("x", np.zeros((3, 1)), np.ones((3, 1, 1)), name="p")
    g.observe("x", np.zeros((4, 1)), np.ones((4, 1, 1)), name="o")
    post = fg.infer(g)
    want = (r"edge 'x': the forward message \(from node 'p'\) has batch shape \(3,\) and the backward message "
            r"\(from node 'o'\) has batch shape \(4,\); they do not broadcast")
    with pytest.raises(DimensionError, match=want):
        post.marginal("x")
    with pytest.raises(DimensionError, match=want):
        post.log_evidence  # noqa: B018 - the property is the call under test


def test_a_node_meeting_clashing_batches_names_itself_and_both_shapes():
    g = fg.Graph()
    g.source("x", np.zeros((3, 1)), np.ones((3, 1, 1)), name="p")
    g.matmul(np.ones((4, 1, 1)), "y", "x", name="A")
    g.observe("y", np.zeros((4, 1)), np.ones((4, 1, 1)), name="o")
    with pytest.raises(DimensionError, match=r"at node 'A', edge 'y': batch shapes that do not broadcast: its "
                                             r"parameter 'A' \(4,\), the message on edge 'x' \(3,\)"):
        fg.infer(g)
    h = fg.Graph()
    h.source("x", np.zeros((3, 1)), np.ones((3, 1, 1)), name="p")
    h.observe("x", np.zeros((4, 1)), np.ones((4, 1, 1)), name="o1")
    h.observe("x", np.zeros((5, 1)), np.ones((5, 1, 1)), name="o2")
    with pytest.raises(DimensionError, match=r"node 'x.=', .*batch shapes that do not broadcast: the message on "
                                             r"edge '.*' \(\d,\), the message on edge '.*' \(\d,\)"):
        fg.infer(h)


@pytest.mark.parametrize("method", [{}, {"method": "exact"}])
@pytest.mark.parametrize("targets", [5, [1, 2], [None]])
def test_targets_that_are_not_edge_names_get_a_named_error(targets, method):
    g = fg.Graph("g")
    g.source("x", [0.0], [[1.0]])
    with pytest.raises(fg.GraphError, match="edge name"):
        fg.infer(g, targets, **method)


def test_a_per_step_value_that_is_not_numeric_gets_a_named_error():
    with pytest.raises(fg.ParameterError, match="per_step value"):
        fg.per_step("abc")


def test_a_dual_message_without_its_forward_reference_gets_a_named_error():
    with pytest.raises(fg.ParameterError, match="forward message"):
        fg.Gaussian.dual([0.0], [[1.0]], None)
    with pytest.raises(fg.ParameterError, match="W_tilde"):
        fg.Gaussian.dual([0.0], [[-1.0]], fg.Gaussian.moments([0.0], [[1.0]]))
