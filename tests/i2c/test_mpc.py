"""Receding-horizon I2C and iLQR-MPC (i2c.mpc) and the ``mpc`` experiment.

The references are independent of the code under test: a plain numpy Riccati recursion and
``scipy.linalg.solve_discrete_are`` for the linear system, :meth:`Env.rollout` for the simulator's noise,
explicit indexing for the shift.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg as sla

from fgraph.exceptions import DimensionError, ParameterError

from i2c import envs
from i2c.baselines.ilqr import ilqr
from i2c.envs.base import Env
from i2c.envs.settings import I2CSettings, ILQRSettings
from i2c.experiments import main
from i2c.mpc import I2CPlanner, ILQRPlanner, closed_loop, shift_steps

# the double integrator: unstable enough that the gain matters, x = [position, velocity]
A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.005], [0.1]])
Q = np.eye(2)
R = np.array([[1.0]])
LQR_RTOL = 1e-6


class LinearEnv(Env):
    """``x' = A x + B u`` with the cost ``x' Q x + u' R u`` (features ``phi(x) = x``, goal 0)."""

    feature_spec = (("x", 0), ("x", 1))
    state_names = ("p", "v")

    def _step(self, x, u, xp):
        return x @ A.T + u @ B.T


def linear_env(horizon: int) -> LinearEnv:
    # no process noise, x0 known exactly, a flat input prior; u is not clipped
    return LinearEnv(name="linear", variant="corrected", dt=0.1, horizon=horizon, x0=np.array([1.0, -0.5]),
                     sigma_x0=np.zeros((2, 2)), sigma_eta=np.zeros((2, 2)), u_low=np.array([-1e9]),
                     u_high=np.array([1e9]), Q=Q, R=R,
                     i2c=I2CSettings(alpha=1.0, alpha_update_tol=1.0, sigma_u0=[[1e6]], iterations=3,
                                     sigma_x0=np.zeros((2, 2)), about="posterior"),
                     ilqr=ILQRSettings(iterations=5, alphas=(1.0, 0.5, 0.1), mult_lmbda=1.6, tolgrad=1e-12,
                                       tolfun=1e-14, u_limit=1e9, cost_scale=1.0))


def riccati_first_gain(H: int) -> np.ndarray:
    """``K_0`` of the ``H``-step LQR with terminal weight ``Q``: ``u_0 = K_0 x_0`` (plain numpy)."""
    P = Q.copy()
    K = None
    for _ in range(H):
        K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A + B @ K)
        P = 0.5 * (P + P.T)
    return K


@pytest.fixture(scope="module")
def pendulum():
    return envs.make("pendulum", horizon=20)


@pytest.fixture(scope="module")
def pendulum_plan(pendulum):
    planner = I2CPlanner(pendulum, iterations=1, offline_iterations=5)
    return planner, planner.plan()


# --------------------------------------------------------------------------- the shift
def test_shift_steps_advances_and_repeats_the_last_entry():
    rng = np.random.default_rng(0)
    a = rng.standard_normal((7, 2, 3))
    for s in range(7):
        out = shift_steps(a, s)
        expected = np.stack([a[min(t + s, 6)] for t in range(7)])
        assert np.array_equal(out, expected)


def test_shifted_plan_is_the_previous_plan_one_step_on(pendulum_plan):
    _, plan = pendulum_plan
    x = np.array([3.0, 0.25])
    for s in (1, 3):
        w = plan.shifted(s, x)
        H = plan.horizon
        idx = [min(t + s, H - 1) for t in range(H)]
        assert np.array_equal(w.priors.u_mean, plan.priors.u_mean[idx])
        assert np.array_equal(w.priors.u_cov, plan.priors.u_cov[idx])
        assert np.array_equal(w.priors.x0_mean, x)
        assert np.array_equal(w.priors.x0_cov, plan.priors.x0_cov)
        assert w.alpha == plan.alpha
        xi = [min(t + s, H) for t in range(H + 1)]
        assert np.array_equal(w.x_lin[1:], plan.x_lin[xi][1:]) and np.array_equal(w.x_lin[0], x)
        assert np.array_equal(w.u_lin, plan.u_lin[idx])
        assert np.array_equal(w.K, plan.K[idx]) and np.array_equal(w.k, plan.k[idx])


def test_shifted_plan_resets_the_input_covariance_when_asked(pendulum_plan):
    _, plan = pendulum_plan
    w = plan.shifted(1, plan.x_mean[1], u_cov=[[0.3]])
    assert np.array_equal(w.priors.u_cov, np.full((plan.horizon, 1, 1), 0.3))


