"""Linear-Gaussian I2C: the E-step against dense conditioning, the LQR limit, the M-step and the turn-off regimes.

References, none of them the code under test: the dynamic-programming Riccati recursion of
``tests/i2c/test_lqr.py``, the dense joint-Gaussian conditioning of ``tests/dense.py`` on the same graphs,
and closed forms (Gaussian KL divergence, weighted averages).

The LQR limit, exactly. With ``Sigma_eta = 0`` the I2C posterior is proportional to
``exp(-alpha/2 [cost + sum_t (u_t - mu_u)' (Sigma_u^-1 / alpha) (u_t - mu_u)])`` on the dynamics: the
input prior is one more quadratic input cost. So I2C's ``p(u_t | x_t)`` *is* the LQR controller of the
problem with ``R~ = R + Sigma_u^-1 / alpha`` and ``ug~ = R~^-1 (R ug + Sigma_u^-1 mu_u / alpha)``, and its
gap to the LQR controller of ``R`` is that of an LQR problem whose input weight moves by
``dR = Sigma_u^-1 / alpha``: ``K(R + dR) - K(R) = dK/dR [dR] + O(|dR|^2)``. The process noise of the
authors' setting, ``Sigma_eta = 1e-20 I``, changes the precision ``(Sigma_eta + (alpha P)^-1)^-1`` of the
future by a relative ``alpha |P| Sigma_eta < 1e-12``.
"""

from __future__ import annotations

import numpy as np
import pytest

import fgraph as fg
from i2c.experiments import appendix_c1_problem
from i2c.graph import I2CPriors, LinearGaussianDynamics, i2c_graph
from i2c.inference import (
    alpha_kl,
    estep,
    estep_chain,
    expected_cost,
    kl_ratio_bound,
    run_em,
    solve_i2c,
    update_alpha,
    update_priors,
)
from i2c.lqr import CostObservation, LQRProblem, solve_lqr
from i2c.policy import controller, paper_controller, rollout, turn_off_factors
from tests.dense import dense_posterior
from tests.i2c.test_lqr import assert_rel, riccati

ALPHA, SIGMA_U = 1e5, 100.0


def _with_R(p: LQRProblem, R, u_goal) -> LQRProblem:
    return LQRProblem(A=p.A, B=p.B, Q=p.Q, R=R, x0=p.x0, horizon=p.horizon, a=p.a, Qf=p.Qf, x_goal=p.x_goal,
                      u_goal=u_goal)


def _i2c_lqr(p, alpha, sigma_u, *, sigma_eta=0.0, sigma_x0=0.0, mu_u=None, **kw):
    n = p.n
    dyn = LinearGaussianDynamics.from_lqr(p, Sigma_eta=sigma_eta * np.eye(n))
    pri = I2CPriors.from_lqr(p, Sigma_u=sigma_u, Sigma_x0=sigma_x0 * np.eye(n), mu_u=mu_u)
    return dyn, CostObservation.from_lqr(p), pri


