"""Bad input to the public i2c entry points is a named toolkit error naming what was expected (issue "never
silently wrong", item 7); ill-conditioned but definite input is accepted and solved correctly."""

import numpy as np
import pytest
import scipy.linalg as sla

import i2c
from fgraph.exceptions import NumericalError, ParameterError


def _problem(**changes):
    base = dict(A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], Q=np.eye(2), R=[[0.1]], x0=[1.0, 0.0], horizon=10)
    return i2c.LQRProblem(**(base | changes))


def _riccati_gains(A, B, Q, R, Qf, T):
    """Finite-horizon LQR gains by the plain backward Riccati recursion (independent of the engine)."""
    P, K = Qf, []
    for _ in range(T):
        G = R + B.T @ P @ B
        Kt = -np.linalg.solve(G, B.T @ P @ A)
        P = Q + A.T @ P @ A + A.T @ P @ B @ Kt
        K.append(Kt)
    return np.array(K[::-1])


# --------------------------------------------------------------------------- LQRProblem and solve_lqr
@pytest.mark.parametrize("layout", ["chain", "graph"])
def test_an_r_of_condition_1e8_is_accepted_and_its_gains_match_the_riccati_recursion_and_the_dare(layout):
    A = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 0.9]])
    B = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]])
    Q, R, T = np.eye(3), np.diag([1.0, 1e-8]), 300
    prob = i2c.LQRProblem(A=A, B=B, Q=Q, R=R, x0=[1.0, 0.0, 0.0], horizon=T)
    sol = i2c.solve_lqr(prob, layout=layout)
    ref = _riccati_gains(A, B, Q, R, Q, T)
    np.testing.assert_allclose(sol.K, ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())
    # far from the end the gain is the stationary one of the discrete algebraic Riccati equation
    P = sla.solve_discrete_are(A, B, Q, R)
    K_inf = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(sol.K[0], K_inf, rtol=1e-5, atol=1e-5 * np.abs(K_inf).max())


def test_an_r_singular_within_round_off_is_refused_naming_its_smallest_eigenvalue():
    R = np.array([[1.0, 1.0], [1.0, 1.0 + 1e-15]])  # eigenvalues 2 and 5e-16: singular within round-off
    with pytest.raises(ParameterError, match=r"input cost weight R: expected a positive definite matrix, got a "
                                             r"singular one \(smallest eigenvalue [0-9.]+e-16, largest 2"):
        i2c.LQRProblem(A=np.eye(2), B=np.eye(2), Q=np.eye(2), R=R, x0=[1.0, 0.0], horizon=3)


@pytest.mark.parametrize("problem, got", [(None, "NoneType"), (3.0, "float"), ([], "an empty sequence"),
                                          ([None], "a sequence holding NoneType")])
def test_solve_lqr_of_something_else_than_problems_names_what_it_expected(problem, got):
    with pytest.raises(ParameterError, match=f"problem: expected an LQRProblem or a non-empty sequence of "
                                             f"LQRProblems, got {got}"):
        i2c.solve_lqr(problem)


@pytest.mark.parametrize("field, what", [("Q", "state cost weight Q"), ("R", "input cost weight R"),
                                         ("Qf", "terminal weight Qf")])
def test_weights_that_overflow_when_symmetrised_are_refused_naming_the_field(field, what):
    n = 1 if field == "R" else 2
    with pytest.raises(ParameterError, match=rf"{what}: entries up to 1e\+308 overflow double precision.*"
                                             r"expected magnitudes below 8.99e\+307"):
        _problem(**{field: 1e308 * np.eye(n)})


def test_q_and_r_of_1e308_blame_the_state_cost_weight_not_an_internal_observation():
    with pytest.raises(ParameterError, match="state cost weight Q"):
        i2c.solve_lqr(_problem(Q=1e308 * np.eye(2), R=[[1e308]]))


def test_weights_too_large_for_the_recursion_are_blamed_on_the_problems_weights():
    prob = _problem(Q=5e307 * np.eye(2), R=[[5e307]])
    with pytest.raises(NumericalError, match=r"cost weights Q, R, Qf reach 5e\+307.*scale Q, R and Qf down"):
        i2c.solve_lqr(prob)


