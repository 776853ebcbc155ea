"""The nonlinear node and its approximations against closed forms, filterpy's unscented filter and smoother,
and dense conditioning of the linear case."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

import fgraph as fg
from fgraph.messages.approximations import Cubature, GaussHermite, Linearization, Unscented
from tests.dense import DenseModel

APPROXIMATIONS = [Linearization(), Unscented(), Unscented(alpha=0.5, beta=2.0, kappa=1.0), Cubature(),
                  GaussHermite(3), GaussHermite(5)]


# --------------------------------------------------------------------------- exactness on polynomials
def _gauss_moment(m, P, powers):
    """``E[prod_i x_i^{k_i}]`` under ``N(m, P)`` by Isserlis' theorem over the expanded factors."""
    idx = [i for i, k in enumerate(powers) for _ in range(k)]
    total = 0.0
    for centred in itertools.product((False, True), repeat=len(idx)):
        mean_part = math.prod(m[i] for i, c in zip(idx, centred) if not c)
        rest = [i for i, c in zip(idx, centred) if c]
        total += mean_part * _isserlis(P, rest)
    return total


def _isserlis(P, idx):
    if not idx:
        return 1.0
    if len(idx) % 2:
        return 0.0
    first, rest = idx[0], idx[1:]
    return sum(P[first, rest[j]] * _isserlis(P, rest[:j] + rest[j + 1:]) for j in range(len(rest)))


def _monomials(n, degree):
    return [p for p in itertools.product(range(degree + 1), repeat=n) if sum(p) <= degree]


@pytest.mark.parametrize("rule,degree", [(Unscented(), 3), (Unscented(alpha=0.5, beta=2.0, kappa=1.0), 3),
                                         (Cubature(), 3), (GaussHermite(2), 3), (GaussHermite(3), 5)])
def test_sigma_point_rules_integrate_polynomials_of_their_degree_exactly(rule, degree):
    rng = np.random.default_rng(3)
    n = 2
    m = rng.standard_normal(n)
    B = rng.standard_normal((n, n))
    P = B @ B.T + 0.3 * np.eye(n)
    powers = _monomials(n, degree)

    def f(x):
        return np.stack([np.prod(x ** np.array(p), axis=-1) for p in powers], axis=-1)

    A, b, Om = rule.slr(f, m, P)
    got = A @ m + b  # the mean of f(x) under the rule
    want = np.array([_gauss_moment(m, P, p) for p in powers])
    np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11)


def test_gauss_hermite_is_not_exact_one_degree_beyond():
    """The check above can fail: degree 2p under p points is off (a Gaussian's 4th moment with p = 2)."""
    A, b, _ = GaussHermite(2).slr(lambda x: x ** 4, np.zeros(1), np.eye(1))
    assert abs(float(b[0]) - 3.0) > 0.5


def test_unscented_weights_follow_the_merwe_parametrisation():
    n, alpha, beta, kappa = 3, 0.3, 2.0, 0.5
    xi, wm, wc = Unscented(alpha, beta, kappa).unit(n)
    lam = alpha**2 * (n + kappa) - n
    pts = MerweScaledSigmaPoints(n, alpha, beta, kappa)
    np.testing.assert_allclose(wm, pts.Wm, rtol=1e-13)
    np.testing.assert_allclose(wc, pts.Wc, rtol=1e-13)
    assert xi.shape == (2 * n + 1, n)
    np.testing.assert_allclose(np.abs(xi).max(), np.sqrt(n + lam), rtol=1e-14)


def test_default_weights_are_non_negative_in_every_dimension():
    for n in range(1, 9):
        for rule in (Unscented(), Cubature(), GaussHermite(3)):
            if isinstance(rule, GaussHermite) and n > 5:
                continue
            _, wm, wc = rule.unit(n)
            assert wm.min() >= 0 and wc.min() >= 0


def test_negative_weights_that_break_the_noise_covariance_are_refused_by_name():
    """n = 3, kappa = -2: a centre weight of -2, and the sum of squares gets a variance of -6."""
    rule = Unscented(alpha=1.0, beta=0.0, kappa=-2.0)
    with pytest.raises(fg.NumericalError, match="indefinite noise covariance.*weights are negative"):
        rule.slr(lambda x: (x ** 2).sum(axis=-1, keepdims=True), np.zeros(3), np.eye(3))