# --------------------------------------------------------------------------- the LQR limit (Figure 3)
@pytest.mark.parametrize("sigma", [0.0, 1e-20])
def test_c1_controller_matches_lqr_to_the_precision_of_the_prior(sigma):
    """Appendix C.1 with alpha = 1e5, Sigma_u = 100: the gap to LQR is the first-order effect of dR = 1e-7."""
    p = appendix_c1_problem()
    dyn, cost, pri = _i2c_lqr(p, ALPHA, SIGMA_U, sigma_eta=sigma, sigma_x0=sigma)
    res = solve_i2c(dyn, cost, pri, ALPHA, max_iter=1, progress=False)
    K, k, _, _, xs, _, _ = riccati(p)
    # exact: I2C is LQR with the prior as an input cost
    dR = np.eye(1) / (SIGMA_U * ALPHA)
    Rt = p.R[0] + dR
    ref = riccati(_with_R(p, Rt, np.linalg.solve(Rt, p.R[0] @ p.u_goal[0])))
    assert_rel(res.K, ref[0], rtol=1e-9)
    assert_rel(res.k, ref[1], rtol=1e-9)
    assert_rel(res.x_mean, ref[4], rtol=1e-9)
    # the gap to LQR is dK/dR [dR] (central differences of the DP recursion) to first order
    h = 1e-4
    plus = riccati(_with_R(p, p.R[0] + h, p.u_goal[0]))
    minus = riccati(_with_R(p, p.R[0] - h, p.u_goal[0]))
    for got, lqr, idx in ((res.K, K, 0), (res.k, k, 1), (res.x_mean, xs, 4)):
        predicted = dR[0, 0] * (plus[idx] - minus[idx]) / (2 * h)
        gap = got - lqr
        assert np.max(np.abs(gap - predicted)) <= 1e-2 * np.max(np.abs(predicted))
        assert np.max(np.abs(gap)) <= 1.01 * np.max(np.abs(predicted))
    # and that is small: relative 1e-7 of the gains
    assert np.max(np.abs(res.K - K)) <= 1e-6 * np.max(np.abs(K))
    assert np.max(np.abs(res.k - k)) <= 1e-6 * np.max(np.abs(k))


def test_c1_sigma_k_is_the_maximum_entropy_covariance():
    """Section 2.1.1: Sigma_k = (R + B' P_{t+1} B)^-1 / alpha; exactly so with R~ (see the module docstring)."""
    p = appendix_c1_problem()
    dyn, cost, pri = _i2c_lqr(p, ALPHA, SIGMA_U)
    res = solve_i2c(dyn, cost, pri, ALPHA, max_iter=1, progress=False)
    _, _, P, *_ = riccati(p)
    B, R = p.B[0], p.R[0]
    maxent = np.stack([np.linalg.inv(R + B.T @ P[t + 1] @ B) / ALPHA for t in range(p.horizon)])
    assert_rel(res.Sigma_k, maxent, rtol=1e-6)  # dR / R = 1e-7, plus its effect on P
    Rt = R + 1.0 / (SIGMA_U * ALPHA)
    Pt = riccati(_with_R(p, Rt, p.u_goal[0]))[2]
    exact = np.stack([np.linalg.inv(Rt + B.T @ Pt[t + 1] @ B) / ALPHA for t in range(p.horizon)])
    assert_rel(res.Sigma_k, exact, rtol=1e-9)
    # the marginal posterior covariance of u_t (eq. 9 as written) adds K Sigma_x K': larger after t = 0
    marg = controller(res.estep.graph, res.estep.posterior, covariance="marginal").cov
    np.testing.assert_allclose(marg[0], res.Sigma_k[0], rtol=1e-9)
    extra = marg[1:] - res.Sigma_k[1:]
    assert np.all(extra[:, 0, 0] > 1e-3 * res.Sigma_k[1:, 0, 0])


def test_gap_to_lqr_shrinks_monotonically_as_alpha_grows_and_the_prior_broadens():
    p = appendix_c1_problem()
    K, k, _, _, xs, _, _ = riccati(p)
    sweep = [(1e-2, 1e-2), (1e-1, 1e-1), (1.0, 1.0), (10.0, 10.0), (1e2, 1e2), (1e3, 1e2), (1e5, 1e2), (1e5, 1e4)]
    gaps = []
    for alpha, su in sweep:
        dyn, cost, pri = _i2c_lqr(p, alpha, su)
        res = solve_i2c(dyn, cost, pri, alpha, max_iter=1, progress=False, method="messages")
        gaps.append((np.max(np.abs(res.K - K)), np.max(np.abs(res.k - k)), np.max(np.abs(res.x_mean - xs))))
    gaps = np.array(gaps)
    assert np.all(np.diff(gaps, axis=0) < 0), gaps
    assert gaps[-1, 0] < 1e-8 * np.max(np.abs(K))


