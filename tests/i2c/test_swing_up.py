"""The planner's weights ``Qf`` and ``Q``, its process noise and its restarts: what they change (the plan) and what they
do not (the task's cost)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import fgraph as fg
from i2c import envs
from i2c.envs.settings import I2CSettings
from i2c.nonlinear import i2c_solve, planning_noise
from i2c.table2 import swung_up


def _cost_by_hand(env, xs, us):
    """The task's cost written out: ``sum_t (z_t - z_g)' Theta (z_t - z_g)`` plus ``phi(x_H)`` weighted by Q."""
    total = 0.0
    for t in range(us.shape[0]):
        d = env.observe(xs[t], us[t]) - env.z_goal
        total += d @ env.Theta @ d
    d = env.features(xs[-1]) - env.phi_goal
    return total + d @ env.Q @ d


def test_the_predicted_cost_is_the_tasks_cost_whatever_terminal_weight_the_planner_uses():
    env = envs.make("pendulum")
    res = i2c_solve(env, iterations=3, init_noise=1e-2, seed=0, progress=False, Qf=50.0 * env.Q)
    assert res.final_cost == pytest.approx(_cost_by_hand(env, np.array(res.x_mean), np.array(res.u_mean)),
                                           rel=1e-10)


@pytest.mark.slow
def test_a_seed_that_left_the_cart_away_swings_up_with_the_tasks_terminal_weight():
    """Cartpole seed 1: with the paper's terminal weight the plan leaves the cart over 3 m from its goal."""
    env = envs.make("cartpole")
    paper = i2c_solve(env, init_noise=1e-2, seed=1, progress=False, patience=10**9, Qf=env.Q, Q=env.Q,
                      about="posterior")
    ours = i2c_solve(env, init_noise=1e-2, seed=1, progress=False, patience=10**9)
    last = env.horizon - env.horizon // 10
    xs_paper, xs = np.array(paper.x_mean)[last:], np.array(ours.x_mean)[last:]
    assert np.abs(xs_paper[:, 0]).min() > 2.0
    assert np.abs(xs[:, 0]).max() < 0.5  # the cart home
    assert np.all(np.cos(xs[:, 1]) > np.cos(0.3))  # the pole within 0.3 rad of upright


@pytest.mark.slow
def test_a_held_out_seed_that_dropped_the_pole_swings_up_with_the_carts_running_weight():
    """Cartpole seed 14: with the cart weighed 1 at every step the plan drops the pole in the judged tenth."""
    env = envs.make("cartpole")
    assert env.i2c.Q[0, 0] == 10.0 and np.array_equal(np.delete(np.diag(env.i2c.Q), 0), np.delete(np.diag(env.Q), 0))
    loose = i2c_solve(env, init_noise=1e-2, seed=14, progress=False, patience=10**9, Q=env.Q)
    ours = i2c_solve(env, init_noise=1e-2, seed=14, progress=False, patience=10**9)
    assert not swung_up(env, np.array(loose.x_mean))
    assert swung_up(env, np.array(ours.x_mean))
    ro = env.rollout(ours.K, ours.k, trials=10, seed=14, noise=True)
    assert np.all(swung_up(env, ro.xs))


def test_a_constant_initial_input_breaks_the_symmetry_and_its_negative_finds_the_mirror_image():
    env = envs.make("pendulum")
    runs = [i2c_solve(env, iterations=50, init_noise=0.0, progress=False, patience=10**9, u_init=s * 1e-2)
            for s in (1.0, -1.0)]
    xp, xm = (np.array(r.x_mean) for r in runs)
    assert np.abs(xp[-1, 0] - np.pi) > 1.0  # left the hanging state
    np.testing.assert_allclose(xm[:, 0], 2 * np.pi - xp[:, 0], atol=1e-6)  # the mirror image: angle
    np.testing.assert_allclose(xm[:, 1], -xp[:, 1], atol=1e-6)  # and velocity
    np.testing.assert_allclose(np.array(runs[1].u_mean), -np.array(runs[0].u_mean), atol=1e-6)
    hanging = i2c_solve(env, iterations=40, init_noise=0.0, progress=False, patience=10**9)
    assert np.abs(np.array(hanging.x_mean)[:, 0] - np.pi).max() < 1e-6  # no symmetry breaking, no swing


