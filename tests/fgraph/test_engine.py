"""Answers read from a run: joints around nodes and of any edges, conditionals, evidence."""

import numpy as np
import pytest

import fgraph as fg
from tests.dense import DenseModel


def model(seed=0):
    rng = np.random.default_rng(seed)
    g = fg.Graph("lq")
    g.source("x", rng.standard_normal(2), np.eye(2), name="px")
    g.source("u", [0.0], [[2.0]], name="pu")
    g.stack("s", "x", "u", name="st")
    g.matmul(rng.standard_normal((2, 3)), "xn", "s", name="AB")
    g.observe("xn", rng.standard_normal(2), 0.3 * np.eye(2), name="goal")
    g.observe("s", np.zeros(3), np.diag([1.0, 2.0, 0.5]), name="cost")
    return g


def test_joint_around_a_node_and_of_edges():
    g = model()
    post = fg.infer(g)
    ref = DenseModel(g)
    ref.solve()
    J = post.joint("st")
    m, V = ref.joint([g.conn["st"][i] for i in ("out", "in1", "in2")])
    np.testing.assert_allclose(J.mean, m, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(J.cov, V, rtol=1e-10, atol=1e-12)
    J = post.joint(edges=["x", "xn"])
    m, V = ref.joint(["x", "xn"])
    np.testing.assert_allclose(J.mean, m, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(J.cov, V, rtol=1e-10, atol=1e-12)


def test_conditional_u_given_x():
    g = model(1)
    post = fg.infer(g)
    ref = DenseModel(g)
    ref.solve()
    c = post.conditional("st", target="in2", given="in1")
    m, V = ref.joint([g.conn["st"]["in2"], g.conn["st"]["in1"]])
    K = np.linalg.solve(V[1:, 1:], V[1:, :1]).T
    np.testing.assert_allclose(c.K, K, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(c.k, m[:1] - K @ m[1:], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(c.cov, V[:1, :1] - K @ V[1:, :1], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(c(m[1:]), m[:1], rtol=1e-9)


def test_conditional_with_a_clamped_given_variable():
    """p(u | x) is defined even when x is a point mass in the posterior (the LQR situation)."""
    g = fg.Graph()
    g.clamp("x", [1.0, -1.0], name="x0")
    g.vague("u", 1, name="flat")
    g.stack("s", "x", "u", name="st")
    g.observe("s", np.zeros(3), precision=np.diag([1.0, 1.0, 2.0]), name="cost")
    g.matmul(np.array([[1.0, 0.1, 0.5]]), "z", "s", name="M")
    g.observe("z", [1.0], precision=[[3.0]], name="goal")
    # the stack's forward message delta(x - x0) * 1(u) has no Gaussian form; the conditional needs only the
    # messages into the stack, which the schedule for the edge u provides
    with pytest.raises(fg.RuleNotFoundError, match="node 'st'"):
        fg.schedule(g)
    post = fg.infer(g, targets=["u"])
    c = post.conditional("st", target="in2", given="in1")
    # closed form: minimise 2 u^2 + 3 (x1 + 0.1 x2 + 0.5 u - 1)^2 over u
    H = 2.0 * 2 + 3.0 * 2 * 0.25
    K = -(3.0 * 2 * 0.5 * np.array([1.0, 0.1])) / H
    k = 3.0 * 2 * 0.5 / H
    np.testing.assert_allclose(c.K[0], K, rtol=1e-10)
    np.testing.assert_allclose(c.k[0], k, rtol=1e-10)
    np.testing.assert_allclose(c.cov[0, 0], 2.0 / H, rtol=1e-10)  # precision H/2 in the N(.) convention


def test_evidence_is_the_same_on_every_edge():
    g = model(2)
    post = fg.infer(g)
    from fgraph.messages.products import log_integral

    values = [float(log_integral(*post.messages_on(e))) for e in g.edges]
    np.testing.assert_allclose(values, values[0], rtol=1e-12)
    ref = DenseModel(g)
    ref.solve()
    np.testing.assert_allclose(post.log_evidence, ref.logZ, rtol=1e-12)


def test_unknown_names_raise():
    post = fg.infer(model())
    with pytest.raises(fg.GraphError, match="no edge 'q'"):
        post.marginal("q")
    with pytest.raises(fg.GraphError, match="no node 'q'"):
        post.joint("q")
    with pytest.raises(fg.GraphError, match="no interface 'bad'"):
        post.conditional("st", "bad", "in1")


def test_the_exact_posterior_reads_the_same_conditional_as_message_passing():
    """p(x | z) at a wide matrix node z = A x, from the exact joint and from the messages around the node;
    a point mass in the given edge is refused by the exact posterior by name."""
    rng = np.random.default_rng(4)
    g = fg.Graph("conditional")
    g.source("x", rng.standard_normal(3), np.eye(3) + 0.3, name="prior")
    g.matmul(rng.standard_normal((2, 3)), "z", "x", name="M")
    g.observe("z", rng.standard_normal(2), 0.2 * np.eye(2), name="y")
    a = fg.infer(g).conditional("M", target="in", given="out")
    b = fg.infer(g, method="exact").conditional("M", target="in", given="out")
    for got, want in [(b.K, a.K), (b.k, a.k), (b.cov, a.cov)]:
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    g.clamp("x", np.zeros(3), name="pin")
    with pytest.raises(fg.NumericalError, match="singular, so the joint does not determine the conditional"):
        fg.infer(g, method="exact").conditional("M", target="out", given="in")
