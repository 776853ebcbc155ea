"""The long paths of a tree's batched plan run as scans and give what the schedule's rules give.

Claims: on random caterpillars (a long path of matrices, sums with noise, equality nodes with observed or
subtree sides and measurement blocks, in state dimensions 1 to 3, some nodes facing against the path), every
message, marginal and the log evidence of the batched run equal the sequential run's, and on short ones the
dense reference (``tests/dense.py``); the plan holds each direction of a path as one unit, the path split
where the dimension changes; a unit that cannot scan (a head with no moment form) or whose scanned messages
miss their rules runs its messages one by one, with the reason on the plan.
"""

from __future__ import annotations

import numpy as np
import pytest

import fgraph as fg
from fgraph.inference import path_runs, paths
from tests.dense import DenseModel

TOL = 1e-10  # the scans against the rules, relative to the messages' size
RTOL = 1e-8  # against the dense reference


@pytest.fixture(autouse=True)
def short_paths(monkeypatch):
    """Paths from 16 nodes are scanned here (the default, paths.MIN_PATH, is a cost threshold: short graphs
    keep the tests fast; test_short_paths_run_in_levels_by_default checks the default)."""
    monkeypatch.setattr(paths, "MIN_PATH", 16)


def _spd(rng, n, scale=1.0):
    M = rng.standard_normal((n, n))
    return scale * (M @ M.T / n + 0.5 * np.eye(n))


def caterpillar(rng, length: int, n: int, *, against: float = 0.0, prior: bool = True, grow_at=None,
                degenerate: bool = False) -> fg.Graph:
    """A path of ``length`` random nodes on a state of dimension ``n`` (``n + 1`` between ``grow_at`` and
    the end, through a tall matrix), each with its sides; ``against``: the chance that a matrix faces
    against the path (``x_k = A x_{k+1}``); ``degenerate``: also sums with singular noise, equality nodes
    with a vague side and one with a clamped side."""
    g = fg.Graph("caterpillar")
    clamped = False
    if prior:
        g.source("x0", rng.standard_normal(n), _spd(rng, n), name="prior")
    d = n
    for k in range(length):
        x, y = f"x{k}", f"x{k + 1}"
        if grow_at is not None and k == grow_at:
            g.matmul(np.vstack([np.eye(d), rng.standard_normal((1, d))]), y, x, name=f"grow{k}")
            d += 1
            continue
        kinds = ["matmul", "plus", "eq_obs", "meas", "eq_tree"]
        kind = rng.choice(kinds + ["plus_singular", "eq_vague", "eq_clamp"] if degenerate else kinds)
        if kind == "plus_singular":
            v = rng.standard_normal((d, 1))
            g.source(f"w{k}", np.zeros(d), v @ v.T, name=f"w{k}")
            g.addition(y, x, f"w{k}", name=f"plus{k}")
            continue
        if kind == "eq_vague":
            g.equality(x, y, f"o{k}", name=f"eq{k}")
            g.vague(f"o{k}", d, name=f"vague{k}")
            continue
        if kind == "eq_clamp" and not clamped:  # (two clamps joined by exact maps may contradict)
            clamped = True
            g.equality(x, y, f"o{k}", name=f"eq{k}")
            g.clamp(f"o{k}", rng.standard_normal(d), name=f"clamp{k}")
            continue
        if kind == "eq_clamp":
            kind = "plus"
        if kind == "matmul":
            A = 0.9 * np.linalg.qr(rng.standard_normal((d, d)))[0] + 0.1 * rng.standard_normal((d, d))
            if rng.random() < against:
                g.matmul(A, x, y, name=f"A{k}")
            else:
                g.matmul(A, y, x, name=f"A{k}")
        elif kind == "plus":
            g.source(f"w{k}", 0.1 * rng.standard_normal(d), _spd(rng, d, 0.3), name=f"w{k}")
            g.addition(y, x, f"w{k}", name=f"plus{k}")
        elif kind == "eq_obs":
            g.equality(x, y, f"o{k}", name=f"eq{k}")
            g.observe(f"o{k}", rng.standard_normal(d), _spd(rng, d), name=f"obs{k}")
        elif kind == "meas":
            m = int(rng.integers(1, d + 1))
            g.measurement(rng.standard_normal((m, d)), y, x, f"yb{k}", name=f"meas{k}")
            g.observe(f"yb{k}", rng.standard_normal(m), _spd(rng, m, 0.5), name=f"y{k}")
        else:  # an equality whose side is a small subtree: a matrix to an observed edge
            g.equality(x, y, f"s{k}", name=f"eq{k}")
            g.matmul(rng.standard_normal((2, d)), f"t{k}", f"s{k}", name=f"B{k}")
            g.observe(f"t{k}", rng.standard_normal(2), _spd(rng, 2), name=f"ot{k}")
    g.observe(f"x{length}", rng.standard_normal(d), _spd(rng, d), name="end")
    return g