def test_the_cartpoles_ask_for_the_cart_at_the_end_and_the_pendulum_keeps_the_papers_terminal_weight():
    assert envs.make("pendulum").i2c.Qf is None
    for task, cart in (("cartpole", [0, 3]), ("double_cartpole", [0, 5])):  # features q and q_dot
        env = envs.make(task)
        Qf, Q = np.diag(env.i2c.Qf), np.diag(env.Q)
        assert np.all(Qf[cart] >= 1e3 * Q[cart])
        poles = [i for i in range(env.dim_phi) if i not in cart]
        np.testing.assert_array_equal(Qf[poles], Q[poles])


def test_a_terminal_weight_that_is_not_psd_is_refused():
    env = envs.make("pendulum")
    with pytest.raises(fg.ParameterError, match="Qf"):
        I2CSettings(alpha=0.01, alpha_update_tol=0.99, sigma_u0=[[0.2]], iterations=1, sigma_x0=1e-6 * np.eye(2),
                    Qf=-np.eye(3))
    with pytest.raises(fg.ParameterError, match="Qf"):
        i2c_solve(env, iterations=1, progress=False, Qf=np.eye(2))


def test_mpc_on_the_cartpole_keeps_a_linearisation_its_replans_take():
    from i2c.mpc import ABOUT, I2CPlanner

    planner = I2CPlanner(envs.make("cartpole"))
    assert envs.make("cartpole").i2c.about not in ABOUT
    assert planner.about == "posterior"


def test_the_planners_running_weight_changes_the_plan_not_the_cost_it_reports():
    env = envs.make("cartpole", horizon=100)
    Q = env.Q.copy()
    Q[0, 0] = 10.0  # the cart
    ours = i2c_solve(env, iterations=3, init_noise=1e-2, seed=0, progress=False, Q=Q)
    xs, us = np.array(ours.x_mean), np.array(ours.u_mean)
    assert ours.final_cost == pytest.approx(_cost_by_hand(env, xs, us), rel=1e-10)  # the task's cost, weight 1
    paper = i2c_solve(env, iterations=3, init_noise=1e-2, seed=0, progress=False, Q=env.Q)
    assert not np.allclose(np.array(paper.u_mean), us)  # another plan
    by_settings = i2c_solve(env.replace(i2c=dataclasses.replace(env.i2c, Q=Q)), iterations=3, init_noise=1e-2,
                            seed=0, progress=False)
    np.testing.assert_array_equal(np.array(by_settings.u_mean), us)  # I2CSettings.Q is the default


def test_a_running_weight_that_is_not_psd_or_of_another_shape_is_refused():
    env = envs.make("pendulum")
    with pytest.raises(fg.ParameterError, match="I2CSettings.Q"):
        I2CSettings(alpha=0.01, alpha_update_tol=0.99, sigma_u0=[[0.2]], iterations=1, sigma_x0=1e-6 * np.eye(2),
                    Q=-np.eye(3))
    with pytest.raises(fg.ParameterError, match="Q must have the shape"):
        i2c_solve(env, iterations=1, progress=False, Q=np.eye(2))


def test_restarts_keep_the_cheapest_of_the_seeded_starts_and_one_start_is_the_plain_plan():
    env = envs.make("pendulum")
    kw = dict(iterations=5, init_noise=0.3, progress=False, patience=10**9)
    plain = i2c_solve(env, seed=4, **kw)
    one = i2c_solve(env, seed=4, restarts=1, **kw)
    np.testing.assert_array_equal(np.array(one.u_mean), np.array(plain.u_mean))
    assert one.restart_costs is None
    starts = [plain] + [i2c_solve(env, seed=[4, k], **kw) for k in (1, 2)]
    three = i2c_solve(env, seed=4, restarts=3, **kw)
    np.testing.assert_array_equal(three.restart_costs, [r.final_cost for r in starts])
    best = starts[int(np.argmin(three.restart_costs))]
    np.testing.assert_array_equal(np.array(three.u_mean), np.array(best.u_mean))
    assert three.final_cost == min(r.final_cost for r in starts)
    assert len(set(three.restart_costs)) == 3  # three different starts


