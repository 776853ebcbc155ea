"""Extended and iterated extended smoothing.

On a linear model the linearisation is exact, so the extended smoother must equal the linear smoother.
On the pendulum observed through ``sin`` (Sarkka 2013, example 5.1) the iterated smoother's trajectory must
be a stationary point of the MAP objective: its gradient, written out by hand here with the analytic
Jacobians, vanishes.
"""

from __future__ import annotations

import numpy as np
import pytest

import fgraph as fg
from kalman import (
    LGSSM,
    NonlinearSSM,
    extended_smoother,
    iterated_extended_smoother,
    kalman_smoother,
    linearize,
    map_objective,
)
from tests.kalman.test_smoother import assert_rel, data, random_model

DT, G = 0.05, 9.81


def pendulum(q=0.1, r=0.01, m0=(1.0, 0.0)):
    Q = q * np.array([[DT**3 / 3, DT**2 / 2], [DT**2 / 2, DT]])

    def f(x):
        return np.array([x[0] + x[1] * DT, x[1] - G * np.sin(x[0]) * DT])

    def h(x):
        return np.array([np.sin(x[0])])

    return NonlinearSSM(f=f, h=h, Q=Q, R=[[r]], m0=list(m0), P0=0.1 * np.eye(2))


def F_of(x):
    return np.array([[1.0, DT], [-G * np.cos(x[0]) * DT, 1.0]])


def H_of(x):
    return np.array([[np.cos(x[0]), 0.0]])


def map_gradient(model: NonlinearSSM, x, y):
    """Gradient of the MAP objective, written out by hand.

    Returns the gradient (T, n) and its scale: the largest sum of absolute values of the terms that
    make up one entry (the size round-off is measured against).
    """
    T = x.shape[0]
    Qi = np.linalg.inv(model.Q)
    Ri = np.linalg.inv(model.R)
    g = np.zeros_like(x)
    s = np.zeros_like(x)

    def add(t, v):
        g[t] += v
        s[t] += np.abs(v)

    add(0, np.linalg.solve(model.P0, x[0] - model.m0))
    for t in range(T):
        if not np.isnan(y[t, 0]):
            e = y[t] - model.h(x[t])
            add(t, -H_of(x[t]).T @ Ri @ e)
        if t < T - 1:
            r = x[t + 1] - model.f(x[t])
            add(t + 1, Qi @ r)
            add(t, -F_of(x[t]).T @ Qi @ r)
    return g, float(np.max(s))


def gauss_newton_hessian(model: NonlinearSSM, x, y):
    """The dense Gauss-Newton matrix ``J' W J`` of the objective."""
    T, n = x.shape
    Qi = np.linalg.inv(model.Q)
    Ri = np.linalg.inv(model.R)
    H = np.zeros((T * n, T * n))
    H[:n, :n] += np.linalg.inv(model.P0)
    for t in range(T):
        a = slice(t * n, (t + 1) * n)
        if not np.isnan(y[t, 0]):
            Ht = H_of(x[t])
            H[a, a] += Ht.T @ Ri @ Ht
        if t < T - 1:
            Jt = np.hstack([-F_of(x[t]), np.eye(n)])
            H[t * n : (t + 2) * n, t * n : (t + 2) * n] += Jt.T @ Qi @ Jt
    return H


def simulate_pendulum(model, T, seed):
    rng = np.random.default_rng(seed)
    x = np.zeros((T, 2))
    x[0] = rng.multivariate_normal(model.m0, model.P0)
    for t in range(1, T):
        x[t] = model.f(x[t - 1]) + rng.multivariate_normal(np.zeros(2), model.Q)
    y = np.array([model.h(v) for v in x]) + rng.normal(0.0, np.sqrt(model.R[0, 0]), (T, 1))
    return x, y


# ------------------------------------------------------------------------------- linear model
def as_nonlinear(model: LGSSM, with_jac=False):
    A, C, b, d = model.A, model.C, model.b, model.d
    kw = {}
    if with_jac:
        kw = {"f_jac": lambda x: A, "h_jac": lambda x: C}
    return NonlinearSSM(
        f=lambda x: A @ x + b, h=lambda x: C @ x + d, Q=model.Q, R=model.R, m0=model.m0, P0=model.P0, **kw
    )


