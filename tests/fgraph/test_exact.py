"""Claims: ``fgraph.infer(graph, method="exact")`` gives every well-posed linear-Gaussian graph its exact
posterior and evidence — trees with point masses through wide matrices, vague messages through tall ones and
stacks of both (which message passing refuses), and graphs with cycles — against the dense conditioning of
:mod:`tests.dense`; an improper posterior or contradicting constraints are refused by name."""

from __future__ import annotations

import numpy as np
import pytest

import fgraph as fg
from tests.dense import DenseModel
from tests.fgraph.randgraph import random_tree


def _worst(g, post, ref) -> float:
    worst = 0.0
    for e in g.edges:
        m = post.marginal(e)
        mr, Vr = ref.marginal(e)
        scale = 1.0 + np.max(np.abs(Vr)) + np.max(np.abs(mr))
        worst = max(worst, np.max(np.abs(m.mean - mr)) / scale, np.max(np.abs(m.cov - Vr)) / scale)
    return max(worst, abs(float(post.log_evidence) - ref.logZ) / (1.0 + abs(ref.logZ)))


def test_a_point_mass_through_a_wide_matrix():
    """x ~ N(0, I2), y = [1 1] x clamped to 1: message passing has no form for the backward message on x;
    the exact posterior is N([0.5, 0.5], [[0.5, -0.5], [-0.5, 0.5]]) and the evidence N(1; 0, 2)."""
    g = fg.Graph("wide")
    g.source("x", np.zeros(2), np.eye(2), name="prior")
    g.matmul([[1.0, 1.0]], "y", "x", name="sum")
    g.clamp("y", [1.0], name="y=1")
    post = fg.infer(g, method="exact")
    np.testing.assert_allclose(post.marginal("x").mean, [0.5, 0.5], atol=1e-15)
    np.testing.assert_allclose(post.marginal("x").cov, [[0.5, -0.5], [-0.5, 0.5]], atol=1e-15)
    assert abs(post.log_evidence - (-0.5 * np.log(4 * np.pi) - 0.25)) < 1e-14


@pytest.mark.parametrize("seed0", [0, 1000])
def test_random_trees_with_degenerate_messages_match_dense_conditioning(seed0):
    """150 random cycle-free graphs per run (point masses, singular covariances, vague sources, composites):
    every one the dense reference solves is solved to 1e-9, whether message passing can or not."""
    compared, refused_by_rules, seed = 0, 0, seed0
    while compared < 150:
        seed += 1
        g = random_tree(np.random.default_rng(seed), int(np.random.default_rng(seed).integers(2, 25)))
        ref = DenseModel(g)
        try:
            ref.solve()
        except (ValueError, np.linalg.LinAlgError):
            continue  # improper or contradictory: the refusals are claimed below
        try:
            fg.schedule(g)
        except fg.RuleNotFoundError:
            refused_by_rules += 1
        post = fg.infer(g, method="exact")
        assert _worst(g, post, ref) < 1e-9, f"seed {seed}"
        compared += 1
    assert refused_by_rules > 0  # the sample holds graphs message passing refuses


def grid(n: int, seed: int = 0, batch=()):
    """Denoising an n x n field: one noisy observation per cell, a smoothness factor per neighbour pair."""
    rng = np.random.default_rng(seed)
    g = fg.Graph(f"grid {n}x{n}")
    edges: dict = {}

    def cell(i, j):
        return f"c{i}_{j}"

    for i in range(n):
        for j in range(n):
            edges[(i, j)] = []
    k = 0
    for i in range(n):
        for j in range(n):
            for di, dj in ((0, 1), (1, 0)):
                if i + di < n and j + dj < n:
                    a, b = f"a{k}", f"b{k}"
                    edges[(i, j)].append(a)
                    edges[(i + di, j + dj)].append(b)
                    g.addition(f"d{k}", a, b, name=f"diff{k}")  # d = a + b with b = -x'
                    g.observe(f"d{k}", [0.0], [[0.5]], name=f"smooth{k}")
                    k += 1
    for (i, j), ends in edges.items():
        obs = f"o{i}_{j}"
        g.observe(obs, rng.standard_normal(batch + (1,)), [[1.0]], name=f"y{i}_{j}")
        parts = [obs] + ends
        if len(parts) == 1:
            continue
        # the cell value on x, copies on every attached edge (b-edges carry its negative)
        g.equality(cell(i, j), *[p if not p.startswith("b") else p + "+" for p in parts], name=f"eq{i}_{j}")
        for p in parts:
            if p.startswith("b"):
                g.matmul([[-1.0]], p, p + "+", name=f"neg_{p}")
    return g


def test_a_loopy_grid_matches_dense_conditioning():
    """Graphs with cycles: message passing refuses to schedule them; the exact posterior of a 5 x 5 grid
    equals dense conditioning to 1e-10, marginals and evidence."""
    g = grid(5)
    assert g.has_cycle
    with pytest.raises(fg.CycleError, match="method='exact'"):
        fg.infer(g)
    ref = DenseModel(g)
    ref.solve()
    post = fg.infer(g, method="exact")
    assert _worst(g, post, ref) < 1e-10


