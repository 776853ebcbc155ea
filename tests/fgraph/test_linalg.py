"""The batched linear-algebra helpers against numpy's own broadcasting."""

from __future__ import annotations

import numpy as np
import pytest

from fgraph import linalg as la
from fgraph.exceptions import NumericalError

SHAPES = [  # (matrix batch, vector batch): the vector varies where the matrix does not, and the reverse
    ((60,), (21, 60)),
    ((), (3,)),
    ((4, 1), (3, 4, 2)),
    ((3, 1), (3, 7)),
    ((7, 1), (1, 6)),
    ((2,), ()),
    ((2,), (2,)),
    ((5, 1, 3), (2, 1, 4, 1)),
]


@pytest.mark.parametrize("abatch, xbatch", SHAPES)
def test_mv_and_solve_vec_match_numpy_broadcasting(abatch, xbatch):
    rng = np.random.default_rng(len(abatch) * 10 + len(xbatch))
    a = rng.standard_normal(abatch + (4, 4)) + 4.0 * np.eye(4)
    x = rng.standard_normal(xbatch + (4,))
    want_mv = (a @ x[..., None])[..., 0]
    want_solve = np.linalg.solve(a, np.broadcast_to(x, np.broadcast_shapes(abatch, xbatch) + (4,))[..., None])[..., 0]
    got_mv = la.mv(a, x)
    got_solve = la.solve_vec(a, x)
    assert got_mv.shape == want_mv.shape and got_solve.shape == want_solve.shape
    np.testing.assert_allclose(got_mv, want_mv, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got_solve, want_solve, rtol=1e-10, atol=1e-12)


def test_solve_vec_names_the_singular_matrix_when_folded():
    a = np.zeros((3, 2, 2))
    x = np.ones((5, 3, 2))
    with pytest.raises(NumericalError, match="gain matrix"):
        la.solve_vec(a, x, "gain matrix")


@pytest.mark.parametrize("n", [1, 2])
def test_many_small_cholesky_factors_equal_lapack_and_refuse_the_same_matrices(n):
    """chol of many 1 x 1 or 2 x 2 matrices takes a closed form; the factors are LAPACK's to round-off and
    a matrix LAPACK (or the pivot test) refuses is refused with the same error."""
    rng = np.random.default_rng(n)
    M = rng.standard_normal((70, 3, n, n))
    W = M @ np.swapaxes(M, -1, -2) + 0.05 * np.eye(n)
    np.testing.assert_allclose(la.chol(W), np.linalg.cholesky(W), rtol=1e-13, atol=1e-15)
    bad = W.copy()
    bad[5, 1] = -np.eye(n) if n == 1 else [[1.0, 2.0], [2.0, 1.0]]  # indefinite
    with pytest.raises(NumericalError, match="not positive definite"):
        la.chol(bad)
    tiny = W.copy()
    if n == 2:  # a pivot lost to round-off relative to its diagonal entry
        tiny[9, 2] = [[1.0, 1.0], [1.0, 1.0 + 1e-14]]
        with pytest.raises(NumericalError, match="singular within round-off"):
            la.chol(tiny)
    else:  # a tiny but exact 1 x 1 entry is definite (the test is relative to the entry itself)
        tiny[9, 2] = [[1e-300]]
        np.testing.assert_allclose(la.chol(tiny)[9, 2], [[1e-150]])


@pytest.mark.parametrize("A_shape, W_shape", [((1000, 2, 3), (60, 1000, 2, 2)), ((3, 20, 25), (60, 3, 20, 20)),
                                              ((2, 3), (5, 2, 2)), ((7, 3, 1), (7, 3, 3))])
def test_congruence_equals_the_matrix_products(A_shape, W_shape):
    """``A' W A`` by einsum (tiny blocks over many matrices) or matmul, broadcast alike."""
    rng = np.random.default_rng(sum(W_shape))
    A, W = rng.standard_normal(A_shape), rng.standard_normal(W_shape)
    ref = np.swapaxes(A, -1, -2) @ W @ A
    got = la.congruence(A, W)
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