def test_large_weights_that_the_recursion_can_carry_give_the_scaled_problems_gains():
    small, big = _problem(), _problem(Q=1e300 * np.eye(2), R=[[1e299]])
    np.testing.assert_allclose(i2c.solve_lqr(big).K, i2c.solve_lqr(small).K, rtol=1e-9)


@pytest.mark.parametrize("alpha", ["x", None, -1.0, 0.0, np.inf, True])
def test_a_bad_alpha_is_a_parameter_error_naming_alpha(alpha):
    with pytest.raises(ParameterError, match="alpha must be a positive finite number"):
        i2c.solve_lqr(_problem(), alpha=alpha)
    with pytest.raises(ParameterError, match="alpha must be a positive finite number"):
        i2c.lqr_graph(_problem(), alpha=alpha)


def test_an_alpha_whose_precisions_overflow_is_refused_before_the_engine_sees_them():
    with pytest.raises(ParameterError, match=r"alpha = 1e\+300 times the largest cost weight 1e\+10"):
        i2c.solve_lqr(_problem(Q=1e10 * np.eye(2)), alpha=1e300)


# --------------------------------------------------------------------------- i2c_solve, environments, baselines
@pytest.fixture(scope="module")
def env():
    return i2c.make("pendulum", horizon=10)


@pytest.mark.parametrize("option, value, expected", [
    ("iterations", -1, "iterations must be an integer >= 1"),
    ("iterations", 2.5, "iterations must be an integer >= 1"),
    ("iterations", "x", "iterations must be an integer >= 1"),
    ("iterations", True, "iterations must be an integer >= 1"),
    ("alpha", -1.0, "alpha must be a positive finite number"),
    ("alpha", "x", "alpha must be a positive finite number"),
    ("delta_alpha", "x", "delta_alpha must be a positive finite number"),
    ("tol", -1.0, "tol must be a finite number >= 0"),
    ("patience", 0, "patience must be an integer >= 1"),
    ("init_noise", -0.1, "init_noise must be a finite number >= 0"),
    ("seed", "x", "seed must be an int, a sequence of ints or a numpy Generator"),
])
def test_bad_i2c_solve_options_are_parameter_errors_naming_the_option(env, option, value, expected):
    with pytest.raises(ParameterError, match=expected):
        i2c.i2c_solve(env, progress=False, **({"iterations": 2} | {option: value}))


def test_i2c_solve_of_something_else_than_an_environment_says_what_it_expected(env):
    with pytest.raises(ParameterError, match="env must be an environment of i2c.envs"):
        i2c.i2c_solve(None)
    with pytest.raises(ParameterError, match="has no I2C settings"):
        i2c.i2c_solve(env.replace(i2c=None), progress=False)


@pytest.mark.parametrize("change, expected", [
    ({"horizon": "x"}, "env 'pendulum': horizon must be an integer >= 1, got 'x'"),
    ({"horizon": None}, "env 'pendulum': horizon must be an integer >= 1"),
    ({"dt": "x"}, "env 'pendulum': dt must be a positive finite number"),
    ({"dt": -0.1}, "env 'pendulum': dt must be a positive finite number"),
    ({"R": [[0.0]]}, "env 'pendulum': R: expected a positive definite matrix"),
])
def test_bad_environment_fields_are_parameter_errors_naming_the_field(change, expected):
    with pytest.raises(ParameterError, match=expected):
        i2c.make("pendulum", **change)


def test_a_rollout_with_a_bad_number_of_trials_names_trials(env):
    with pytest.raises(ParameterError, match="trials must be an integer >= 1, got 'x'"):
        env.rollout(np.zeros((10, 1, 2)), np.zeros((10, 1)), trials="x")


@pytest.mark.parametrize("solver", ["ilqr", "gps"])
def test_baselines_name_a_bad_iteration_count_and_a_missing_environment(env, solver):
    run = getattr(i2c, solver)
    with pytest.raises(ParameterError, match=f"{solver}: iterations must be an integer >= 0, got 'x'"):
        run(env, iterations="x", progress=False)
    with pytest.raises(ParameterError, match=f"{solver}: env must be an environment of i2c.envs"):
        run(None, progress=False)