def test_a_batched_graph_is_solved_per_batch_element():
    g = grid(3, batch=(4,))
    post = fg.infer(g, method="exact")
    m = post.marginal("c1_1")
    assert m.mean.shape == (4, 1) and m.cov.shape == (4, 1, 1) and post.log_evidence.shape == (4,)
    for b in range(4):
        ref = DenseModel(g, batch_index=(b,))
        ref.solve()
        mr, Vr = ref.marginal("c1_1")
        np.testing.assert_allclose(m.mean[b], mr, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(m.cov[b], Vr, rtol=1e-10)
        assert abs(post.log_evidence[b] - ref.logZ) < 1e-9 * (1 + abs(ref.logZ))


def test_an_exact_kalman_observation_of_two_of_three_states():
    """R = 0 on two of three states (a point mass through a wide measurement): refused by the rules,
    solved exactly; the observed states' marginals are the observations."""
    rng = np.random.default_rng(3)
    A = 0.9 * np.linalg.qr(rng.standard_normal((3, 3)))[0]
    C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    g = fg.Graph("exact sensors")
    g.source("x0", np.zeros(3), np.eye(3), name="prior")
    prev = "x0"
    ys = rng.standard_normal((4, 2))
    for t in range(4):
        g.measurement(C, f"xf{t}", prev, f"y{t}", name=f"meas{t}")
        g.clamp(f"y{t}", ys[t], name=f"obs{t}")
        g.matmul(A, f"xa{t}", f"xf{t}", name=f"A{t}")
        g.source(f"w{t}", np.zeros(3), 0.1 * np.eye(3), name=f"noise{t}")
        g.addition(f"x{t + 1}", f"xa{t}", f"w{t}", name=f"plus{t}")
        prev = f"x{t + 1}"
    post = fg.infer(g, method="exact")
    ref = DenseModel(g)
    ref.solve()
    assert _worst(g, post, ref) < 1e-10
    for t in range(4):
        np.testing.assert_allclose(post.marginal(f"xf{t}").mean[:2], ys[t], atol=1e-12)
        np.testing.assert_allclose(post.marginal(f"xf{t}").cov[:2, :2], 0.0, atol=1e-12)


def test_contradicting_clamps_are_refused_naming_the_edges():
    g = fg.Graph("contradiction")
    g.clamp("x", [1.0], name="one")
    g.clamp("x", [2.0], name="two")
    with pytest.raises(fg.NumericalError, match="contradicting constraints on the edges .*'x'"):
        fg.infer(g, method="exact")


def test_an_improper_posterior_is_refused_on_the_targets_it_reaches():
    """x has a vague prior and nothing else: refused on x; the separate proper part is still answered when
    only it is asked for."""
    g = fg.Graph("improper")
    g.vague("x", 2, name="flat")
    g.source("z", [1.0], [[2.0]], name="prior")
    with pytest.raises(fg.NumericalError, match="improper on the edges 'x'"):
        fg.infer(g, method="exact")
    post = fg.infer(g, ["z"], method="exact")
    np.testing.assert_allclose(post.marginal("z").mean, [1.0])
    np.testing.assert_allclose(post.marginal("z").cov, [[2.0]])
    with pytest.raises(fg.NumericalError, match="evidence is not finite"):
        post.log_evidence
    with pytest.raises(fg.ScheduleError, match="not among the targets"):
        post.marginal("x")


def test_options_that_do_not_apply_are_refused():
    g = fg.Graph("g")
    g.source("x", [0.0], [[1.0]], name="p")
    with pytest.raises(fg.ScheduleError, match="no schedule options"):
        fg.infer(g, method="exact", backward="dual")
    with pytest.raises(fg.ScheduleError, match="method must be 'exact'"):
        fg.infer(g, method="fast")
    with pytest.raises(fg.ScheduleError, match="not an edge"):
        fg.infer(g, ["nope"], method="exact")


def test_a_loop_of_copies_is_one_variable():
    """x = y = z = x through three equality nodes: the repeated relation drops out; the posterior is the
    product of the two observations."""
    g = fg.Graph("copies")
    g.equality("x", "y", "x1", name="e1")
    g.equality("y1", "z", "y", name="e2")
    g.equality("x1", "z1", "y1", name="e3")
    g.observe("x", [1.0], [[1.0]], name="o1")
    g.observe("z", [3.0], [[1.0]], name="o2")
    g.vague("z1", 1, name="open")
    post = fg.infer(g, method="exact")
    for e in ("x", "y", "z", "x1", "y1"):
        np.testing.assert_allclose(post.marginal(e).mean, [2.0])
        np.testing.assert_allclose(post.marginal(e).cov, [[0.5]])


def test_a_parameter_reassigned_after_the_node_joined_the_graph_reaches_the_exact_method():
    """The graph stacks its nodes' parameters as they are added; an observation whose message is then
    replaced gives the exact method the new value (the stacked ones are void for that group), as message
    passing and a graph built with the new value do."""
    def build(values):
        g = fg.Graph("repeated sensor")
        g.source("x", [0.0, 0.0], np.eye(2), name="prior")
        for i, v in enumerate(values):
            g.observe("x", [v, -v], 0.5 * np.eye(2), name=f"o{i}")
        return g

    values = [0.1, 0.2, 0.3, 0.4, 0.5]
    g = build(values)
    before = fg.infer(g, ["x"], method="exact").marginal("x").mean
    g.nodes["o2"].message = fg.Gaussian.moments([3.0, -3.0], 0.5 * np.eye(2))
    values[2] = 3.0
    ref = fg.infer(build(values), ["x"], method="exact").marginal("x").mean
    got = fg.infer(g, ["x"], method="exact").marginal("x").mean
    assert np.abs(ref - before).max() > 0.1
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    np.testing.assert_allclose(fg.infer(g, ["x"]).marginal("x").mean, ref, rtol=1e-12)