def test_closed_loop_cost_of_i2c_controller_equals_lqr():
    p = appendix_c1_problem()
    lqr = solve_lqr(p)
    dyn, cost, pri = _i2c_lqr(p, ALPHA, SIGMA_U)
    res = solve_i2c(dyn, cost, pri, ALPHA, max_iter=1, progress=False)
    xs, us = rollout(dyn, res.policy, p.x0)
    # LQR is optimal, and the gains differ by O(1e-7): the cost differs to second order
    assert p.cost(xs, us) >= lqr.cost * (1 - 1e-12)
    assert p.cost(xs, us) == pytest.approx(lqr.cost, rel=1e-10)


# --------------------------------------------------------------------------- the E-step against dense conditioning
def _joint_cost_setting(seed=0, T=4, n=2, m=1):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((T, n, n)) * 0.6
    B = rng.standard_normal((T, n, m))
    d = n + m
    E = rng.standard_normal((T, d, n))
    F = rng.standard_normal((T, d, m))
    M = rng.standard_normal((T, d, d))
    Theta = M @ np.swapaxes(M, 1, 2) + 0.1 * np.eye(d)
    cost = CostObservation(E=E, F=F, Theta=Theta, z=rng.standard_normal((T, d)), e=rng.standard_normal((T, d)),
                           horizon=T, E_f=rng.standard_normal((n, n)), Theta_f=np.eye(n), z_f=rng.standard_normal(n))
    dyn = LinearGaussianDynamics(A=A, B=B, a=rng.standard_normal((T, n)), Sigma_eta=0.2 * np.eye(n), horizon=T)
    pri = I2CPriors(x0_mean=rng.standard_normal(n), x0_cov=0.3 * np.eye(n), u_mean=rng.standard_normal((T, m)),
                    u_cov=2.0 * np.eye(m), horizon=T)
    return dyn, cost, pri


