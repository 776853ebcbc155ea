"""The batched plan of a schedule computes what the schedule computes, message by message.

Claims: on random cycle-free graphs of every node type (point masses, vague priors, clamps, composites, a
user node), with boundary messages and with dual backward messages, every message, marginal and the log
evidence of ``run(..., plan="batched")`` equal those of ``plan="sequential"`` to ``TOL`` and the dense
reference (``tests/dense.py``) to ``RTOL``; the plan is data that says which groups ran stacked and which
ran message by message, and why; a user rule that does not broadcast over a leading axis is detected and
run message by message.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

import fgraph as fg
from fgraph.exceptions import ScheduleError
from fgraph.inference.plan import AUTO_MIN, SchedulePlan, compile_plan
from fgraph.rules import register
from tests.dense import DenseModel
from tests.fgraph.randgraph import Noisy, random_tree
from tests.fgraph.test_user_node import Scale

TOL = 1e-12  # batched against sequential: the same rules on the same inputs
RTOL = 1e-8  # against the dense reference (as tests/fgraph/test_property.py)


def forest(graphs, name="forest") -> fg.Graph:
    """The graphs side by side in one graph (copies of their nodes, edges renamed ``k/edge``)."""
    out = fg.Graph(name)
    for k, g in enumerate(graphs):
        for e, ed in g.edges.items():
            out.variable(f"{k}/{e}", ed.dim)
        for n, node in g.nodes.items():
            new = copy.copy(node)
            new.name = None
            out.add(new, *[f"{k}/{g.conn[n][i]}" for i in node.interfaces], name=f"{k}/{n}")
    return out


def _native_close(a: fg.Gaussian, b: fg.Gaussian) -> bool:
    if a.form != b.form:
        return False
    for x, y in zip(a.native(), b.native()):
        if np.shape(x) != np.shape(y) and np.broadcast_shapes(np.shape(x), np.shape(y)) != np.shape(y):
            return False
        if np.max(np.abs(x - y), initial=0.0) > TOL * (1.0 + np.max(np.abs(y), initial=0.0)):
            return False
    if (a.log_scale is None) != (b.log_scale is None):
        return False
    return a.log_scale is None or abs(float(a.log_scale) - float(b.log_scale)) <= TOL * (1 + abs(float(b.log_scale)))


def assert_same_run(g, sched, boundary=None):
    """Every message of the batched run equals the sequential one; returns the batched posterior."""
    seq = fg.run(g, sched, plan="sequential", boundary=boundary)
    bat = fg.run(g, sched, plan="batched", boundary=boundary)
    assert seq.plan.strategy == "sequential" and bat.plan.strategy == "batched"
    assert set(bat.messages) == set(seq.messages)
    bad = [m for m in seq.messages if not _native_close(bat.messages[m], seq.messages[m])]
    assert not bad, f"messages differ: {bad[:5]}"
    return bat


def _random_forest(seed, options, count=12):
    """A forest of ``count`` random trees, each with a proper dense posterior that the sequential run of a
    schedule with ``options`` gets right (a message without any Gaussian form is refused, which
    tests/fgraph/test_property.py checks; a point mass on a measurement branch is pinned in
    :func:`test_a_point_mass_pulled_back_through_a_wide_matrix_on_a_measurement_branch_is_exact`)."""
    rng = np.random.default_rng(seed)
    trees = []
    while len(trees) < count:
        t = random_tree(rng, int(rng.integers(4, 16)))
        try:
            _compare_dense(t, fg.run(t, fg.schedule(t, **options), plan="sequential"))
        except (ValueError, np.linalg.LinAlgError, fg.FGraphError, AssertionError):
            continue
        trees.append(t)
    return forest(trees)


def _compare_dense(g, post):
    ref = DenseModel(g)
    ref.solve()
    for e in g.edges:
        m = post.marginal(e)
        mr, Vr = ref.marginal(e)
        scale = 1.0 + np.max(np.abs(Vr)) + np.max(np.abs(mr))
        assert np.max(np.abs(m.mean - mr)) <= RTOL * scale and np.max(np.abs(m.cov - Vr)) <= RTOL * scale, e
    try:
        le = float(post.log_evidence)
    except ScheduleError:  # dual backward messages carry no scale
        return
    assert abs(le - ref.logZ) <= RTOL * (1.0 + abs(ref.logZ))


def test_a_point_mass_pulled_back_through_a_wide_matrix_on_a_measurement_branch_is_exact():
    """The tree of seed 1002 whose measurement branch carries a point mass: the product of moments gave it a
    round-off covariance (4e-17) instead of zero, which the canonical conversion made a precision of 1e16."""
    rng = np.random.default_rng(1002)
    trees = []
    while len(trees) < 10:
        t = random_tree(rng, int(rng.integers(4, 16)))
        try:
            DenseModel(t).solve()
            fg.schedule(t)
        except (ValueError, np.linalg.LinAlgError, fg.RuleNotFoundError):
            continue
        trees.append(t)
    _compare_dense(trees[9], fg.run(trees[9], plan="sequential"))


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("options", [{}, {"backward": "dual"}, {"prefer": "moments"}], ids=["canonical", "dual",
                                                                                             "moments"])
def test_batched_run_equals_the_sequential_run_and_the_dense_answer_on_random_forests(seed, options):
    g = _random_forest(1000 + seed, options)
    sched = fg.schedule(g, **options)
    post = assert_same_run(g, sched)
    assert post.plan.stacked > 0, "the forest has like messages at one level: some must run stacked"
    _compare_dense(g, post)


def test_point_masses_and_vague_messages_run_stacked_exactly():
    rng = np.random.default_rng(3)
    g = fg.Graph("degenerate")
    for k in range(30):
        n = 2
        if k % 3 == 0:
            g.source(f"x{k}", rng.standard_normal(n), np.zeros((n, n)), name=f"p{k}")  # a point mass
        elif k % 3 == 1:
            g.source(f"x{k}", np.zeros(n), precision=np.zeros((n, n)), name=f"p{k}")  # vague
        else:
            g.source(f"x{k}", rng.standard_normal(n), np.eye(n), name=f"p{k}")
        g.matmul(np.array([[1.0, 0.5]]), f"y{k}", f"x{k}", name=f"A{k}")
        g.observe(f"y{k}", rng.standard_normal(1), [[0.3]], name=f"o{k}")
        g.observe(f"x{k}", rng.standard_normal(n), np.eye(n), name=f"q{k}")
    post = assert_same_run(g, fg.schedule(g))
    assert post.plan.stacked > 0
    _compare_dense(g, post)


def test_a_user_node_with_a_broadcasting_rule_runs_stacked():
    rng = np.random.default_rng(0)
    g = fg.Graph("user nodes")
    for k in range(20):
        g.source(f"x{k}", rng.standard_normal(2), np.eye(2), name=f"p{k}")
        g.add(Scale(1.0 + rng.random()), f"y{k}", f"x{k}", name=f"s{k}")
        g.observe(f"y{k}", rng.standard_normal(2), 0.5 * np.eye(2), name=f"o{k}")
    post = assert_same_run(g, fg.schedule(g))
    stacked = [grp for grp in post.plan.groups if grp.kind == "user_scale" and grp.batched]
    assert stacked and sum(grp.size for grp in stacked) == 40  # both directions of all 20 nodes
    _compare_dense(g, post)


class FirstScale(fg.Node):
    """``out = c in`` whose rules read ``c`` as ``float(c.flat[0])``: right for one node, wrong when stacked."""

    interfaces, outputs, kind, label, params = ("out", "in"), ("out",), "user_first_scale", "c", (("c", 0),)

    def __init__(self, c):
        super().__init__()
        self.c = np.asarray(c, dtype=float)

    def factor(self, dims):
        return fg.Factor([{"out": np.eye(dims["out"]), "in": -float(self.c) * np.eye(dims["in"])}])

    def check_dims(self, dims):
        n = next((v for v in dims.values() if v is not None), None)
        return dict(dims) if n is None else {i: n for i in self.interfaces}


@register("user_first_scale", "out", inputs={"in": "moments"}, out="moments", check=lambda node, st: st[0])
def user_first_scale_out_moments(node, x):
    c = float(np.asarray(node.c).flat[0])
    return fg.Gaussian.moments(c * x.mean, c * c * x.cov, x.log_scale, check=False)


@register("user_first_scale", "in", inputs={"out": "canonical"}, out="canonical", check=lambda node, st: st[0])
def user_first_scale_in_canonical(node, y):
    c = float(np.asarray(node.c).flat[0])
    return fg.Gaussian.canonical(c * y.xi, c * c * y.precision, y.log_scale, check=False)


def test_a_user_rule_that_does_not_broadcast_is_detected_and_runs_message_by_message():
    rng = np.random.default_rng(1)
    g = fg.Graph("non-broadcasting rule")
    for k in range(10):
        g.source(f"x{k}", rng.standard_normal(1), [[1.0]], name=f"p{k}")
        g.add(FirstScale(1.0 + k), f"y{k}", f"x{k}", name=f"s{k}")
        g.observe(f"y{k}", rng.standard_normal(1), [[0.5]], name=f"o{k}")
    post = assert_same_run(g, fg.schedule(g))
    user = [grp for grp in post.plan.groups if grp.kind == "user_first_scale"]
    assert user and all(not grp.batched and "does not broadcast" in grp.reason for grp in user)
    assert set(post.plan.fallbacks()) >= set(user)
    assert "does not broadcast" in str(post.plan)
    _compare_dense(g, post)


def test_composites_stack_by_their_own_rules_and_run_message_by_message_by_the_inside_rule():
    rng = np.random.default_rng(2)
    g = fg.Graph("measurements")
    for k in range(6):
        g.source(f"x{k}", rng.standard_normal(2), np.eye(2), name=f"p{k}")
        g.measurement(rng.standard_normal((1, 2)), f"xo{k}", f"x{k}", f"yb{k}", name=f"m{k}")
        g.observe(f"yb{k}", rng.standard_normal(1), [[0.2]], name=f"y{k}")
        g.add(Noisy(rng.standard_normal((2, 2)), np.eye(2)), f"z{k}", f"xo{k}", name=f"n{k}")
        g.observe(f"z{k}", rng.standard_normal(2), np.eye(2), name=f"o{k}")
    post = assert_same_run(g, fg.schedule(g))
    meas = [grp for grp in post.plan.groups if grp.kind == "measurement" and grp.size > 1]
    assert meas and all(grp.batched for grp in meas)  # the measurement block's own rules read its C
    inside = [grp for grp in post.plan.groups if grp.kind == "noisy"]
    assert inside and not any(grp.batched for grp in inside)  # the generic rule runs each one's inside
    _compare_dense(g, post)


def test_boundary_messages_enter_stacked_groups():
    rng = np.random.default_rng(4)
    g = fg.Graph("open")
    boundary = {}
    for k in range(12):
        g.matmul(rng.standard_normal((1, 1)) + 2.0, f"y{k}", f"u{k}", name=f"A{k}")
        g.observe(f"y{k}", rng.standard_normal(1), [[0.5]], name=f"o{k}")
        boundary[f"u{k}"] = fg.Gaussian.moments(rng.standard_normal(1), [[1.0 + k]])
    sched = fg.schedule(g, boundary=boundary)
    post = assert_same_run(g, sched, boundary=boundary)
    assert any(grp.batched and grp.kind == "matmul" and grp.interface == "out" for grp in post.plan.groups)


def test_the_plan_is_data_levels_groups_rules_and_sizes():
    rng = np.random.default_rng(5)
    g = fg.Graph("walks")
    for k in range(40):
        g.source(f"x{k}", [0.0], [[1.0]], name=f"p{k}")
        g.observe(f"x{k}", rng.standard_normal(1), [[1.0]], name=f"o{k}")
    sched = fg.schedule(g)
    plan = compile_plan(sched)
    assert isinstance(plan, SchedulePlan) and plan.strategy == "batched"
    assert plan.messages == len(sched) == 80
    assert sorted(j for grp in plan.groups for j in grp.entries) == list(range(len(sched)))
    assert {(grp.level, grp.kind, grp.rule, grp.size) for grp in plan.groups} == {
        (0, "source", "source_out_moments", 40), (0, "observation", "observation_in_moments", 40)}
    text = str(plan)
    assert "80 messages in 1 levels of 2 groups" in text and "source_out_moments" in text


def test_auto_takes_the_batched_plan_for_long_schedules_and_the_posterior_says_so():
    g = fg.Graph("pairs")
    for k in range(AUTO_MIN):
        g.source(f"x{k}", [0.0], [[1.0]], name=f"p{k}")
        g.observe(f"x{k}", [1.0], [[1.0]], name=f"o{k}")
    assert fg.run(g).plan.strategy == "batched"
    small = fg.Graph("one")
    small.source("x", [0.0], [[1.0]], name="p")
    small.observe("x", [1.0], [[1.0]], name="o")
    post = fg.run(small)
    assert post.plan.strategy == "sequential" and "auto" in post.plan.reason
    assert fg.infer(small, plan="batched").plan.strategy == "batched"


def test_auto_runs_a_deep_narrow_schedule_sequentially_and_says_why():
    """A walk whose state changes dimension at every step (1 -> 2 -> 1): no two path edges alike, so no path
    to scan, and a level per message."""
    g = fg.Graph("walk")
    g.source("x0", [0.0], [[1.0]], name="prior")
    for t in range(AUTO_MIN):
        g.matmul([[1.0], [0.5]], f"z{t}", f"x{t}", name=f"up{t}")
        g.matmul([[0.5, 0.4]], f"x{t + 1}", f"z{t}", name=f"down{t}")
    post = fg.run(g)
    assert post.plan.strategy == "sequential" and "deep, narrow" in post.plan.reason
    assert_same_run(g, fg.schedule(g))


def test_an_unknown_plan_is_a_named_error():
    g = fg.Graph("one")
    g.source("x", [0.0], [[1.0]], name="p")
    with pytest.raises(ScheduleError, match="plan must be one of"):
        fg.run(g, plan="fast")


class Picky(fg.Node):
    """``out = c in`` whose forward rule refuses a negative ``c`` with a NumericalError."""

    interfaces, outputs, kind, label, params = ("out", "in"), ("out",), "user_picky", "c", (("c", 0),)

    def __init__(self, c):
        super().__init__()
        self.c = np.asarray(c, dtype=float)

    def factor(self, dims):
        c = self.c[..., None, None]
        return fg.Factor([{"out": np.eye(dims["out"]), "in": -c * np.eye(dims["in"])}])

    def check_dims(self, dims):
        n = next((v for v in dims.values() if v is not None), None)
        return dict(dims) if n is None else {i: n for i in self.interfaces}


@register("user_picky", "out", inputs={"in": "moments"}, out="moments", check=lambda node, st: st[0])
def user_picky_out_moments(node, x):
    if np.any(node.c < 0):
        raise fg.NumericalError("a negative scale")
    c = node.c[..., None]
    return fg.Gaussian.moments(c * x.mean, c[..., None] ** 2 * x.cov, x.log_scale, check=False)


def test_a_failing_message_raises_the_same_error_as_the_sequential_run():
    g = fg.Graph("picky")
    for k, c in enumerate([1.0, 2.0, -1.0, 3.0]):
        g.source(f"x{k}", [0.0], [[1.0]], name=f"p{k}")
        g.add(Picky(c), f"y{k}", f"x{k}", name=f"s{k}")
    sched = fg.schedule(g, messages=[(f"s{k}", "out") for k in range(4)], targets=[])
    with pytest.raises(fg.NumericalError) as seq:
        fg.run(g, sched, plan="sequential")
    with pytest.raises(fg.NumericalError) as bat:
        fg.run(g, sched, plan="batched")
    assert str(bat.value) == str(seq.value) and "s2" in str(bat.value)


def test_the_compiled_plan_does_not_keep_its_schedule_alive():
    import gc
    import weakref

    g = fg.Graph("pairs")
    for k in range(AUTO_MIN):
        g.source(f"x{k}", [0.0], [[1.0]], name=f"p{k}")
        g.observe(f"x{k}", [1.0], [[1.0]], name=f"o{k}")
    sched = fg.schedule(g)
    post = fg.run(g, sched, plan="batched")
    ref = weakref.ref(sched)
    del sched, post
    gc.collect()
    assert ref() is None