@pytest.mark.parametrize("how", ["fd", "complex", "user"])
def test_extended_smoother_on_a_linear_model_is_the_linear_smoother(how):
    rng = np.random.default_rng(21)
    T = 20
    model = random_model(rng, 3, 2, T)
    y = data(rng, model, T, whole=0.2, partial=0.2)
    lin = kalman_smoother(model, y)
    nl = as_nonlinear(model, with_jac=how == "user")
    jac = "auto" if how == "user" else how
    rtol = 1e-8
    for method in ("rts", "dual"):
        res = extended_smoother(nl, y, jacobian=jac, method=method, x_init=rng.standard_normal((T, 3)))
        assert_rel(res.smoothed_means, lin.smoothed_means, rtol)
        assert_rel(res.smoothed_covs, lin.smoothed_covs, rtol)
        assert_rel(res.cross_covs, lin.cross_covs, rtol)
        assert abs(res.log_likelihood - float(lin.log_likelihood)) <= rtol * abs(float(lin.log_likelihood))
    it = iterated_extended_smoother(nl, y, jacobian=jac)
    assert it.converged and it.n_iter <= 3
    assert_rel(it.smoothed_means, lin.smoothed_means, rtol)


def test_linearize_gives_the_taylor_expansion():
    model = pendulum()
    x = np.array([[0.3, -1.0], [1.2, 0.5], [-0.4, 2.0]])
    lin = linearize(model, x, jacobian="complex")
    assert lin.per_step >= {"A", "b", "C", "d"} and lin.horizon == 3
    for t in range(3):
        np.testing.assert_allclose(lin.C[t], H_of(x[t]), rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(lin.C[t] @ x[t] + lin.d[t], model.h(x[t]), rtol=1e-14)
    for t in range(2):
        np.testing.assert_allclose(lin.A[t], F_of(x[t]), rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(lin.A[t] @ x[t] + lin.b[t], model.f(x[t]), rtol=1e-14)


# ------------------------------------------------------------------------------- pendulum
@pytest.fixture(scope="module")
def pendulum_case():
    model = pendulum()
    x, y = simulate_pendulum(model, 100, seed=0)
    y[[10, 11, 40]] = np.nan  # a few missing observations
    res = iterated_extended_smoother(model, y, jacobian="complex", tol=1e-12)
    return model, x, y, res


def test_iterated_smoother_reaches_a_stationary_point(pendulum_case):
    model, x_true, y, res = pendulum_case
    assert res.converged
    x_init = np.zeros_like(x_true)
    x_init[0] = model.m0
    for t in range(1, len(x_init)):
        x_init[t] = model.f(x_init[t - 1])
    g0, _ = map_gradient(model, x_init, y)
    g, _ = map_gradient(model, res.smoothed_means, y)
    # measured in the curvature's metric: the Newton step the gradient implies is at round-off level
    step = np.linalg.solve(gauss_newton_hessian(model, res.smoothed_means, y), g.ravel())
    assert np.max(np.abs(step)) <= 1e-9, np.max(np.abs(step))
    assert np.max(np.abs(g)) <= 1e-6 * np.max(np.abs(g0))
    # the objective went down monotonically and the MAP fits at least as well as the truth
    assert np.all(np.diff(res.objective) <= 1e-9 * res.objective[0])
    assert map_objective(model, res.smoothed_means, y) <= map_objective(model, x_true, y)
    assert np.max(np.abs(res.smoothed_means[:, 0] - x_true[:, 0])) < 0.5
    # one extended smoother pass about the prior-mean trajectory is not yet stationary
    one = extended_smoother(model, y, jacobian="complex")
    assert np.max(np.abs(map_gradient(model, one.smoothed_means, y)[0])) > 1e3 * np.max(np.abs(g))


def test_jacobian_methods_agree_on_the_pendulum(pendulum_case):
    """User, complex-step and finite-difference Jacobians agree.

    User Jacobians with plain Gauss-Newton and the dual smoother reach the same trajectory as the
    complex step with line search; finite differences give the same linearisation."""
    model, _, y, ref = pendulum_case
    user = NonlinearSSM(
        f=model.f, h=model.h, Q=model.Q, R=model.R, m0=model.m0, P0=model.P0, f_jac=F_of, h_jac=H_of
    )
    res = iterated_extended_smoother(user, y, tol=1e-9, jacobian="auto", line_search=False, method="dual")
    assert res.converged
    assert_rel(res.smoothed_means, ref.smoothed_means, 1e-6)
    fd = extended_smoother(model, y, x_init=ref.smoothed_means, jacobian="fd")
    cs = extended_smoother(model, y, x_init=ref.smoothed_means, jacobian="complex")
    assert_rel(fd.smoothed_means, cs.smoothed_means, 1e-7)
    assert_rel(fd.smoothed_covs, cs.smoothed_covs, 1e-7)


def test_jacobian_methods_are_checked_by_name():
    model = NonlinearSSM(f=lambda x: x, h=lambda x: x, Q=1.0, R=1.0, m0=[0.0], P0=1.0)
    with pytest.raises(fg.ParameterError, match="unknown Jacobian method 'symbolic'"):
        extended_smoother(model, [[1.0], [2.0]], jacobian="symbolic")
    real_only = NonlinearSSM(f=lambda x: np.real(x), h=lambda x: x, Q=1.0, R=1.0, m0=[0.0], P0=1.0)
    with pytest.raises(fg.ParameterError, match="not complex-step safe"):
        extended_smoother(real_only, [[1.0], [2.0]], jacobian="complex")



def test_nonlinear_model_errors():
    with pytest.raises(fg.ParameterError, match="f must be callable"):
        NonlinearSSM(f=1.0, h=np.sin, Q=1.0, R=1.0, m0=[0.0], P0=1.0)
    with pytest.raises(fg.ParameterError, match="parameter Q: .*indefinite"):
        NonlinearSSM(f=np.sin, h=np.sin, Q=-1.0, R=1.0, m0=[0.0], P0=1.0)
    bad = NonlinearSSM(f=lambda x: np.zeros(3), h=lambda x: x, Q=1.0, R=1.0, m0=[0.0], P0=1.0)
    with pytest.raises(fg.DimensionError, match=r"f\(x\) returned shape \(3,\), expected \(1,\)"):
        extended_smoother(bad, [[0.0], [1.0]])
    model = pendulum()
    with pytest.raises(fg.DimensionError, match="x_init: expected shape"):
        extended_smoother(model, np.zeros((5, 1)), x_init=np.zeros((4, 2)))
    with pytest.raises(fg.DimensionError, match="one sequence"):
        extended_smoother(model, np.zeros((2, 5, 1)))
    with pytest.raises(fg.ParameterError, match="max_iter"):
        iterated_extended_smoother(model, np.zeros((5, 1)), max_iter=0)


def _objective_by_hand(model, x, y, Q, R):
    """The MAP objective term by term, one step at a time, by solves."""
    def quad(V, r):
        return float(r @ np.linalg.solve(V, r))

    J = quad(np.asarray(model.P0), x[0] - np.asarray(model.m0))
    for t in range(len(y)):
        o = ~np.isnan(y[t])
        if o.any():
            J += quad(R[np.ix_(o, o)], (y[t] - model.h(x[t]))[o])
        if t + 1 < len(y):
            J += quad(Q, x[t + 1] - model.f(x[t]))
    return 0.5 * J


@pytest.mark.parametrize("vectorised", [True, False], ids=["functions on arrays", "functions on one vector"])
def test_map_objective_is_the_sum_of_its_terms(vectorised):
    """Written for arrays of points, ``f`` and ``h`` are called once on the whole trajectory; written for
    one vector (as ``pendulum``'s are), once per step. Either way the objective equals its terms summed by
    hand, with a step missing one observation and a step missing both."""
    rng = np.random.default_rng(3)
    Q = np.array([[0.02, 0.005], [0.005, 0.03]])
    R = np.array([[0.1, 0.02], [0.02, 0.2]])
    if vectorised:
        def f(x):
            return np.stack([x[..., 0] + 0.1 * x[..., 1], x[..., 1] - 0.1 * np.sin(x[..., 0])], axis=-1)

        def h(x):
            return np.stack([np.sin(x[..., 0]), x[..., 0] * x[..., 1]], axis=-1)
    else:
        def f(x):
            return np.array([x[0] + 0.1 * x[1], x[1] - 0.1 * float(np.sin(x[0]))])

        def h(x):
            return np.array([float(np.sin(x[0])), float(x[0] * x[1])])
    model = NonlinearSSM(f=f, h=h, Q=Q, R=R, m0=[0.1, -0.2], P0=0.5 * np.eye(2))
    x = rng.standard_normal((25, 2))
    y = rng.standard_normal((25, 2))
    y[4, 1] = np.nan
    y[11] = np.nan
    ref = _objective_by_hand(model, x, y, Q, R)
    assert map_objective(model, x, y) == pytest.approx(ref, rel=1e-12)


def test_map_objective_names_the_step_where_f_is_not_finite():
    model = NonlinearSSM(f=lambda x: np.where(x > 2.0, np.inf, x), h=lambda x: x, Q=1.0, R=1.0, m0=[0.0],
                         P0=1.0)
    x = np.array([[0.0], [1.0], [3.0], [0.5]])
    with pytest.raises(fg.NumericalError, match=r"f\(x\) returned non-finite values .*step 2"):
        map_objective(model, x, np.zeros((4, 1)))
