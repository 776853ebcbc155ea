"""Loopy belief propagation: exact on graphs without cycles, the exact means on loopy graphs at convergence.

References are the dense conditioning of the joint Gaussian (``tests/dense.py``) and, for the grid, a solve
of its precision matrix built without the graph. Every schedule runs over the same cases.
"""

import warnings

import numpy as np
import pytest

import fgraph as fg
import fgraph.inference.batched as batched
from tests.dense import DenseModel
from fgraph.inference.loopy import colours
from tests.fgraph.test_property import _refused_correctly, proper_random_trees

SCHEDULES = ["colours", "sweep"]
RTOL = 1e-9  # relative to 1 + the largest entry of the reference's mean and covariance, as in test_property
TREE_CHUNKS, TREES_PER_CHUNK = 4, 55  # 220 graphs per schedule; the first chunk in the fast suite


def loopy_graph(rng, nvar=6, nedge=9, dim=2, coupling=0.3):
    """A Gaussian model with loops: priors on x_i and pairwise factors x_j = A x_i + w."""
    g = fg.Graph("loopy")
    for i in range(nvar):
        g.source(f"x{i}", rng.standard_normal(dim), 0.5 * np.eye(dim), name=f"p{i}")
    pairs = set()
    while len(pairs) < nedge:
        i, j = rng.choice(nvar, 2, replace=False)
        pairs.add((int(i), int(j)))
    for k, (i, j) in enumerate(sorted(pairs)):
        g.matmul(coupling * rng.standard_normal((dim, dim)) / dim, f"a{k}", f"x{i}", name=f"A{k}")
        g.source(f"w{k}", np.zeros(dim), np.eye(dim), name=f"w{k}")
        g.addition(f"x{j}", f"a{k}", f"w{k}", name=f"s{k}")
    return g


def _dominant(g):
    ref = DenseModel(g)
    ref.solve()
    return ref


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("damping", [0.0, 0.3])
def test_means_converge_to_exact(seed, damping):
    g = loopy_graph(np.random.default_rng(seed), dim=1 + seed % 3)
    assert g.has_cycle
    with pytest.raises(fg.CycleError):
        fg.schedule(g)
    tol = 1e-12 if damping == 0.0 else 1e-10  # damping mixes in round-off from the form conversions
    res = fg.loopy_bp(g, tol=tol, max_iter=500, damping=damping)
    assert res.converged, res.report()
    assert res.residuals[-1] < tol and len(res.residuals) == res.iterations
    ref = _dominant(g)
    for e in g.edges:
        np.testing.assert_allclose(res.marginal(e).mean, ref.marginal(e)[0], rtol=1e-8, atol=1e-10)


def test_variances_are_approximate_but_close():
    g = loopy_graph(np.random.default_rng(1), coupling=0.1)
    res = fg.loopy_bp(g, tol=1e-12)
    ref = _dominant(g)
    gaps = [np.max(np.abs(res.marginal(e).cov - ref.marginal(e)[1])) for e in g.edges]
    assert max(gaps) < 0.05  # BP variances are not exact on loops, but weak coupling keeps them close


def test_iteration_limit_is_reported():
    g = loopy_graph(np.random.default_rng(2))
    res = fg.loopy_bp(g, tol=0.0, max_iter=3)
    assert not res.converged and res.iterations == 3
    assert "did not converge" in res.report()


def test_tree_gives_the_exact_answer_too():
    g = fg.Graph("tree")
    g.source("x", [0.0, 1.0], np.eye(2), name="p")
    g.matmul(np.array([[1.0, 2.0]]), "y", "x", name="C")
    g.observe("y", [3.0], [[0.5]], name="o")
    res = fg.loopy_bp(g, tol=1e-14)
    exact = fg.infer(g)
    np.testing.assert_allclose(res.marginal("x").mean, exact.marginal("x").mean, rtol=1e-12)
    np.testing.assert_allclose(res.marginal("x").cov, exact.marginal("x").cov, rtol=1e-12)


