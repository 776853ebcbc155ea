"""The sigma-point and posterior-linearisation smoothers of kalman.sigma against filterpy's unscented filter
and RTS smoother, the linear Kalman smoother and the iterated extended (MAP) smoother."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

import fgraph as fg
from kalman import (
    LGSSM,
    NonlinearSSM,
    cubature_smoother,
    gauss_hermite_smoother,
    iterated_extended_smoother,
    kalman_smoother,
    posterior_linearization_smoother,
    sigma_point_smoother,
    unscented_smoother,
)


def coupled(dt=0.1):
    """Two coupled pendulums observed through a nonlinear sensor (n = 4, m = 2)."""

    def f(x):
        return np.stack([x[..., 0] + dt * x[..., 1], x[..., 1] - dt * np.sin(x[..., 0]) + dt * 0.3 * x[..., 2],
                         x[..., 2] + dt * x[..., 3], x[..., 3] - dt * np.sin(x[..., 2])], axis=-1)

    def h(x):
        return np.stack([np.sin(x[..., 0]) + x[..., 2], x[..., 1] * x[..., 3]], axis=-1)

    Q = np.diag([1e-3, 4e-3, 1e-3, 2e-3])
    R = np.array([[0.05, 0.01], [0.01, 0.08]])
    return NonlinearSSM(f=f, h=h, Q=Q, R=R, m0=[0.6, 0.0, -0.4, 0.1], P0=np.diag([0.1, 0.05, 0.1, 0.05]))


def simulate(model, T, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.multivariate_normal(model.m0, model.P0)
    ys = []
    for t in range(T):
        ys.append(model.h(x) + rng.multivariate_normal(np.zeros(model.m), model.R))
        x = model.f(x) + rng.multivariate_normal(np.zeros(model.n), model.Q)
    return np.array(ys)


def filterpy_uks(model, y, alpha, beta, kappa):
    """filterpy's UKF and RTS smoother with the update's points redrawn from the predicted density (the
    additive-noise unscented filter; filterpy reuses the prediction's propagated points instead)."""
    pts = MerweScaledSigmaPoints(model.n, alpha=alpha, beta=beta, kappa=kappa)
    ukf = UnscentedKalmanFilter(dim_x=model.n, dim_z=model.m, dt=1.0, hx=model.h,
                                fx=lambda x, dt: model.f(x), points=pts)
    ukf.x, ukf.P, ukf.Q, ukf.R = np.array(model.m0, float), np.array(model.P0, float), model.Q, model.R
    xs, Ps, ll = [], [], 0.0
    for t, z in enumerate(y):
        if t:
            ukf.predict()
        ukf.sigmas_f = pts.sigma_points(ukf.x, ukf.P)
        if np.isnan(z).any():
            ukf.x_post, ukf.P_post = ukf.x.copy(), ukf.P.copy()
        else:
            ukf.update(z)
            ll += ukf.log_likelihood
        xs.append(ukf.x.copy())
        Ps.append(ukf.P.copy())
    xs, Ps = np.array(xs), np.array(Ps)
    sx, sP, _ = ukf.rts_smoother(xs, Ps)
    return xs, Ps, sx, sP, ll


@pytest.mark.parametrize("alpha,beta,kappa", [(1.0, 0.0, 0.0), (0.5, 2.0, 1.0), (1.0, 2.0, -1.0)])
def test_unscented_smoother_equals_filterpy_with_the_same_points_and_weights(alpha, beta, kappa):
    model = coupled()
    y = simulate(model, 40)
    y[7] = np.nan  # a step without observation: predict only
    fx, fP, sx, sP, ll = filterpy_uks(model, y, alpha, beta, kappa)
    for method in ("sequential", "parallel"):
        res = unscented_smoother(model, y, alpha=alpha, beta=beta, kappa=kappa, method=method)
        np.testing.assert_allclose(res.filtered_means, fx, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(res.filtered_covs, fP, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(res.smoothed_means, sx, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(res.smoothed_covs, sP, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(res.log_likelihood, ll, rtol=1e-8)


def test_unscented_smoother_equals_filterpy_over_a_long_run_whose_pendulum_spins_far_from_the_origin():
    """T = 1,000 of the coupled pendulums (the benchmark's run): the first angle reaches -1,500 rad with a
    variance of 2e-6, a spread of 1e-6 of the mean that the points still resolve; every step stays the
    unscented filter's, so the smoother equals filterpy's to 1e-8 to the end (the rules once took such
    directions for null ones and drifted off by 4e-4 from step 781 on)."""
    model = coupled()
    y = simulate(model, 1000, seed=1)
    fx, fP, sx, sP, ll = filterpy_uks(model, y, 1.0, 0.0, 0.0)
    assert np.abs(fx[:, 0]).max() > 1e3
    res = unscented_smoother(model, y, kappa=0.0)
    scale = np.abs(fx).max(axis=0)
    np.testing.assert_allclose(res.filtered_means / scale, fx / scale, rtol=0, atol=1e-8)
    np.testing.assert_allclose(res.smoothed_means / scale, sx / scale, rtol=0, atol=1e-8)
    np.testing.assert_allclose(res.smoothed_covs, sP, rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(res.log_likelihood, ll, rtol=1e-8)


def _linear_case(T=30, with_inputs=False, seed=3):
    rng = np.random.default_rng(seed)
    A = np.array([[0.9, 0.2], [-0.1, 0.95]])
    B = np.array([[0.5], [1.0]])
    C = rng.standard_normal((3, 2))
    Q, R = np.diag([0.05, 0.02]), 0.1 * np.eye(3)
    m0, P0 = np.array([0.5, -0.2]), np.diag([0.3, 0.2])
    u = rng.standard_normal((T, 1)) if with_inputs else None
    if with_inputs:
        model = NonlinearSSM(f=lambda x, u: x @ A.T + u @ B.T, h=lambda x, u: x @ C.T, Q=Q, R=R, m0=m0, P0=P0)
        lin = LGSSM(A=A, C=C, Q=Q, R=R, m0=m0, P0=P0, B=B)
    else:
        model = NonlinearSSM(f=lambda x: x @ A.T, h=lambda x: x @ C.T, Q=Q, R=R, m0=m0, P0=P0)
        lin = LGSSM(A=A, C=C, Q=Q, R=R, m0=m0, P0=P0)
    y = rng.standard_normal((T, 3))
    y[4, 1] = np.nan  # partly missing
    return model, lin, y, u


@pytest.mark.parametrize("smoother", [unscented_smoother, cubature_smoother, gauss_hermite_smoother,
                                      lambda *a, **k: sigma_point_smoother(*a, approximation="linearization", **k),
                                      lambda *a, **k: posterior_linearization_smoother(*a, iterations=2, **k)])
@pytest.mark.parametrize("with_inputs", [False, True])
def test_a_linear_model_through_every_smoother_is_the_kalman_smoother(smoother, with_inputs):
    model, lin, y, u = _linear_case(with_inputs=with_inputs)
    ref = kalman_smoother(lin, y, u)
    res = smoother(model, y, u)
    np.testing.assert_allclose(res.smoothed_means, ref.smoothed_means, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(res.smoothed_covs, ref.smoothed_covs, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(res.cross_covs, ref.cross_covs, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(res.log_likelihood, ref.log_likelihood, rtol=1e-10)


def test_iterated_linearisation_reaches_the_iterated_extended_smoothers_map_estimate():
    model = coupled()
    y = simulate(model, 30, seed=5)
    ieks = iterated_extended_smoother(model, y, tol=1e-12, jacobian="complex")
    res = sigma_point_smoother(model, y, approximation=fg.Linearization(jacobian="complex"), iterations=60,
                               tol=1e-12)
    assert res.converged and ieks.converged
    np.testing.assert_allclose(res.smoothed_means, ieks.smoothed_means, rtol=1e-8, atol=1e-9)


def test_posterior_linearisation_converges_with_a_record():
    model = coupled()
    y = simulate(model, 50, seed=2)
    res = posterior_linearization_smoother(model, y, iterations=40, tol=1e-10)
    conv = res.convergence
    assert res.converged and conv.iterations == res.n_iter - 1
    assert np.all(np.diff(np.log(conv.changes[-5:])) < 0)  # contracting at the end
    first = cubature_smoother(model, y)
    assert np.abs(first.smoothed_means - res.smoothed_means).max() > 1e-6  # the iterations moved it


def test_a_function_written_for_one_vector_is_called_point_by_point():
    """A transition that indexes its input as a vector (x[0], x[1]) must not be fed arrays of points."""
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    vec = NonlinearSSM(f=lambda x: np.array([x[0] + 0.1 * x[1], x[1]]), h=lambda x: np.array([x[0]]),
                       Q=0.01 * np.eye(2), R=[[0.1]], m0=[0.0, 1.0], P0=np.eye(2))
    lin = LGSSM(A=A, C=[[1.0, 0.0]], Q=0.01 * np.eye(2), R=[[0.1]], m0=[0.0, 1.0], P0=np.eye(2))
    y = np.random.default_rng(0).standard_normal((12, 1))
    np.testing.assert_allclose(unscented_smoother(vec, y).smoothed_means, kalman_smoother(lin, y).smoothed_means,
                               rtol=1e-10, atol=1e-12)


def test_unscented_smoother_equals_pykalmans_additive_unscented_filter_and_smoother():
    """pykalman draws the update's points from the predicted density too; its default kappa is 3 - n."""
    from pykalman import AdditiveUnscentedKalmanFilter

    model = coupled()
    y = simulate(model, 30, seed=3)
    ukf = AdditiveUnscentedKalmanFilter(model.f, model.h, model.Q, model.R, np.array(model.m0),
                                        np.array(model.P0))
    fm, fc = ukf.filter(y)
    sm, sc = ukf.smooth(y)
    res = unscented_smoother(model, y, alpha=1.0, beta=0.0, kappa=3.0 - model.n)
    np.testing.assert_allclose(res.filtered_means, fm, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.filtered_covs, fc, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.smoothed_means, sm, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.smoothed_covs, sc, rtol=1e-10, atol=1e-12)


def test_a_long_unscented_smoother_keeps_its_accuracy_where_the_whole_chain_scan_misses():
    """T = 1,000 of the coupled pendulums: the scan over the whole linearised chain misses the sections' own
    rules (1e-7 against 1e-8), the scan in short blocks takes over, and its moments are the sequential
    sweep's (the rules' own order, checked against filterpy above) to 1e-8."""
    model = coupled()
    y = simulate(model, 1000, seed=1)
    fast = unscented_smoother(model, y, alpha=1.0, beta=0.0, kappa=0.0)
    ref = unscented_smoother(model, y, alpha=1.0, beta=0.0, kappa=0.0, method="sequential")
    for name in ("filtered_means", "filtered_covs", "smoothed_means", "smoothed_covs"):
        np.testing.assert_allclose(getattr(fast, name), getattr(ref, name), rtol=1e-8, atol=1e-9, err_msg=name)
    np.testing.assert_allclose(fast.log_likelihood, ref.log_likelihood, rtol=1e-8)


@pytest.mark.slow
def test_relinearised_passes_that_start_from_the_blocked_scan_keep_its_accuracy():
    """Posterior linearisation over 1,000 steps: the first pass's scan over the whole chain misses its
    rules and the blocked scan holds them; the relinearised passes run the blocked scan straight away (a
    whole-chain scan would miss again), still checked, and agree with the sequential sweep's passes to
    1e-8."""
    model = coupled()
    y = simulate(model, 1000, seed=1)
    fast = posterior_linearization_smoother(model, y, iterations=2, tol=0.0)
    ref = posterior_linearization_smoother(model, y, iterations=2, tol=0.0, method="sequential")
    for name in ("smoothed_means", "smoothed_covs"):
        np.testing.assert_allclose(getattr(fast, name), getattr(ref, name), rtol=1e-8, atol=1e-9, err_msg=name)
    np.testing.assert_allclose(fast.log_likelihood, ref.log_likelihood, rtol=1e-8)