def spine(rng, length: int, n: int) -> fg.Graph:
    """A path of ``length`` nodes of every kind the element form meets: differences and input blocks with
    source sides, a user composite by its inside rule, measurement blocks with more outputs than states,
    equality nodes with a source side, sums; each between two state edges of dimension ``n``."""
    from tests.fgraph.randgraph import Noisy

    g = fg.Graph("spine")
    g.source("x0", rng.standard_normal(n), _spd(rng, n), name="prior")
    for k in range(length):
        x, y = f"x{k}", f"x{k + 1}"
        kind = rng.choice(["sub", "input", "noisy", "wide", "eq_source", "plus"])
        if kind == "sub":
            g.source(f"w{k}", rng.standard_normal(n), _spd(rng, n, 0.2), name=f"w{k}")
            g.subtraction(y, x, f"w{k}", name=f"sub{k}")
        elif kind == "input":
            p = int(rng.integers(1, 3))
            g.source(f"u{k}", rng.standard_normal(p), _spd(rng, p), name=f"u{k}")
            g.input_block(rng.standard_normal((n, p)), y, x, f"u{k}", name=f"ib{k}")
        elif kind == "noisy":
            g.add(Noisy(0.9 * np.eye(n) + 0.1 * rng.standard_normal((n, n)), _spd(rng, n, 0.1)), y, x, name=f"nz{k}")
        elif kind == "wide":
            g.measurement(rng.standard_normal((n + 1, n)), y, x, f"yb{k}", name=f"meas{k}")
            g.observe(f"yb{k}", rng.standard_normal(n + 1), _spd(rng, n + 1), name=f"o{k}")
        elif kind == "eq_source":
            g.equality(x, y, f"s{k}", name=f"eq{k}")
            g.source(f"s{k}", rng.standard_normal(n), _spd(rng, n, 3.0), name=f"sp{k}")
        else:
            g.source(f"w{k}", np.zeros(n), _spd(rng, n, 0.3), name=f"w{k}")
            g.addition(y, x, f"w{k}", name=f"plus{k}")
    g.observe(f"x{length}", rng.standard_normal(n), _spd(rng, n), name="end")
    return g


def _close(a: fg.Gaussian, b: fg.Gaussian) -> bool:
    if a.form != b.form:
        return False
    for x, y in zip(a.native(), b.native()):
        if np.abs(x - y).max(initial=0.0) > TOL * (1.0 + np.abs(y).max(initial=0.0)):
            return False
    return True


def same_runs(g: fg.Graph, **options):
    sched = fg.schedule(g, **options)
    boundary = options.get("boundary")
    seq = fg.run(g, sched, plan="sequential", boundary=boundary)
    bat = fg.run(g, sched, plan="batched", boundary=boundary)
    bad = [m for m in seq.messages if not _close(bat.messages[m], seq.messages[m])]
    assert not bad, f"{len(bad)} messages differ, e.g. {bad[:3]}"
    assert bat.log_evidence == pytest.approx(seq.log_evidence, rel=TOL, abs=TOL)
    return bat


def units(post):
    return [grp for grp in post.plan.groups if grp.kind == "path"]


