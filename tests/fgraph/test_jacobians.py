"""fgraph.jacobians against closed-form derivatives."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from fgraph.exceptions import DimensionError, ParameterError
from fgraph.jacobians import jacobian, linearize

RTOL_EXACT = 1e-13  # complex step, autograd
RTOL_FD = 1e-8


def f(x, a=1.0):
    """f(x) = [a sin(x0) x1, exp(x1) / (1 + x0^2), x0^3]."""
    x0, x1 = x[..., 0], x[..., 1]
    return np.stack(np.broadcast_arrays(a * np.sin(x0) * x1, np.exp(x1) / (1 + x0**2), x0**3), axis=-1)


def df(x, a=1.0):
    x0, x1 = x[..., 0], x[..., 1]
    J = np.zeros(np.broadcast_shapes(x.shape[:-1], np.shape(a)) + (3, 2))
    J[..., 0, 0] = a * np.cos(x0) * x1
    J[..., 0, 1] = a * np.sin(x0)
    J[..., 1, 0] = -2 * x0 * np.exp(x1) / (1 + x0**2) ** 2
    J[..., 1, 1] = np.exp(x1) / (1 + x0**2)
    J[..., 2, 0] = 3 * x0**2
    return J


@pytest.mark.parametrize("method,rtol", [("complex", RTOL_EXACT), ("fd", RTOL_FD)])
@pytest.mark.parametrize("shape", [(2,), (5, 2), (3, 4, 2)])
def test_jacobian_matches_closed_form(method, rtol, shape):
    x = np.random.default_rng(0).standard_normal(shape)
    J = jacobian(f, x, method=method)
    assert J.shape == shape[:-1] + (3, 2)
    np.testing.assert_allclose(J, df(x), rtol=rtol, atol=rtol)


@pytest.mark.parametrize("method", ["complex", "fd"])
def test_jacobian_broadcasts_args_over_batch(method):
    x = np.array([0.3, -0.7])  # one point, a batch of parameters
    a = np.linspace(0.5, 2.0, 6)
    J = jacobian(f, x, a, method=method)
    assert J.shape == (6, 3, 2)
    np.testing.assert_allclose(J, df(np.broadcast_to(x, (6, 2)), a), rtol=RTOL_FD, atol=RTOL_FD)


def test_linearize_is_exact_at_the_point_and_matches_derivatives():
    rng = np.random.default_rng(1)
    xs, us = rng.standard_normal((7, 2)), rng.standard_normal((7, 1))

    def g(x, u):
        return f(x) + np.concatenate([u**2, np.sin(u), u * x[..., :1]], axis=-1)

    A, B, c = linearize(g, xs, us)
    assert A.shape == (7, 3, 2) and B.shape == (7, 3, 1) and c.shape == (7, 3)
    expA = df(xs)
    expA[..., 2, 0] += us[:, 0]
    np.testing.assert_allclose(A, expA, rtol=RTOL_EXACT, atol=RTOL_EXACT)
    expB = np.stack([2 * us[:, 0], np.cos(us[:, 0]), xs[:, 0]], axis=-1)[..., None]
    np.testing.assert_allclose(B, expB, rtol=RTOL_EXACT, atol=RTOL_EXACT)
    recon = np.einsum("tij,tj->ti", A, xs) + np.einsum("tij,tj->ti", B, us) + c
    np.testing.assert_allclose(recon, g(xs, us), rtol=1e-13, atol=1e-13)


def test_linearize_broadcasts_one_state_over_inputs():
    A, B, c = linearize(lambda x, u: x * u, np.array([2.0]), np.array([[1.0], [3.0]]))
    np.testing.assert_allclose(A[:, 0, 0], [1.0, 3.0])
    np.testing.assert_allclose(B[:, 0, 0], [2.0, 2.0])
    np.testing.assert_allclose(c[:, 0], [-2.0, -6.0])


def test_complex_step_refuses_functions_that_drop_the_imaginary_part():
    with pytest.raises(ParameterError, match="complex-step safe"):
        jacobian(lambda x: np.real(x) ** 2, np.ones(2))
    # the same function is fine with finite differences
    np.testing.assert_allclose(
        jacobian(lambda x: np.real(x) ** 2, np.ones(2), method="fd"), 2 * np.eye(2), rtol=RTOL_FD
    )


def test_bad_input_raises_clear_errors():
    with pytest.raises(ParameterError, match="unknown method"):
        jacobian(f, np.ones(2), method="spline")
    with pytest.raises(ParameterError, match="NaN"):
        jacobian(f, np.array([np.nan, 1.0]))
    with pytest.raises(ParameterError, match="complex"):
        jacobian(f, np.array([1j, 1.0]))
    with pytest.raises(DimensionError, match="scalar"):
        jacobian(f, 1.0)
    with pytest.raises(ParameterError, match="eps"):
        jacobian(f, np.ones(2), eps=-1.0)
    with pytest.raises(DimensionError, match="broadcast"):
        linearize(lambda x, u: x, np.ones((3, 2)), np.ones((4, 1)))


def test_autograd_missing_gives_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "autograd", None)  # import autograd now raises ImportError
    with pytest.raises(ParameterError, match="optional package 'autograd'"):
        jacobian(f, np.ones(2), method="autograd")


def test_autograd_matches_closed_form():
    anp = pytest.importorskip("autograd.numpy")

    def fa(x, a=1.0):
        x0, x1 = x[..., 0], x[..., 1]
        return anp.stack([a * anp.sin(x0) * x1, anp.exp(x1) / (1 + x0**2), x0**3], axis=-1)

    x = np.random.default_rng(2).standard_normal((4, 2))
    np.testing.assert_allclose(jacobian(fa, x, method="autograd"), df(x), rtol=RTOL_EXACT, atol=RTOL_EXACT)