def test_restarts_need_an_int_seed_and_a_positive_count():
    env = envs.make("pendulum")
    with pytest.raises(fg.ParameterError, match="int seed"):
        i2c_solve(env, iterations=1, progress=False, restarts=2, seed=np.random.default_rng(0))
    with pytest.raises(fg.ParameterError, match="restarts"):
        i2c_solve(env, iterations=1, progress=False, restarts=0)


def test_the_paper_pendulum_plans_with_the_noise_its_simulator_adds_and_the_cartpoles_with_sigma_eta():
    pend = envs.make("pendulum")
    np.testing.assert_array_equal(planning_noise(pend), pend.sigma_eta @ pend.sigma_eta.T)  # diag(1e-24, 1e-6)
    for env in (envs.make("pendulum", variant="corrected"), envs.make("cartpole"), envs.make("double_cartpole")):
        np.testing.assert_array_equal(planning_noise(env), env.sigma_eta)  # the simulator's already, or the paper's
    kw = dict(iterations=3, init_noise=1e-2, progress=False, patience=10**9)
    default = i2c_solve(pend, **kw)
    given = i2c_solve(pend, sigma_eta=np.diag([1e-24, 1e-6]), **kw)
    np.testing.assert_array_equal(np.array(default.u_mean), np.array(given.u_mean))
    papers = i2c_solve(pend, sigma_eta=pend.sigma_eta, **kw)
    assert np.abs(np.array(papers.u_mean) - np.array(default.u_mean)).max() > 1e-5  # the noise changes the plan
    assert default.final_cost == pytest.approx(float(pend.trajectory_cost(default.x_mean, default.u_mean)))


def test_a_planning_noise_that_is_not_a_covariance_is_refused():
    env = envs.make("pendulum")
    with pytest.raises(fg.ParameterError, match="sigma_eta must be None, 'simulator' or a covariance"):
        dataclasses.replace(env.i2c, sigma_eta="simulated")
    with pytest.raises(fg.ParameterError, match="sigma_eta must be a covariance or 'simulator'"):
        i2c_solve(env, iterations=1, progress=False, sigma_eta="simulated")
    with pytest.raises(fg.ParameterError, match="sigma_eta"):
        i2c_solve(env, iterations=1, progress=False, sigma_eta=-np.eye(2))
    with pytest.raises(fg.DimensionError, match="sigma_eta"):
        i2c_solve(env, iterations=1, progress=False, sigma_eta=np.eye(3))


def _velocity_defect(env, res) -> float:
    """How far the plan's mean trajectory is from one of the dynamics: sum over steps of
    ``|f(x_t, u_t) - x_{t+1}|`` in the velocity."""
    x, u = np.array(res.x_mean), np.array(res.u_mean)
    return float(np.abs(env.dynamics(x[:-1], u) - x[1:])[:, 1].sum())


@pytest.mark.slow
@pytest.mark.parametrize("seed", [14, 20])
def test_pendulum_plans_with_the_simulators_noise_are_trajectories_their_controllers_follow(seed):
    """Held-out seeds 14 and 20: planned with the paper's reading of sigma_eta (velocity variance 1e-3, 1000 times
    the simulator's) the plan is up but moves the pendulum by the noise's posterior mean (a velocity defect of
    2.7 and 5.8 rad/s over the horizon) and none of its controller's rollouts swings up; with the simulator's
    noise the plan is a trajectory of the dynamics and every rollout swings up."""
    env = envs.make("pendulum")
    kw = dict(seed=seed, init_noise=1e-2, progress=False, patience=10**9)
    papers = i2c_solve(env, sigma_eta=env.sigma_eta, **kw)
    ours = i2c_solve(env, **kw)
    for res in (papers, ours):
        assert swung_up(env, res.x_mean)
    assert _velocity_defect(env, papers) > 1.0 and _velocity_defect(env, ours) < 0.1
    assert not np.any(swung_up(env, env.rollout(papers.K, papers.k, trials=30, seed=seed).xs))
    assert np.all(swung_up(env, env.rollout(ours.K, ours.k, trials=30, seed=seed).xs))
