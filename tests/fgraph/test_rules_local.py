"""Tests of the numeric fallback rules (fgraph.rules.local, fgraph._local.local_message) against the dense
model.

The fallback integrates a node's function against its inbound messages densely. It must return the
message exactly where it exists in the asked form (a finite measure for moments, a function without deltas
for canonical form) and raise NumericalError where it does not; which is which is decided here by the dense
model of the tiny graph (:func:`tests.fgraph.rulecheck.representable_forms`), independently of the engine.
"""

from __future__ import annotations

import numpy as np
import pytest

import fgraph as fg
from fgraph.rules.elimination import local_message
from tests.dense import DenseModel
from tests.fgraph.rulecheck import (
    assert_close,
    check_against_dense,
    element,
    elements,
    inbound_messages,
    matrix,
    psd,
    representable_forms,
    rule_named,
    spd,
    tiny_graph,
)

RTOL = 1e-8
_rng = np.random.default_rng(77)
TALL = matrix(_rng, 3, 2)  # injective
WIDE = matrix(_rng, 2, 3)  # full row rank
X0 = _rng.standard_normal(2)


def _cov_with_null(rng, n, null):
    """A PSD covariance whose null space is spanned by the columns of ``null``."""
    Q = np.linalg.qr(np.column_stack([null, rng.standard_normal((n, n))]))[0]
    R = Q[:, null.shape[1] : n]
    M = R @ spd(rng, R.shape[1]) @ R.T
    return 0.5 * (M + M.T)


def _m(mean, cov):
    return {"mean": np.asarray(mean, float), "cov": np.asarray(cov, float)}


def _c(xi, W):
    return {"precision": np.asarray(W, float), "xi": np.asarray(xi, float)}


def _cases():
    rng = np.random.default_rng(5)
    y_in_range = TALL @ X0
    # the covariance of the out message is zero along m - n = 1 direction: pulled back, in is determined
    V1 = psd(rng, 3, 2)
    # zero along 2 directions: pulled back, a delta in one direction of in and a Gaussian in the other
    V2 = psd(rng, 3, 1)
    Wpv = psd(rng, 3, 2)  # partially vague, with information along the null space of WIDE
    Wrow = WIDE.T @ spd(rng, 2) @ WIDE  # information only along the row space of WIDE
    Wrow = 0.5 * (Wrow + Wrow.T)
    return [
        # (id, node factory, outgoing interface, inbound source kwargs)
        ("tall-pullback-rank2", lambda: fg.MatMul(TALL), "in", {"out": _m(y_in_range + 0.1, V1)}),
        ("tall-pullback-rank1", lambda: fg.MatMul(TALL), "in", {"out": _m(y_in_range, V2)}),
        (
            "tall-pullback-point-mass",
            lambda: fg.MatMul(TALL),
            "in",
            {"out": _m(y_in_range, np.zeros((3, 3)))},
        ),
        (
            "wide-pullback-point-mass",
            lambda: fg.MatMul(WIDE),
            "in",
            {"out": _m([0.3, -0.2], np.zeros((2, 2)))},
        ),
        ("wide-push-partially-vague", lambda: fg.MatMul(WIDE), "out", {"in": _c(Wpv @ [1.0, 0.0, 2.0], Wpv)}),
        (
            "wide-push-vague-on-null-space",
            lambda: fg.MatMul(WIDE),
            "out",
            {"in": _c(Wrow @ [1.0, 0.0, 2.0], Wrow)},
        ),
        (
            "wide-push-point-mass",
            lambda: fg.MatMul(WIDE),
            "out",
            {"in": _m([1.0, 2.0, 3.0], np.zeros((3, 3)))},
        ),
        ("tall-push-singular", lambda: fg.MatMul(TALL), "out", {"in": _m([1.0, 2.0], psd(rng, 2, 1))}),
        (
            "point-plus-vague",
            fg.Addition,
            "out",
            {"in1": _m([1.0, 2.0], np.zeros((2, 2))), "in2": _c([0.0, 0.0], np.zeros((2, 2)))},
        ),
        (
            "point-minus-singular",
            fg.Subtraction,
            "in2",
            {"out": _m([1.0, 2.0], np.zeros((2, 2))), "in1": _c([0.5, 0.0], np.diag([1.0, 0.0]))},
        ),
        (
            "equality-two-equal-point-masses",
            lambda: fg.Equality(3),
            "x1",
            {"x2": _m([1.0, 2.0], np.zeros((2, 2))), "x3": _m([1.0, 2.0], np.zeros((2, 2)))},
        ),
        (
            "equality-point-masses-on-complementary-directions",
            lambda: fg.Equality(3),
            "x1",
            {"x2": _m([1.0, 2.0], np.diag([0.0, 1.0])), "x3": _m([3.0, -1.0], np.diag([2.0, 0.0]))},
        ),
        (
            "equality-point-and-singular-canonical",
            lambda: fg.Equality(3),
            "x3",
            {"x1": _m([1.0, 2.0], np.zeros((2, 2))), "x2": _c([0.3, 0.0], np.diag([2.0, 0.0]))},
        ),
        (
            "measurement-exact-branch",
            lambda: fg.MeasurementBlock(WIDE),
            "out",
            {"in": _m([0.0, 1.0, 0.0], psd(rng, 3, 2)), "branch": _m([0.2, 0.1], np.zeros((2, 2)))},
        ),
        (
            "measurement-toward-in-exact-branch",
            lambda: fg.MeasurementBlock(WIDE),
            "in",
            {"out": _c([0.0, 0.0, 0.0], np.zeros((3, 3))), "branch": _m([0.2, 0.1], np.zeros((2, 2)))},
        ),
        (
            "addition-definite",
            fg.Addition,
            "in1",
            {"out": _m([1.0, 2.0], np.diag([1.0, 2.0])), "in2": _c([0.5, 0.0], np.diag([2.0, 1.0]))},
        ),
        (
            "input-block-vague-in2",
            lambda: fg.InputBlock(TALL),
            "out",
            {"in1": _m([0.0, 1.0, 0.0], psd(rng, 3, 1)), "in2": _c([0.0, 0.0], np.zeros((2, 2)))},
        ),
    ]


