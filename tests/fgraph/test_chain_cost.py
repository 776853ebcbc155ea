"""The chain plan's cost model: the strategy ``method="auto"`` takes between the sequential sweep and the
scan, the figures it gives, the plan made once per run, and the one-run section elements."""

import numpy as np
import pytest

import fgraph as fg
from fgraph.chain import estimate_costs, plan_chain, schedule_chain
from i2c.lqr import LQRProblem, solve_lqr
from tests.fgraph.test_chain import random_chain


def _problem(n, m, T, seed=0):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 1.05 / max(np.abs(np.linalg.eigvals(A)))
    M = rng.standard_normal((n, n))
    return LQRProblem(A=A, B=rng.standard_normal((n, m)), Q=M @ M.T + 0.1 * np.eye(n), R=np.eye(m),
                      x0=rng.standard_normal(n), horizon=T, a=0.1 * rng.standard_normal(n),
                      x_goal=rng.standard_normal(n))


def _riccati(p):
    """The textbook Riccati recursion for the gains and value matrices (the independent reference)."""
    T = p.horizon
    P = [None] * (T + 1)
    K = [None] * T
    P[T] = p.Qf
    for t in range(T - 1, -1, -1):
        A, B = p.A[t], p.B[t]
        S = p.R[t] + B.T @ P[t + 1] @ B
        K[t] = -np.linalg.solve(S, B.T @ P[t + 1] @ A)
        Pt = p.Q[t] + A.T @ P[t + 1] @ A + A.T @ P[t + 1] @ B @ K[t]
        P[t] = 0.5 * (Pt + Pt.T)
    return np.array(K), np.array(P)


@pytest.mark.parametrize("n, m, T, strategy", [(2, 1, 60, "parallel"), (60, 10, 10, "sequential")])
def test_auto_takes_the_cheaper_estimate_and_the_controller_matches_the_riccati_loop(n, m, T, strategy):
    """A narrow carry scans, a short chain of wide carries sweeps (the scan's combines and its accuracy check
    each cost about the sweep's matrix work); either way the gains and value matrices are the Riccati
    recursion's, and the plan's reason gives both estimates."""
    p = _problem(n, m, T)
    sol = solve_lqr(p, trajectory=None)
    plan = sol.posterior.plan
    assert plan.strategy == strategy and plan.fallback is None
    assert "estimated" in plan.reason and "sequentially" in plan.reason
    K, P = _riccati(p)
    np.testing.assert_allclose(sol.K, K, rtol=1e-9, atol=1e-9 * np.max(np.abs(K)))
    np.testing.assert_allclose(sol.P, P, rtol=1e-9, atol=1e-9 * np.max(np.abs(P)))


def _walk(n, T):
    """A random walk in ``n`` dimensions observed at every step, the same section for every length."""
    sec = fg.Graph("walk")
    sec.measurement(np.eye(n), "xf", "x", "yb", name="meas")
    sec.observe("yb", np.zeros(n), np.eye(n), name="y")
    sec.source("w", np.zeros(n), np.eye(n), name="w")
    sec.addition("x_next", "xf", "w", name="plus")
    return fg.Chain(sec, T, carry=("x", "x_next"))


def test_the_estimates_grow_as_the_work_does():
    """The sweep's estimate is linear in the length; a wider carry costs both more, the sweep relatively
    less (its matrix work is what the scan repeats), and a backward-only run costs less than a smoother."""
    short, long_ = _walk(3, 50), _walk(3, 100)
    a = estimate_costs(short, "odd-even", True)
    b = estimate_costs(long_, "odd-even", True)
    assert b["sequential"] == pytest.approx(2 * a["sequential"])
    assert b["parallel"] > a["parallel"]
    narrow, wide = _walk(2, 40), _walk(40, 40)
    x, y = estimate_costs(narrow, "odd-even", True), estimate_costs(wide, "odd-even", True)
    assert y["sequential"] > x["sequential"] and y["parallel"] > x["parallel"]
    assert y["sequential"] / y["parallel"] < x["sequential"] / x["parallel"]
    back = estimate_costs(short, "odd-even", True, forward=False)
    assert back["sequential"] < a["sequential"] and back["parallel"] < a["parallel"]


