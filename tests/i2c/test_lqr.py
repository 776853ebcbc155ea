"""LQR on the factor graph against the dynamic-programming Riccati recursion and the algebraic Riccati equation.

The references are independent of the engine: :func:`riccati` is the textbook backward recursion of the
seed paper's Appendix A (eqs. 11-17, with the sign of the last term of eq. 16 corrected), and
``scipy.linalg.solve_discrete_are`` gives the infinite-horizon limit. The dense joint-Gaussian conditioning
of ``tests/dense.py`` checks the graph's posterior independently of message passing.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.linalg as sla

import fgraph as fg
from i2c.lqr import CostObservation, LQRProblem, lqr_graph, solve_lqr
from tests.dense import dense_posterior

#: Relative tolerance of the graph against the DP recursion: max |graph - dp| <= RTOL * max |dp|.
RTOL = 1e-9


def riccati(p: LQRProblem):
    """Finite-horizon LQR by dynamic programming (seed eqs. 11-17).

    ``V_t(x) = x' P_t x + 2 p_t' x + c_t``, ``P_T = Qf``, ``p_T = -Qf xg_T``;
    ``u_t = K_t x + k_t`` with ``K_t = -(R + B'P B)^-1 B'P A`` and ``k_t = -(R + B'P B)^-1 (B'P a + B'p - R ug)``;
    ``P_t = Q + A'P A + A'P B K_t``, ``p_t = A'(P a + p + P B k_t) - Q xg_t``. Returns K, k, P, p, xs, us, cost.
    """
    T, n, m = p.horizon, p.n, p.m
    P = np.empty((T + 1, n, n))
    pv = np.empty((T + 1, n))
    K = np.empty((T, m, n))
    k = np.empty((T, m))
    P[T] = p.Qf
    pv[T] = -p.Qf @ p.x_goal[T]
    for t in reversed(range(T)):
        A, B, a, R, Q = p.A[t], p.B[t], p.a[t], p.R[t], p.Q[t]
        S = R + B.T @ P[t + 1] @ B
        K[t] = -np.linalg.solve(S, B.T @ P[t + 1] @ A)
        k[t] = -np.linalg.solve(S, B.T @ P[t + 1] @ a + B.T @ pv[t + 1] - R @ p.u_goal[t])
        P[t] = Q + A.T @ P[t + 1] @ A + A.T @ P[t + 1] @ B @ K[t]
        P[t] = 0.5 * (P[t] + P[t].T)
        pv[t] = A.T @ (P[t + 1] @ a + pv[t + 1] + P[t + 1] @ B @ k[t]) - Q @ p.x_goal[t]
    xs = np.empty((T + 1, n))
    us = np.empty((T, m))
    xs[0] = p.x0
    cost = 0.0
    for t in range(T):
        us[t] = K[t] @ xs[t] + k[t]
        xs[t + 1] = p.A[t] @ xs[t] + p.B[t] @ us[t] + p.a[t]
        dx, du = xs[t] - p.x_goal[t], us[t] - p.u_goal[t]
        cost += dx @ p.Q[t] @ dx + du @ p.R[t] @ du
    dx = xs[T] - p.x_goal[T]
    cost += dx @ p.Qf @ dx
    return K, k, P, pv, xs, us, cost


def random_problem(seed: int, n: int, m: int, T: int, time_varying: bool, *, rho: float = 1.2,
                   q_rank: int | None = None) -> LQRProblem:
    """A random controllable LQR problem with affine terms and goals; spectral radius ``rho`` of ``A``."""
    rng = np.random.default_rng(seed)

    def mat_A():
        while True:
            A = rng.standard_normal((n, n))
            A *= rho / max(np.abs(np.linalg.eigvals(A)))
            return A

    def psd(d, rank=None, definite=False):
        M = rng.standard_normal((d, d if rank is None else rank))
        return M @ M.T + (0.5 * np.eye(d) if definite else 0.0)

    steps = T if time_varying else 1
    A = np.stack([mat_A() for _ in range(steps)])
    B = rng.standard_normal((steps, n, m))
    if not time_varying:
        ctrb = np.hstack([np.linalg.matrix_power(A[0], i) @ B[0] for i in range(n)])
        assert np.linalg.matrix_rank(ctrb) == n, "the test system must be controllable"
    Q = np.stack([psd(n, q_rank) for _ in range(steps)])
    R = np.stack([psd(m, definite=True) for _ in range(steps)])
    sel = (lambda x: x) if time_varying else (lambda x: x[0])
    return LQRProblem(A=sel(A), B=sel(B), Q=sel(Q), R=sel(R), x0=rng.standard_normal(n), horizon=T,
                      a=rng.standard_normal((T, n)) if time_varying else rng.standard_normal(n),
                      Qf=psd(n), x_goal=rng.standard_normal((T + 1, n)) if time_varying else rng.standard_normal(n),
                      u_goal=rng.standard_normal((T, m)) if time_varying else rng.standard_normal(m))


def assert_rel(actual, expected, rtol=RTOL, what=""):
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.shape == expected.shape, what
    err = np.max(np.abs(actual - expected))
    scale = max(np.max(np.abs(expected)), 1e-300)
    assert err <= rtol * scale, f"{what}: max abs error {err:.3e} > {rtol:g} * {scale:.3e}"


#: (seed, n, m, T, time_varying): state dimension 1-6, input dimension 1-3, horizons up to 200.
CASES = [
    (0, 1, 1, 1, False),
    (1, 1, 1, 7, True),
    (2, 2, 1, 60, False),
    (3, 2, 2, 25, True),
    (4, 3, 1, 120, False),
    (5, 3, 2, 40, True),
    (6, 4, 3, 200, False),
    (7, 5, 2, 90, True),
    (8, 6, 1, 200, True),
    (9, 6, 3, 150, False),
]


@pytest.mark.parametrize("seed,n,m,T,tv", CASES)
@pytest.mark.parametrize("trajectory", ["closed_loop", "marginal"])
def test_graph_lqr_equals_dynamic_programming(seed, n, m, T, tv, trajectory):
    p = random_problem(seed, n, m, T, tv)
    # the engine's general conditional on the shorter horizons, the closed form from the messages on all
    sol = solve_lqr(p, method="conditional" if T <= 60 else "messages", trajectory=trajectory)
    K, k, P, pv, xs, us, cost = riccati(p)
    assert_rel(sol.K, K, what="K")
    assert_rel(sol.k, k, what="k")
    assert_rel(sol.P, P, what="P")
    assert_rel(sol.p, pv, what="p")
    assert_rel(sol.xs, xs, what="xs")
    assert_rel(sol.us, us, what="us")
    assert sol.cost == pytest.approx(cost, rel=RTOL)


@pytest.mark.parametrize("layout", ["chain", "graph"])
@pytest.mark.parametrize("method", ["messages", "conditional"])
def test_the_controller_alone_equals_dynamic_programming(layout, method):
    """``trajectory=None``: the gains and value functions of the DP recursion, no trajectory."""
    for seed, n, m, T, tv in (CASES[3], CASES[7]):
        p = random_problem(seed, n, m, T, tv)
        sol = solve_lqr(p, trajectory=None, layout=layout, method=method)
        K, k, P, pv, *_ = riccati(p)
        for name, got, ref in (("K", sol.K, K), ("k", sol.k, k), ("P", sol.P, P), ("p", sol.p, pv)):
            assert_rel(got, ref, what=name)
        assert sol.xs is None and sol.us is None and sol.cost is None


def test_the_controllers_of_a_batch_equal_dynamic_programming():
    probs = [random_problem(80 + i, 3, 2, 20, bool(i % 2)) for i in range(3)]
    sol = solve_lqr(probs, trajectory=None)
    assert sol.K.shape == (3, 20, 2, 3) and sol.xs is None
    for i, p in enumerate(probs):
        K, k, P, pv, *_ = riccati(p)
        for name, got, ref in (("K", sol.K[i], K), ("k", sol.k[i], k), ("P", sol.P[i], P), ("p", sol.p[i], pv)):
            assert_rel(got, ref, what=f"problem {i} {name}")


@pytest.mark.parametrize("seed,n,m,T,tv", [CASES[3], (7, 5, 2, 30, True)])
def test_message_gains_equal_engine_conditional(seed, n, m, T, tv):
    p = random_problem(seed, n, m, T, tv)
    a, b = solve_lqr(p, method="conditional"), solve_lqr(p, method="messages")
    assert_rel(b.K, a.K, what="K")
    assert_rel(b.k, a.k, what="k")


@pytest.mark.parametrize("seed,n,m,T,tv", [CASES[2], CASES[5], CASES[7]])
@pytest.mark.parametrize("method", ["messages", "conditional"])
def test_chain_and_unrolled_graph_layouts_agree(seed, n, m, T, tv, method):
    p = random_problem(seed, n, m, T, tv)
    a = solve_lqr(p, method=method, layout="chain")
    b = solve_lqr(p, method=method, layout="graph")
    ref = riccati(p)
    for name, x, y, r in zip(("K", "k", "P", "p", "xs", "us"), (a.K, a.k, a.P, a.p, a.xs, a.us),
                             (b.K, b.k, b.P, b.p, b.xs, b.us), ref):
        assert_rel(x, r, what=f"chain {name}")
        assert_rel(y, r, what=f"graph {name}")
    assert a.posterior.method == ("parallel" if T >= 4 else "sequential")


def _assert_each_equals_dp(sol, probs):
    """Every problem of a batch solution equals the DP recursion of that problem alone."""
    for i, p in enumerate(probs):
        K, k, P, pv, xs, us, cost = riccati(p)
        for name, got, ref in (("K", sol.K[i], K), ("k", sol.k[i], k), ("P", sol.P[i], P), ("p", sol.p[i], pv),
                               ("xs", sol.xs[i], xs), ("us", sol.us[i], us)):
            assert_rel(got, ref, what=f"problem {i} {name}")
        assert sol.cost[i] == pytest.approx(cost, rel=RTOL)


@pytest.mark.parametrize("trajectory", ["marginal", "closed_loop"])
def test_a_batch_of_problems_is_solved_in_one_pass(trajectory):
    """Problems with different dynamics, costs, goals and starts, solved together, each equal to DP."""
    probs = [random_problem(40 + i, 3, 2, 30, bool(i % 2)) for i in range(5)]
    sol = solve_lqr(probs, trajectory=trajectory)
    assert sol.K.shape == (5, 30, 2, 3) and sol.P.shape == (5, 31, 3, 3) and sol.cost.shape == (5,)
    assert sol.xs.shape == (5, 31, 3) and sol.us.shape == (5, 30, 2)
    _assert_each_equals_dp(sol, probs)


def test_a_batch_of_time_invariant_problems_keeps_their_parameters_once():
    """A batch whose problems all keep their parameters over the steps (the chain then holds the first
    steps only), one of them with a terminal goal apart from its running goal: each equals DP."""
    probs = [random_problem(60 + i, 3, 2, 25, False) for i in range(4)]
    p = probs[0]
    xg = np.vstack([np.broadcast_to(p.x_goal[0], (25, 3)), [[1.0, -2.0, 0.5]]])  # the same goal but the last
    probs[0] = LQRProblem(A=p.A[0], B=p.B[0], Q=p.Q[0], R=p.R[0], x0=p.x0, horizon=25, a=p.a[0], Qf=p.Qf,
                          x_goal=xg, u_goal=p.u_goal[0])
    assert all({"A", "B", "Q", "R", "a", "x_goal", "u_goal"} <= q._constant for q in probs)
    sol = solve_lqr(probs)
    _assert_each_equals_dp(sol, probs)


def test_a_batch_must_share_its_dimensions():
    with pytest.raises(fg.DimensionError, match="problem 1"):
        solve_lqr([random_problem(1, 2, 1, 10, False), random_problem(2, 3, 1, 10, False)])
    with pytest.raises(fg.ParameterError, match="batch"):
        solve_lqr([random_problem(1, 2, 1, 10, False)], layout="graph")
    with pytest.raises(fg.ParameterError, match="layout"):
        solve_lqr(random_problem(1, 2, 1, 10, False), layout="unrolled")


def test_singular_state_cost_marginal_trajectory():
    """Q of rank 1 (it may be singular: it is an observation given by its precision)."""
    p = random_problem(11, 4, 2, 80, True, q_rank=1, rho=1.0)
    sol = solve_lqr(p, trajectory="marginal")
    K, k, P, pv, xs, us, _ = riccati(p)
    for got, ref in ((sol.K, K), (sol.k, k), (sol.P, P), (sol.p, pv), (sol.xs, xs), (sol.us, us)):
        assert_rel(got, ref)


def test_no_running_state_cost_unstable_long_horizon_closed_loop():
    """Q = 0 and rho(A) = 1.2 over 200 steps: the open-loop forward messages grow like 1.2^(2t), so the
    trajectory is read by propagating the posterior mean through the conditionals."""
    p = random_problem(12, 4, 2, 200, False, q_rank=0, rho=1.2)
    assert not np.any(p.Q)
    sol = solve_lqr(p, trajectory="closed_loop", method="messages")
    # the time-parallel scan's element products grow like 1.2^span here: the engine runs it sequentially
    assert sol.posterior.method == "sequential" and "grew" in sol.posterior.fallback
    K, k, P, pv, xs, us, _ = riccati(p)
    for got, ref in ((sol.K, K), (sol.k, k), (sol.P, P), (sol.p, pv), (sol.xs, xs), (sol.us, us)):
        assert_rel(got, ref)


@pytest.mark.parametrize("alpha", [1.0, 7.3, 1e5])
def test_backward_messages_are_the_value_function(alpha):
    """Seed Table 1: the backward message on x_t has precision alpha P_t and scaled mean -alpha p_t."""
    p = random_problem(13, 3, 2, 15, True)
    lg = lqr_graph(p, alpha=alpha)
    post = fg.infer(lg.graph, lg.targets)
    _, _, P, pv, *_ = riccati(p)
    for t, (node, iface) in enumerate(lg.value):
        msg = post.message(node, iface)
        assert_rel(msg.precision, alpha * P[t], rtol=1e-10)
        assert_rel(msg.xi, -alpha * pv[t], rtol=1e-10)
    sol = solve_lqr(p, alpha=alpha)
    assert_rel(sol.P, P)
    assert_rel(sol.K, riccati(p)[0])


def test_trajectory_is_the_dense_posterior_mean():
    """The graph's posterior, conditioned densely (no message passing), has the LQR trajectory as its mean."""
    p = random_problem(14, 2, 1, 6, True)
    lg = lqr_graph(p)
    model = dense_posterior(lg.graph)
    _, _, _, _, xs, us, _ = riccati(p)
    for t in range(p.horizon + 1):
        np.testing.assert_allclose(model.marginal(lg.x[t])[0], xs[t], rtol=1e-8, atol=1e-8)
    for t in range(p.horizon):
        np.testing.assert_allclose(model.marginal(lg.u[t])[0], us[t], rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("n,m", [(1, 1), (3, 2), (4, 1)])
def test_first_gain_converges_to_dare(n, m):
    """For long horizons the first gain tends to the infinite-horizon gain of the DARE (geometrically)."""
    rng = np.random.default_rng(20 + n)
    A = rng.standard_normal((n, n))
    A *= 1.1 / max(np.abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((n, m))
    M = rng.standard_normal((n, n))
    Q = M @ M.T + 0.1 * np.eye(n)
    R = np.eye(m)
    P_inf = sla.solve_discrete_are(A, B, Q, R)
    K_inf = -np.linalg.solve(R + B.T @ P_inf @ B, B.T @ P_inf @ A)
    errs = []
    for T in (2, 5, 10, 20, 100):
        p = LQRProblem(A=A, B=B, Q=Q, R=R, x0=np.ones(n), horizon=T, Qf=np.zeros((n, n)))
        sol = solve_lqr(p, method="messages", trajectory="closed_loop")
        errs.append(np.max(np.abs(sol.K[0] - K_inf)) / np.max(np.abs(K_inf)))
        if T == 100:
            assert_rel(sol.P[0], P_inf, rtol=1e-9)
    assert errs[-1] <= 1e-9
    # decreasing until the round-off level
    assert all(b <= a or b <= 1e-13 for a, b in itertools.pairwise(errs)), errs


def test_cost_observation_of_lqr_has_the_same_cost():
    p = random_problem(15, 3, 2, 12, True)
    rng = np.random.default_rng(0)
    xs, us = rng.standard_normal((13, 3)), rng.standard_normal((12, 2))
    co = CostObservation.from_lqr(p)
    assert co.separable
    assert co.cost(xs, us) == pytest.approx(p.cost(xs, us), rel=1e-12)
    assert co.dim == 5 and co.Theta.shape == (12, 5, 5)


def test_problem_broadcasts_constant_parameters():
    p = LQRProblem(A=np.eye(2), B=[[1.0], [0.0]], Q=np.eye(2), R=[[2.0]], x0=[1.0, 2.0], horizon=4)
    assert p.A.shape == (4, 2, 2) and p.B.shape == (4, 2, 1) and p.a.shape == (4, 2)
    assert p.x_goal.shape == (5, 2) and p.u_goal.shape == (4, 1)
    np.testing.assert_array_equal(p.Qf, np.eye(2))
    with pytest.raises(ValueError):
        p.A[0, 0, 0] = 3.0  # read-only


@pytest.mark.parametrize("kwargs,error,match", [
    (dict(R=[[0.0]]), fg.ParameterError, "input cost weight R"),
    (dict(R=[[-1.0]]), fg.ParameterError, "input cost weight R"),
    (dict(Q=[[1.0, 2.0], [0.0, 1.0]]), fg.ParameterError, "symmetric"),
    (dict(Q=-np.eye(2)), fg.ParameterError, "state cost weight Q"),
    (dict(B=np.ones((3, 1))), fg.DimensionError, "input matrix B"),
    (dict(A=np.ones((2, 3))), fg.DimensionError, "square"),
    (dict(x0=[1.0, np.nan]), fg.ParameterError, "NaN"),
    (dict(x0=[1.0, 2.0, 3.0]), fg.DimensionError, "initial state"),
    (dict(horizon=0), fg.ParameterError, "horizon"),
    (dict(horizon=2.5), fg.ParameterError, "horizon"),
    (dict(A=np.ones((5, 2, 2))), fg.DimensionError, "per time step"),
    (dict(x_goal=np.ones((3, 2))), fg.DimensionError, "x_goal"),
])
def test_bad_problems_are_refused(kwargs, error, match):
    base = dict(A=np.eye(2), B=[[1.0], [0.0]], Q=np.eye(2), R=[[1.0]], x0=[0.0, 0.0], horizon=3)
    base.update(kwargs)
    with pytest.raises(error, match=match):
        LQRProblem(**base)


def test_bad_solver_options_are_refused():
    p = random_problem(16, 2, 1, 3, False)
    with pytest.raises(fg.ParameterError, match="method"):
        solve_lqr(p, method="dp")
    with pytest.raises(fg.ParameterError, match="trajectory"):
        solve_lqr(p, trajectory="open_loop")
    with pytest.raises(fg.ParameterError, match="alpha"):
        lqr_graph(p, alpha=0.0)
    with pytest.raises(fg.ParameterError, match="LQRProblem"):
        lqr_graph("not a problem")
    with pytest.raises(fg.DimensionError, match="controller"):
        p.closed_loop(np.zeros((3, 2, 2)), np.zeros((3, 1)))


@pytest.mark.xfail(strict=True, raises=fg.NumericalError,
                   reason="engine: the forward message of s = [x; u] with x a point mass and u vague has neither a "
                          "moment nor a canonical form, so message passing cannot schedule a joint cost branch [E F] s "
                          "with vague input priors; fg.infer solves the graph exactly instead, but x0 is a point mass "
                          "in that joint, which then does not determine p(u | x); lqr_graph puts the input cost on "
                          "the input edge instead")
def test_joint_cost_branch_with_vague_inputs():
    p = random_problem(17, 2, 1, 3, False)
    g = fg.Graph("joint cost LQR")
    g.clamp("x0", p.x0)
    for t in range(p.horizon):
        g.vague(f"u{t}", p.m)
        g.stack(f"s{t}", f"x{t}", f"u{t}", name=f"stack{t}")
        g.matmul(np.eye(p.n + p.m), f"z{t}", f"s{t}")
        g.observe(f"z{t}", np.concatenate([p.x_goal[t], p.u_goal[t]]),
                  precision=sla.block_diag(p.Q[t], p.R[t]))
        g.matmul(np.hstack([p.A[t], p.B[t]]), f"y{t}", f"s{t}")
        g.source(f"w{t}", p.a[t], np.zeros((p.n, p.n)))
        g.addition(f"x{t + 1}", f"y{t}", f"w{t}")
    g.observe(f"x{p.horizon}", p.x_goal[-1], precision=p.Qf)
    post = fg.infer(g)
    np.testing.assert_allclose(post.conditional("stack0", target="in2", given="in1").K, riccati(p)[0][0])