def test_estep_and_controller_equal_dense_conditioning_for_a_joint_cost():
    dyn, cost, pri = _joint_cost_setting()
    assert not cost.separable
    alpha = 0.7
    step = estep(dyn, cost, pri, alpha)
    model = dense_posterior(step.graph.graph)
    g = step.graph
    for t in range(dyn.horizon + 1):
        m, V = model.marginal(g.x[t])
        np.testing.assert_allclose(step.x_mean[t], m, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(step.x_cov[t], V, rtol=1e-9, atol=1e-10)
    pol = controller(g, step.posterior)
    pol_msg = controller(g, step.posterior, method="messages")
    pol_marg = controller(g, step.posterior, covariance="marginal")
    for t in range(dyn.horizon):
        m, V = model.joint([g.x[t], g.u[t]])
        n = dyn.n
        Kd = np.linalg.solve(V[:n, :n], V[:n, n:]).T
        kd = m[n:] - Kd @ m[:n]
        Sd = V[n:, n:] - Kd @ V[:n, n:]
        for p_ in (pol, pol_msg):
            np.testing.assert_allclose(p_.K[t], Kd, rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(p_.k[t], kd, rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(p_.cov[t], Sd, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(pol_marg.cov[t], V[n:, n:], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(step.u_mean[t], m[n:], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(step.xu_cov[t], V[:n, n:], rtol=1e-9, atol=1e-10)
    # expected cost under the dense posterior
    total = 0.0
    for t in range(dyn.horizon):
        m, V = model.joint([g.x[t], g.u[t]])
        H = np.hstack([cost.E[t], cost.F[t]])
        r = cost.z[t] - cost.e[t] - H @ m
        total += r @ cost.Theta[t] @ r + np.trace(cost.Theta[t] @ H @ V @ H.T)
    m, V = model.marginal(g.x[-1])
    r = cost.z_f - cost.e_f - cost.E_f @ m
    total += r @ cost.Theta_f @ r + np.trace(cost.Theta_f @ cost.E_f @ V @ cost.E_f.T)
    assert step.expected_cost == pytest.approx(total, rel=1e-9)
    assert step.log_evidence == pytest.approx(model.logZ, rel=1e-9, abs=1e-9)
    assert step.dof == dyn.horizon * 3 + 2


def test_factorised_layout_needs_a_separable_cost():
    dyn, cost, pri = _joint_cost_setting()
    with pytest.raises(fg.ParameterError, match="separable"):
        i2c_graph(dyn, cost, pri, 1.0, layout="factorised")
    with pytest.raises(fg.ParameterError, match="layout"):
        i2c_graph(dyn, cost, pri, 1.0, layout="loopy")


def test_layouts_give_the_same_posterior_for_a_separable_cost():
    p = appendix_c1_problem(12)
    dyn, cost, pri = _i2c_lqr(p, 3.0, 2.0, sigma_eta=0.5, sigma_x0=0.1, mu_u=[0.3])
    a = estep(dyn, cost, pri, 3.0)
    b = estep(dyn, cost, pri, 3.0, layout="factorised")
    for name in ("x_mean", "x_cov", "u_mean", "u_cov", "filtered_mean", "filtered_cov", "predicted_mean",
                 "predicted_cov"):
        assert_rel(getattr(b, name), getattr(a, name), rtol=1e-10, what=name)
    assert b.expected_cost == pytest.approx(a.expected_cost, rel=1e-10)
    assert b.log_evidence is None and a.log_evidence is not None
    with pytest.raises(fg.GraphError, match="stacked"):
        controller(b.graph, b.posterior)
    with pytest.raises(fg.GraphError, match="factorised"):
        turn_off_factors(a.graph, a.posterior)


def test_paper_gain_is_the_conditional_on_the_noisy_pre_input_state():
    """Eq. 7's Gamma and Psi cancel: K_paper = gain of p(u_t | x'''_t) times A_t (dense reference)."""
    p = appendix_c1_problem(5)
    dyn, cost, pri = _i2c_lqr(p, 2.0, 3.0, sigma_eta=0.4, sigma_x0=0.2, mu_u=[0.5])
    step = estep(dyn, cost, pri, 2.0, layout="factorised")
    g = step.graph
    pc = paper_controller(g, step.posterior)
    model = dense_posterior(g.graph)
    f = turn_off_factors(g, step.posterior)
    n = dyn.n
    for t in range(dyn.horizon):
        _, V = model.joint([g.x_pre[t], g.u[t]])
        Kd = np.linalg.solve(V[:n, :n], V[:n, n:]).T  # u_t | x'''_t
        np.testing.assert_allclose(pc.K[t], Kd @ dyn.A[t], rtol=1e-8, atol=1e-12)
        # the closed form: -(Lambda_u + alpha R + B' L B)^-1 B' L A with L the backward precision on x_{t+1}
        Lu = np.linalg.inv(pri.u_cov[t]) + 2.0 * p.R[t]
        B, L = dyn.B[t], f.Lambda_next[t]
        closed = -np.linalg.solve(Lu + B.T @ L @ B, B.T @ L @ dyn.A[t])
        np.testing.assert_allclose(pc.K[t], closed, rtol=1e-9, atol=1e-12)
        # eq. 9: the marginal posterior covariance of u_t
        np.testing.assert_allclose(pc.cov[t], model.marginal(g.u[t])[1], rtol=1e-9)
        np.testing.assert_allclose(pc.k[t] + pc.K[t] @ step.x_mean[t], step.u_mean[t], rtol=1e-9)
    # with process noise it is not p(u_t | x_t)
    stacked = estep(dyn, cost, pri, 2.0)
    pol = controller(stacked.graph, stacked.posterior)
    assert np.max(np.abs(pol.K - pc.K)) > 1e-2 * np.max(np.abs(pc.K))


def test_paper_gain_equals_the_conditional_without_process_noise():
    p = appendix_c1_problem(6)
    dyn, cost, pri = _i2c_lqr(p, 2.0, 3.0, sigma_eta=0.0, sigma_x0=0.5, mu_u=[0.5])
    fact = estep(dyn, cost, pri, 2.0, layout="factorised")
    pc = paper_controller(fact.graph, fact.posterior)
    s = estep(dyn, cost, pri, 2.0)
    pol = controller(s.graph, s.posterior)
    assert_rel(pc.K, pol.K, rtol=1e-9)
    assert_rel(pc.k, pol.k, rtol=1e-9)


# --------------------------------------------------------------------------- the turn-off regimes (Sec. B.4)
#: The regimes use the C.1 dynamics with a small input weight, so that the input uncertainty after its own cost
#: innovation, Sigma_u' = (Sigma_u^-1 + alpha R)^-1, follows the prior: "high" and "low" input uncertainty are then
#: Sigma_u = 1e12 and 1e-8. Process uncertainty is Sigma_eta = 1e12 I ("high") or 0 ("low", with x_0 exact).
R_SMALL, HIGH, LOW = 1e-6, 1e12, 1e-8
MU_U, U_GOAL = 1.0, -1.0


def _regime(sigma_eta, sigma_u):
    base = appendix_c1_problem(8)
    p = LQRProblem(A=base.A, B=base.B, a=base.a, Q=np.eye(2), R=[[R_SMALL]], x0=base.x0, horizon=8,
                   x_goal=base.x_goal, u_goal=[U_GOAL])
    dyn, cost, pri = _i2c_lqr(p, 1.0, sigma_u, sigma_eta=sigma_eta, mu_u=[MU_U])
    stacked = estep(dyn, cost, pri, 1.0)
    fact = estep(dyn, cost, pri, 1.0, layout="factorised")
    return (p, controller(stacked.graph, stacked.posterior), turn_off_factors(fact.graph, fact.posterior),
            paper_controller(fact.graph, fact.posterior), stacked)


def _input_part(L, B):
    """B' L B: the part of a precision that the input can act on (B has rank 1 here)."""
    return np.einsum("ij,tjk,kl->til", B.T, L, B)[:, 0, 0]


def test_regime_1_high_process_and_input_uncertainty_cuts_the_controller_off():
    """Gamma -> 0 and Lambda_bwd(x''') -> 0 (along B): p(u_t | x_t) no longer sees the backward messages and is a
    weighted average of its prior and its goal, u ~ N((L_u mu_u + alpha R ug) / (L_u + alpha R), (L_u + alpha R)^-1).

    The paper's (Watson et al. 2019) "Psi -> 0" cannot happen: Psi = I + Sigma_fwd(x''') Lambda_bwd(x''') has eigenvalues >= 1.
    """
    p, pol, f, _, _ = _regime(HIGH, HIGH)
    B = p.B[0]
    assert np.max(np.abs(f.Gamma)) < 1e-9
    # along B the ratio is 1 / (1 + B' Lambda B Sigma_u') with Sigma_u' ~ 1 / (alpha R) = 1e6
    assert np.all(_input_part(f.Lambda_pre, B) < 1e-3 * _input_part(f.Lambda_next, B))
    assert np.all(np.linalg.eigvals(f.Psi).real >= 1 - 1e-9)
    K_lqr = riccati(p)[0]
    # K = -Sigma_k B' (Sigma_eta + Sigma_bwd(x_{t+1}))^-1 A, of the order Sigma_k / Sigma_eta = 1e-6
    assert np.max(np.abs(pol.K)) < 1e-7 * np.max(np.abs(K_lqr))
    Lu, aR = 1.0 / HIGH, R_SMALL
    # what is left of the future is of the order Sigma_k / Sigma_eta |B| |x_g| = 1e-6
    np.testing.assert_allclose(pol.k, (Lu * MU_U + aR * U_GOAL) / (Lu + aR), rtol=1e-5)
    np.testing.assert_allclose(pol.cov, 1.0 / (Lu + aR), rtol=1e-6)


def test_regime_2_high_process_low_input_uncertainty():
    """Gamma -> 0, Psi -> Gamma^-1 and Lambda_bwd(x''') -> Lambda_bwd(x_{t+1}). Psi cancels Gamma in eq. 7, whose
    gain stays -Sigma_u B' Lambda_bwd(x_{t+1}) A (the "reactivation" of Watson et al. 2019); the conditional p(u_t | x_t) stays
    at its confident prior, u ~ N(mu_u, Sigma_u), because the process noise lies between u_t and x_{t+1}."""
    p, pol, f, pc, _ = _regime(HIGH, LOW)
    eye = np.eye(2)
    assert np.max(np.abs(f.Gamma)) < 1e-9
    assert np.max(np.abs(f.Psi @ f.Gamma - eye)) < 1e-6
    assert_rel(f.Lambda_pre, f.Lambda_next, rtol=1e-6)
    reactivated = np.stack([-LOW * p.B[t].T @ f.Lambda_next[t] @ p.A[t] for t in range(p.horizon)])
    assert_rel(pc.K, reactivated, rtol=1e-6)
    assert np.max(np.abs(pol.K)) < 1e-9 * np.max(np.abs(pc.K))
    np.testing.assert_allclose(pol.k, MU_U, rtol=1e-7)
    np.testing.assert_allclose(pol.cov, LOW, rtol=1e-6)


def test_regime_3_low_process_high_input_uncertainty_is_lqr():
    """Gamma -> I, Psi -> I where the state is certain (t = 0, x_0 exact) and Lambda_bwd(x''') -> 0 along B: the LQR
    setting. (For t > 0 broad inputs make x_t uncertain, so Gamma is not I there; the gain does not care, since
    Gamma and Psi cancel.) The controller is the LQR controller and Sigma_k the maximum-entropy covariance."""
    p, pol, f, pc, _ = _regime(0.0, HIGH)
    eye = np.eye(2)
    assert np.max(np.abs(f.Gamma[0] - eye)) < 1e-9 and np.max(np.abs(f.Psi[0] - eye)) < 1e-9
    B = p.B[0]
    assert np.all(_input_part(f.Lambda_pre, B) < 1e-3 * _input_part(f.Lambda_next, B))
    K, k, P, *_ = riccati(p)
    assert_rel(pol.K, K, rtol=1e-5)  # dR / R = 1e-12 / 1e-6
    assert_rel(pol.k, k, rtol=1e-5)
    assert_rel(pc.K, pol.K, rtol=1e-9)
    maxent = np.stack([np.linalg.inv(p.R[t] + B.T @ P[t + 1] @ B) for t in range(p.horizon)])
    assert_rel(pol.cov, maxent, rtol=1e-5)


def test_regime_4_low_process_low_input_uncertainty_is_lqr_close_to_the_prior():
    """Gamma -> I, Psi -> I, Lambda_bwd(x''') -> Lambda_bwd(x_{t+1}): LQR-like, with the update pulled to the prior.
    Exactly: LQR with R~ = R + Sigma_u^-1 / alpha toward ug~ (see the module docstring)."""
    p, pol, f, _, step = _regime(0.0, LOW)
    eye = np.eye(2)
    assert np.max(np.abs(f.Gamma - eye)) < 1e-6 and np.max(np.abs(f.Psi - eye)) < 1e-6
    assert_rel(f.Lambda_pre, f.Lambda_next, rtol=1e-6)
    Rt = R_SMALL + 1.0 / LOW
    ref = riccati(_with_R(p, [[Rt]], [(R_SMALL * U_GOAL + MU_U / LOW) / Rt]))
    assert_rel(pol.K, ref[0], rtol=1e-9)
    assert_rel(pol.k, ref[1], rtol=1e-9)
    lqr_u = riccati(p)[5]
    assert np.all(np.abs(step.u_mean - MU_U) < 1e-3 * np.abs(lqr_u - MU_U))


# --------------------------------------------------------------------------- the M-step and the loop
def test_alpha_update_maximises_the_expected_log_likelihood():
    dyn, cost, pri = _joint_cost_setting(3)
    step = estep(dyn, cost, pri, 0.5)
    new = update_alpha(step, 0.5)
    # E[log p(z | x, u; alpha)] = dof/2 log alpha - alpha/2 E[cost] + const: zero derivative at the update
    assert new == pytest.approx(step.dof / step.expected_cost, rel=1e-12)
    q = lambda a: 0.5 * step.dof * np.log(a) - 0.5 * a * step.expected_cost
    assert q(new) > q(new * 1.01) and q(new) > q(new / 1.01)
    assert expected_cost(step.graph, step.posterior) == step.expected_cost
    assert update_alpha(step, 0.5, delta_alpha=1.1) == pytest.approx(min(max(new, 0.5 / 1.1), 0.5 * 1.1))
    with pytest.raises(fg.ParameterError, match="delta_alpha"):
        update_alpha(step, 0.5, delta_alpha=0.9)


def test_alpha_kl_is_the_gaussian_kl_of_successive_observation_models():
    rng = np.random.default_rng(1)
    M = rng.standard_normal((3, 3))
    Theta = M @ M.T + np.eye(3)
    a_old, a_new = 2.0, 3.1
    S0, S1 = np.linalg.inv(a_old * Theta), np.linalg.inv(a_new * Theta)
    kl = 0.5 * (np.log(np.linalg.det(S1) / np.linalg.det(S0)) + np.trace(np.linalg.solve(S1, S0)) - 3)
    assert float(alpha_kl(a_new / a_old, 3)) == pytest.approx(kl, rel=1e-12)
    r = kl_ratio_bound(kl, 3)
    assert r == pytest.approx(a_new / a_old, rel=1e-10)
    ratios = np.linspace(1.0, 3.0, 50)
    assert np.all(np.diff(alpha_kl(ratios, 3)) > 0)


def test_prior_update_is_the_posterior():
    dyn, cost, pri = _joint_cost_setting(4)
    step = estep(dyn, cost, pri, 1.3)
    new = update_priors(step)
    np.testing.assert_array_equal(new.u_mean, step.u_mean)
    np.testing.assert_array_equal(new.u_cov, step.u_cov)
    np.testing.assert_array_equal(new.x0_cov, pri.x0_cov)


@pytest.mark.parametrize("delta_alpha", [None, 1.05])
def test_em_never_decreases_the_evidence(delta_alpha):
    """EM (and the ratio-bounded GEM) over alpha and the input priors: the marginal likelihood does not decrease."""
    p = appendix_c1_problem(15)
    dyn, cost, pri = _i2c_lqr(p, 1e-2, 10.0, sigma_eta=1e-2, sigma_x0=1e-2)
    res = solve_i2c(dyn, cost, pri, 1e-2, max_iter=12, tol=0.0, delta_alpha=delta_alpha, progress=False)
    assert res.n_iter == 12 and not res.converged
    assert np.all(np.diff(res.log_evidence) >= -1e-9 * np.abs(res.log_evidence[1:]))
    assert res.log_evidence[-1] > res.log_evidence[0] + 1.0
    if delta_alpha is not None:
        r = res.alpha[1:] / res.alpha[:-1]
        assert np.all(r <= delta_alpha * (1 + 1e-12)) and np.all(r >= (1 - 1e-12) / delta_alpha)


def test_em_converges_and_reports_it():
    p = appendix_c1_problem(10)
    dyn, cost, pri = _i2c_lqr(p, 1.0, 10.0, sigma_eta=1e-2, sigma_x0=1e-2)
    res = solve_i2c(dyn, cost, pri, 1.0, max_iter=200, tol=1e-8, learn_priors=False, progress=False)
    assert res.converged and res.n_iter < 200
    # at the fixed point alpha = dof / E[cost] under its own posterior
    assert res.alpha[-1] == pytest.approx(res.estep.dof / res.expected_cost[-1], rel=1e-7)
    np.testing.assert_array_equal(res.priors.u_cov, pri.u_cov)


def test_single_pass_and_the_relinearisation_hook(capsys):
    p = appendix_c1_problem(6)
    dyn, cost, pri = _i2c_lqr(p, 2.0, 5.0, sigma_eta=0.1)
    seen = []

    def model(last):
        seen.append(last)
        return dyn, cost

    run_em(model, pri, 2.0, max_iter=3, tol=0.0, progress=True)
    assert seen[0] is None and all(s is not None for s in seen[1:]) and len(seen) == 3
    err = capsys.readouterr().err
    assert "I2C EM" in err and "3/3" in err
    one = run_em((dyn, cost), pri, 2.0, max_iter=1, progress=False)
    assert one.n_iter == 1 and one.priors is pri and one.alpha.tolist() == [2.0]
    assert one.K.shape == (6, 1, 2) and one.Sigma_k.shape == (6, 1, 1)


def test_bad_inputs_are_refused():
    p = appendix_c1_problem(4)
    dyn, cost, pri = _i2c_lqr(p, 1.0, 1.0)
    with pytest.raises(fg.ParameterError, match="alpha"):
        estep(dyn, cost, pri, -1.0)
    with pytest.raises(fg.ParameterError, match="Sigma_u"):
        I2CPriors.from_lqr(p, Sigma_u=0.0)
    with pytest.raises(fg.DimensionError, match="horizons"):
        estep(LinearGaussianDynamics.from_lqr(appendix_c1_problem(5)), cost, pri, 1.0)
    with pytest.raises(fg.ParameterError, match="max_iter"):
        solve_i2c(dyn, cost, pri, 1.0, max_iter=0)
    with pytest.raises(fg.ParameterError, match="model"):
        run_em(42, pri, 1.0)
    with pytest.raises(fg.ParameterError, match="process noise"):
        LinearGaussianDynamics(A=np.eye(2), B=np.ones((2, 1)), horizon=3, Sigma_eta=-np.eye(2))
    step = estep(dyn, cost, pri, 1.0)
    with pytest.raises(fg.ParameterError, match="covariance"):
        controller(step.graph, step.posterior, covariance="joint")


def test_bounded_alpha_update_moves_both_ways():
    """From far above its fixed point alpha comes down (to alpha / delta with the bound), from far below it
    goes up (to alpha * delta): the bound clips the ratio in both directions."""
    dyn, cost, pri = _joint_cost_setting(3)
    step = estep(dyn, cost, pri, 0.5)
    fixed = step.dof / step.expected_cost
    high, low = 1e3 * fixed, 1e-3 * fixed
    assert update_alpha(step, high) == pytest.approx(fixed, rel=1e-12) and fixed < high
    assert update_alpha(step, high, delta_alpha=2.0) == pytest.approx(high / 2.0, rel=1e-12)
    assert update_alpha(step, low, delta_alpha=2.0) == pytest.approx(low * 2.0, rel=1e-12)
    assert update_alpha(step, fixed * 1.5, delta_alpha=2.0) == pytest.approx(fixed, rel=1e-12)


@pytest.mark.parametrize("method", ["sequential", "parallel"])
def test_chain_estep_expected_cost_equals_dense_conditioning(method):
    """The chain E-step (the default of I2C's loop) gives the expected cost of the dense posterior of the
    unrolled graph, its covariance term included, and the same moments."""
    dyn, cost, pri = _joint_cost_setting(5, T=6)
    alpha = 0.7
    ref_step = estep(dyn, cost, pri, alpha)
    model = dense_posterior(ref_step.graph.graph)
    g = ref_step.graph
    total, trace = 0.0, 0.0
    for t in range(dyn.horizon):
        m, V = model.joint([g.x[t], g.u[t]])
        H = np.hstack([cost.E[t], cost.F[t]])
        r = cost.z[t] - cost.e[t] - H @ m
        total += r @ cost.Theta[t] @ r + np.trace(cost.Theta[t] @ H @ V @ H.T)
        trace += np.trace(cost.Theta[t] @ H @ V @ H.T)
    m, V = model.marginal(g.x[-1])
    r = cost.z_f - cost.e_f - cost.E_f @ m
    total += r @ cost.Theta_f @ r + np.trace(cost.Theta_f @ cost.E_f @ V @ cost.E_f.T)
    step = estep_chain(dyn, cost, pri, alpha, method=method)
    assert step.expected_cost == pytest.approx(total, rel=1e-9)
    assert trace > 1e-3 * total  # the covariance term is a visible part of what is pinned
    for t in range(dyn.horizon + 1):
        mt, Vt = model.marginal(g.x[t])
        np.testing.assert_allclose(step.x_mean[t], mt, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(step.x_cov[t], Vt, rtol=1e-9, atol=1e-10)
