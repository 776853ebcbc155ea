"""Loopy belief propagation: converges on diagonally dominant loopy graphs to the exact means."""

import numpy as np
import pytest

import fgraph as fg
from tests.dense import DenseModel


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
