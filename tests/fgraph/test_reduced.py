"""Claims: the reduced path of the exact method (relations substituted, a positive definite precision,
marginals by selected inversion) gives the dense answer on the graphs it takes — grids, random trees and
random loopy graphs — to ``TOL``; it declines, and the saddle-point system answers, where a term is a point
mass or a relation defines no edge; the selected inverse equals the dense inverse on its pattern."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

import fgraph as fg
from fgraph.inference.reduced import selected_inverse
from tests.dense import DenseModel
from tests.fgraph.randgraph import random_tree
from tests.fgraph.test_exact import _worst, grid

TOL = 1e-9


def _grid_graph(n, seed=0):
    """The grid of examples/loopy.py: cells observed, neighbours' differences observed to be 0."""
    rng = np.random.default_rng(seed)
    g = fg.Graph(f"grid {n}")
    for i in range(n):
        for j in range(n):
            g.observe(f"x{i}_{j}", [rng.standard_normal()], [[0.3]], name=f"y{i}_{j}")
    for i in range(n):
        for j in range(n):
            for di, dj in ((0, 1), (1, 0)):
                if i + di < n and j + dj < n:
                    d = f"d{i}_{j}_{di}{dj}"
                    g.subtraction(d, f"x{i}_{j}", f"x{i + di}_{j + dj}")
                    g.observe(d, [0.0], [[0.3]])
    return g


@pytest.mark.parametrize("n", [3, 8])
def test_a_grid_takes_the_reduced_path_and_equals_dense_conditioning(n):
    g = _grid_graph(n)
    post = fg.infer(g, method="exact")
    assert post.method == "reduced"
    ref = DenseModel(g)
    ref.solve()
    assert _worst(g, post, ref) < TOL
    # a joint of two neighbours and of a cell with a difference it defines
    for edges in (["x0_0", "x0_1"], ["x1_1", "d1_1_01"]):
        np.testing.assert_allclose(post.joint(edges).cov, ref.joint(edges)[1], atol=TOL)


def test_random_trees_and_loopy_graphs_on_either_path_equal_dense_conditioning():
    taken, compared, seed = 0, 0, 0
    while compared < 80:
        seed += 1
        rng = np.random.default_rng(seed)
        g = random_tree(rng, int(rng.integers(2, 20)), degenerate=seed % 3 == 0)
        ref = DenseModel(g)
        try:
            ref.solve()
        except (ValueError, np.linalg.LinAlgError):
            continue
        post = fg.infer(g, method="exact")
        assert _worst(g, post, ref) < TOL, f"seed {seed} ({post.method})"
        taken += post.method == "reduced"
        compared += 1
    for n in (2, 4):
        g = grid(n)
        ref = DenseModel(g)
        ref.solve()
        post = fg.infer(g, method="exact")
        assert _worst(g, post, ref) < TOL
    assert taken >= 10  # the sample exercises the reduced path


def test_a_point_mass_declines_the_reduced_path():
    g = fg.Graph("clamped")
    g.source("x", np.zeros(2), np.eye(2), name="prior")
    g.matmul([[1.0, 1.0]], "y", "x", name="sum")
    g.clamp("y", [1.0], name="y=1")
    assert fg.infer(g, method="exact").method == "saddle"
    g2 = fg.Graph("observed")
    g2.source("x", np.zeros(2), np.eye(2), name="prior")
    g2.matmul([[1.0, 1.0]], "y", "x", name="sum")
    g2.observe("y", [1.0], [[0.5]], name="y")
    assert fg.infer(g2, method="exact").method == "reduced"


def test_the_selected_inverse_equals_the_dense_inverse_on_its_pattern():
    rng = np.random.default_rng(0)
    n = 60
    A = sp.random(n, n, density=0.05, random_state=1)
    A = (A @ A.T + sp.identity(n) * 2.0).tocsc()
    lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    assert np.array_equal(lu.perm_r, lu.perm_c)
    keys, Z, zd = selected_inverse(lu)
    P = np.asarray(lu.perm_c)
    inv = np.linalg.solve(A.toarray(), np.eye(n))
    Pinv = np.empty((n, n))
    Pinv[np.ix_(P, P)] = inv  # inverse in the permuted order
    np.testing.assert_allclose(zd, np.diag(Pinv), rtol=1e-12)
    col, row = keys // n, keys % n
    np.testing.assert_allclose(Z, Pinv[row, col], rtol=1e-10, atol=1e-14)
    assert len(keys) and rng is not None
