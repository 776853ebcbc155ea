"""Claims: the default LQR solve keeps its accuracy at extreme cost ratios (state weights 1e8, input
weights 1e-8 and beyond) against a 50-digit Riccati recursion (:mod:`tests.precise`) and the plain
dynamic programme; where the time-parallel scan cannot, the posterior's plan says why."""

from __future__ import annotations

import numpy as np
import pytest

from i2c.lqr import LQRProblem, solve_lqr
from tests.i2c.test_lqr import riccati as dp
from tests.precise import riccati as precise_riccati


def problem(q: float, r: float, T: int = 200, seed: int = 1, goals: bool = True) -> LQRProblem:
    rng = np.random.default_rng(seed)
    n, m = 3, 2
    kw = {}
    if goals:
        kw = dict(a=0.1 * rng.standard_normal(n), x_goal=rng.standard_normal(n), u_goal=rng.standard_normal(m))
    return LQRProblem(A=np.eye(n) + 0.1 * rng.standard_normal((n, n)), B=rng.standard_normal((n, m)),
                      Q=q * np.eye(n), R=r * np.eye(m), x0=rng.standard_normal(n), horizon=T, **kw)


@pytest.mark.parametrize("q, r", [(1e8, 1e-8), (1e4, 1e-12), (1e-4, 1e4), (1.0, 1.0)])
def test_extreme_cost_ratios_match_fifty_digits(q, r):
    """K and the value matrices P within 1e-8 relative of the 50-digit recursion; k and the closed-loop
    cost within 1e-8 of the dynamic programme."""
    p = problem(q, r)
    Kd, Pd = precise_riccati(p.A[0], p.B[0], p.Q[0], p.R[0], p.Qf, p.horizon)
    K, k, P, _, _, _, cost = dp(p)
    sol = solve_lqr(p)
    assert np.max(np.abs(sol.K - Kd)) <= 1e-8 * np.max(np.abs(Kd))
    assert np.max(np.abs(sol.P - Pd)) <= 1e-8 * np.max(np.abs(Pd))
    assert np.max(np.abs(sol.k - k)) <= 1e-8 * max(1.0, np.max(np.abs(k)))
    assert abs(sol.cost - cost) <= 1e-8 * abs(cost)
    plan = sol.posterior.plan
    if plan.fallback is not None:
        assert plan.strategy == "sequential"


def test_the_controller_alone_at_an_extreme_ratio():
    """trajectory=None (the backward messages only): the same gains, and the plan names the loss the
    backward scan's check found."""
    p = problem(1e8, 1e-8, goals=False)
    Kd, _ = precise_riccati(p.A[0], p.B[0], p.Q[0], p.R[0], p.Qf, p.horizon)
    sol = solve_lqr(p, trajectory=None)
    assert np.max(np.abs(sol.K - Kd)) <= 1e-8 * np.max(np.abs(Kd))
    assert sol.posterior.plan.strategy == "sequential" and sol.posterior.plan.fallback


def test_ordinary_weights_keep_the_scan():
    sol = solve_lqr(problem(1.0, 1.0, T=400), trajectory=None)
    assert sol.posterior.plan.strategy != "sequential"


def test_the_backward_scans_check_names_its_miss_and_the_sweep_takes_over():
    """A cost ratio of 1e12 (Q = 1e6 I, R = 1e-6 I): the backward scan runs, but its messages miss the
    section's own rules by about 1e-4 of their scale; the plan says so, and the sweep's gains equal the
    50-digit recursion."""
    p = problem(1e6, 1e-6, goals=False)
    Kd, _ = precise_riccati(p.A[0], p.B[0], p.Q[0], p.R[0], p.Qf, p.horizon)
    sol = solve_lqr(p, trajectory=None)
    plan = sol.posterior.plan
    assert plan.strategy == "sequential"
    assert plan.fallback.startswith("the scan's backward messages miss the section's own rules by ")
    assert "cancel in the scan's combines" in plan.fallback
    assert np.max(np.abs(sol.K - Kd)) <= 1e-8 * np.max(np.abs(Kd))
