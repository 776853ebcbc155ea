"""I2C on the engine's nonlinear node: every inference method is LQR on a linear system (against a plain
Riccati recursion), the linearisation reproduces the hand-linearised I2C loop, the sigma-point rules
regress about the densities they name, and bad options get named errors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

import fgraph as fg
from fgraph.messages.approximations import Cubature, GaussHermite
from i2c.approximate import INFERENCE, env_chain, inference_method
from i2c.envs import make
from i2c.envs.base import Env
from i2c.envs.settings import I2CSettings
from i2c.graph import I2CPriors
from i2c.inference import estep_chain, update_alpha, update_priors
from i2c.nonlinear import i2c_solve, linearised_models, planning_noise
from i2c.table2 import swung_up

A_LIN = np.array([[1.0, 0.1], [-0.2, 0.95]])
B_LIN = np.array([[0.0], [0.1]])


@dataclass(frozen=True, eq=False)
class LinearEnv(Env):
    """``x' = A x + B u`` with the features ``phi(x) = x``: LQR with ``Q`` on the state."""

    feature_spec = (("x", 0), ("x", 1))
    state_names = ("p", "v")
    feature_names = ("p", "v")

    def _step(self, x, u, xp):
        return x @ A_LIN.T + u @ B_LIN.T


def _linear_env(alpha=1.0, sigma_u=2.0, horizon=25):
    return LinearEnv(name="linear", variant="paper", dt=0.1, horizon=horizon, x0=np.array([1.0, -0.5]),
                     sigma_x0=np.zeros((2, 2)), sigma_eta=np.zeros((2, 2)), u_low=np.array([-1e6]),
                     u_high=np.array([1e6]), Q=np.diag([1.0, 0.3]), R=np.array([[0.5]]),
                     x_goal=np.array([0.4, 0.0]),
                     i2c=I2CSettings(alpha=alpha, alpha_update_tol=1.0, sigma_u0=[[sigma_u]], iterations=1,
                                     sigma_x0=np.zeros((2, 2)), about="posterior"))


def _riccati(env, alpha, sigma_u):
    """Finite-horizon LQR by the plain affine Riccati recursion for the cost
    ``alpha [(x - x_g)' Q (x - x_g) + u' R u] + u' Sigma_u^-1 u`` (the input prior is an input cost), terminal
    ``alpha (x_H - x_g)' Q (...)``: ``u_t = K_t x_t + k_t``."""
    Q, xg = alpha * env.Q, env.x_goal
    R = alpha * env.R + np.linalg.solve(np.atleast_2d(sigma_u), np.eye(1))
    P, p = Q.copy(), Q @ xg
    K = np.zeros((env.horizon, 1, 2))
    k = np.zeros((env.horizon, 1))
    for t in reversed(range(env.horizon)):
        S = R + B_LIN.T @ P @ B_LIN
        K[t] = -np.linalg.solve(S, B_LIN.T @ P @ A_LIN)
        k[t] = np.linalg.solve(S, B_LIN.T @ p)
        Acl = A_LIN + B_LIN @ K[t]
        P, p = Q + A_LIN.T @ P @ Acl, Q @ xg + Acl.T @ p
    return K, k


