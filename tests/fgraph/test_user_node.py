"""A user node type written here alone (class + rules), used through the whole engine via the node contract.

The node ``Scale`` is ``f(out, in) = delta(out - c in)`` with a scalar ``c`` (or one per batch element, or one
per chain section). It declares its array parameter (``params``) and its function (``factor``); its two rules
are registered below. Nothing else in the toolkit knows of it, yet joints and conditionals around it, and
chains with a per-section ``c``, must come out right. The references are built without the new node: the
same model with ``MatMul(c I)`` in its place, solved by dense joint-Gaussian conditioning
(:mod:`tests.dense`).
"""

from __future__ import annotations

import numpy as np
import pytest

import fgraph as fg
from fgraph.exceptions import DimensionError
from fgraph.rules import register
from tests.dense import DenseModel

TOL = 1e-9


class Scale(fg.Node):
    """Scaling by a scalar: ``f(out, in) = delta(out - c in)``; ``c`` of shape ``(...)`` (batch axes)."""

    interfaces, outputs, kind, label, params = ("out", "in"), ("out",), "user_scale", "\u00d7c", (("c", 0),)

    def __init__(self, c):
        super().__init__()
        self.c = c if isinstance(c, fg.PerStep) else np.asarray(c, dtype=float)

    def check_dims(self, dims: dict) -> dict:
        known = {n for n in dims.values() if n is not None}
        if len(known) > 1:
            raise DimensionError(f"scale node {self.name!r}: its edges have different dimensions {dims}")
        if not known:
            return dict(dims)
        n = known.pop()
        return {i: n for i in self.interfaces}

    def signature(self) -> tuple:
        return (bool(np.all(self.c != 0.0)), bool(np.any(self.c != 0.0)))

    def factor(self, dims: dict) -> fg.Factor:
        """``out - c in = 0``."""
        eye = np.eye(dims["out"])
        c = np.asarray(self.c, dtype=float)[..., None, None]
        return fg.Factor([{"out": np.broadcast_to(eye, c.shape[:-2] + eye.shape), "in": -c * eye}])


def _status(node, statuses):
    """A zero scale sends a point mass forward and a vague message backward."""
    if np.all(node.c != 0.0):
        return statuses[0]
    return "zero" if not np.any(node.c) else "singular"


@register("user_scale", "out", inputs={"in": "moments"}, out="moments", check=_status)
def user_scale_out_moments(node, x):
    """``m = c m_in``, ``V = c^2 V_in``."""
    c = np.asarray(node.c, dtype=float)
    return fg.Gaussian.moments(c[..., None] * x.mean, (c * c)[..., None, None] * x.cov, x.log_scale, check=False)


@register("user_scale", "in", inputs={"out": "canonical"}, out="canonical", check=_status)
def user_scale_in_canonical(node, y):
    """``xi = c xi_out``, ``W = c^2 W_out``: the message ``mu_out(c x)``."""
    c = np.asarray(node.c, dtype=float)
    return fg.Gaussian.canonical(c[..., None] * y.xi, (c * c)[..., None, None] * y.precision, y.log_scale,
                                 check=False)


def _scaled(c, n, custom):
    """The new node, or the built-in ``MatMul(c I)`` with the same function."""
    return Scale(c) if custom else fg.MatMul(np.asarray(c, dtype=float)[..., None, None] * np.eye(n))


def fusion(custom: bool, c=1.7, seed=0) -> fg.Graph:
    """``x ~ N``, ``y = c x``, both observed with noise."""
    rng = np.random.default_rng(seed)
    g = fg.Graph("user scale")
    g.source("x", rng.standard_normal(2), np.eye(2) + 0.3, name="prior")
    g.add(_scaled(c, 2, custom), "y", "x", name="sc")
    g.observe("x", rng.standard_normal(2), 0.5 * np.eye(2), name="ox")
    g.observe("y", rng.standard_normal(2), np.diag([0.4, 0.9]), name="oy")
    return g


def _dense_joint(g, node):
    dm = DenseModel(g)
    dm.solve()
    return dm.joint([g.conn[node][i] for i in g.nodes[node].interfaces])