CASES = _cases()


@pytest.mark.parametrize("cid, make, out, kwargs", CASES, ids=[c[0] for c in CASES])
def test_local_message_against_dense(cid, make, out, kwargs):
    """In each form: the dense message where it exists, NumericalError where it does not."""
    g = tiny_graph(make, kwargs)
    forms = representable_forms(g, out)
    msgs = inbound_messages(g, kwargs)
    node = g.nodes["n"]
    for form in ("moments", "canonical"):
        if form in forms:
            res = local_message(node, out, msgs, form)
            assert res.form == form
            check_against_dense(lambda pp: tiny_graph(make, kwargs, out, pp), out, res, rtol=RTOL)
        else:
            with pytest.raises(fg.NumericalError):
                local_message(node, out, msgs, form)


EXPECTED_FORMS = {
    # what the dense model should say for the cases the brief names (so the table above stays meaningful)
    "tall-pullback-rank2": {"moments"},
    "tall-pullback-rank1": {"moments"},
    "tall-pullback-point-mass": set(),
    "wide-pullback-point-mass": set(),
    "wide-push-vague-on-null-space": set(),
    "wide-push-point-mass": {"moments"},
    "point-plus-vague": {"canonical"},
    "equality-two-equal-point-masses": set(),
    "equality-point-masses-on-complementary-directions": {"moments"},
    "addition-definite": {"moments", "canonical"},
}


@pytest.mark.parametrize("cid", EXPECTED_FORMS)
def test_the_cases_mean_what_they_say(cid):
    _, make, out, kwargs = next(c for c in CASES if c[0] == cid)
    assert representable_forms(tiny_graph(make, kwargs), out) == EXPECTED_FORMS[cid]


