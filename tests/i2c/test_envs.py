"""The swing-up environments: Jacobians vs finite differences, the paper's tables, physics of both variants,
the seeded simulator and its noise law."""

from __future__ import annotations

import numpy as np
import pytest

from fgraph.exceptions import DimensionError, ParameterError
from i2c.envs import ENVIRONMENTS, VARIANTS, make
from fgraph.jacobians import jacobian

NAMES = tuple(ENVIRONMENTS)
CASES = [(n, v) for n in NAMES for v in VARIANTS]
FD_TOL = 1e-7  # central differences vs the complex step, unit-scale states


def _random_points(env, n, rng, inside=True):
    x = rng.uniform(-3, 3, (n, env.dim_x))
    u = (
        rng.uniform(0.9 * env.u_low, 0.9 * env.u_high, (n, env.dim_u))
        if inside
        else rng.choice([-1.0, 1.0], (n, env.dim_u)) * 2 * env.u_high
    )
    return x, u


# ----------------------------------------------------------------------------------------- Jacobians
@pytest.mark.parametrize("name,variant", CASES)
def test_dynamics_jacobians_agree_with_central_differences(name, variant):
    env = make(name, variant)
    x, u = _random_points(env, 6, np.random.default_rng(0))
    A, B = env.jacobians(x, u)
    assert A.shape == (6, env.dim_x, env.dim_x) and B.shape == (6, env.dim_x, env.dim_u)
    A_fd = jacobian(lambda x_, u_: env.dynamics(x_, u_), x, u, method="fd")
    B_fd = jacobian(lambda u_, x_: env.dynamics(x_, u_), u, x, method="fd")
    np.testing.assert_allclose(A, A_fd, rtol=FD_TOL, atol=FD_TOL)
    np.testing.assert_allclose(B, B_fd, rtol=FD_TOL, atol=FD_TOL)
    # the public complex-step route gives the same, and linearize reconstructs f at the point
    np.testing.assert_allclose(jacobian(lambda x_, u_: env.dynamics(x_, u_), x, u), A, rtol=1e-14, atol=1e-14)
    A2, B2, a = env.linearize(x, u)
    recon = np.einsum("nij,nj->ni", A2, x) + np.einsum("nij,nj->ni", B2, u) + a
    np.testing.assert_allclose(recon, env.dynamics(x, u), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", NAMES)
def test_input_jacobian_is_zero_where_the_input_is_clipped(name):
    env = make(name)
    x, u = _random_points(env, 4, np.random.default_rng(1), inside=False)
    _, B = env.jacobians(x, u)
    assert np.all(B == 0.0)
    B_fd = jacobian(lambda u_, x_: env.dynamics(x_, u_), u, x, method="fd")
    np.testing.assert_allclose(B_fd, 0.0, atol=1e-12)
    _, B_edge = env.jacobians(x, np.broadcast_to(env.u_high, u.shape))  # at the bound: 0, as autograd's clip
    assert np.all(B_edge == 0.0)


@pytest.mark.parametrize("name,variant", CASES)
def test_observation_jacobians_agree_with_central_differences(name, variant):
    env = make(name, variant)
    x, u = _random_points(env, 5, np.random.default_rng(2))
    E, F = env.observe_jacobians(x, u)
    assert E.shape == (5, env.dim_z, env.dim_x) and F.shape == (5, env.dim_z, env.dim_u)
    np.testing.assert_allclose(
        E, jacobian(lambda x_, u_: env.observe(x_, u_), x, u, method="fd"), rtol=FD_TOL, atol=FD_TOL
    )
    np.testing.assert_allclose(
        F, jacobian(lambda u_, x_: env.observe(x_, u_), u, x, method="fd"), rtol=FD_TOL, atol=FD_TOL
    )


@pytest.mark.parametrize("name,variant", CASES)
def test_autograd_agrees_with_the_complex_step(name, variant):
    pytest.importorskip("autograd")
    env = make(name, variant)
    x, u = _random_points(env, 3, np.random.default_rng(3))
    A, B = env.jacobians(x, u)
    np.testing.assert_allclose(
        jacobian(lambda x_, u_: env.dynamics(x_, u_), x, u, method="autograd"), A, rtol=1e-12, atol=1e-12
    )
    np.testing.assert_allclose(
        jacobian(lambda u_, x_: env.dynamics(x_, u_), u, x, method="autograd"), B, rtol=1e-12, atol=1e-12
    )


# ----------------------------------------------------------------------------------------- the paper's tables
TABLE3 = {  # z_g, diag(Theta), u limit, diag(Sigma_eta); R of the double cartpole is the code's 0.1
    "pendulum": ([0, 1, 0, 0], [1, 100, 1, 1], 2, [1e-12, 1e-3]),
    "cartpole": ([0, 0, 1, 0, 0, 0], [1, 1, 100, 1, 1, 1], 5, [1e-12, 1e-12, 1e-6, 1e-6]),
    "double_cartpole": (
        [0, 0, 1, 0, 1, 0, 0, 0, 0],
        [1, 1, 100, 1, 100, 1, 1, 1, 0.1],
        10,
        [1e-12] * 3 + [1e-6] * 3,
    ),
}
TABLE4 = {
    "pendulum": (0.2, 1 / 100, 0.99, 100),
    "cartpole": (0.25, 1 / 67, 0.993, 200),
    "double_cartpole": (0.04, 1 / 90, 0.9995, 200),
}
#: Where our defaults leave Table 4 so that the double cartpole's plans arrive upright
#: (i2c/envs/double_cartpole.py): tau and iterations.
LEAVES_TABLE4 = {"double_cartpole": (0.99, 600)}
START_COST = {"pendulum": 400.0, "cartpole": 400.0, "double_cartpole": 800.0}
SETUP = {
    "pendulum": (0.05, 100, [np.pi, 0]),
    "cartpole": (0.002, 1000, [0, np.pi, 0, 0]),
    "double_cartpole": (0.002, 1000, [0, np.pi, np.pi, 0, 0, 0]),
}


@pytest.mark.parametrize("name,variant", CASES)
def test_tables_3_and_4_and_the_reference_setup(name, variant):
    env = make(name, variant)
    zg, theta, ulim, seta = TABLE3[name]
    np.testing.assert_array_equal(env.z_goal, zg)
    np.testing.assert_array_equal(env.Theta, np.diag(theta))
    np.testing.assert_array_equal(env.u_high, [ulim]), np.testing.assert_array_equal(env.u_low, [-ulim])
    np.testing.assert_array_equal(env.sigma_eta, np.diag(seta))
    su, alpha, tau, iters = TABLE4[name]
    tau, iters = LEAVES_TABLE4.get(name, (tau, iters))
    assert env.i2c.sigma_u0[0, 0] == su and env.i2c.alpha == alpha and env.i2c.alpha_update_tol == tau
    assert env.i2c.iterations == iters and np.isclose(env.i2c.alpha_code, 1 / alpha)
    dt, H, x0 = SETUP[name]
    assert env.dt == dt and env.horizon == env.H == H
    np.testing.assert_array_equal(env.x0, x0)
    assert env.dim_z == env.dim_phi + env.dim_u == len(zg)
    assert env.name == name and env.variant == variant


def test_baseline_settings_follow_tables_5_and_6():
    p, c, d = make("pendulum"), make("cartpole"), make("double_cartpole")
    assert (p.ilqr.mult_lmbda, c.ilqr.mult_lmbda, d.ilqr.mult_lmbda) == (1.002, 1.001, 1.001)
    assert (p.ilqr.cost_scale, c.ilqr.cost_scale, d.ilqr.cost_scale) == (1e-4, 1e-3, 1e-3)
    assert p.ilqr.init_noise == c.ilqr.init_noise == d.ilqr.init_noise == 1e-2
    assert (
        len(p.ilqr.alphas) == 50
        and np.isclose(p.ilqr.alphas[-1], 1e-10)
        and np.isclose(c.ilqr.alphas[-1], 1e-8)
    )
    assert (p.gps.kl_bound, c.gps.kl_bound, d.gps.kl_bound) == (0.07, 1.0, 0.75)
    assert (p.gps.init_ctl_sigma, c.gps.init_ctl_sigma, d.gps.init_ctl_sigma) == (2.0, 1.25, 5.0)
    assert (p.gps.init_noise, c.gps.init_noise, d.gps.init_noise) == (1e-2, 0.1, 0.1)
    assert (p.ilqr.iterations, c.gps.iterations, d.ilqr.iterations) == (100, 200, 200)


@pytest.mark.parametrize("name,variant", CASES)
def test_start_cost_per_step(name, variant):
    env = make(name, variant)
    assert env.cost(env.x0, np.zeros(env.dim_u)) == START_COST[name]
    # hanging still with u = 0: (H + 1) times the start cost (the reference curves start at 40400/400400/800800)
    H = env.horizon
    xs = env.open_loop(np.zeros((H, env.dim_u)))
    np.testing.assert_allclose(
        env.trajectory_cost(xs, np.zeros((H, env.dim_u))), (H + 1) * START_COST[name], rtol=1e-9
    )


def test_cost_is_the_weighted_observation_error():
    env = make("cartpole")
    rng = np.random.default_rng(4)
    x, u = rng.standard_normal((3, 4)), rng.standard_normal((3, 1))
    z = np.stack([x[:, 0], np.sin(x[:, 1]), np.cos(x[:, 1]), x[:, 2], x[:, 3], u[:, 0]], axis=-1)
    np.testing.assert_allclose(env.observe(x, u), z, rtol=1e-15)
    e = z - env.z_goal
    np.testing.assert_allclose(env.cost(x, u), np.einsum("ni,ij,nj->n", e, env.Theta, e), rtol=1e-13)
    xs, us = rng.standard_normal((2, 6, 4)), rng.standard_normal((2, 5, 1))
    expected = env.cost(xs[:, :-1], us).sum(-1) + env.cost(xs[:, -1], np.zeros(1))
    np.testing.assert_allclose(env.trajectory_cost(xs, us), expected, rtol=1e-13)


# ----------------------------------------------------------------------------------------- physics of the variants
def _accel(env, x, u):
    """Continuous accelerations from one (semi-)explicit Euler step: v' = v + dt a(x, u)."""
    n = env.dim_x // 2
    return (env.dynamics(x, u)[..., n:] - x[..., n:]) / env.dt


def _energy_rate(energy, x, a, h=1e-6):
    """dE/dt along (q_dot, q_ddot) by central differences of an energy function written here."""
    n = x.shape[-1] // 2
    q, v = x[..., :n], x[..., n:]
    return (energy(q + h * v, v + h * a) - energy(q - h * v, v - h * a)) / (2 * h)


def test_pendulum_variants_differ_only_in_the_damping_sign():
    rng = np.random.default_rng(5)
    x = rng.uniform(-3, 3, (8, 2))
    u = rng.uniform(-1, 1, (8, 1))
    paper, corr = make("pendulum", "paper"), make("pendulum", "corrected")
    d, dt = paper.params.d, paper.dt
    diff = paper.dynamics(x, u) - corr.dynamics(x, u)
    np.testing.assert_allclose(diff[:, 1], 2 * d * x[:, 1] * dt, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(diff[:, 0], 2 * d * x[:, 1] * dt**2, rtol=1e-7, atol=1e-15)
    x[:, 1] = 0.0
    np.testing.assert_array_equal(paper.dynamics(x, u), corr.dynamics(x, u))


def test_pendulum_energy_grows_with_the_paper_sign_and_falls_when_corrected():
    p = make("pendulum").params
    inertia = p.m * p.l**2 / 3  # a rod about its end

    def energy(q, v):
        return 0.5 * inertia * v[..., 0] ** 2 + p.m * p.g * p.l / 2 * np.cos(q[..., 0])

    x = np.random.default_rng(6).uniform(-3, 3, (8, 2))
    for variant, sign in (("paper", 1.0), ("corrected", -1.0)):
        env = make("pendulum", variant)
        rate = _energy_rate(energy, x, _accel(env, x, np.zeros((8, 1))))
        np.testing.assert_allclose(rate, sign * inertia * p.d * x[:, 1] ** 2, rtol=1e-6, atol=1e-9)


def _cartpole_energy(p):
    def energy(q, v):  # uniform pole of half-length l: inertia about its centre m l^2 / 3
        xd, th, thd = v[..., 0], q[..., 1], v[..., 1]
        vx, vy = xd + p.l * np.cos(th) * thd, -p.l * np.sin(th) * thd
        return (
            0.5 * p.Mc * xd**2
            + 0.5 * p.Mp * (vx**2 + vy**2)
            + 0.5 * p.Mp * p.l**2 / 3 * thd**2
            + p.Mp * p.g * p.l * np.cos(th)
        )

    return energy


def test_cartpole_corrected_conserves_energy_and_paper_does_not():
    rng = np.random.default_rng(7)
    x = rng.uniform(-3, 3, (8, 4))
    u = rng.uniform(-4, 4, (8, 1))
    paper, corr = make("cartpole", "paper"), make("cartpole", "corrected")
    energy = _cartpole_energy(corr.params)
    # with a force the energy rate is the power u * x_dot
    rate = _energy_rate(energy, x, _accel(corr, x, u))
    np.testing.assert_allclose(rate, u[:, 0] * x[:, 2], rtol=1e-6, atol=1e-8)
    bad = _energy_rate(energy, x, _accel(paper, x, u)) - u[:, 0] * x[:, 2]
    assert np.all(np.abs(bad) > 1e-6) and np.max(np.abs(bad)) > 1e-2  # conservation holds to ~1e-9 above
    # positions are the same; velocities differ only through the centripetal term, so not when theta_dot = 0
    diff = paper.dynamics(x, u) - corr.dynamics(x, u)
    np.testing.assert_array_equal(diff[:, :2], 0.0)
    assert np.all(np.abs(diff[:, 3]) > 0)
    x[:, 3] = 0.0
    np.testing.assert_array_equal(paper.dynamics(x, u), corr.dynamics(x, u))


def _double_cartpole_energy(p, J):
    def energy(q, v):
        t1, t2 = q[..., 1], q[..., 2]
        xd, t1d, t2d = v[..., 0], v[..., 1], v[..., 2]
        l1, l2 = p.L1 / 2, p.L2 / 2
        v1 = (xd + l1 * np.cos(t1) * t1d, -l1 * np.sin(t1) * t1d)  # centres of mass
        v2 = (
            xd + p.L1 * np.cos(t1) * t1d + l2 * np.cos(t2) * t2d,
            -p.L1 * np.sin(t1) * t1d - l2 * np.sin(t2) * t2d,
        )
        kin = (
            0.5 * p.Mc * xd**2
            + 0.5 * p.Mp1 * (v1[0] ** 2 + v1[1] ** 2)
            + 0.5 * p.Mp2 * (v2[0] ** 2 + v2[1] ** 2)
            + 0.5 * J[0] * t1d**2
            + 0.5 * J[1] * t2d**2
        )
        pot = p.g * (p.Mp1 * l1 * np.cos(t1) + p.Mp2 * (p.L1 * np.cos(t1) + l2 * np.cos(t2)))
        return kin + pot

    return energy


def test_double_cartpole_variants_are_mechanical_systems_with_different_inertias():
    rng = np.random.default_rng(8)
    x = rng.uniform(-3, 3, (8, 6))
    u = rng.uniform(-8, 8, (8, 1))
    p = make("double_cartpole").params
    J_true = (p.Mp1 * p.L1**2 / 12, p.Mp2 * p.L2**2 / 12)  # uniform rods about their centres
    J_code = (p.Mp1 * p.L1 / 12, p.Mp2 * p.L2 / 12)  # the authors' code: no square
    power = p.input_amp * u[:, 0] * x[:, 3]
    for variant, J, J_other in (("corrected", J_true, J_code), ("paper", J_code, J_true)):
        env = make("double_cartpole", variant)
        a = _accel(env, x, u)
        np.testing.assert_allclose(
            _energy_rate(_double_cartpole_energy(p, J), x, a), power, rtol=1e-6, atol=1e-7
        )
        wrong = _energy_rate(_double_cartpole_energy(p, J_other), x, a) - power
        assert np.all(np.abs(wrong) > 1e-4)


# ----------------------------------------------------------------------------------------- simulator
def _controller(env, rng):
    H = env.horizon
    return 0.1 * rng.standard_normal((H, env.dim_u, env.dim_x)), 0.5 * rng.standard_normal((H, env.dim_u))


@pytest.mark.parametrize("name", NAMES)
def test_rollouts_are_seeded_vectorised_and_follow_the_controller(name):
    env = make(name, horizon=40)
    K, k = _controller(env, np.random.default_rng(9))
    a = env.rollout(K, k, trials=5, seed=3)
    b = env.rollout(K, k, trials=5, seed=3)
    c = env.rollout(K, k, trials=5, seed=4)
    assert a.xs.shape == (5, 41, env.dim_x) and a.us.shape == (5, 40, env.dim_u) and a.costs.shape == (5,)
    np.testing.assert_array_equal(a.xs, b.xs)
    assert not np.array_equal(a.xs, c.xs)
    assert not np.array_equal(a.xs[0], a.xs[1])  # independent trials
    np.testing.assert_array_equal(a.xs[:, 0], np.broadcast_to(env.x0, (5, env.dim_x)))  # x0 is not sampled
    np.testing.assert_allclose(a.us, np.einsum("tij,ntj->nti", K, a.xs[:, :-1]) + k, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.costs, env.trajectory_cost(a.xs, a.us), rtol=1e-13)
    # noiseless: a plain loop over env.dynamics, all trials alike
    q = env.rollout(K, k, trials=3, noise=False)
    x = env.x0.copy()
    for t in range(40):
        x = env.dynamics(x, K[t] @ x + k[t])
    np.testing.assert_allclose(q.xs[:, -1], np.broadcast_to(x, (3, env.dim_x)), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(env.open_loop(q.us[0]), q.xs[0], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "name,variant,law",
    [
        ("pendulum", "paper", None),
        ("pendulum", "corrected", None),
        ("cartpole", "paper", None),
        ("cartpole", "corrected", None),
        ("pendulum", "paper", "covariance"),
        ("cartpole", "corrected", "std_matrix"),
    ],
)
def test_simulator_noise_follows_the_variants_law(name, variant, law):
    """Paper: w = sigV @ n, covariance sigV^2 (sigV read as a std matrix). Corrected: w ~ N(0, sigV)."""
    env = make(name, variant, horizon=50, simulator_noise=law)
    assert env.simulator_noise == (law or ("std_matrix" if variant == "paper" else "covariance"))
    H = env.horizon
    ro = env.rollout(np.zeros((H, 1, env.dim_x)), np.zeros((H, 1)), trials=800, seed=11)
    w = ro.xs[:, 1:] - env.dynamics(ro.xs[:, :-1], ro.us)  # the noise added at every step
    var = w.reshape(-1, env.dim_x).var(axis=0)
    sig = np.diag(env.sigma_eta)
    expected = sig**2 if env.simulator_noise == "std_matrix" else sig
    np.testing.assert_allclose(var, expected, rtol=0.05)  # 40000 samples: 5 % is about 7 standard errors
    np.testing.assert_allclose(w.reshape(-1, env.dim_x).mean(0) / np.sqrt(expected), 0.0, atol=0.05)
    np.testing.assert_allclose(np.diag(env.simulator_cov), var, rtol=0.05)  # the property says what is drawn


@pytest.mark.parametrize("name", NAMES)
def test_render_writes_a_figure(name, tmp_path):
    env = make(name, horizon=30)
    K, k = _controller(env, np.random.default_rng(12))
    ro = env.rollout(K, k, trials=2)
    path = env.render(ro.xs, ro.us, path=tmp_path / f"{name}.png", title="test")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ----------------------------------------------------------------------------------------- errors
def test_bad_input_raises_clear_errors():
    env = make("pendulum")
    with pytest.raises(ParameterError, match="unknown environment"):
        make("acrobot")
    with pytest.raises(ParameterError, match="variant"):
        make("pendulum", variant="fixed")
    with pytest.raises(ParameterError, match="bad override"):
        make("pendulum", horizont=10)
    with pytest.raises(DimensionError, match=r"x must have shape \(\.\.\., 2\)"):
        env.dynamics(np.zeros(3), np.zeros(1))
    with pytest.raises(ParameterError, match="NaN"):
        env.dynamics(np.array([np.nan, 0.0]), np.zeros(1))
    with pytest.raises(DimensionError, match="rollout needs K"):
        env.rollout(np.zeros((10, 2)), np.zeros((10, 1)))
    with pytest.raises(DimensionError, match="trajectory_cost"):
        env.trajectory_cost(np.zeros((5, 2)), np.zeros((5, 1)))
    with pytest.raises(ParameterError, match="positive semidefinite|symmetric"):
        make("pendulum", sigma_eta=-np.eye(2))
    with pytest.raises(ParameterError, match="simulator_noise"):
        make("pendulum", simulator_noise="std")
    with pytest.raises(ParameterError, match="u_low < u_high"):
        make("cartpole", u_low=np.array([1.0]), u_high=np.array([-1.0]))
