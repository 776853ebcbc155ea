"""Nonlinear I2C: linearisation, the EM loop on a shortened pendulum, and the Table 2 command."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

import i2c.envs as envs
from i2c.graph import I2CPriors
from i2c.inference import run_em
from i2c.nonlinear import i2c_solve, linearised_models, planning_noise


def test_linearisation_is_exact_at_the_point():
    env = envs.make("cartpole")
    rng = np.random.default_rng(0)
    H = 7
    x = rng.standard_normal((H + 1, env.dim_x))
    u = rng.uniform(-3, 3, (H, env.dim_u))
    dyn, cost = linearised_models(env, x, u, env.sigma_eta)
    np.testing.assert_allclose(np.einsum("tij,tj->ti", dyn.A, x[:H]) + np.einsum("tij,tj->ti", dyn.B, u) + dyn.a,
                               env.dynamics(x[:H], u), rtol=1e-12, atol=1e-12)
    z = np.einsum("tij,tj->ti", cost.E, x[:H]) + np.einsum("tij,tj->ti", cost.F, u) + cost.e
    np.testing.assert_allclose(z, env.observe(x[:H], u), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cost.E_f @ x[H] + cost.e_f, env.features(x[H]), rtol=1e-12, atol=1e-12)
    # the cost observation reproduces the environment's cost at the point
    r = cost.z - z
    np.testing.assert_allclose(np.einsum("ti,tij,tj->t", r, cost.Theta, r), env.cost(x[:H], u), rtol=1e-10)


@pytest.mark.parametrize("method", ["complex", "fd"])
def test_jacobian_choices_agree(method):
    env = envs.make("double_cartpole")
    rng = np.random.default_rng(1)
    x = rng.standard_normal((4, env.dim_x))
    u = rng.uniform(-5, 5, (3, env.dim_u))
    a = linearised_models(env, x, u, env.sigma_eta, jacobians="env")
    b = linearised_models(env, x, u, env.sigma_eta, jacobians=method)
    tol = 1e-12 if method == "complex" else 1e-6
    np.testing.assert_allclose(a[0].A, b[0].A, rtol=tol, atol=tol)
    np.testing.assert_allclose(a[0].B, b[0].B, rtol=tol, atol=tol)
    np.testing.assert_allclose(a[1].E, b[1].E, rtol=tol, atol=tol)


def test_shortened_pendulum_swings_up_end_to_end():
    env = envs.make("pendulum", variant="corrected")
    res = i2c_solve(env, iterations=60, init_noise=1e-2, seed=0, progress=False, patience=10**6)
    assert res.n_iter == 60 and res.K.shape == (env.horizon, 1, 2) and res.Sigma_k.shape == (env.horizon, 1, 1)
    assert res.predicted_cost[0] == pytest.approx(101 * 400, rel=1e-3)  # the hanging start, terminal included
    assert res.final_cost < 0.5 * res.predicted_cost[0]
    ratios = res.alpha[1:] / res.alpha[:-1]  # the M-step's update-ratio bound (seed eq. 10)
    assert np.all(np.abs(np.log(ratios)) <= -np.log(env.i2c.alpha_update_tol) * (1 + 1e-12))
    theta, omega = res.x_mean[-1]
    assert abs(np.angle(np.exp(1j * theta))) < 0.3  # near upright (modulo 2 pi)
    ro = env.rollout(res.K, res.k, trials=5, seed=0)
    assert abs(ro.costs.mean() / res.final_cost - 1) < 0.1


def test_first_iteration_is_linear_i2c_on_the_linearisation():
    """Nonlinear I2C's first E-step is linear I2C on the linearisation about the prior rollout."""

    env = envs.make("pendulum")
    H = env.horizon
    x = np.zeros((H + 1, 2))
    x[:, 0] = np.pi
    u = np.zeros((H, 1))
    dyn, cost = linearised_models(env, x, u, planning_noise(env))  # the noise I2C plans with
    pri = I2CPriors(x0_mean=env.x0, x0_cov=env.i2c.sigma_x0, u_mean=u, u_cov=np.broadcast_to(env.i2c.sigma_u0, (H, 1, 1)),
                    horizon=H)
    lin = run_em((dyn, cost), pri, env.i2c.alpha, max_iter=1, progress=False)
    non = i2c_solve(env, iterations=1, progress=False)
    np.testing.assert_allclose(non.x_mean, lin.x_mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(non.K, lin.K, rtol=1e-8, atol=1e-10)


def test_table2_command_writes_csv_and_json(tmp_path):
    out = tmp_path / "t2"
    cmd = [sys.executable, "-m", "i2c.experiments", "table2", "--tasks", "pendulum", "--algorithms", "i2c,ilqr",
           "--iterations", "3", "--trials", "3", "--seeds", "1", "--out", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    rows = json.loads(res.stdout.strip().splitlines()[-1])
    assert [r["algorithm"] for r in rows] == ["i2c", "ilqr"]
    with open(out / "table2.csv") as f:
        table = list(csv.DictReader(f))
    assert list(table[0]) == ["task", "algorithm", "restarts", "predicted_cost", "evaluated_mean", "evaluated_std",
                              "ratio",
                              "seconds_per_iteration"]
    assert (out / "table2.md").exists() and (out / "costs_pendulum.png").exists()
    assert (out / "trajectories_pendulum.png").exists()


def test_linearisation_point_is_the_tasks_unless_given():
    """Each task carries its default linearisation (the cartpole about the closed-loop rollout, the double
    cartpole about the posterior); the point chosen changes the E-steps, and an unknown one is refused by name."""
    from fgraph.exceptions import ParameterError
    from i2c.envs.base import I2CSettings

    assert envs.make("pendulum").i2c.about == "filtered"
    assert envs.make("cartpole").i2c.about == "rollout"
    assert envs.make("double_cartpole").i2c.about == "posterior"
    env = envs.make("pendulum", variant="corrected")
    runs = {a: i2c_solve(env, iterations=12, init_noise=1e-2, seed=0, progress=False, patience=10**6, about=a)
            for a in ("filtered", "posterior")}
    default = i2c_solve(env, iterations=12, init_noise=1e-2, seed=0, progress=False, patience=10**6)
    np.testing.assert_array_equal(default.predicted_cost, runs["filtered"].predicted_cost)
    assert not np.allclose(runs["posterior"].predicted_cost[2:], runs["filtered"].predicted_cost[2:], rtol=1e-9)
    with pytest.raises(ParameterError, match="about"):
        i2c_solve(env, iterations=2, progress=False, about="prior")
    with pytest.raises(ParameterError, match="I2CSettings.about"):
        I2CSettings(alpha=1.0, alpha_update_tol=0.9, sigma_u0=[[1.0]], iterations=1, sigma_x0=np.eye(2), about="x")