# --------------------------------------------------------------------------- graphs without cycles
def _gap(res, ref, g) -> float:
    """Largest gap of the beliefs to the dense marginals, relative to the reference's scale."""
    worst = 0.0
    for e in g.edges:
        m, V = ref.marginal(e)
        b = res.marginal(e)
        scale = 1.0 + np.max(np.abs(V)) + np.max(np.abs(m))
        worst = max(worst, np.max(np.abs(b.mean - m)) / scale, np.max(np.abs(b.cov - V)) / scale)
    return worst


def equality_into_a_tall_matrix(rng):
    """``a = b = c`` (one equality node); ``a`` and ``b`` each observed through a 1 x 2 matrix, ``c`` into a
    tall 3 x 2 matrix whose output is observed. The message toward ``c`` is the product of two rank-one
    precisions: singular by the equality rule's structure, definite by its value."""
    g = fg.Graph("a=b=c")
    g.equality("a", "b", "c", name="eq")
    g.matmul(rng.standard_normal((1, 2)), "ya", "a", name="Ca")
    g.observe("ya", [1.0], [[0.5]], name="oa")
    g.matmul(rng.standard_normal((1, 2)), "yb", "b", name="Cb")
    g.observe("yb", [2.0], [[0.7]], name="ob")
    g.matmul(rng.standard_normal((3, 2)), "yc", "c", name="Cc")
    g.observe("yc", [1.0, 0.0, -1.0], np.eye(3), name="oc")
    return g


@pytest.mark.parametrize("schedule", SCHEDULES)
def test_equality_of_two_wide_observations_into_a_tall_matrix(schedule):
    g = equality_into_a_tall_matrix(np.random.default_rng(0))
    res = fg.loopy_bp(g, tol=1e-12, schedule=schedule)
    assert res.converged and not res.missing, res.report()
    ref = DenseModel(g)
    ref.solve()
    assert _gap(res, ref, g) < RTOL
    # the reported failure: the output's marginal came back as its observation alone
    assert not np.allclose(res.marginal("yc").cov, np.eye(3), atol=1e-3)


def _engine_refuses(g) -> bool:
    try:
        fg.schedule(g)
    except fg.RuleNotFoundError:
        return True
    return False


@pytest.mark.parametrize("schedule", SCHEDULES)
@pytest.mark.parametrize("chunk", [pytest.param(c, marks=[pytest.mark.slow] if c else [])
                                   for c in range(TREE_CHUNKS)])
def test_random_trees_match_dense_reference(schedule, chunk):
    """Exact, or refused for a message without a Gaussian form, or not converged with the message missing:
    never a converged run with a wrong or missing belief."""
    compared, failures = 0, []
    for seed, g, ref in proper_random_trees(300000 + chunk * 100000):
        if compared == TREES_PER_CHUNK:
            break
        try:
            res = fg.loopy_bp(g, tol=1e-12, schedule=schedule)
        except fg.RuleNotFoundError as exc:
            # a message without a Gaussian form, or a graph the exact scheduler refuses as well (issue 22,
            # item 6: degenerate messages that neither moment nor canonical form holds)
            assert _refused_correctly(g, exc) or _engine_refuses(g), f"seed {seed}: refused: {exc}"
            continue
        if not res.converged:
            assert res.missing, f"seed {seed}: {res.report()}"
            edge = g.conn[res.missing[0][0]][res.missing[0][1]]
            with pytest.raises(fg.NumericalError, match="could not compute"):
                res.marginal(edge)
            continue
        assert res.iterations < 200
        gap = _gap(res, ref, g)
        if gap > RTOL:
            failures.append((seed, gap))
        compared += 1
    assert not failures, f"beliefs differ from the dense reference: {failures}"
    assert compared == TREES_PER_CHUNK