@pytest.mark.parametrize("c", [1.7, -0.4, 0.0])
def test_joint_around_a_user_node_is_dense_conditioning(c):
    g = fusion(True, c)
    post = fg.infer(g)
    m, V = _dense_joint(fusion(False, c), "sc")
    J = post.joint("sc")
    np.testing.assert_allclose(J.mean, m, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(J.cov, V, rtol=TOL, atol=TOL)


@pytest.mark.parametrize("c", [1.7, -0.4])
@pytest.mark.parametrize("target, given", [("out", "in"), ("in", "out")])
def test_conditional_around_a_user_node_is_dense_conditioning(c, target, given):
    """``p(target | given)`` from the dense joint of the twin model: ``K = V_tg V_gg^-1``."""
    g = fusion(True, c, seed=3)
    post = fg.infer(g)
    m, V = _dense_joint(fusion(False, c, seed=3), "sc")
    t, s = (slice(0, 2), slice(2, 4)) if target == "out" else (slice(2, 4), slice(0, 2))
    K = np.linalg.solve(V[s, s], V[s, t]).T
    cond = post.conditional("sc", target=target, given=given)
    np.testing.assert_allclose(cond.K, K, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(cond.k, m[t] - K @ m[s], rtol=TOL, atol=TOL)
    np.testing.assert_allclose(cond.cov, V[t, t] - K @ V[s, t], rtol=TOL, atol=TOL)
    # the relation out = c in makes the conditional exact
    np.testing.assert_allclose(cond.K, (c if target == "out" else 1.0 / c) * np.eye(2), rtol=TOL, atol=TOL)


def test_batched_user_node_joint_is_dense_conditioning_per_element():
    cs = np.array([0.5, -2.0, 1.1])
    post = fg.infer(fusion(True, cs, seed=5))
    J = post.joint("sc")
    twin = fusion(False, cs, seed=5)
    for k in range(3):
        dm = DenseModel(twin, batch_index=(k,))
        dm.solve()
        m, V = dm.joint([twin.conn["sc"][i] for i in ("out", "in")])
        np.testing.assert_allclose(J.mean[k], m, rtol=TOL, atol=TOL)
        np.testing.assert_allclose(J.cov[k], V, rtol=TOL, atol=TOL)


# --------------------------------------------------------------------------- chains with a per-section c
T_LONG = 2000  # the chain of the headline check: sequential and parallel runs against the unrolled graph
T_SHORT = 40  # short enough for the dense joint of the whole unrolled chain


def ar_parts(custom: bool, T: int, batch: int | None = None, y=None) -> tuple:
    """Section and head of ``x[t+1] = c[t] x[t] + w[t]`` observed through ``C``, with ``c = per_step(...)``:
    the user node ``Scale(c)``, or its twin ``MatMul(c I)``.

    With ``batch`` the observed values carry a batch axis after the step axis, ``(T, batch, 1)``, so that
    a chain gives the per-step ``c`` (shape ``(T,)``) a batch axis too; ``y`` overrides the values."""
    n = 2
    c = fg.per_step(0.8 + 0.15 * np.sin(np.arange(T)))
    if y is None:
        y = np.random.default_rng(11).standard_normal((T, 1) if batch is None else (T, batch, 1))
    sec = fg.Graph("ar section")
    sec.measurement(np.array([[1.0, 0.5]]), "xf", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step(y), [[0.3]], name="y")
    twin = fg.MatMul(fg.per_step(np.asarray(c)[:, None, None] * np.eye(n)))
    sec.add(Scale(c) if custom else twin, "a", "xf", name="sc")
    sec.source("w", [0.0, 0.0], np.diag([0.2, 0.05]), name="w")
    sec.addition("x_next", "a", "w", name="plus")
    head = fg.Graph("prior")
    head.source("x", [0.0, 1.0], np.eye(n), name="prior")
    return sec, head


def ar_chain(custom: bool, T: int = T_LONG, batch: int | None = None, y=None) -> fg.Chain:
    """The chain of :func:`ar_parts`."""
    sec, head = ar_parts(custom, T, batch, y)
    return fg.Chain(sec, T, carry=("x", "x_next"), head=head)


def test_per_step_parameter_of_a_user_node_is_marked_from_its_params():
    node = ar_chain(True, T_SHORT).section.nodes["sc"]
    assert node.per_step == {"c"} and node.steps() == T_SHORT
    assert float(node.at(7).c) == pytest.approx(0.8 + 0.15 * np.sin(7.0))
    assert node.at(7).per_step == frozenset()


def test_a_per_step_parameter_the_class_does_not_declare_is_a_named_error():
    """Per-step values only the class's ``params`` can give core ranks to: a chain refuses others by name."""

    class Loose(Scale):
        params = ()

    node = Loose(1.0)
    node.c, node.per_step = fg.per_step(np.ones(T_SHORT)), frozenset({"c"})
    g = fg.Graph("loose")
    g.variable("x", 2)
    g.add(node, "x_next", "x", name="sc")
    with pytest.raises(fg.GraphError, match=r"'sc'.*per-step parameters \['c'\].*Loose\.params"):
        fg.Chain(g, T_SHORT)


@pytest.fixture(scope="module")
def long_unrolled():
    """The T = 2000 chain unrolled into one graph, the user node in every section, and its posterior."""
    g = ar_chain(True).unroll()
    return g, fg.infer(g)


@pytest.mark.parametrize("method", ["sequential", "parallel"])
def test_long_chain_with_a_per_step_user_node_equals_the_unrolled_graph(method, long_unrolled):
    _, unrolled = long_unrolled
    post = fg.run(ar_chain(True), method=method)
    assert post.method == method and post.fallback is None
    got = post.marginal("x")
    ref_mean = np.stack([unrolled.marginal(f"x[{t}]").mean for t in range(T_LONG + 1)])
    ref_cov = np.stack([unrolled.marginal(f"x[{t}]").cov for t in range(T_LONG + 1)])
    np.testing.assert_allclose(got.mean, ref_mean, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(got.cov, ref_cov, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(float(post.log_evidence), float(unrolled.log_evidence), rtol=TOL)


def test_long_chain_joints_and_conditionals_around_the_user_node_equal_the_unrolled_graph(long_unrolled):
    _, unrolled = long_unrolled
    post = fg.run(ar_chain(True), method="parallel")
    every = post.sections().joint("sc")  # all sections at once: a leading axis over t
    for t in (0, 1, 977, T_LONG - 1):
        ref = unrolled.joint(f"sc[{t}]")
        sec = post.section(t)
        np.testing.assert_allclose(sec.joint("sc").mean, ref.mean, rtol=TOL, atol=TOL)
        np.testing.assert_allclose(sec.joint("sc").cov, ref.cov, rtol=TOL, atol=TOL)
        np.testing.assert_allclose(every.mean[t], ref.mean, rtol=TOL, atol=TOL)
        np.testing.assert_allclose(every.cov[t], ref.cov, rtol=TOL, atol=TOL)
        cond, cref = sec.conditional("sc", target="in", given="out"), unrolled.conditional(f"sc[{t}]", "in", "out")
        for field in ("K", "k", "cov"):
            np.testing.assert_allclose(getattr(cond, field), getattr(cref, field), rtol=TOL, atol=TOL)


@pytest.fixture(scope="module")
def short_dense():
    """The short chain's twin (``MatMul(c I)`` for the user node) unrolled and solved densely."""
    g = ar_chain(False, T_SHORT).unroll()
    dm = DenseModel(g)
    dm.solve()
    return g, dm


@pytest.mark.parametrize("method", ["sequential", "parallel"])
def test_chain_with_a_per_step_user_node_is_dense_conditioning(method, short_dense):
    g, dm = short_dense
    post = fg.run(ar_chain(True, T_SHORT), method=method)
    got = post.marginal("x")
    for t in range(T_SHORT + 1):
        m, V = dm.marginal(f"x[{t}]")
        np.testing.assert_allclose(got.mean[t], m, rtol=TOL, atol=TOL, err_msg=f"mean of x[{t}]")
        np.testing.assert_allclose(got.cov[t], V, rtol=TOL, atol=TOL, err_msg=f"cov of x[{t}]")
    np.testing.assert_allclose(float(post.log_evidence), dm.logZ, rtol=TOL)


@pytest.mark.parametrize("t", [0, 17, T_SHORT - 1])
def test_chain_joint_and_conditional_around_the_user_node_are_dense_conditioning(t, short_dense):
    """``p(out, in)`` at the user node of section ``t``, and ``p(out | in)``, ``p(in | out)`` from the dense
    joint of the whole twin chain: ``K = V_tg V_gg^-1``, ``k = m_t - K m_g``, ``cov = V_tt - K V_gt``."""
    g, dm = short_dense
    sec = fg.run(ar_chain(True, T_SHORT), method="parallel").section(t)
    m, V = dm.joint([g.conn[f"sc[{t}]"][i] for i in ("out", "in")])
    J = sec.joint("sc")
    np.testing.assert_allclose(J.mean, m, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(J.cov, V, rtol=TOL, atol=TOL)
    for target, (ts, gs) in (("out", (slice(0, 2), slice(2, 4))), ("in", (slice(2, 4), slice(0, 2)))):
        given = "in" if target == "out" else "out"
        K = np.linalg.solve(V[gs, gs], V[gs, ts]).T
        cond = sec.conditional("sc", target=target, given=given)
        np.testing.assert_allclose(cond.K, K, rtol=TOL, atol=TOL)
        np.testing.assert_allclose(cond.k, m[ts] - K @ m[gs], rtol=TOL, atol=TOL)
        np.testing.assert_allclose(cond.cov, V[ts, ts] - K @ V[gs, ts], rtol=TOL, atol=TOL)


# --------------------------------------------------------------------------- the user's objects stay the user's
def _state(graphs) -> dict:
    """Every attribute of every node of ``graphs``, by identity, with its array parameters' shapes."""
    out = {}
    for g in graphs:
        for name, node in g.nodes.items():
            out[(g.name, name)] = {k: (id(v), np.shape(v) if isinstance(v, np.ndarray) else None)
                                   for k, v in vars(node).items()}
    return out


@pytest.mark.parametrize("method", ["sequential", "parallel"])
def test_chain_aligns_batch_axes_on_copies_and_leaves_the_users_nodes_alone(method):
    """Observed values of shape ``(T, 3, 1)`` give the chain a batch axis; the user node's per-step ``c``
    of shape ``(T,)`` needs one too. The chain aligns a copy: the user's graphs and nodes keep every
    attribute (by identity), and each batch element equals the chain built from that element's data."""
    B = 3
    sec, head = ar_parts(True, T_SHORT, batch=B)
    node, c = sec.nodes["sc"], sec.nodes["sc"].c
    before, wiring = _state([sec, head]), {n: dict(w) for n, w in sec.conn.items()}
    chain = fg.Chain(sec, T_SHORT, carry=("x", "x_next"), head=head)
    post = fg.run(chain, method=method)
    got = post.marginal("x")
    post.section(3).joint("sc")
    post.sections().conditional("sc", target="out", given="in")
    assert _state([sec, head]) == before and sec.conn == wiring and sec.nodes["sc"] is node
    assert node.c is c and node.c.shape == (T_SHORT,)
    assert chain.batch_ndim == 1 and chain.section.nodes["sc"] is not node
    assert chain.section.nodes["sc"].c.shape == (T_SHORT, 1)
    y = sec.nodes["y"].message.mean
    for b in range(B):
        ref = fg.run(ar_chain(True, T_SHORT, y=y[:, b]), method="sequential").marginal("x")
        np.testing.assert_allclose(got.mean[:, b], ref.mean, rtol=TOL, atol=TOL)
        np.testing.assert_allclose(got.cov[:, b], ref.cov, rtol=TOL, atol=TOL)


def test_rule_and_schedule_caches_stay_off_the_users_nodes():
    """Scheduling, running and reading a graph and a chain (a wide matrix, whose rules keep a range/null
    factorisation; composites, whose inside graphs and schedules are kept; the user node) add nothing to
    the nodes and replace none of their attributes."""

    class NoisyScale(fg.Composite):
        """A generic composite around the user node: ``out = c in + w``."""

        interfaces, outputs, kind, label = ("out", "in"), ("out",), "user_noisy_scale", "c+w"

        def build(self, g):
            g.add(Scale(0.7), "cx", "in", name="sc")
            g.source("w", [0.0, 0.0], 0.1 * np.eye(2), name="w")
            g.addition("out", "cx", "w", name="plus")

    g = fg.Graph("caches")
    rng = np.random.default_rng(4)
    g.source("x", xi=rng.standard_normal(3), precision=np.eye(3), name="prior")  # canonical through A
    g.matmul(rng.standard_normal((2, 3)), "z", "x", name="wide")
    g.add(NoisyScale(), "y", "z", name="ns")
    g.add(Scale(1.3), "v", "y", name="sc")
    g.observe("v", rng.standard_normal(2), 0.5 * np.eye(2), name="obs")
    sec, head = ar_parts(True, T_SHORT)
    graphs = [g, sec, head, fg.inside(g.nodes["ns"])]
    before = _state(graphs)
    post = fg.infer(g)
    post.marginal("z"), post.joint("sc"), post.joint("ns"), post.conditional("sc", "out", "in"), post.log_evidence
    fg.schedule(g)
    chain = fg.Chain(sec, T_SHORT, carry=("x", "x_next"), head=head)
    for method in ("sequential", "parallel"):
        cp = fg.run(chain, method=method)
        cp.marginal("x"), cp.section(2).joint("sc"), cp.sections().joint("sc"), cp.log_evidence
    assert _state(graphs) == before
