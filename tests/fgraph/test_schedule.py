"""Schedules: minimal, ordered, inspectable; partial schedules validated and completed; rules recorded."""

import numpy as np
import pytest

import fgraph as fg
from tests.dense import DenseModel


def chain(T=4, n=2):
    rng = np.random.default_rng(0)
    g = fg.Graph("chain")
    g.source("x0", np.zeros(n), np.eye(n), name="prior")
    for t in range(T):
        g.observe(f"x{t}", rng.standard_normal(n), np.eye(n), name=f"y{t}")
        if t + 1 < T:
            g.matmul(0.9 * np.eye(n), f"a{t}", f"x{t}", name=f"A{t}")
            g.source(f"w{t}", np.zeros(n), 0.1 * np.eye(n), name=f"w{t}")
            g.addition(f"x{t + 1}", f"a{t}", f"w{t}", name=f"plus{t}")
    return g


def test_every_message_once_after_its_inputs():
    g = chain()
    s = fg.schedule(g)
    keys = s.messages()
    assert len(keys) == len(set(keys))
    seen = set()
    for k, e in enumerate(s):
        for j in s.consumes(k):
            assert j < k
        for iface, _ in e.inputs:
            src = g.other_end(e.node, iface)
            if src is not None:
                assert src in seen, f"entry {e.index} reads {src} before it is computed"
        seen.add(e.message)
    # all edges: both directions of every full edge, one message on each half edge
    expected = sum(len(ed.ends) for ed in g.edges.values())
    assert len(s) == expected


def test_targets_give_a_smaller_schedule():
    g = chain(T=6)
    full = fg.schedule(g)
    part = fg.schedule(g, ["x5"])
    assert len(part) < len(full)
    post = fg.run(g, part)
    ref = DenseModel(g)
    ref.solve()
    np.testing.assert_allclose(post.marginal("x5").mean, ref.marginal("x5")[0], rtol=1e-10)


def test_chain_schedule_is_forward_pass_then_backward_pass():
    g = chain(T=5)
    s = fg.schedule(g)
    pos = {m: k for k, m in enumerate(s.messages())}
    filter_msgs = [pos[(f"plus{t}", "out")] for t in range(4)] + [pos[(f"A{t}", "out")] for t in range(4)]
    smoother_msgs = [pos[(f"plus{t}", "in1")] for t in range(4)] + [pos[(f"A{t}", "in")] for t in range(4)]
    assert max(filter_msgs) < min(smoother_msgs)
    # the backward pass runs from the end of the chain to its start
    assert [pos[(f"A{t}", "in")] for t in range(4)] == sorted((pos[(f"A{t}", "in")] for t in range(4)), reverse=True)


def test_printable_and_records():
    s = fg.schedule(chain(T=2))
    text = str(s)
    assert text.splitlines()[0].startswith("Schedule for graph 'chain'")
    assert "[source_out_moments]" in text and "->" in text and "<-" in text
    recs = s.to_records()
    assert recs[0]["index"] == 1 and {"node", "interface", "edge", "rule", "form", "direction"} <= set(recs[0])


def test_partial_schedule_is_completed_in_the_given_order():
    g = chain(T=3)
    partial = [("prior", "out"), ("plus1", "out")]
    s = fg.schedule(g, partial=partial)
    pos = {m: k for k, m in enumerate(s.messages())}
    assert pos[("prior", "out")] < pos[("plus1", "out")]
    post = fg.run(g, s)
    ref = DenseModel(g)
    ref.solve()
    for e in g.edges:
        np.testing.assert_allclose(post.marginal(e).mean, ref.marginal(e)[0], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("options", [dict(), dict(prefer="moments"), dict(prefer="canonical"),
                                     dict(backward="dual"), dict(expand=True)],
                         ids=["default", "moments", "canonical", "dual", "expand"])
def test_parametrisations_give_the_same_marginals(options):
    g = fg.Graph("mixed")
    rng = np.random.default_rng(3)
    g.source("x0", np.zeros(3), np.eye(3), name="prior")
    g.measurement(rng.standard_normal((2, 3)), "xf", "x0", "yb", name="meas")
    g.observe("yb", rng.standard_normal(2), 0.3 * np.eye(2), name="y")
    g.input_block(rng.standard_normal((3, 1)), "x1", "xf", "u", name="inp")
    g.source("u", [0.0], [[2.0]], name="uprior")
    g.observe("x1", rng.standard_normal(3), np.eye(3), name="y1")
    s = fg.schedule(g, **options)
    if options.get("prefer") == "canonical":
        assert sum(e.form == "canonical" for e in s) > sum(e.form == "moments" for e in s)
    post = fg.run(g, s)
    ref = DenseModel(g)
    ref.solve()
    for e in ["x0", "xf", "x1", "u", "yb"]:
        np.testing.assert_allclose(post.marginal(e).mean, ref.marginal(e)[0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(post.marginal(e).cov, ref.marginal(e)[1], rtol=1e-9, atol=1e-12)
    if options.get("backward") != "dual":
        np.testing.assert_allclose(post.log_evidence, ref.logZ, rtol=1e-10)


def test_dual_schedule_uses_dual_backward_messages():
    s = fg.schedule(chain(T=4), backward="dual")
    backward = [e for e in s if e.direction == "backward" and e.kind not in ("observation", "source")]
    assert backward and all(e.form == "dual" for e in backward)


def test_boundary_messages_enter_half_edges():
    g = fg.Graph()
    g.matmul([[2.0]], "y", "x", name="A")
    g.observe("y", [1.0], [[1.0]], name="o")
    prior = fg.Gaussian.moments([0.5], [[0.25]])
    post = fg.infer(g, boundary={"x": prior})
    h = fg.Graph()
    h.source("x", [0.5], [[0.25]], name="p")
    h.matmul([[2.0]], "y", "x", name="A")
    h.observe("y", [1.0], [[1.0]], name="o")
    ref = DenseModel(h)
    ref.solve()
    np.testing.assert_allclose(post.marginal("x").mean, ref.marginal("x")[0], rtol=1e-12)
    np.testing.assert_allclose(post.log_evidence, ref.logZ, rtol=1e-12)