# --------------------------------------------------------------------------- against LQR
@pytest.mark.parametrize("apply", ["feedback", "mean"])
def test_linear_mpc_applies_the_first_lqr_input_from_every_state(apply):
    env = linear_env(30)
    planner = I2CPlanner(env, iterations=2, delta_alpha=1.0, u_cov=[[1e6]])
    run = closed_loop(env, planner, episodes=1, apply=apply)
    K0 = riccati_first_gain(30)
    expected = run.xs[0, :-1] @ K0.T
    assert run.plan_seconds.shape == (1, 29)
    np.testing.assert_allclose(run.us[0], expected, rtol=LQR_RTOL, atol=LQR_RTOL * np.abs(expected).max())
    # without noise the states are the closed loop of that gain
    x = env.x0
    for t in range(30):
        x = A @ x + B @ (K0 @ x)
        np.testing.assert_allclose(run.xs[0, t + 1], x, rtol=1e-5, atol=1e-8)


def test_linear_mpc_with_a_long_horizon_is_the_infinite_horizon_lqr():
    H = 120
    P = sla.solve_discrete_are(A, B, Q, R)
    K_inf = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    assert np.allclose(riccati_first_gain(H), K_inf, rtol=1e-6)  # the horizon is long enough for the limit
    env = linear_env(H).replace(x0=np.array([-2.0, 1.0]))
    run = closed_loop(env, I2CPlanner(env, iterations=1, delta_alpha=1.0, u_cov=[[1e6]]), episodes=1,
                      replan_every=10)
    replans = run.xs[0, 10:-1:10]
    np.testing.assert_allclose(run.us[0, 10::10], replans @ K_inf.T, rtol=1e-5, atol=1e-7)


def test_linear_ilqr_mpc_applies_the_first_lqr_input():
    env = linear_env(30)
    run = closed_loop(env, ILQRPlanner(env, iterations=2), episodes=1)
    expected = run.xs[0, :-1] @ riccati_first_gain(30).T
    np.testing.assert_allclose(run.us[0], expected, rtol=1e-6, atol=1e-8)


def test_shifted_covariances_anchor_the_replan_to_the_previous_plan():
    # the default warm start keeps the last posterior's covariances, which shrink with every M-step: the
    # replanned input moves towards LQR's as EM iterations are added, but stays further from it than a replan
    # from the flat prior covariance does with a single iteration
    env = linear_env(10)
    K0 = riccati_first_gain(10)

    def error(**options):
        run = closed_loop(env, I2CPlanner(env, delta_alpha=1.0, **options), episodes=1)
        return np.max(np.abs(run.us[0] - run.xs[0, :-1] @ K0.T))

    one, four, reset = error(iterations=1), error(iterations=4), error(iterations=1, u_cov=[[1e6]])
    assert reset < 1e-6 * np.abs(env.x0).max() < four < one


# --------------------------------------------------------------------------- the simulator and seeds
def test_without_replans_the_loop_is_the_paper_evaluation(pendulum, pendulum_plan):
    planner, plan = pendulum_plan
    run = closed_loop(pendulum, planner, episodes=4, seed=3, replan_every=pendulum.horizon, first_plan=plan)
    ro = pendulum.rollout(plan.K, plan.k, trials=4, seed=3)
    assert run.plan_seconds.shape == (4, 0)
    np.testing.assert_allclose(run.xs, ro.xs, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.costs, ro.costs, rtol=1e-12)


def test_process_noise_is_the_noise_of_rollout():
    env = envs.make("cartpole", variant="corrected", horizon=5)
    w = env.process_noise(5, 3, seed=7)
    ro = env.rollout(np.zeros((5, 1, 4)), np.zeros((5, 1)), trials=3, seed=7)
    x = np.broadcast_to(env.x0, (3, 4))
    for t in range(5):
        x = env.dynamics(x, np.zeros((3, 1))) + w[t]
        np.testing.assert_array_equal(ro.xs[:, t + 1], x)


def test_mpc_run_is_reproducible_from_its_seed(pendulum, pendulum_plan):
    planner, plan = pendulum_plan
    a = closed_loop(pendulum, planner, episodes=2, seed=5, replan_every=4, first_plan=plan)
    b = closed_loop(pendulum, planner, episodes=2, seed=5, replan_every=4, first_plan=plan)
    c = closed_loop(pendulum, planner, episodes=2, seed=6, replan_every=4, first_plan=plan)
    assert np.array_equal(a.xs, b.xs) and np.array_equal(a.us, b.us)
    assert not np.array_equal(a.xs, c.xs)
    assert a.xs.shape == (2, 21, 2) and a.plan_seconds.shape == (2, 4)


