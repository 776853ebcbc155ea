"""The input conventions of the builder and the node constructors (fgraph.model.inputs), each against a
numpy closed form: a scalar covariance is sigma^2 I, a 1-D one a diagonal, NaN in an observed value is a
missing component, a 1-D matrix is a row."""

import numpy as np
import pytest

import fgraph as fg
from tests.closed_forms import LOG2PI, conditioned, gauss_logpdf  # noqa: F401
from fgraph.exceptions import DimensionError, ParameterError

TOL = 1e-12




def posterior_of(build):
    g = fg.Graph()
    build(g)
    post = fg.infer(g)
    return post.marginal("x"), post.log_evidence


def test_a_scalar_covariance_on_an_n_dimensional_edge_is_sigma_squared_times_the_identity():
    y = np.array([1.0, -2.0, 0.5])
    got, ev = posterior_of(lambda g: (g.source("x", np.zeros(3), 2.0), g.observe("x", y, 0.5)))
    mean, cov, lz = conditioned(np.zeros(3), 2.0 * np.eye(3), np.eye(3), y, 0.5 * np.eye(3))
    np.testing.assert_allclose(got.mean, mean, atol=TOL)
    np.testing.assert_allclose(got.cov, cov, atol=TOL)
    assert abs(ev - lz) < TOL


def test_a_one_dimensional_covariance_is_a_diagonal():
    y = np.array([1.0, -2.0])
    got, ev = posterior_of(lambda g: (g.source("x", [0.0, 1.0], [1.0, 3.0]),
                                      g.observe("x", y, precision=[2.0, 0.5])))
    mean, cov, lz = conditioned(np.array([0.0, 1.0]), np.diag([1.0, 3.0]), np.eye(2), y, np.diag([0.5, 2.0]))
    np.testing.assert_allclose(got.mean, mean, atol=TOL)
    np.testing.assert_allclose(got.cov, cov, atol=TOL)
    assert abs(ev - lz) < TOL
    assert fg.Observation([0.0], cov=[1.0]).message.cov.shape == (1, 1)


def test_a_diagonal_of_the_wrong_length_is_refused_naming_the_dimension():
    with pytest.raises(DimensionError, match="diagonal, expected 3 entries"):
        fg.Source(np.zeros(3), [1.0, 2.0])


def test_per_step_scalars_and_diagonals_are_one_per_section():
    node = fg.Observation(fg.per_step(np.zeros((3, 2))), fg.per_step([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(node.message.cov, [k * np.eye(2) for k in (1.0, 2.0, 3.0)])
    node = fg.Source(np.zeros(2), fg.per_step([[1.0, 2.0], [3.0, 4.0]]))
    np.testing.assert_array_equal(node.message.cov[1], np.diag([3.0, 4.0]))


@pytest.mark.parametrize("noise", ["cov", "precision"])
def test_nan_entries_of_an_observation_are_missing_components(noise):
    rng = np.random.default_rng(3)
    m, L = rng.normal(size=3), rng.normal(size=(3, 3))
    P = L @ L.T + np.eye(3)
    M = rng.normal(size=(3, 3))
    R = M @ M.T + 0.5 * np.eye(3)
    y = np.array([0.3, np.nan, -1.2])
    kw = {"cov": R} if noise == "cov" else {"precision": np.linalg.solve(R, np.eye(3))}
    got, ev = posterior_of(lambda g: (g.source("x", m, P), g.observe("x", y, **kw)))
    o = [0, 2]  # the reference drops the missing row
    mean, cov, lz = conditioned(m, P, np.eye(3)[o], y[o], R[np.ix_(o, o)])
    np.testing.assert_allclose(got.mean, mean, atol=1e-10)
    np.testing.assert_allclose(got.cov, cov, atol=1e-10)
    assert abs(ev - lz) < 1e-10


def test_an_observation_missing_altogether_observes_nothing():
    got, ev = posterior_of(lambda g: (g.source("x", [1.0, 2.0], np.eye(2)),
                                      g.observe("x", [np.nan, np.nan], cov=1.0)))
    np.testing.assert_allclose(got.mean, [1.0, 2.0], atol=TOL)
    np.testing.assert_allclose(got.cov, np.eye(2), atol=TOL)
    assert abs(ev) < TOL


def test_a_clamp_with_missing_entries_is_refused():
    g = fg.Graph()
    with pytest.raises(ParameterError, match="clamp cannot have missing"):
        g.clamp("x", [1.0, np.nan])


def test_a_one_dimensional_row_given_as_a_matrix_is_one_by_n():
    g = fg.Graph()
    g.source("x", np.zeros(2), np.eye(2))
    g.matmul([1.0, 2.0], "y", "x")
    g.observe("y", 1.0, 0.5)
    assert g.edges["y"].dim == 1
    mean, cov, lz = conditioned(np.zeros(2), np.eye(2), np.array([[1.0, 2.0]]), np.array([1.0]), np.eye(1) * 0.5)
    post = fg.infer(g)
    np.testing.assert_allclose(post.marginal("x").mean, mean, atol=TOL)
    assert abs(post.log_evidence - lz) < TOL
    assert fg.MeasurementBlock([1.0, 0.0]).C.shape == (1, 2)
    assert fg.MatMul(fg.per_step([[1.0, 2.0], [3.0, 4.0]])).A.shape == (2, 1, 2)


def test_a_ragged_value_is_still_refused_by_name_before_any_convention_applies():
    with pytest.raises(ParameterError, match="observed value: cannot be read as an array"):
        fg.Observation([[1.0, 2.0], [3.0]], 1.0)
    with pytest.raises(ParameterError, match="mean of source: cannot be read as an array"):
        fg.Source([[1.0, 2.0], [3.0]], 1.0)