@pytest.mark.parametrize("seed", range(6))
def test_a_random_caterpillar_scans_its_path_and_gives_the_rules_messages(seed):
    rng = np.random.default_rng(seed)
    g = caterpillar(rng, 120, 1 + seed % 3)
    post = same_runs(g)
    scanned = units(post)
    assert len(scanned) == 2 and all(grp.batched for grp in scanned)
    assert {grp.interface for grp in scanned} == {"forward", "backward"}
    assert post.plan.levels < 10  # not a level per message of the path


@pytest.mark.parametrize("seed", range(8))
def test_a_random_spine_of_every_node_kind_gives_the_rules_messages(seed):
    """Found by fuzzing: stacked, the user composite's scanned messages missed their rules by up to 1.6."""
    rng = np.random.default_rng(400 + seed)
    post = same_runs(spine(rng, 60, 1 + seed % 3))
    assert units(post) and all(grp.batched for grp in units(post))


@pytest.mark.parametrize("seed", range(4))
def test_nodes_facing_against_the_path_give_the_rules_messages(seed):
    """A matrix read backwards has no element in moment form from a point mass: the path is cut there or
    its unit runs one by one; the messages are the rules' either way."""
    rng = np.random.default_rng(100 + seed)
    same_runs(caterpillar(rng, 100, 2, against=0.3))


@pytest.mark.parametrize("seed", range(3))
def test_a_short_caterpillar_equals_the_dense_reference(seed):
    rng = np.random.default_rng(200 + seed)
    g = caterpillar(rng, 40, 2)
    post = same_runs(g)
    assert units(post) and all(grp.batched for grp in units(post))
    ref = DenseModel(g)
    ref.solve()
    for e in g.edges:
        m, (mr, Vr) = post.marginal(e), ref.marginal(e)
        scale = 1.0 + np.abs(Vr).max() + np.abs(mr).max()
        assert np.abs(m.mean - mr).max() <= RTOL * scale and np.abs(m.cov - Vr).max() <= RTOL * scale, e
    assert post.log_evidence == pytest.approx(ref.logZ, rel=RTOL)


@pytest.mark.parametrize("seed", range(5))
def test_degenerate_sides_give_the_rules_messages(seed):
    """Singular noise, vague and clamped sides: a clamped side's element (an infinite precision) has no
    canonical form, so that node, and those its point mass reaches, run by their rules between scans."""
    rng = np.random.default_rng(300 + seed)
    g = caterpillar(rng, 60, 1 + seed % 2, degenerate=True)
    post = same_runs(g)
    scanned = units(post)
    assert scanned and all(grp.batched for grp in scanned)  # the clamp's node by its rule, the rest scanned
    assert any("without an element" in grp.reason for grp in scanned)
    if seed < 2:
        ref = DenseModel(g)
        ref.solve()
        for e in ("x0", "x30", "x60"):
            m, (mr, Vr) = post.marginal(e), ref.marginal(e)
            scale = 1.0 + np.abs(Vr).max() + np.abs(mr).max()
            assert np.abs(m.mean - mr).max() <= RTOL * scale and np.abs(m.cov - Vr).max() <= RTOL * scale


def test_a_path_through_the_first_node_scans_both_sides_of_it():
    """The first node added sits in the middle of the chain: the search starts there, and the chain's two
    halves are two paths."""
    g = fg.Graph("middle first")
    g.observe("x40", [0.5], [[1.0]], name="mid")
    for k in range(80):
        g.source(f"w{k}", [0.0], [[0.3]], name=f"w{k}")
        g.addition(f"x{k + 1}", f"x{k}", f"w{k}", name=f"plus{k}")
    g.source("x0", [0.0], [[1.0]], name="prior")
    post = same_runs(g)
    assert len(units(post)) >= 2 and all(grp.batched for grp in units(post))
    assert post.plan.levels < 12