@pytest.mark.parametrize("inference", INFERENCE)
def test_on_a_linear_system_every_inference_method_is_the_lqr_controller(inference):
    alpha, sigma_u = 3.0, 2.0
    env = _linear_env(alpha, sigma_u)
    K, k = _riccati(env, alpha, sigma_u)
    res = i2c_solve(env, progress=False, inference=inference)
    np.testing.assert_allclose(res.policy.K, K, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(res.policy.k, k, rtol=1e-8, atol=1e-9)


def _hand_i2c(env, iterations, about):
    """The paper's nonlinear I2C loop written with the hand linearisation (Jacobians at the points, one
    linear E-step per iteration): the reference the node-based linearisation must reproduce."""
    s = env.i2c
    H, du = env.horizon, env.dim_u
    priors = I2CPriors(x0_mean=env.x0, x0_cov=s.sigma_x0, u_mean=np.zeros((H, du)),
                       u_cov=np.broadcast_to(s.sigma_u0, (H, du, du)), horizon=H)
    x_bar, u_bar, x_obs = env.open_loop(np.zeros((H, du))), np.zeros((H, du)), None
    alpha = s.alpha
    costs = []
    for _ in range(iterations):
        dyn, cost = linearised_models(env, x_bar, u_bar, env.sigma_eta, x_obs=x_obs)
        step = estep_chain(dyn, cost, priors, alpha)
        costs.append(env.trajectory_cost(step.x_mean, step.u_mean))
        alpha = update_alpha(step, alpha, delta_alpha=1.0 / s.alpha_update_tol)
        priors = update_priors(step)
        if about == "filtered":
            x_bar = np.concatenate([step.filtered_mean, step.predicted_mean[-1:]])
            u_bar = np.array(step.filtered_u_mean)
            x_obs = np.concatenate([env.x0[None], step.predicted_mean])
        else:
            x_bar, u_bar, x_obs = np.array(step.x_mean), np.array(step.u_mean), None
    return np.array(costs), step


@pytest.mark.parametrize("about", ["filtered", "posterior"])
def test_the_linearisation_on_the_node_reproduces_the_hand_linearised_loop(about):
    env = make("pendulum", horizon=40)
    ref, step = _hand_i2c(env, 6, about)
    res = i2c_solve(env, iterations=6, about=about, tol=0.0, progress=False)
    np.testing.assert_allclose(res.predicted_cost, ref, rtol=1e-9)
    np.testing.assert_allclose(res.x_mean, step.x_mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(res.u_mean, step.u_mean, rtol=1e-8, atol=1e-10)


def test_a_sigma_point_e_step_regresses_the_dynamics_about_the_filtered_joint():
    env = make("pendulum", horizon=20)
    inf = inference_method("cubature")
    H, du = env.horizon, env.dim_u
    priors = I2CPriors(x0_mean=env.x0, x0_cov=env.i2c.sigma_x0, u_mean=np.full((H, du), 0.1),
                       u_cov=np.broadcast_to(env.i2c.sigma_u0, (H, du, du)), horizon=H)
    ic = env_chain(env, priors, env.i2c.alpha, env.sigma_eta, inference=inf)
    lin = fg.chain.linearize_chain(ic.chain)
    post = fg.run(lin)
    joint = post.forward_message("sd").to("moments")  # the filtered joint of (x_t, u_t)
    n = env.dim_x

    def f(s):
        return env.dynamics(s[..., :n], s[..., n:])

    A, b, Om = Cubature().slr(f, joint.mean, joint.cov)
    node = lin.section.nodes["f"]
    np.testing.assert_allclose(node.A, A, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(node.b, b, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(node.Omega, Om, rtol=1e-9, atol=1e-15)
    assert np.trace(Om[-1]) > 0  # the regression's error is part of the model, not thrown away
    gh = inference_method("gauss-hermite").approximation
    assert isinstance(gh, GaussHermite) and gh.degree == 3


def test_posterior_linearisation_relinearises_inside_each_e_step():
    env = make("pendulum", horizon=30)
    one = i2c_solve(env, iterations=1, inference="cubature", init_noise=0.5, progress=False)
    pl = i2c_solve(env, iterations=1, inference="posterior-linearization", relinearizations=4, init_noise=0.5,
                   progress=False)
    # the relinearised E-step is linearised about its own posterior: relinearising once more moves nothing
    ic = pl.estep.graph
    again = fg.run(fg.chain.linearize_chain(env_chain(env, ic.priors, ic.alpha, planning_noise(env),
                                                      inference=inference_method("cubature")).chain,
                                            about=pl.estep.posterior))
    assert np.abs(again.marginal("x").mean - pl.x_mean).max() < 1e-3 * np.abs(pl.x_mean - one.x_mean).max()


@pytest.mark.parametrize("bad, match", [({"inference": "ukf"}, "inference must be one of"),
                                        ({"inference": "cubature", "relinearizations": -1}, "relinearizations"),
                                        ({"inference": "cubature", "jacobians": "magic"}, "jacobians")])
def test_bad_inference_options_get_named_errors(bad, match):
    with pytest.raises(fg.ParameterError, match=match):
        i2c_solve(make("pendulum", horizon=5), iterations=1, progress=False, **bad)


@pytest.mark.slow
@pytest.mark.parametrize("inference", ["cubature", "gauss-hermite"])
def test_quadrature_i2c_plans_the_pendulum_swing_up(inference):
    env = make("pendulum")
    res = i2c_solve(env, inference=inference, init_noise=1e-2, progress=False)
    assert swung_up(env, res.x_mean)


@pytest.mark.slow
def test_the_settled_cubature_controller_holds_the_pendulum_under_noise():
    env = make("pendulum")
    res = i2c_solve(env, inference="cubature", init_noise=1e-2, progress=False)
    ro = env.rollout(res.policy.K, res.policy.k, trials=10, seed=3)
    assert swung_up(env, ro.xs).all()
    raw = i2c_solve(env, inference="cubature", init_noise=1e-2, progress=False, settle=False)
    assert swung_up(env, raw.x_mean)  # the plan swings up; its controller alone would not hold it