def test_a_message_no_rule_computes_is_never_reported_converged():
    """``y = [1 1] x`` clamped: the message back through the wide matrix is a point mass on a line, which no
    Gaussian form holds. The residual is zero at once; the run must not report convergence (it did, with
    ``x`` at its prior mean)."""
    g = fg.Graph("wide clamp")
    g.source("x", np.zeros(2), np.eye(2), name="p")
    g.matmul([[1.0, 1.0]], "y", "x", name="C")
    g.clamp("y", [1.0], name="c")
    for schedule in SCHEDULES:
        with pytest.raises(fg.RuleNotFoundError, match=r"could not compute the message C\.in onto edge 'x'"):
            fg.loopy_bp(g, schedule=schedule)


def test_a_message_that_fails_on_its_values_is_missing_and_its_belief_raises():
    """``o = a - b`` with ``o`` and ``a`` observed in one direction only: the message toward ``b`` integrates
    over a direction both leave flat (no finite Gaussian form); the run stops with it missing, not
    converged, and the belief on ``b`` raises instead of showing the prior alone."""
    g = fg.Graph("flat difference")
    g.subtraction("o", "a", "b", name="s")
    g.observe("o", [1.0, 0.0], precision=np.diag([1.0, 0.0]), name="oo")
    g.observe("a", [2.0, 0.0], precision=np.diag([1.0, 0.0]), name="oa")
    g.source("b", np.zeros(2), np.eye(2), name="pb")
    for schedule in SCHEDULES:
        res = fg.loopy_bp(g, schedule=schedule)
        assert not res.converged and res.missing == (("s", "in2"),)
        assert "could not be computed" in res.report() and "s.in2" in res.report()
        with pytest.raises(fg.NumericalError, match="no belief on edge 'b'"):
            res.marginal("b")


# --------------------------------------------------------------------------- the grid
def grid(n, obs_var=0.3, smooth_var=0.3, seed=3):
    """The denoising grid of ``examples/loopy.py`` and its exact posterior from the precision matrix."""
    rng = np.random.default_rng(seed)
    y = rng.standard_normal((n, n))
    g = fg.Graph(f"grid{n}")
    J = np.eye(n * n) / obs_var
    for i in range(n):
        for j in range(n):
            g.observe(f"x{i}_{j}", [y[i, j]], [[obs_var]], name=f"y{i}_{j}")
    for i in range(n):
        for j in range(n):
            for k, l in ((i, j + 1), (i + 1, j)):
                if k < n and l < n:
                    d = f"d{i}_{j}-{k}_{l}"
                    g.subtraction(d, f"x{i}_{j}", f"x{k}_{l}", name=f"s{i}_{j}-{k}_{l}")
                    g.observe(d, [0.0], [[smooth_var]], name=f"o{i}_{j}-{k}_{l}")
                    e = np.zeros(n * n)
                    e[i * n + j], e[k * n + l] = 1.0, -1.0
                    J += np.outer(e, e) / smooth_var
    mean = np.linalg.solve(J, y.reshape(-1) / obs_var)
    var = np.diag(np.linalg.inv(J))
    return g, mean, var


@pytest.mark.parametrize("schedule", SCHEDULES)
def test_grid_means_are_exact_variances_underestimated_no_warnings(schedule):
    n = 8
    g, mean, var = grid(n)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # the log-scale sums overflowed here
        res = fg.loopy_bp(g, tol=1e-12, max_iter=500, schedule=schedule)
    assert res.converged, res.report()
    assert all(m.log_scale is None for m in res.messages.values())  # no evidence on a loopy graph
    got = np.array([res.marginal(f"x{i}_{j}").mean[0] for i in range(n) for j in range(n)])
    v = np.array([res.marginal(f"x{i}_{j}").cov[0, 0] for i in range(n) for j in range(n)])
    np.testing.assert_allclose(got, mean, rtol=0, atol=1e-9)
    assert np.all(v < var) and np.all(v > 0.9 * var)  # Gaussian loopy BP is overconfident, mildly here