def test_messages_with_batch_axes_run_one_by_one():
    """A prior with a batch of three means: the messages along the path carry the batch axis, which the
    scans' arrays do not hold."""
    rng = np.random.default_rng(13)
    g = fg.Graph("batched walk")
    g.source("x0", rng.standard_normal((3, 1)), [[1.0]], name="prior")
    for k in range(40):
        g.source(f"w{k}", [0.0], [[0.3]], name=f"w{k}")
        g.addition(f"x{k + 1}", f"x{k}", f"w{k}", name=f"plus{k}")
    g.observe("x40", [1.0], [[0.5]], name="end")
    post = same_runs(g)
    forward = [grp for grp in units(post) if grp.interface == "forward"]
    assert forward and not forward[0].batched and "batch axes" in forward[0].reason


def test_a_side_with_batch_axes_runs_one_by_one():
    """An observation in the middle with a batch of two values: its node has no element, and the batch
    axis it passes on reaches the rest of the path."""
    rng = np.random.default_rng(14)
    g = fg.Graph("batched side")
    g.source("x0", [0.0], [[1.0]], name="prior")
    for k in range(40):
        g.source(f"w{k}", [0.0], [[0.3]], name=f"w{k}")
        g.addition(f"z{k}", f"x{k}", f"w{k}", name=f"plus{k}")
        g.equality(f"z{k}", f"x{k + 1}", f"o{k}", name=f"eq{k}")
        g.observe(f"o{k}", rng.standard_normal((2, 1)) if k == 20 else rng.standard_normal(1), [[0.5]], name=f"y{k}")
    post = same_runs(g)
    assert any(not grp.batched and "batch axes" in grp.reason for grp in units(post))


def test_a_schedule_with_dual_backward_messages_runs_in_levels():
    """Dual messages carry a reference to the forward message on their edge: no path units."""
    rng = np.random.default_rng(12)
    post = same_runs(caterpillar(rng, 60, 2), backward="dual")
    assert not units(post)


def test_a_schedule_of_the_last_edge_alone_scans_the_forward_messages():
    rng = np.random.default_rng(8)
    g = caterpillar(rng, 80, 2)
    post = same_runs(g, targets=["x80"])
    assert [grp.interface for grp in units(post)] == ["forward"] and units(post)[0].batched


def test_boundary_messages_and_a_user_node_on_the_path():
    """A user node (``out = c in``, rules of its own) on the path and a boundary message entering the
    first edge."""
    from tests.fgraph.test_user_node import Scale

    rng = np.random.default_rng(9)
    g = fg.Graph("user path")
    for k in range(50):
        g.add(Scale(0.9 + 0.1 * rng.random()), f"s{k}", f"x{k}", name=f"c{k}")
        g.source(f"w{k}", [0.0], [[0.2]], name=f"w{k}")
        g.addition(f"x{k + 1}", f"s{k}", f"w{k}", name=f"plus{k}")
    g.observe("x50", [1.0], [[0.5]], name="end")
    post = same_runs(g, boundary={"x0": fg.Gaussian.moments([0.3], [[2.0]])})
    assert units(post) and all(grp.batched for grp in units(post))


def test_a_user_rule_that_does_not_broadcast_on_the_path_is_detected():
    """``out = c in`` whose rules read ``c`` as its first entry: stacked, every node would scale by the first
    node's ``c``, and the messages recomputed by the same stacked rules would agree with the scan. The
    element check sees it: those nodes run by their rules between the scans of the sums."""
    from tests.fgraph.test_plan import FirstScale

    g = fg.Graph("non-broadcasting path")
    g.source("x0", [0.0], [[1.0]], name="prior")
    for k in range(40):
        g.add(FirstScale(0.5 + 0.02 * k), f"s{k}", f"x{k}", name=f"c{k}")
        g.source(f"w{k}", [0.0], [[0.2]], name=f"w{k}")
        g.addition(f"x{k + 1}", f"s{k}", f"w{k}", name=f"plus{k}")
    g.observe("x40", [1.0], [[0.5]], name="end")
    post = same_runs(g)
    assert units(post) and all("40 nodes without an element" in grp.reason and "does not broadcast" in grp.reason
                               for grp in units(post))


