"""Property tests: on random cycle-free graphs, every marginal and the log evidence equal the dense answer.

Each graph has 2 to 30 factors of every node type (equality of any degree, sums, differences, matrices of
every shape, sources, observations, the built-in composites and a user composite), edge dimensions 1 to 5,
point-mass and vague priors and clamps mixed in. The reference conditions the dense joint Gaussian directly
(``tests/dense.py``, KKT system). Graphs whose exact posterior is improper must be refused by name; a
message that has no Gaussian form at all (a delta that is also flat, e.g. a clamp pulled back through a wide
matrix) is refused by the scheduler — checked against the dense representability test — and ``fg.infer``
then solves the graph exactly. At least 300 well-posed graphs are compared in every run, none refused.
"""

import re

import numpy as np
import pytest

import fgraph as fg
from tests.dense import DenseModel
from tests.fgraph.randgraph import random_tree

RTOL = 1e-8
CHUNKS = 4
PER_CHUNK = 80  # graphs compared per chunk: 4 x 80 = 320 per run
MODES = {
    "canonical": dict(),
    "dual": dict(backward="dual"),
    "prefer-moments": dict(prefer="moments"),
    "prefer-canonical": dict(prefer="canonical"),
}


def _subtree(g, node, iface):
    seen, stack = {node}, [node]
    while stack:
        n = stack.pop()
        for i in g.conn[n]:
            if n == node and i == iface:
                continue
            other = g.other_end(n, i)
            if other and other[0] not in seen:
                seen.add(other[0])
                stack.append(other[0])
    return seen


def _refused_correctly(g, exc) -> bool:
    """A RuleNotFoundError is right only for a message without any Gaussian form."""
    m = re.search(r"out of node '([^']+)' \([^)]+\) through interface '([^']+)'", str(exc))
    node, iface = m.groups()
    if node not in g.nodes:  # raised inside a composite: judge the composite's message instead
        return False
    return not DenseModel(g, nodes=_subtree(g, node, iface)).representable(g.conn[node][iface])


def _compare(g, ref, post, mode):
    worst = 0.0
    for e in g.edges:
        m = post.marginal(e)
        mr, Vr = ref.marginal(e)
        scale = 1.0 + np.max(np.abs(Vr)) + np.max(np.abs(mr))
        worst = max(worst, np.max(np.abs(m.mean - mr)) / scale, np.max(np.abs(m.cov - Vr)) / scale)
    try:
        le = float(post.log_evidence)
    except fg.ScheduleError:
        assert mode == "dual", "the evidence must be available outside dual mode"
    else:
        worst = max(worst, abs(le - ref.logZ) / (1.0 + abs(ref.logZ)))
    return worst


def proper_random_trees(first_seed: int):
    """``(seed, graph, dense reference)`` of random cycle-free graphs (``tests/fgraph/randgraph.py``) from
    the seeds after ``first_seed`` whose dense posterior is proper, without end."""
    seed = first_seed
    while True:
        seed += 1
        rng = np.random.default_rng(seed)
        g = random_tree(rng, int(rng.integers(2, 31)))
        ref = DenseModel(g)
        try:
            ref.solve()
        except (ValueError, np.linalg.LinAlgError):
            continue  # improper or contradictory: no exact answer to compare with
        yield seed, g, ref


@pytest.mark.parametrize("chunk", range(CHUNKS))
def test_random_trees_match_dense_reference_and_none_is_refused(chunk):
    """Every well-posed tree gets its exact posterior from fg.infer under every schedule option: by message
    passing, or, where a message has no Gaussian form (checked against the dense representability test), by
    the exact method with the reason recorded."""
    compared, by_exact = 0, 0
    failures = []
    for seed, g, ref in proper_random_trees(chunk * 100000):
        if compared >= PER_CHUNK:
            break
        posts = {mode: fg.infer(g, **opts) for mode, opts in MODES.items()}
        reasons = {mode: getattr(post, "reason", None) for mode, post in posts.items()}
        for mode, reason in reasons.items():
            if reason is None:
                continue
            by_exact += 1
            try:
                fg.run(g, fg.schedule(g, **MODES[mode]))
            except fg.RuleNotFoundError as refused:
                assert "no Gaussian form" in reason
                assert _refused_correctly(g, refused), f"seed {seed}: fell back on a representable message"
            except fg.NumericalError:
                assert "cannot form" in reason
            else:
                raise AssertionError(f"seed {seed}: fell back though message passing runs")
        for mode, post in posts.items():
            err = _compare(g, ref, post, mode)
            if err > RTOL:
                failures.append((seed, mode, err))
        compared += 1
    assert not failures, f"marginals or evidence differ from the dense reference: {failures}"
    assert by_exact > 0, "the degenerate mixes must include messages without a Gaussian form"


