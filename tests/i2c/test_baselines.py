"""iLQR and GPS: the LQR solution on a linear-quadratic task (Riccati recursion written here), progress on a
short pendulum, valid controllers, and GPS's KL bound checked with dense trajectory Gaussians."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fgraph.exceptions import ParameterError
from i2c.baselines import ControlResult, gps, ilqr
from i2c.envs import make
from i2c.envs.base import Env, GPSSettings, ILQRSettings, stack_last

A_LIN = np.array([[1.1, 0.0], [0.1, 1.1]])
B_LIN = np.array([[0.1], [0.0]])
X_GOAL = np.array([10.0, 10.0])
A_OFF = X_GOAL - A_LIN @ X_GOAL  # the paper's App. C.1 task: a = x_g - A x_g


class LinearEnv(Env):
    """x' = A x + B u + a, features = the state (the paper's linear LQR task)."""

    feature_spec = (("x", 0), ("x", 1))

    def _step(self, x, u, xp):
        return stack_last(
            xp,
            [
                x[..., 0] * A_LIN[0, 0] + x[..., 1] * A_LIN[0, 1] + B_LIN[0, 0] * u[..., 0] + A_OFF[0],
                x[..., 0] * A_LIN[1, 0] + x[..., 1] * A_LIN[1, 1] + B_LIN[1, 0] * u[..., 0] + A_OFF[1],
            ],
        )


def linear_env(H=25):
    return LinearEnv(
        name="linear",
        variant="corrected",
        dt=1.0,
        horizon=H,
        x0=np.array([5.0, 5.0]),
        sigma_x0=1e-4 * np.eye(2),
        sigma_eta=1e-4 * np.eye(2),
        u_low=np.array([-1e9]),
        u_high=np.array([1e9]),
        Q=np.diag([10.0, 10.0]),
        R=np.array([[1.0]]),
        x_goal=X_GOAL,
        ilqr=ILQRSettings(
            iterations=5,
            alphas=(1.0, 0.5, 0.1),
            mult_lmbda=1.6,
            tolgrad=1e-12,
            tolfun=1e-12,
            u_limit=1e9,
            cost_scale=1e-2,
            init_noise=1.0,
            lmbda_init=0.0,
        ),
        gps=GPSSettings(
            iterations=40, kl_bound=50.0, u_limit=1e9, init_ctl_sigma=1.0, init_noise=1.0, cost_scale=1e-2
        ),
    )


def riccati(H, A, B, a, Q, R, xg):
    """Finite-horizon affine LQR for sum_{t<H} |x-xg|_Q^2 + |u|_R^2 + |x_H-xg|_Q^2: u_t = K_t x + k_t."""
    P, p = Q.copy(), -Q @ xg
    K, k = np.zeros((H, B.shape[1], A.shape[0])), np.zeros((H, B.shape[1]))
    for t in range(H - 1, -1, -1):
        S = R + B.T @ P @ B
        K[t] = -np.linalg.solve(S, B.T @ P @ A)
        k[t] = -np.linalg.solve(S, B.T @ (P @ a + p))
        p = -Q @ xg + A.T @ (P @ (a + B @ k[t]) + p)
        P = Q + A.T @ P @ A + A.T @ P @ B @ K[t]
        P = 0.5 * (P + P.T)
    return K, k


def test_ilqr_reaches_the_lqr_solution_on_a_linear_quadratic_task():
    env = linear_env()
    res = ilqr(env, progress=False)
    K, k = riccati(env.horizon, A_LIN, B_LIN, A_OFF, env.Q, env.R, X_GOAL)
    np.testing.assert_allclose(res.K, K, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(res.k, k, rtol=1e-8, atol=1e-6)
    lqr = env.rollout(K, k, noise=False)
    np.testing.assert_allclose(res.xs, lqr.xs[0], rtol=1e-8, atol=1e-6)
    np.testing.assert_allclose(res.predicted_cost, lqr.costs[0], rtol=1e-10)
    assert (
        res.info["stop"] in ("tolfun", "tolgrad") and res.iterations <= 3
    )  # Newton on a quadratic: one step


def test_ilqr_with_the_slow_regularisation_schedule_still_converges_to_lqr():
    env = linear_env()
    st = dataclasses.replace(env.ilqr, lmbda_init=1.0, iterations=60, tolfun=0.0)
    res = ilqr(env, settings=st, progress=False)
    K, k = riccati(env.horizon, A_LIN, B_LIN, A_OFF, env.Q, env.R, X_GOAL)
    np.testing.assert_allclose(res.K, K, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(res.k, k, rtol=1e-6, atol=1e-4)
    assert np.all(np.diff(res.costs) <= 1e-9 * res.costs[0])


def test_gps_approaches_the_lqr_solution_on_a_linear_quadratic_task():
    env = linear_env()
    res = gps(env, progress=False)
    K, k = riccati(env.horizon, A_LIN, B_LIN, A_OFF, env.Q, env.R, X_GOAL)
    lqr = env.rollout(K, k, noise=False).costs[0]
    assert res.predicted_cost <= lqr * (1 + 1e-4)
    np.testing.assert_allclose(res.K, K, rtol=1e-3, atol=1e-3)


@pytest.fixture(scope="module")
def pendulum():
    return make("pendulum", horizon=50)


def _check_controller(env, res, name):
    H, dx, du = env.horizon, env.dim_x, env.dim_u
    assert isinstance(res, ControlResult) and res.name == name
    assert res.K.shape == (H, du, dx) and res.k.shape == (H, du)
    assert res.xs.shape == (H + 1, dx) and res.us.shape == (H, du)
    assert res.costs.shape == (res.iterations + 1,) and res.predicted_cost == res.costs[-1]
    assert all(np.all(np.isfinite(a)) for a in (res.K, res.k, res.xs, res.us, res.costs))
    assert res.seconds_per_iteration > 0
    with pytest.raises((AttributeError, dataclasses.FrozenInstanceError)):
        res.K = None
    # the deterministic controller reproduces the plan and its predicted cost on the noiseless system
    ro = env.rollout(res.K, res.k, noise=False)
    np.testing.assert_allclose(ro.xs[0], res.xs, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ro.costs[0], res.predicted_cost, rtol=1e-9)


def test_ilqr_reduces_the_pendulum_cost_monotonically(pendulum):
    st = dataclasses.replace(pendulum.ilqr, mult_lmbda=1.6)
    res = ilqr(pendulum, 15, seed=1, progress=False, settings=st)
    _check_controller(pendulum, res, "ilqr")
    assert np.all(np.diff(res.costs) <= 0.0)
    assert res.costs[-1] < 0.8 * res.costs[0]
    # the default (Table 5) schedule runs and is monotone as well; it is seeded
    a = ilqr(pendulum, 10, seed=2, progress=False)
    b = ilqr(pendulum, 10, seed=2, progress=False)
    assert np.all(np.diff(a.costs) <= 0.0)
    np.testing.assert_array_equal(a.K, b.K)


def test_gps_reduces_the_pendulum_cost(pendulum):
    res = gps(pendulum, 15, seed=1, progress=False)
    _check_controller(pendulum, res, "gps")
    assert res.costs[-1] < 0.8 * res.costs[0]
    assert np.mean(np.diff(res.costs) <= 0) >= 0.7  # monotone-ish
    S = res.info["Sigma"]
    assert S.shape == (pendulum.horizon, 1, 1) and np.all(S > 0)


def _trajectory_gaussian(A, B, c, x0, S0, Sw, K, k, S):
    """Dense joint Gaussian of (x_0, u_0, x_1, ..., u_{H-1}, x_H) as an affine map of independent normals."""
    H, du, dx = k.shape[0], k.shape[1], x0.shape[0]
    n_w = dx + H * (du + dx)
    chol = lambda M: np.linalg.cholesky(M)
    mx, Tx = x0.copy(), np.zeros((dx, n_w))
    Tx[:, :dx] = chol(S0)
    means, maps, col = [mx], [Tx], dx
    for t in range(H):
        mu = K[t] @ mx + k[t]
        Tu = K[t] @ Tx
        Tu[:, col : col + du] = chol(S[t])
        col += du
        mx = A[t] @ mx + B[t] @ mu + c[t]
        Tx = A[t] @ Tx + B[t] @ Tu
        Tx[:, col : col + dx] = chol(Sw)
        col += dx
        means += [mu, mx]
        maps += [Tu, Tx]
    T = np.concatenate(maps)
    return np.concatenate(means), T @ T.T


def _kl(m1, S1, m0, S0):
    """KL(N(m1, S1) || N(m0, S0))."""
    d = m0 - m1
    L0 = np.linalg.cholesky(S0)
    tr = np.trace(np.linalg.solve(S0, S1))
    maha = d @ np.linalg.solve(S0, d)
    logdet0 = 2 * np.sum(np.log(np.diag(L0)))
    logdet1 = 2 * np.sum(np.log(np.diag(np.linalg.cholesky(S1))))
    return 0.5 * (tr - len(m0) + maha + logdet0 - logdet1)


def test_gps_update_respects_the_kl_bound_between_trajectory_distributions():
    env = make("pendulum", horizon=20, sigma_x0=1e-2 * np.eye(2), sigma_eta=1e-2 * np.eye(2))
    steps = []
    res = gps(env, 6, progress=False, callback=steps.append)
    assert len(steps) == 6 and res.iterations == 6
    for it in steps:
        old = _trajectory_gaussian(it.A, it.B, it.c, env.x0, env.sigma_x0, env.sigma_eta, *it.old)
        new = _trajectory_gaussian(it.A, it.B, it.c, env.x0, env.sigma_x0, env.sigma_eta, *it.new)
        kl = _kl(new[0], new[1], old[0], old[1])
        np.testing.assert_allclose(it.kl, kl, rtol=1e-6)
        assert it.accepted
        assert kl <= (1 + env.gps.kl_accept_tol) * it.kl_bound
    np.testing.assert_allclose(res.info["kl"], [s.kl for s in steps])
    assert np.any(res.info["kl"] > 0.5 * res.info["kl_bound"])  # the bound is active, not trivially met


def test_progress_bar_goes_to_stderr(capsys, pendulum):
    ilqr(pendulum, 2, progress=True)
    err = capsys.readouterr().err
    assert "iLQR pendulum" in err and "2/2" in err


def test_bad_arguments_raise_clear_errors(pendulum):
    with pytest.raises(ParameterError, match="iterations"):
        ilqr(pendulum, -1)
    with pytest.raises(ParameterError, match="iterations"):
        gps(pendulum, 1.5)
    with pytest.raises(ParameterError, match="no iLQR settings"):
        ilqr(dataclasses.replace(pendulum, ilqr=None))
    with pytest.raises(ParameterError, match="alphas"):
        ilqr(pendulum, 1, settings=dataclasses.replace(pendulum.ilqr, alphas=()))


def test_an_ilqr_step_whose_rollout_diverges_is_refused_like_a_costlier_one(pendulum, monkeypatch):
    """The corrected double cartpole's iLQR from seed 2 tried a full step whose rollout overflowed to NaN,
    and the task refused to cost it ("xs contains NaN or inf"), ending a 45-job table2 run. A diverging
    candidate must lose the line search, not raise: here the full step is made to diverge on every
    iteration, and iLQR takes the next step size instead, with the same monotone descent."""
    import importlib

    mod = importlib.import_module("i2c.baselines.ilqr")  # (the package's name ilqr is the function)
    real = mod._line_search

    def diverging(env, xs, us, K, kff, alphas, u_limit):
        X, U = real(env, xs, us, K, kff, alphas, u_limit)
        X[0, len(xs) // 2:] = np.nan  # the largest step leaves the finite numbers halfway
        return X, U

    monkeypatch.setattr(mod, "_line_search", diverging)
    res = ilqr(pendulum, 8, seed=1, progress=False)
    alphas = np.asarray(pendulum.ilqr.alphas, dtype=float)
    taken = res.info["alpha"][res.info["alpha"] > 0]
    assert taken.size and np.all(taken < alphas.max())
    assert np.all(np.isfinite(res.costs)) and np.all(np.diff(res.costs) <= 0.0)