def test_the_plan_follows_the_estimates():
    """For chains across lengths and widths, smoothers and backward-only runs, ``auto`` runs sequentially
    exactly where the sweep's estimate is the lower one, and both cases occur."""
    seen = set()
    for seed, T, n in [(3, 20, 2), (4, 20, 30), (5, 8, 50), (6, 40, 12), (8, 6, 80)]:
        chain = random_chain(seed, T=T, n=n, changing=True)
        sched = schedule_chain(chain)
        for forward in (True, False):
            plan = plan_chain(chain, sched, forward=forward)
            cost = estimate_costs(chain, plan.scan or "odd-even", True, forward=forward)
            assert (plan.strategy == "sequential") == (cost["sequential"] < cost["parallel"]), (seed, plan)
            seen.add(plan.strategy)
    assert seen == {"sequential", "parallel"}


def test_a_run_plans_for_its_own_options():
    """A backward-only run plans for itself (not the full run's plan); a run with a schedule keeps the
    schedule's plan; a method given to the run replaces the schedule's."""
    chain = random_chain(7, T=30, n=3, changing=True)
    sched = fg.schedule(chain)
    assert fg.run(chain, sched).plan == sched.plan
    assert fg.run(chain, sched, method="sequential").plan.strategy == "sequential"
    back = fg.run(chain, forward=False, method="steady-state")
    assert back.plan.strategy == "parallel" and "forward=False" in back.plan.fallback


@pytest.mark.parametrize("seed", range(6))
def test_one_run_elements_give_the_unrolled_graphs_answer(seed):
    """Sections whose matrices and offsets change together take their elements from one run of the probes:
    the marginals and evidence still equal the unrolled graph's (dense conditioning)."""
    from tests.fgraph.test_chain import _check_against_unrolled

    chain = random_chain(20 + seed, T=25, changing=True)
    post = fg.run(chain, method="parallel")
    assert post.plan.strategy == "parallel" and post.plan.fallback is None
    _check_against_unrolled(chain, post)


def _invariant_kalman(n, T, seed=0):
    """A time-invariant Kalman model of ``n`` states (a damped rotation, ``n / 2`` observations)."""
    from kalman import LGSSM, simulate

    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    m = max(1, n // 2)
    model = LGSSM(A=0.97 * Q, C=rng.standard_normal((m, n)), Q=0.1 * np.eye(n), R=0.5 * np.eye(m),
                  m0=np.zeros(n), P0=np.eye(n))
    return model, simulate(model, T, seed=1).y


@pytest.mark.parametrize("n, strategy", [(2, "parallel"), (32, "steady-state")])
def test_a_short_time_invariant_chain_takes_the_steady_state_where_the_scans_matrix_work_outweighs_it(n, strategy):
    """T = 100 is too few sections for the steady state to pay by their number; with 32 states the scan's
    matrix products cost more than the fixed point's iterations (``benchmarks/scaling.py``), with 2 they do
    not. Either way the answer is the sequential sweep's."""
    from kalman import kalman_smoother

    model, y = _invariant_kalman(n, 100)
    auto = kalman_smoother(model, y)
    assert auto.plan.strategy == strategy
    if strategy == "steady-state":
        assert "matrix work" in auto.plan.reason
    ref = kalman_smoother(model, y, strategy="sequential")
    scale = 1.0 + np.abs(ref.smoothed_covs).max() + np.abs(ref.smoothed_means).max()
    assert np.abs(auto.smoothed_means - ref.smoothed_means).max() <= 1e-9 * scale
    assert np.abs(auto.smoothed_covs - ref.smoothed_covs).max() <= 1e-9 * scale