def test_replanning_changes_what_is_applied(pendulum, pendulum_plan):
    planner, plan = pendulum_plan
    run = closed_loop(pendulum, planner, episodes=1, seed=0, first_plan=plan)
    ol = pendulum.rollout(plan.K, plan.k, trials=1, seed=0)
    assert np.array_equal(run.us[0, 0], ol.us[0, 0])  # the first input is the offline plan's
    assert not np.allclose(run.us[0, 1:], ol.us[0, 1:])


# --------------------------------------------------------------------------- bad options
def test_bad_options_raise_named_errors(pendulum, pendulum_plan):
    planner, plan = pendulum_plan
    with pytest.raises(ParameterError, match="iterations"):
        I2CPlanner(pendulum, iterations=0)
    with pytest.raises(ParameterError, match="about"):
        I2CPlanner(pendulum, about="rollout")
    with pytest.raises(ParameterError, match="delta_alpha"):
        I2CPlanner(pendulum, delta_alpha=0.5)
    with pytest.raises(ParameterError, match="u_cov"):
        I2CPlanner(pendulum, u_cov=[[-1.0]])
    with pytest.raises(ParameterError, match="method"):
        I2CPlanner(pendulum, method="fast")
    with pytest.raises(ParameterError, match="environment"):
        I2CPlanner("pendulum")
    with pytest.raises(ParameterError, match="iterations"):
        ILQRPlanner(pendulum, iterations=-1)
    with pytest.raises(ParameterError, match="apply"):
        closed_loop(pendulum, planner, apply="open", first_plan=plan)
    with pytest.raises(ParameterError, match="replan_every"):
        closed_loop(pendulum, planner, replan_every=21, first_plan=plan)
    with pytest.raises(ParameterError, match="episodes"):
        closed_loop(pendulum, planner, episodes=0, first_plan=plan)
    with pytest.raises(ParameterError, match="planner"):
        closed_loop(pendulum, object(), first_plan=plan)
    with pytest.raises(DimensionError):
        closed_loop(envs.make("cartpole"), planner, first_plan=plan)
    with pytest.raises(ParameterError, match="below"):
        plan.shifted(20, plan.x_mean[0])
    with pytest.raises(ParameterError, match="steps"):
        plan.shifted(0, plan.x_mean[0])
    with pytest.raises(DimensionError):
        plan.shifted(1, [1.0, 2.0, 3.0])
    with pytest.raises(ParameterError, match="below"):
        shift_steps(np.zeros(3), 3)
    with pytest.raises(DimensionError, match="us_init"):
        ilqr(pendulum, 1, progress=False, us_init=np.zeros((5, 1)))
    with pytest.raises(ParameterError, match="steps"):
        pendulum.process_noise(0, 1)


# --------------------------------------------------------------------------- the command
def test_mpc_command_prints_json_last_and_writes_its_files(tmp_path, capsys):
    out = tmp_path / "mpc"
    assert main(["mpc", "--task", "pendulum", "--episodes", "2", "--replan-every", "50", "--offline-iters", "3",
                 "--no-gif", "--out", str(out)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    r = json.loads(last)
    for key in ("mpc_closed_loop_cost", "open_loop_cost", "ilqr_mpc_cost", "plan_ms_per_step"):
        assert isinstance(r[key], float) and np.isfinite(r[key])
    assert r["episodes"] == 2 and r["replan_every"] == 50
    assert (out / "mpc_pendulum.md").read_text().count("\n| ") >= 4
    assert (out / "mpc_pendulum.csv").read_text().splitlines()[0].startswith("controller,")
    from PIL import Image

    with Image.open(out / "mpc_pendulum.png") as im:
        assert im.format == "PNG" and im.size[0] <= 2000


def test_mpc_command_rejects_bad_options(capsys):
    with pytest.raises(SystemExit) as e:
        main(["mpc", "--task", "double_cartpole"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["mpc", "--episodes", "0"])
    assert e.value.code == 2


@pytest.mark.slow
def test_mpc_command_writes_a_gif(tmp_path):
    out = tmp_path / "mpc"
    assert main(["mpc", "--task", "pendulum", "--episodes", "1", "--replan-every", "50", "--offline-iters", "3",
                 "--out", str(out)]) == 0
    from PIL import Image

    with Image.open(out / "mpc_pendulum.gif") as im:
        assert im.format == "GIF" and im.n_frames > 10