def test_ill_posed_random_trees_are_refused_with_the_reason():
    """A tree whose dense posterior is improper or contradictory is refused by name: by fg.infer, or when its
    marginals or evidence are read — never answered with numbers."""
    refused, seed = 0, 700000
    while refused < 30:
        seed += 1
        rng = np.random.default_rng(seed)
        g = random_tree(rng, int(rng.integers(2, 31)))
        try:
            DenseModel(g).solve()
            continue
        except (ValueError, np.linalg.LinAlgError):
            pass
        with pytest.raises(fg.NumericalError) as bad:
            post = fg.infer(g)
            for e in g.edges:
                post.marginal(e)
            post.log_evidence
        assert re.search(r"improper|contradict|diverge|repeat", str(bad.value)), f"seed {seed}: {bad.value}"
        refused += 1


def test_marginals_do_not_depend_on_the_order_of_a_partial_schedule():
    rng = np.random.default_rng(7)
    checked, seed = 0, 500
    while checked < 40:
        seed += 1
        g = random_tree(np.random.default_rng(seed), 12, degenerate=False)
        try:
            DenseModel(g).solve()
        except (ValueError, np.linalg.LinAlgError):
            continue  # improper: nothing to compare
        try:
            full = fg.schedule(g)
        except fg.RuleNotFoundError as exc:
            assert _refused_correctly(g, exc), f"seed {seed}: refused a representable message: {exc}"
            continue
        msgs = full.messages()
        # a random valid order of a random subset: keep the dependency order of the derived schedule
        pick = sorted(rng.choice(len(msgs), size=len(msgs) // 2, replace=False))
        partial = [msgs[k] for k in pick][::-1]
        try:
            s = fg.schedule(g, partial=partial)
        except fg.ScheduleError:
            partial = partial[::-1]
            s = fg.schedule(g, partial=partial)
        a, b = fg.run(g, full), fg.run(g, s)
        for e in g.edges:
            np.testing.assert_allclose(a.marginal(e).mean, b.marginal(e).mean, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(a.marginal(e).cov, b.marginal(e).cov, rtol=1e-9, atol=1e-12)
        checked += 1
    assert checked == 40


def test_batched_messages_match_unbatched_runs():
    rng = np.random.default_rng(11)
    B, n = 5, 3
    means = rng.standard_normal((B, n))
    A = rng.standard_normal((B, 2, n))
    obs = rng.standard_normal((B, 2))

    def build(m, a, y):
        g = fg.Graph()
        g.source("x", m, np.eye(n), name="prior")
        g.measurement(a, "xf", "x", "yb", name="meas")
        g.observe("yb", y, 0.5 * np.eye(2), name="y")
        g.matmul(np.eye(n) * 0.8, "x1", "xf", name="F")
        g.observe("x1", np.zeros(n), np.eye(n), name="y1")
        return g

    batched = fg.infer(build(means, A, obs))
    for b in range(B):
        single = fg.infer(build(means[b], A[b], obs[b]))
        for e in ["x", "xf", "x1", "yb"]:
            np.testing.assert_allclose(batched.marginal(e).mean[b], single.marginal(e).mean, rtol=1e-12)
            np.testing.assert_allclose(batched.marginal(e).cov[b], single.marginal(e).cov, rtol=1e-12)
        np.testing.assert_allclose(batched.log_evidence[b], single.log_evidence, rtol=1e-12)