@pytest.mark.parametrize("cid, make, out, kwargs", CASES, ids=[c[0] for c in CASES])
def test_fallback_rules(cid, make, out, kwargs):
    """local_moments / local_canonical: the numeric check returns a status exactly where the message
    exists in the rule's form, and the rule then returns it."""
    g = tiny_graph(make, kwargs)
    forms = representable_forms(g, out)
    node = g.nodes["n"]
    msgs = inbound_messages(g, kwargs)
    for name in ("local_moments", "local_canonical"):
        rule = rule_named("local", "*", name)
        assert rule.numeric
        status = rule.check(node, out, msgs)
        assert (status is not None) == (rule.out in forms), f"{name}: check says {status!r}, dense {forms}"
        if status is None:
            continue
        args = [msgs[i] for i in node.interfaces if i != out]
        res = rule(node, *args, out=out)
        assert res.form == rule.out
        check_against_dense(lambda pp: tiny_graph(make, kwargs, out, pp), out, res, rtol=RTOL, probes=1)


def test_batched_local_message():
    """A batch of partial point masses pulled back through the tall matrix, element by element."""
    rng = np.random.default_rng(9)
    means = np.stack([TALL @ rng.standard_normal(2) + 0.1 * rng.standard_normal(3) for _ in range(3)])
    covs = np.stack([_cov_with_null(rng, 3, rng.standard_normal((3, 1))) for _ in range(3)])
    kwargs = {"out": _m(means, covs)}
    g = tiny_graph(lambda: fg.MatMul(TALL), kwargs)
    msgs = inbound_messages(g, kwargs)
    res = local_message(g.nodes["n"], "in", msgs, "moments")
    assert res.batch_shape == (3,)
    check_against_dense(
        lambda pp: tiny_graph(lambda: fg.MatMul(TALL), kwargs, "in", pp), "in", res, rtol=RTOL, probes=2
    )
    for idx in elements((3,)):
        single = local_message(g.nodes["n"], "in", {"out": element(msgs["out"], idx)}, "moments")
        for a, b in zip(element(res, idx).native(), single.native()):
            assert_close(a, b, f"element {idx}", RTOL)


def test_scheduler_uses_the_fallback_and_matches_dense():
    """A state observed through a tall matrix with a partly exact noise: no closed-form rule pulls the
    observation back, the scheduler evaluates it numerically, and the marginals equal the dense ones."""
    rng = np.random.default_rng(3)
    g = fg.Graph("fallback")
    g.source("x", [0.0, 0.0], np.eye(2), name="prior")
    g.matmul(TALL, out="y", in_="x", name="C")
    g.observe("y", TALL @ X0 + 0.05 * rng.standard_normal(3), psd(rng, 3, 2), name="obs")
    sched = fg.schedule(g)
    assert any(e.rule.startswith("local_") for e in sched.entries), str(sched)
    post = fg.run(g, sched)
    dm = DenseModel(g)
    dm.solve()
    for edge in ("x", "y"):
        m_ref, V_ref = dm.marginal(edge)
        assert_close(post.marginal(edge).mean, m_ref, f"{edge} mean", RTOL)
        assert_close(post.marginal(edge).cov, V_ref, f"{edge} cov", RTOL)
    assert_close(post.log_evidence, dm.logZ, "log evidence", RTOL)


def test_node_without_a_declared_factor_is_a_clear_error():
    """A node type that does not declare its function: the error names the node, its kind and the method."""
    class Opaque(fg.Node):
        interfaces, outputs, kind, label = ("out", "in"), ("out",), "opaque", "?"

    node = Opaque()
    node.name = "mystery"
    with pytest.raises(fg.GraphError, match=r"'mystery' \(opaque.*factor\(dims\)"):
        local_message(node, "out", {"in": fg.Gaussian.moments([0.0], [[1.0]])}, "moments")


def test_local_message_with_a_batch_of_matrices():
    """The fallback with a batch of tall matrices and one unbatched, partly exact message."""
    rng = np.random.default_rng(12)
    A = np.stack([matrix(rng, 3, 2) for _ in range(2)])
    kwargs = {"out": _m([0.5, -1.0, 0.2], psd(rng, 3, 1))}
    g = tiny_graph(lambda: fg.MatMul(A), kwargs)
    res = local_message(g.nodes["n"], "in", inbound_messages(g, kwargs), "moments")
    assert res.batch_shape == (2,)
    check_against_dense(
        lambda pp: tiny_graph(lambda: fg.MatMul(A), kwargs, "in", pp), "in", res, rtol=RTOL, probes=2
    )
