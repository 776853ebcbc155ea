"""A compiled sequence of message updates: levels, statuses from values, stacked nodes, the store."""

import numpy as np
import pytest

import fgraph as fg
from fgraph.inference.batched import levels_of, stacked_node
from fgraph.inference.store import FORMS, STATUSES, MessageStore, statuses


def _sequential(writes, reads, start):
    """Run the updates one after another on symbolic values; what each update read, and the end state."""
    val, seen = dict(start), []
    for k, (w, rs) in enumerate(zip(writes, reads)):
        got = tuple(val[r] for r in rs)
        seen.append(got)
        val[w] = (k, got)
    return seen, val


def _by_levels(writes, reads, start, levels):
    """Run level by level, each level reading all its inputs before writing."""
    val, seen = dict(start), [None] * len(writes)
    for level in range(max(levels) + 1):
        steps = [k for k, lv in enumerate(levels) if lv == level]
        for k in steps:
            seen[k] = tuple(val[r] for r in reads[k])
        for k in steps:
            val[writes[k]] = (k, seen[k])
    return seen, val


@pytest.mark.parametrize("seed", range(40))
def test_levels_give_the_results_of_the_sequence(seed):
    rng = np.random.default_rng(seed)
    slots = int(rng.integers(2, 7))
    n = int(rng.integers(1, 30))
    writes = [int(rng.integers(slots)) for _ in range(n)]
    reads = [[int(r) for r in rng.choice(slots, size=int(rng.integers(0, slots)), replace=False) if r != w]
             for w in writes]
    start = {s: ("start", s) for s in range(slots)}
    levels = levels_of(writes, reads)
    assert _by_levels(writes, reads, start, levels) == _sequential(writes, reads, start)


def test_levels_of_a_chain_and_of_independent_updates():
    # 0 <- 1 <- 2 <- 3: each reads the one before; then four updates that read nothing
    assert levels_of([1, 2, 3], [[0], [1], [2]]) == [0, 1, 2]
    assert levels_of([0, 1, 2, 3], [[], [], [], []]) == [0, 0, 0, 0]
    # a write after a read of the old value may share the reader's level (reads come first), not precede it
    assert levels_of([1, 0], [[0], []]) == [0, 0]
    assert levels_of([1, 2, 0], [[], [1], []]) == [0, 1, 0]
    assert levels_of([1, 2, 0, 0], [[], [1, 0], [], []]) == [0, 1, 1, 2]


@pytest.mark.parametrize("mat, status", [
    (np.zeros((2, 2)), "zero"),
    (np.eye(2), "definite"),
    (np.diag([1.0, 1e-12]), "definite"),  # badly scaled but well conditioned once scaled
    (np.array([[1.0, 1.0], [1.0, 1.0]]), "singular"),
    (np.array([[1.0, 1 - 1e-7], [1 - 1e-7, 1.0]]), "singular"),  # ill conditioned: converting it loses digits
    (np.array([[2.0]]), "definite"),
    (np.array([[-1e-17]]), "singular"),
    (np.diag([1.0, 0.0]), "singular"),
])
def test_statuses_from_values(mat, status):
    assert STATUSES[statuses(mat[None])[0]] == status
    stacked = statuses(np.stack([mat, np.eye(len(mat)), np.zeros_like(mat)]))
    assert [STATUSES[s] for s in stacked] == [status, "definite", "zero"]


def test_statuses_over_batch_axes_take_the_least_definite():
    mats = np.stack([np.stack([np.eye(2), np.eye(2)]), np.stack([np.eye(2), np.zeros((2, 2))])])
    assert [STATUSES[s] for s in statuses(mats)] == ["definite", "singular"]


def test_stacked_nodes():
    a = fg.MatMul(np.eye(2))
    b = fg.MatMul(2 * np.eye(2))
    s = stacked_node([a, b])
    assert s is not a and s.A.shape == (2, 2, 2) and np.array_equal(s.A[1], b.A)
    e1, e2 = fg.Equality(3), fg.Equality(3)
    e1.name, e2.name = "one", "two"
    assert stacked_node([e1, e2]) is e1  # nothing differs but names: the node itself
    assert stacked_node([fg.MatMul(np.eye(2)), fg.MatMul(np.ones((2, 3)))]) is None  # shapes differ
    assert stacked_node([fg.MatMul(np.ones((3, 2, 2))), fg.MatMul(np.ones((3, 2, 2)))]) is None  # batch axes
    o1, o2 = fg.Observation([1.0], [[2.0]]), fg.Observation([3.0], [[4.0]])
    s = stacked_node([o1, o2])
    assert s.message.batch_shape == (2,) and np.array_equal(s.message.cov[:, 0, 0], [2.0, 4.0])
    m1, m2 = fg.MeasurementBlock(np.eye(2)), fg.MeasurementBlock(np.eye(2))
    assert stacked_node([m1, m2]) is None  # composites run their insides


def test_store_round_trip_and_widening():
    st = MessageStore([2, 1, 2])
    assert [st.form(s) for s in range(3)] == ["canonical"] * 3
    msg = fg.Gaussian("moments", np.array([[1.0, 2.0], [3.0, 4.0]]), np.stack([np.eye(2), np.zeros((2, 2))]))
    st.put(np.array([0, 2]), msg, 7)
    assert [STATUSES[c % 3] for c in st.code] == ["definite", "zero", "zero"]
    assert st.code[0] // 3 == FORMS.index("moments") and list(st.stamp) == [7, 0, 7]
    st.put(np.array([0, 2]), msg, 9)  # the same values: no change
    assert list(st.stamp) == [7, 0, 7]
    np.testing.assert_array_equal(st.gather(np.array([2, 0])).mean, [[3.0, 4.0], [1.0, 2.0]])
    batched = fg.Gaussian("canonical", np.ones((1, 3, 1)), np.ones((1, 3, 1, 1)))
    st.put(np.array([1]), batched, 10)
    assert st.batch_shape == (3,)
    np.testing.assert_array_equal(st.message(0).mean, [[1.0, 2.0]] * 3)  # the others broadcast