# --------------------------------------------------------------------------- linear functions are exact
def _linear_graph(approx, use_node=True, point_mass=False):
    rng = np.random.default_rng(7)
    M = rng.standard_normal((3, 2))
    c = rng.standard_normal(3)
    g = fg.Graph("linear")
    g.source("x", [0.3, -0.2], np.zeros((2, 2)) if point_mass else [[1.0, 0.3], [0.3, 0.5]], name="prior")
    if use_node:
        g.add(fg.Nonlinear(lambda x: x @ M.T + c, 3, approximation=approx), "y", "x", name="f")
    else:
        g.matmul(M, "mx", "x", name="M")
        g.source("c", c, np.zeros((3, 3)), name="c")
        g.addition("y", "mx", "c", name="plus")
    g.observe("y", [1.0, 0.5, -0.4], np.diag([0.2, 0.3, 0.1]), name="obs")
    return g


@pytest.mark.parametrize("approx", APPROXIMATIONS, ids=str)
def test_a_linear_function_through_every_approximation_is_the_exact_linear_answer(approx):
    ref_graph = _linear_graph(None, use_node=False)
    dense = DenseModel(ref_graph)
    dense.solve()
    for post in (fg.infer(_linear_graph(approx)), fg.infer(_linear_graph(approx), iterations=3)):
        mean, cov = dense.marginal("x")
        np.testing.assert_allclose(post.marginal("x").mean, mean, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(post.marginal("x").cov, cov, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(post.log_evidence, dense.logZ, rtol=1e-10)


@pytest.mark.parametrize("approx", APPROXIMATIONS, ids=str)
def test_a_point_mass_goes_through_exactly(approx):
    post = fg.infer(_linear_graph(approx, point_mass=True))
    ref = fg.infer(_linear_graph(None, use_node=False, point_mass=True))
    np.testing.assert_allclose(post.marginal("y").mean, ref.marginal("y").mean, rtol=1e-12)
    assert not post.marginal("x").cov.any()
    np.testing.assert_allclose(post.log_evidence, ref.log_evidence, rtol=1e-12)


def test_a_vague_input_is_refused_naming_the_node():
    g = fg.Graph("vague")
    g.vague("x", 2)
    g.add(fg.Nonlinear(np.sin, 2), "y", "x", name="f")
    g.observe("y", [0.1, 0.2], 0.1 * np.eye(2))
    with pytest.raises(fg.FGraphError, match="'f'"):
        fg.infer(g)


# --------------------------------------------------------------------------- against filterpy
def _model():
    dt = 0.1

    def f(x):
        return np.stack([x[..., 0] + dt * x[..., 1], x[..., 1] - dt * 2.0 * np.sin(x[..., 0])], axis=-1)

    def h(x):
        return np.stack([np.sin(x[..., 0]) + 0.5 * x[..., 1] ** 2], axis=-1)

    return f, h, np.diag([1e-3, 4e-3]), np.array([[0.05]]), np.array([0.8, -0.2]), np.diag([0.2, 0.1])


def _unrolled(approx, y):
    f, h, Q, R, m0, P0 = _model()
    g = fg.Graph("pendulum")
    g.source("x0", m0, P0, name="prior")
    prev = "x0"
    for t in range(1, len(y) + 1):
        g.add(fg.Nonlinear(f, 2, approximation=approx), f"fx{t}", prev, name=f"f{t}")
        g.source(f"w{t}", np.zeros(2), Q, name=f"w{t}")
        g.addition(f"x{t}", f"fx{t}", f"w{t}", name=f"plus{t}")
        g.add(fg.Nonlinear(h, 1, approximation=approx), f"hx{t}", f"x{t}", name=f"h{t}")
        g.observe(f"hx{t}", y[t - 1], R, name=f"y{t}")
        prev = f"x{t}"
    return g


def _data(T=15, seed=4):
    f, h, Q, R, m0, P0 = _model()
    rng = np.random.default_rng(seed)
    x = rng.multivariate_normal(m0, P0)
    ys = []
    for _ in range(T):
        x = f(x) + rng.multivariate_normal(np.zeros(2), Q)
        ys.append(h(x) + rng.multivariate_normal(np.zeros(1), R))
    return np.array(ys)


def _filterpy(y, alpha, beta, kappa):
    f, h, Q, R, m0, P0 = _model()
    pts = MerweScaledSigmaPoints(2, alpha=alpha, beta=beta, kappa=kappa)
    ukf = UnscentedKalmanFilter(dim_x=2, dim_z=1, dt=1.0, hx=h, fx=lambda x, dt: f(x), points=pts)
    ukf.x, ukf.P, ukf.Q, ukf.R = m0.copy(), P0.copy(), Q, R
    xs, Ps, ll = [], [], 0.0
    for z in y:
        ukf.predict()
        # filterpy propagates the prediction's points into the update; redrawn from the predicted density
        # they are the points of the additive-noise unscented filter that the graph computes
        ukf.sigmas_f = pts.sigma_points(ukf.x, ukf.P)
        ukf.update(z)
        ll += ukf.log_likelihood
        xs.append(ukf.x.copy())
        Ps.append(ukf.P.copy())
    sx, sP, _ = ukf.rts_smoother(np.array(xs), np.array(Ps))
    return sx, sP, ll


@pytest.mark.parametrize("alpha,beta,kappa", [(1.0, 0.0, 1.0), (0.5, 2.0, 1.0)])
def test_the_unrolled_graph_is_filterpys_unscented_filter_and_smoother(alpha, beta, kappa):
    y = _data()
    sx, sP, ll = _filterpy(y, alpha, beta, kappa)
    post = fg.infer(_unrolled(Unscented(alpha, beta, kappa), y))
    for t in range(1, len(y) + 1):
        m = post.marginal(f"x{t}")
        np.testing.assert_allclose(m.mean, sx[t - 1], rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(m.cov, sP[t - 1], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(post.log_evidence, ll, rtol=1e-8)


def test_iterated_posterior_linearisation_converges_and_reports_it():
    y = _data()
    res = fg.infer(_unrolled(Cubature(), y), iterations=50, tol=1e-10)
    conv = res.convergence
    assert conv.converged and 1 <= conv.iterations < 50
    assert conv.changes[-1] <= 1e-10 < conv.changes[0]
    # at the fixed point, relinearising about the posterior changes nothing
    again = fg.infer(fg.linearize(_unrolled(Cubature(), y), res.posterior))
    np.testing.assert_allclose(again.marginal("x5").mean, res.marginal("x5").mean, rtol=1e-8)


def test_iterated_extended_linearisation_reaches_the_map_estimate():
    """With Linearization nodes the fixed point is a stationary point of the MAP objective."""
    f, h, Q, R, m0, P0 = _model()
    y = _data()
    res = fg.infer(_unrolled(Linearization(), y), iterations=60, tol=1e-12)
    x = np.array([res.marginal("x0").mean] + [res.marginal(f"x{t}").mean for t in range(1, len(y) + 1)])

    def objective(z):
        z = z.reshape(x.shape)
        r0 = z[0] - m0
        J = r0 @ np.linalg.solve(P0, r0)
        for t in range(1, len(z)):
            rw = z[t] - f(z[t - 1])
            rv = y[t - 1] - h(z[t])
            J += rw @ np.linalg.solve(Q, rw) + rv @ np.linalg.solve(R, rv)
        return 0.5 * J

    grad = np.zeros(x.size)
    eps = 1e-6
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = eps
        grad[i] = (objective(x.ravel() + e) - objective(x.ravel() - e)) / (2 * eps)
    assert res.convergence.converged
    assert np.abs(grad).max() < 1e-5


def test_several_inputs_and_the_drawing():
    g = fg.Graph("two inputs")
    g.source("x", [1.0], [[0.1]], name="px")
    g.source("u", [0.5], [[0.2]], name="pu")
    g.add(fg.Nonlinear(lambda x, u: x * np.cos(u), 1, (1, 1), approximation=Cubature()), "y", "x", "u",
          name="f")
    g.observe("y", [0.7], [[0.01]], name="obs")
    post = fg.infer(g)
    joint = fg.inference.input_posterior(post, "f")
    assert joint.dim == 2
    np.testing.assert_allclose(joint.mean[0], post.marginal("x").mean[0], rtol=1e-12)
    np.testing.assert_allclose(joint.mean[1], post.marginal("u").mean[0], rtol=1e-12)
    dot = fg.view.to_dot(g, fg.schedule(g))
    assert "f" in dot
    lin = fg.linearize(g, post)
    exact = fg.infer(lin, method="exact")
    np.testing.assert_allclose(exact.marginal("x").mean, fg.infer(lin).marginal("x").mean, rtol=1e-10)


# --------------------------------------------------------------------------- chains
def _chain(approx, y):
    f, h, Q, R, m0, P0 = _model()
    sec = fg.Graph("step")
    sec.add(fg.Nonlinear(f, 2, 2, approximation=approx), "fx", "x", name="f")
    sec.source("w", np.zeros(2), Q, name="w")
    sec.addition("xp", "fx", "w", name="plus")
    sec.equality("xp", "x_next", "xh", name="eq")
    sec.add(fg.Nonlinear(h, 1, 2, approximation=approx), "hx", "xh", name="h")
    sec.observe("hx", fg.per_step(y), R, name="y")
    head = fg.Graph("prior")
    head.source("x", m0, P0, name="prior")
    return fg.Chain(sec, len(y), carry=("x", "x_next"), head=head)


def test_the_first_pass_computes_the_messages_no_carry_reaches_once(rule_calls):
    """The filter's pass of a nonlinear chain runs step by step, but the noise source's message (the same
    in every section) is computed once; the nonlinear nodes' messages are computed in every step, about
    that step's beliefs. The pass still equals the unrolled graph's first linearisation."""
    y = _data(T=12)
    chain = _chain(Cubature(), y)
    lin = fg.chain.linearize_chain(chain)
    assert rule_calls[("w", "out")] == 1 and rule_calls[("f", "out")] == 12
    ref = fg.infer(chain.unroll(), iterations=0)
    post = fg.run(lin)
    np.testing.assert_allclose(post.marginal("x", 12).mean, ref.marginal("x[12]").mean, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("approx", [Linearization(), Unscented(alpha=0.5, beta=2.0, kappa=1.0), Cubature(),
                                    GaussHermite(3)], ids=str)
def test_a_chain_of_nonlinear_sections_equals_its_unrolled_graph(approx):
    y = _data(T=12)
    chain = _chain(approx, y)
    ref = fg.infer(chain.unroll(), iterations=2)
    for method in ("sequential", "parallel"):
        post = fg.infer(chain, iterations=2, method=method)
        for t in (0, 5, 12):
            np.testing.assert_allclose(post.marginal("x", t).mean, ref.marginal(f"x[{t}]").mean, rtol=1e-9,
                                       atol=1e-11)
            np.testing.assert_allclose(post.marginal("x", t).cov, ref.marginal(f"x[{t}]").cov, rtol=1e-9,
                                       atol=1e-11)
        np.testing.assert_allclose(post.log_evidence, ref.log_evidence, rtol=1e-9)
        assert post.convergence.iterations == 2


def test_an_adaptive_chain_is_refused_a_plan_of_its_own_with_the_way_out():
    chain = _chain(Cubature(), _data(T=4))
    with pytest.raises(fg.ScheduleError, match="linearise it per step first"):
        fg.schedule(chain)
    lin = fg.chain.linearize_chain(chain)
    assert "plan:" in str(fg.schedule(lin))


def test_linearised_graphs_draw_and_step_through(tmp_path):
    g = fg.linearize_in_order(_unrolled(Unscented(), _data(T=3)))
    sched = fg.schedule(g)
    svg = fg.view.to_svg(g, sched)
    assert svg.count("<svg") == 1 and ">f<" in svg
    fg.view.save_html(g, sched, tmp_path / "steps.html")
    assert (tmp_path / "steps.html").stat().st_size > 1000


def _chain_with_terminal(approx, y, y_end):
    chain = _chain(approx, y)
    tail = fg.Graph("terminal")
    tail.add(fg.Nonlinear(lambda x: np.sin(x[..., :1]) + x[..., 1:] ** 2, 1, 2, approximation=approx), "g",
             "x_next", name="g")
    tail.observe("g", [y_end], 0.05, name="y_end")
    return fg.Chain(chain.section, chain.length, carry=chain.carry, head=chain.head, tail=tail)


@pytest.mark.parametrize("approx", [Linearization(), Cubature(), GaussHermite(3)], ids=str)
def test_a_nonlinear_node_in_the_tail_is_linearised_with_the_sections(approx):
    chain = _chain_with_terminal(approx, _data(T=8), 0.4)
    ref = fg.infer(chain.unroll(), iterations=2)
    for method in ("sequential", "parallel"):
        post = fg.infer(chain, iterations=2, method=method)
        for t in (0, 8):
            np.testing.assert_allclose(post.marginal("x", t).mean, ref.marginal(f"x[{t}]").mean, rtol=1e-9,
                                       atol=1e-11)
            np.testing.assert_allclose(post.marginal("x", t).cov, ref.marginal(f"x[{t}]").cov, rtol=1e-9,
                                       atol=1e-11)
        np.testing.assert_allclose(post.log_evidence, ref.log_evidence, rtol=1e-9)
        tail = fg.chain.tail_posterior(post.posterior if hasattr(post, "posterior") else post)
        np.testing.assert_allclose(tail.marginal("g").mean, ref.marginal("g").mean, rtol=1e-9)


def test_a_chain_linearises_about_given_beliefs_and_about_a_runs_forward_messages():
    chain = _chain_with_terminal(Cubature(), _data(T=6), 0.4)
    first = fg.chain.linearize_chain(chain)
    post = fg.run(first)
    # the forward messages of the first pass's own run are the points it linearised about
    again = fg.chain.linearize_chain(chain, about=post, at="forward")
    for name in ("f", "h"):
        np.testing.assert_allclose(again.section.nodes[name].A, first.section.nodes[name].A, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(again.section.nodes[name].Omega, first.section.nodes[name].Omega, rtol=1e-9,
                                   atol=1e-12)
    np.testing.assert_allclose(again.tail.nodes["g"].A, first.tail.nodes["g"].A, rtol=1e-9)
    # given beliefs: a point mass linearises (the Jacobian), whatever the rule
    T = chain.length
    mean = np.tile([0.3, -0.2], (T, 1))
    about = {"f": (mean, np.zeros((T, 2, 2))), "h": (mean, np.zeros((T, 2, 2))),
             "g": (np.array([0.3, -0.2]), np.zeros((2, 2)))}
    lin = fg.chain.linearize_chain(chain, about=about)
    np.testing.assert_allclose(lin.tail.nodes["g"].A, [[np.cos(0.3), -0.4]], rtol=1e-12)
    with pytest.raises(fg.GraphError, match="missing"):
        fg.chain.linearize_chain(chain, about={"f": about["f"]})
    with pytest.raises(fg.ParameterError, match="at must be"):
        fg.chain.linearize_chain(chain, about=post, at="filtered")


@pytest.mark.parametrize("rule", [Unscented(), Cubature(), GaussHermite(3)], ids=str)
def test_a_spread_below_the_round_off_of_f_is_a_null_direction_not_a_division_of_round_off(rule):
    # P[0, 0] = 5e-32: the round-off left of an exactly known coordinate; a regression along it would divide
    # f's round-off (1e-16) by the spread (2e-16)
    A = np.array([[1.0, 0.1, 0.0], [-0.2, 0.95, 0.1]])
    m = np.array([0.95, -0.675, 0.0])
    P = np.diag([4.93e-32, 5e-3, 2.0])
    A_hat, b, Om = rule.slr(lambda s: s @ A.T, m, P)
    np.testing.assert_allclose(A_hat, A, atol=1e-13)
    np.testing.assert_allclose(b, 0.0, atol=1e-13)
    # and a spread the points resolve is regressed, not linearised: sin over N(0, 0.5^2) shrinks the slope
    A_sin, _, _ = rule.slr(np.sin, np.zeros(1), 0.25 * np.eye(1))
    assert A_sin[0, 0] < 0.97  # exact: exp(-1/8) = 0.88; a linearisation would give 1


@pytest.mark.parametrize("rule", [Unscented(), Cubature(), GaussHermite(3)], ids=str)
def test_a_small_spread_far_from_the_origin_is_regressed_not_linearised(rule):
    """A belief at 1,500.3 rad with variance 2e-6 (a spinning pendulum's angle): its spread is 1e-6 of its
    mean but far above round-off, so ``sin`` is regressed, not linearised: the slope moves off the
    Jacobian ``cos(m)`` by the rules' second-order term (``s^2 / 6`` of it for the cubature points
    ``m +- s``, ``s^2 / 2`` for the others) towards the exact statistical slope ``cos(m) exp(-s^2 / 2)``."""
    m, var = 1500.3, 2e-6
    A, _, _ = rule.slr(np.sin, np.array([m]), np.array([[var]]))
    exact = np.cos(m) * np.exp(-var / 2)
    assert abs(A[0, 0] - np.cos(m)) > 2e-7 * abs(np.cos(m))  # a linearisation gives cos(m) to round-off
    assert abs(A[0, 0] - exact) < var * abs(np.cos(m))


def _range_graph(backward, prior_cov=0.3):
    g = fg.Graph("range")
    g.source("x", mean=[1.0, 0.5], cov=prior_cov * np.eye(2), name="prior")
    g.add(fg.Nonlinear(lambda x: np.linalg.norm(x, axis=-1, keepdims=True), 1, 2, approximation=Cubature(),
                       backward=backward), "r", "x", name="range")
    g.observe("r", [1.6], cov=[[0.04]], name="sensor")
    return g


def test_joint_marginalise_divide_is_the_kalman_update_of_the_joint_regression():
    g = _range_graph("divide")
    post = fg.run(g, fg.schedule(g, ["x"]))  # the adaptive node's own rules (fg.infer would linearise it)
    # the reference: the cubature regression of the range about the prior, then a plain Kalman update
    m, P = np.array([1.0, 0.5]), 0.3 * np.eye(2)
    A, b, Om = Cubature().slr(lambda x: np.linalg.norm(x, axis=-1, keepdims=True), m, P)
    S = A @ P @ A.T + Om + 0.04
    G = np.linalg.solve(S, A @ P).T
    np.testing.assert_allclose(post.marginal("x").mean, m + G @ (np.array([1.6]) - A @ m - b), rtol=1e-10)
    np.testing.assert_allclose(post.marginal("x").cov, P - G @ S @ G.T, rtol=1e-10)
    lin = fg.infer(_range_graph("linearized"), ["x"])  # with targets, as without
    np.testing.assert_allclose(post.marginal("x").mean, lin.marginal("x").mean, rtol=1e-10)
    np.testing.assert_allclose(fg.infer(_range_graph("linearized")).marginal("x").cov, post.marginal("x").cov,
                               rtol=1e-10)
    assert "nonlinear_in_divide" in str(fg.schedule(_range_graph("divide"), ["x"]))


def test_a_division_that_is_not_positive_semidefinite_or_of_a_point_mass_is_refused():
    from fgraph.rules.nonlinear_divide import divided

    with pytest.raises(fg.NumericalError, match="not positive semidefinite"):
        divided(np.zeros(2), 2.0 * np.eye(2), np.zeros(2), np.eye(2), "h", "in")
    with pytest.raises(fg.NumericalError, match="not positive definite"):
        divided(np.zeros(2), np.eye(2), np.zeros(2), np.diag([1.0, 0.0]), "h", "in")
    # a point-mass prior has no division: the scheduler finds no backward rule and names the node
    with pytest.raises(fg.FGraphError, match="range"):
        fg.schedule(_range_graph("divide", prior_cov=0.0), ["x"])
    with pytest.raises(fg.ParameterError, match="backward must be"):
        fg.Nonlinear(np.sin, 1, backward="invert")