def test_composites_by_the_inside_rule_run_by_their_rules_between_scans():
    """A user composite without shortcut rules (its rule runs its inside graph) is not stacked: stacked,
    its messages missed their rules by up to 1.6 of their scale."""
    from tests.fgraph.randgraph import Noisy

    rng = np.random.default_rng(15)
    g = fg.Graph("noisy path")
    g.source("x0", [0.0, 0.0], np.eye(2), name="prior")
    for k in range(40):
        if k % 3 == 0:
            g.add(Noisy(0.9 * np.eye(2) + 0.1 * rng.standard_normal((2, 2)), _spd(rng, 2, 0.1)), f"x{k + 1}",
                  f"x{k}", name=f"nz{k}")
        else:
            g.source(f"w{k}", [0.0, 0.0], _spd(rng, 2, 0.3), name=f"w{k}")
            g.addition(f"x{k + 1}", f"x{k}", f"w{k}", name=f"plus{k}")
    g.observe("x40", [1.0, 0.0], np.eye(2), name="end")
    post = same_runs(g)
    assert units(post) and all(grp.batched and "inside graphs" in grp.reason for grp in units(post))


def test_short_paths_run_in_levels_by_default(monkeypatch):
    """Under the default threshold a path of 60 nodes stays in the levels, one of 300 is scanned."""
    monkeypatch.undo()
    assert paths.MIN_PATH > 60
    short = same_runs(caterpillar(np.random.default_rng(16), 60, 1))
    assert not units(short)
    long = same_runs(caterpillar(np.random.default_rng(16), 300, 1))
    assert units(long) and all(grp.batched for grp in units(long))


def test_the_path_splits_where_the_dimension_changes():
    rng = np.random.default_rng(7)
    g = caterpillar(rng, 90, 2, grow_at=40)
    post = same_runs(g)
    dims = sorted({len(post.messages[(g.edges[e].ends[0][0], g.edges[e].ends[0][1])].native()[0])
                   for e in g.edges if e.startswith("x")})
    assert dims == [2, 3]
    assert len(units(post)) == 4 and all(grp.batched for grp in units(post))


def test_a_path_without_a_proper_head_runs_one_by_one_and_says_why():
    """A walk with no prior, its first sum the tree's first node: every forward message on the path is
    vague, with no moment form for the prefix scan."""
    g = fg.Graph("no prior")
    for k in range(40):
        g.addition(f"x{k + 1}", f"x{k}", f"w{k}", name=f"plus{k}")
        g.source(f"w{k}", [0.0], [[0.5]], name=f"w{k}")
    g.observe("x40", [1.0], [[1.0]], name="end")
    post = same_runs(g)
    forward = [grp for grp in units(post) if grp.interface == "forward"]
    assert forward and not forward[0].batched and "moments form" in forward[0].reason


def test_scanned_messages_that_miss_their_rules_are_recomputed_one_by_one(monkeypatch):
    monkeypatch.setattr(path_runs, "TOLERANCE", -1.0)  # every scan misses
    rng = np.random.default_rng(5)
    post = same_runs(caterpillar(rng, 60, 2))
    assert units(post) and all(not grp.batched and "missed their own rules" in grp.reason for grp in units(post))


def test_a_hard_walk_is_exact_or_recomputed():
    """Near-singular observations (variance 1e-12) beside unit process noise over 2,000 steps: whatever the
    scan does, the messages are the rules'."""
    g = fg.Graph("hard walk")
    rng = np.random.default_rng(11)
    g.source("x0", [0.0, 0.0], np.eye(2), name="prior")
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    for t in range(2000):
        g.measurement([[1.0, 0.0]], f"xf{t}", f"x{t}", f"yb{t}", name=f"m{t}")
        g.observe(f"yb{t}", rng.standard_normal(1), [[1e-12]], name=f"y{t}")
        g.matmul(A, f"xa{t}", f"xf{t}", name=f"A{t}")
        g.source(f"w{t}", [0.0, 0.0], np.eye(2), name=f"w{t}")
        g.addition(f"x{t + 1}", f"xa{t}", f"w{t}", name=f"plus{t}")
    same_runs(g)