def test_schedules_and_a_custom_one_reach_the_same_means():
    g = loopy_graph(np.random.default_rng(4), dim=2)
    ref = _dominant(g)

    def backwards(graph):  # every message once, in reverse order of the nodes added
        return [(n, i) for n in reversed(list(graph.nodes)) for i in graph.nodes[n].interfaces]

    for schedule in SCHEDULES + [backwards]:
        res = fg.loopy_bp(g, tol=1e-13, max_iter=500, schedule=schedule)
        assert res.converged, res.report()
        assert sorted(res.order) == sorted(set(res.updates))
        for e in g.edges:
            np.testing.assert_allclose(res.marginal(e).mean, ref.marginal(e)[0], rtol=1e-8, atol=1e-10)


def test_colour_classes_share_no_edge_and_cover_every_message():
    g, _, _ = grid(4)
    updates = colours(g)
    assert sorted(updates) == sorted((n, i) for n, node in g.nodes.items() for i in node.interfaces)
    res = fg.loopy_bp(g, max_iter=1)
    assert res.plan.startswith(f"{len(updates)} updates in 2 levels")  # the grid's nodes take two colours
    sweep = fg.loopy_bp(g, max_iter=1, schedule="sweep")
    assert len(sweep.updates) == 2 * len(updates)


def test_bad_schedules_are_named_errors():
    g = loopy_graph(np.random.default_rng(0))
    with pytest.raises(fg.ScheduleError, match="unknown loopy schedule 'flood'"):
        fg.loopy_bp(g, schedule="flood")
    with pytest.raises(fg.ScheduleError, match="never updates"):
        fg.loopy_bp(g, schedule=lambda graph: colours(graph)[:1])
    with pytest.raises(fg.ScheduleError, match="no message"):
        fg.loopy_bp(g, schedule=lambda graph: [("nobody", "out")])
    with pytest.raises(fg.ScheduleError, match="a name or a callable"):
        fg.loopy_bp(g, schedule=3)


@pytest.mark.parametrize("damping", [0.0, 0.4])
def test_stacked_rule_calls_equal_one_call_per_message(monkeypatch, damping):
    """The vectorised groups compute what the rules compute message by message."""
    g = loopy_graph(np.random.default_rng(6), dim=2)
    grid_g, _, _ = grid(3)
    fast = [fg.loopy_bp(x, tol=1e-11, max_iter=500, damping=damping) for x in (g, grid_g)]
    monkeypatch.setattr(batched, "stacked_node", lambda nodes: None)
    slow = [fg.loopy_bp(x, tol=1e-11, max_iter=500, damping=damping) for x in (g, grid_g)]
    for a, b in zip(fast, slow):
        assert a.iterations == b.iterations
        for m in a.order:
            for x, y in zip(a.messages[m].native(), b.messages[m].native()):
                np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-14)


def test_batched_parameters_match_runs_one_by_one():
    means = np.random.default_rng(5).standard_normal((3, 2))

    def build(mean):
        g = fg.Graph("batched loop")
        g.source("a", mean, 0.5 * np.eye(2), name="pa")
        g.source("b", np.zeros(2), np.eye(2), name="pb")
        g.matmul(0.3 * np.eye(2), "ab", "a", name="A")
        g.addition("b", "ab", "w", name="s1")
        g.source("w", np.zeros(2), np.eye(2), name="pw")
        g.matmul(0.2 * np.ones((2, 2)), "ba", "b", name="B")
        g.addition("a", "ba", "v", name="s2")
        g.source("v", np.zeros(2), np.eye(2), name="pv")
        return g

    g = build(means)
    assert g.has_cycle
    res = fg.loopy_bp(g, tol=1e-13)
    assert res.converged
    for k in range(3):
        one = fg.loopy_bp(build(means[k]), tol=1e-13)
        for e in ("a", "b", "ab"):
            np.testing.assert_allclose(res.marginal(e).mean[k], one.marginal(e).mean, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(res.marginal(e).cov[k], one.marginal(e).cov, rtol=1e-10, atol=1e-12)
