"""Claims: the exact method equals the dense reference of :mod:`tests.dense` to ``TOL`` on every well-posed
random tree and random loopy graph mixing all node types, and refuses the ill-posed ones with the reason,
however its systems are factored — densely by LAPACK (small systems), sparsely by SuperLU (forced here with
``DENSE_FACTOR_LIMIT = 0``) with the selected inversion compiled by numba or run by numpy; a 30 x 30 grid
equals its precision matrix built directly and solved densely, marginals and log evidence; a structurally
singular system never reaches SuperLU (which can crash the process on one)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import scipy.sparse as sp

import fgraph as fg
from fgraph.inference import exact as exact_module
from fgraph.inference import factorize, takahashi
from tests.dense import DenseModel
from tests.fgraph.randgraph import random_loopy, random_tree
from tests.fgraph.test_exact import _worst

TOL = 1e-9
SOLVERS = ["lapack", "superlu-numba", "superlu-numpy"]
REFUSALS = "improper on the edges|contradicting constraints|is not proper"


@pytest.fixture(params=SOLVERS)
def solver(request, monkeypatch):
    """How the exact method factors its systems: densely, or sparsely with either selected inversion."""
    if request.param != "lapack":
        monkeypatch.setattr(factorize, "DENSE_FACTOR_LIMIT", 0)
    if request.param == "superlu-numpy":
        monkeypatch.setattr(takahashi, "HAVE_NUMBA", False)
    elif request.param == "superlu-numba" and not takahashi.HAVE_NUMBA:
        pytest.skip("numba is not installed (the fast extra)")
    return request.param


def _check_against_dense(g, label) -> str:
    """``"reduced"`` or ``"saddle"`` (compared, solved by that system), ``"refused"`` (both refuse) or
    ``"redundant"`` (the reference cannot tell)."""
    ref = DenseModel(g)
    try:
        ref.solve()
    except (ValueError, np.linalg.LinAlgError) as err:
        if "redundant" in str(err):
            # repeated constraints: the reference refuses them all, the exact method drops the repeats (and
            # refuses contradicting ones, or an improper posterior)
            try:
                fg.infer(g, method="exact")
            except fg.NumericalError as exc:
                assert re.search(REFUSALS, str(exc)), label
            return "redundant"
        with pytest.raises(fg.NumericalError, match=REFUSALS):
            fg.infer(g, method="exact")
        return "refused"
    post = fg.infer(g, method="exact")
    assert _worst(g, post, ref) < TOL, f"{label} ({post.method})"
    return post.method


def test_random_trees_equal_the_dense_reference_or_are_refused_with_the_reason(solver):
    """The 400 random trees of seeds 1..400 in one process (ill-posed ones among them: SuperLU once crashed
    the process on one)."""
    seen = {"reduced": 0, "saddle": 0, "refused": 0, "redundant": 0}
    for seed in range(1, 401):
        rng = np.random.default_rng(seed)
        g = random_tree(rng, int(rng.integers(2, 31)))
        seen[_check_against_dense(g, f"seed {seed}")] += 1
    assert seen["reduced"] + seen["saddle"] > 200 and seen["refused"] > 80 and seen["reduced"] > 10


def test_random_loopy_graphs_equal_the_dense_reference_or_are_refused_with_the_reason(solver):
    seen = {"reduced": 0, "saddle": 0, "refused": 0, "redundant": 0}
    cycles = 0
    for seed in range(1, 121):
        rng = np.random.default_rng(seed)
        g = random_loopy(rng, int(rng.integers(4, 25)), loops=int(rng.integers(1, 4)), degenerate=seed % 3 == 0)
        cycles += g.has_cycle
        seen[_check_against_dense(g, f"seed {seed}")] += 1
    # (their chains of relations, u = M a then d = u - b, take the saddle-point system: the reduced one
    # substitutes one relation deep; grids and trees exercise it)
    assert seen["saddle"] > 60 and seen["refused"] > 10 and cycles > 100


def _grid(n: int, seed: int = 0, clamp: bool = False):
    """Denoising an n x n field: each cell observed, each neighbour difference observed to be 0."""
    rng = np.random.default_rng(seed)
    y = rng.standard_normal((n, n))
    g = fg.Graph(f"grid {n}")
    for i in range(n):
        for j in range(n):
            g.observe(f"x{i}_{j}", [y[i, j]], [[OBS_VAR]], name=f"y{i}_{j}")
    pairs = [((i, j), (i + di, j + dj)) for i in range(n) for j in range(n) for di, dj in ((0, 1), (1, 0))
             if i + di < n and j + dj < n]
    for (i, j), (k, l) in pairs:
        d = f"d{i}_{j}_{k}_{l}"
        g.subtraction(d, f"x{i}_{j}", f"x{k}_{l}")
        g.observe(d, [0.0], [[SMOOTH_VAR]])
    if clamp:
        g.clamp("x0_0", [0.5], name="clamp")
    return g, y, pairs


OBS_VAR, SMOOTH_VAR = 0.3, 0.5


def _grid_reference(n, y, pairs):
    """Means, variances and log evidence of the grid from its precision built here, solved densely."""
    N = n * n
    J = np.eye(N) / OBS_VAR
    for (i, j), (k, l) in pairs:
        a, b = i * n + j, k * n + l
        J[a, a] += 1 / SMOOTH_VAR
        J[b, b] += 1 / SMOOTH_VAR
        J[a, b] -= 1 / SMOOTH_VAR
        J[b, a] -= 1 / SMOOTH_VAR
    h = y.reshape(-1) / OBS_VAR
    cov = np.linalg.solve(J, np.eye(N))
    mean = cov @ h
    c = -0.5 * h @ y.reshape(-1) - 0.5 * N * np.log(2 * np.pi * OBS_VAR) - 0.5 * len(pairs) * np.log(2 * np.pi * SMOOTH_VAR)
    logZ = c + 0.5 * N * np.log(2 * np.pi) - 0.5 * np.linalg.slogdet(J)[1] + 0.5 * h @ mean
    return mean, np.diag(cov), logZ


@pytest.mark.parametrize("recurrence", ["numba", "numpy"])
def test_a_30_by_30_grid_equals_its_precision_solved_densely(recurrence, monkeypatch):
    if recurrence == "numpy":
        monkeypatch.setattr(takahashi, "HAVE_NUMBA", False)
    elif not takahashi.HAVE_NUMBA:
        pytest.skip("numba is not installed (the fast extra)")
    n = 30
    g, y, pairs = _grid(n)
    mean, var, logZ = _grid_reference(n, y, pairs)
    cells = [f"x{i}_{j}" for i in range(n) for j in range(n)]
    post = fg.infer(g, cells, method="exact")
    assert post.method == "reduced"  # 900 unknowns: SuperLU and the selected inversion
    got = post.marginals(cells)
    scale = 1.0 + np.abs(mean).max()
    assert np.abs(got.mean[:, 0] - mean).max() < TOL * scale
    assert np.abs(got.cov[:, 0, 0] - var).max() < TOL
    assert abs(post.log_evidence - logZ) < TOL * (1 + abs(logZ))
    # a cell's joint with its neighbour: off the diagonal, on the factor's pattern
    J = post.joint(["x3_4", "x3_5"]).cov
    ref = np.linalg.solve(_precision(n, pairs), np.eye(n * n))[np.ix_([3 * n + 4, 3 * n + 5], [3 * n + 4, 3 * n + 5])]
    np.testing.assert_allclose(J, ref, atol=TOL)


def _precision(n, pairs):
    D = np.zeros((len(pairs), n * n))
    for r, ((i, j), (k, l)) in enumerate(pairs):
        D[r, i * n + j], D[r, k * n + l] = 1.0, -1.0
    return np.eye(n * n) / OBS_VAR + D.T @ D / SMOOTH_VAR


@pytest.mark.parametrize("n, clamp, system", [(8, False, "reduced"), (12, False, "reduced"), (10, True, "reduced"),
                                             (10, True, "saddle")])
def test_grids_equal_the_dense_reference(n, clamp, system, solver, monkeypatch):
    """The reduced system (a clamp, a point mass, conditioned on in it) and the saddle-point system (where
    the reduced one is refused) on grids, every edge (the differences the reduced system substitutes too)
    and the log evidence."""
    g, _, _ = _grid(n, seed=n, clamp=clamp)
    ref = DenseModel(g)
    ref.solve()
    if system == "saddle":
        monkeypatch.setattr(exact_module, "reduce_system", lambda terms, name: None)
    post = fg.infer(g, method="exact")
    assert post.method == system
    assert _worst(g, post, ref) < TOL


def test_many_marginals_at_once_equal_the_single_ones():
    g, _, _ = _grid(6)
    post = fg.infer(g, method="exact")
    cells = [f"x{i}_{j}" for i in range(6) for j in range(6)]
    diffs = [e for e in g.edges if e.startswith("d")]
    for edges in (cells, diffs):
        got = post.marginals(edges)
        assert got.mean.shape == (len(edges), 1) and got.cov.shape == (len(edges), 1, 1)
        for k, e in enumerate(edges):
            np.testing.assert_allclose(got.mean[k], post.marginal(e).mean, rtol=1e-13, atol=1e-15)
            np.testing.assert_allclose(got.cov[k], post.marginal(e).cov, rtol=1e-13)
    g2 = fg.Graph("two dims")
    g2.source("a", [0.0], [[1.0]], name="pa")
    g2.source("b", [0.0, 0.0], np.eye(2), name="pb")
    post2 = fg.infer(g2, method="exact")
    with pytest.raises(fg.DimensionError, match="one dimension"):
        post2.marginals(["a", "b"])
    with pytest.raises(fg.ScheduleError, match="not among the targets"):
        fg.infer(g2, ["a"], method="exact").marginals(["b"])


def test_a_structurally_singular_system_never_reaches_superlu(monkeypatch):
    """A matrix with an empty column (no matching of its rows and columns) is refused before SuperLU."""

    def no_superlu(*args, **kwargs):
        raise AssertionError("SuperLU was handed a structurally singular matrix")

    monkeypatch.setattr(factorize.spla, "splu", no_superlu)
    n = factorize.DENSE_FACTOR_LIMIT + 50
    K = sp.lil_matrix((n, n))
    K.setdiag(1.0)
    K[7, 7] = 0.0
    K[3, 7] = 0.0
    K[7, 3] = 2.0
    K = K.tocsc()
    K.eliminate_zeros()
    assert factorize.lu(K) is None
    assert factorize.cholesky(K) is None
    # and the dense path reports the zero pivot of a small one
    assert factorize.lu(sp.csc_matrix(np.array([[1.0, 2.0], [2.0, 4.0]]))) is None
    assert factorize.cholesky(sp.csc_matrix(np.array([[1.0, 1.0], [1.0, 1.0]]))) is None


def _grid_precision(n: int) -> sp.csc_matrix:
    """``I / 2 + (graph Laplacian of the n x n grid) / 0.1``: wide supernodes on several levels."""
    idx = np.arange(n * n).reshape(n, n)
    a = np.r_[idx[:, :-1].ravel(), idx[:-1, :].ravel()]
    b = np.r_[idx[:, 1:].ravel(), idx[1:, :].ravel()]
    adj = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(n * n, n * n))
    adj = adj + adj.T
    return (sp.identity(n * n) * 0.5 + (sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj) / 0.1).tocsc()


def _random_precision(n: int, density: float, seed: int) -> sp.csc_matrix:
    A = sp.random(n, n, density=density, random_state=seed)
    return (A @ A.T + sp.identity(n) * 0.5).tocsc()


SELECTED_CASES = {
    "random": lambda: _random_precision(200, 0.02, 2),
    "sparse forest": lambda: _random_precision(300, 0.003, 5),  # several roots, many single columns
    "grid": lambda: _grid_precision(18),
    "tridiagonal": lambda: sp.diags([np.full(149, -1.0), np.full(150, 2.5), np.full(149, -1.0)], [-1, 0, 1]).tocsc(),
    "diagonal": lambda: sp.diags(np.linspace(1.0, 2.0, 50)).tocsc(),  # no entry below the diagonal
    "blocks": lambda: sp.block_diag([sp.identity(20) * 2.0, _random_precision(40, 0.05, 7)]).tocsc(),
}


@pytest.mark.parametrize("case", list(SELECTED_CASES))
@pytest.mark.parametrize("compiled", [True, False])
def test_the_selected_inverse_equals_the_dense_inverse_on_its_pattern(compiled, case):
    if compiled and not takahashi.HAVE_NUMBA:
        pytest.skip("numba is not installed (the fast extra)")
    A = SELECTED_CASES[case]()
    n = A.shape[0]
    import scipy.sparse.linalg as spla

    lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    assert np.array_equal(lu.perm_r, lu.perm_c)
    keys, Z, zd = takahashi.selected_inverse(lu, compiled=compiled)
    P = np.asarray(lu.perm_c)
    Pinv = np.empty((n, n))
    Pinv[np.ix_(P, P)] = np.linalg.solve(A.toarray(), np.eye(n))  # the inverse in the permuted order
    np.testing.assert_allclose(zd, np.diag(Pinv), rtol=1e-11)
    col, row = keys // n, keys % n
    np.testing.assert_allclose(Z, Pinv[row, col], rtol=1e-9, atol=1e-13)


def test_unconnected_variables_past_the_dense_limit_equal_their_closed_form():
    """700 scalars, each a prior times an observation and coupled to no other: a reduced precision with no
    entry below the diagonal, factored by SuperLU (more unknowns than ``DENSE_FACTOR_LIMIT``)."""
    n = factorize.DENSE_FACTOR_LIMIT + 100
    rng = np.random.default_rng(4)
    m0, v0, y, r = rng.standard_normal(n), rng.uniform(0.5, 2.0, n), rng.standard_normal(n), rng.uniform(0.1, 1.0, n)
    g = fg.Graph("unconnected")
    for k in range(n):
        g.source(f"x{k}", [m0[k]], [[v0[k]]], name=f"prior{k}")
        g.observe(f"x{k}", [y[k]], [[r[k]]], name=f"y{k}")
    post = fg.infer(g, method="exact")
    assert post.method == "reduced"
    got = post.marginals([f"x{k}" for k in range(n)])
    var = 1.0 / (1.0 / v0 + 1.0 / r)
    np.testing.assert_allclose(got.cov[:, 0, 0], var, rtol=TOL)
    np.testing.assert_allclose(got.mean[:, 0], var * (m0 / v0 + y / r), rtol=TOL, atol=TOL)
    s = v0 + r  # y ~ N(m0, v0 + r)
    np.testing.assert_allclose(post.log_evidence, np.sum(-0.5 * (np.log(2 * np.pi * s) + (y - m0) ** 2 / s)), rtol=TOL)
