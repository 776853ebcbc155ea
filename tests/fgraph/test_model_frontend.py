"""The model front end (fgraph.frontend): models written as expressions on handles give the posteriors of
numpy closed forms, and bad handles, names and models are caught by name."""

import warnings

import numpy as np
import pytest

import fgraph as fg
from tests.closed_forms import LOG2PI, conditioned, gauss_logpdf  # noqa: F401
from fgraph.exceptions import DimensionError, GraphError, HandleError

TOL = 1e-10


@pytest.fixture(autouse=True)
def _model_warnings_are_errors():
    """A model that should be clean must not warn (the warning tests catch theirs)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", fg.ModelWarning)
        yield




def close(a, b, tol=TOL):
    np.testing.assert_allclose(a, b, rtol=0, atol=tol)


# --------------------------------------------------------------------------- the three models of issue 15
def test_bayesian_linear_regression_is_the_closed_form_posterior_and_evidence():
    rng = np.random.default_rng(0)
    X, w_true = rng.normal(size=(12, 3)), np.array([0.5, -1.0, 2.0])
    y = X @ w_true + 0.3 * rng.normal(size=12)
    m0, S0 = np.array([0.0, 0.5, 0.0]), np.diag([1.0, 2.0, 0.5])
    m = fg.Model("regression")
    w = m.normal(mean=m0, cov=S0, name="w")
    for x_i, y_i in zip(X, y):
        m.observe(x_i @ w, y_i, cov=0.1)
    post = m.infer()
    mean, cov, lz = conditioned(m0, S0, X, y, 0.1 * np.eye(12))
    close(post[w].mean, mean)
    close(post[w].cov, cov)
    close(post.log_evidence, lz)
    assert post.method == "messages" and "w.=" in m.build().nodes  # w in 13 factors: one equality node


def _tracker_reference(m0, P0, A, B, u, Q, sensors, T):
    """The joint of x[0..T] as z = [x0, w1..wT] mapped linearly, conditioned on both sensors."""
    n = len(m0)
    Phi = np.zeros(((T + 1) * n, (T + 1) * n))
    c = np.zeros((T + 1) * n)
    Phi[:n, :n] = np.eye(n)
    for t in range(T):
        rows, prev = slice((t + 1) * n, (t + 2) * n), slice(t * n, (t + 1) * n)
        Phi[rows] = A @ Phi[prev]
        Phi[rows, rows] += np.eye(n)
        c[rows] = A @ c[prev] + B @ u[t]
    Pz = np.zeros_like(Phi)
    Pz[:n, :n] = P0
    for t in range(T):
        Pz[(t + 1) * n:(t + 2) * n, (t + 1) * n:(t + 2) * n] = Q
    mz = np.concatenate([m0, np.zeros(T * n)])
    mean_x, cov_x = Phi @ mz + c, Phi @ Pz @ Phi.T
    H, y, R = [], [], []
    for C, ys, Rs in sensors:
        for t in range(T + 1):
            row = np.zeros((C.shape[0], (T + 1) * n))
            row[:, t * n:(t + 1) * n] = C
            H.append(row), y.append(ys[t]), R.append(Rs)
    R_all = np.zeros((len(np.concatenate(y)),) * 2)
    k = 0
    for Rs in R:
        R_all[k:k + len(Rs), k:k + len(Rs)] = Rs
        k += len(Rs)
    return conditioned(mean_x, cov_x, np.vstack(H), np.concatenate(y), R_all)


TRACK = dict(A=np.array([[1.0, 0.5], [0.0, 1.0]]), B=np.array([[0.125], [0.5]]), Q=0.02 * np.eye(2),
             C1=np.array([[1.0, 0.0]]), R1=np.array([[0.2]]), C2=np.array([[0.0, 1.0]]), R2=np.array([[0.5]]))


@pytest.mark.parametrize("layout", ["loop", "chain"])
def test_a_tracker_with_a_control_input_and_two_sensors_is_the_closed_form(layout):
    A, B, Q, C1, R1, C2, R2 = (TRACK[k] for k in ("A", "B", "Q", "C1", "R1", "C2", "R2"))
    rng = np.random.default_rng(1)
    T = 5
    u, y1, y2 = rng.normal(size=(T, 1)), rng.normal(size=(T + 1, 1)), rng.normal(size=(T + 1, 1))
    m0, P0 = np.array([0.0, 1.0]), np.eye(2)
    m = fg.Model("tracker")
    x = m.normal(m0, P0, name="x")

    def sense(x, a, b):
        m.observe(C1 @ x, a, cov=R1)
        m.observe(C2 @ x, b, cov=R2)

    def step(x, u_t, a, b):
        x_next = A @ x + B @ m.normal(u_t, 0.0) + m.normal(np.zeros(2), Q)  # a known input: a point mass
        sense(x_next, a, b)
        return x_next

    sense(x, y1[0], y2[0])
    if layout == "loop":
        xs = [x]
        for t in range(T):
            xs.append(step(xs[-1], u[t], y1[t + 1], y2[t + 1]))
        post = m.infer()
        means = np.stack([post[h].mean for h in xs])
        covs = np.stack([post[h].cov for h in xs])
    else:
        P = fg.per_step
        steps = m.chain(step, x, P(u), P(y1[1:]), P(y2[1:]))
        post = m.infer()
        means, covs = post[steps].mean, post[steps].cov
    mean, cov, lz = _tracker_reference(m0, P0, A, B, u, Q, [(C1, y1, R1), (C2, y2, R2)], T)
    close(means, mean.reshape(T + 1, 2))
    close(covs, np.stack([cov[2 * t:2 * t + 2, 2 * t:2 * t + 2] for t in range(T + 1)]))
    close(post.log_evidence, lz)


def test_an_exact_observation_and_a_vague_prior_give_the_constrained_least_squares_posterior():
    H = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    R = np.array([[0.5, 0.1], [0.1, 0.3]])
    c, v, y = np.array([1.0, 1.0, 0.0]), 0.5, np.array([1.0, 2.0])
    m = fg.Model("exact")
    x = m.vague(3, name="x")
    m.observe(H @ x, y, cov=R)
    m.clamp(c @ x, v)
    post = m.infer()
    # the KKT system of  min (y - Hx)' R^-1 (y - Hx)  s.t.  c x = v; its inverse's top-left block is the covariance
    W = np.linalg.solve(R, np.eye(2))
    K = np.block([[H.T @ W @ H, c[:, None]], [c[None, :], np.zeros((1, 1))]])
    sol = np.linalg.solve(K, np.concatenate([H.T @ W @ y, [v]]))
    close(post[x].mean, sol[:3])
    close(post[x].cov, np.linalg.solve(K, np.eye(4))[:3, :3])
    assert post.method == "exact" and "no schedule" in post.reason  # a clamp seen through a wide matrix


# --------------------------------------------------------------------------- expressions
def test_expressions_sums_differences_scalings_slices_stacks_and_constants_are_their_linear_maps():
    rng = np.random.default_rng(2)
    mx, Lx = rng.normal(size=3), rng.normal(size=(3, 3))
    Px = Lx @ Lx.T + np.eye(3)
    mu, Pu = rng.normal(size=2), np.diag([0.5, 2.0])
    A, b = rng.normal(size=(2, 3)), np.array([0.3, -0.2])
    m = fg.Model("expressions")
    x, u = m.normal(mx, Px, name="x"), m.normal(mu, Pu, name="u")
    e1 = A @ x + 0.5 * u - b           # (2,)
    e2 = fg.stack([x[0], u[1:], -x[2]]) / 2.0   # (3,)
    e3 = b - u                          # (2,)
    m.observe(e1, [1.0, 0.0], cov=0.3)
    m.observe(e2, [0.2, 0.1, -0.4], cov=[0.2, 0.4, 0.1])
    m.observe(e3, [0.0, 1.0], cov=1.0)
    post = m.infer()
    # z = [x; u]: every expression is  M z + d
    I3, I2 = np.eye(3), np.eye(2)
    M1, d1 = np.hstack([A, 0.5 * I2]), -b
    M2 = np.zeros((3, 5))
    M2[0, 0], M2[1, 4], M2[2, 2] = 0.5, 0.5, -0.5
    M3, d3 = np.hstack([np.zeros((2, 3)), -I2]), b
    H = np.vstack([M1, M2, M3])
    y = np.concatenate([[1.0, 0.0] - d1, [0.2, 0.1, -0.4], [0.0, 1.0] - d3])
    R = np.diag([0.3, 0.3, 0.2, 0.4, 0.1, 1.0, 1.0])
    mz = np.concatenate([mx, mu])
    Pz = np.block([[Px, np.zeros((3, 2))], [np.zeros((2, 3)), Pu]])
    mean, cov, lz = conditioned(mz, Pz, H, y, R)
    assert post.method == "exact"  # x and u each reach e2 twice: a cycle
    close(post[x].mean, mean[:3])
    close(post[u].cov, cov[3:, 3:])
    close(post.joint(x, u).cov, cov)
    close(post[e1].mean, M1 @ mean + d1)
    close(post[e3].cov, M3 @ cov @ M3.T)
    close(post.log_evidence, lz)
    later = 2.0 * x[0] - u[1:] + 1.0   # made after inference: read as a linear map of the joint
    row = np.array([[2.0, 0, 0, 0, -1.0]])
    close(post[later].mean, row @ mean + 1.0)
    close(post[later].cov, row @ cov @ row.T)
    cond = post.conditional(u, x)
    K = np.linalg.solve(cov[:3, :3], cov[:3, 3:]).T
    close(cond.K, K)
    close(cond.k, mean[3:] - K @ mean[:3])
    close(cond.cov, cov[3:, 3:] - K @ cov[:3, 3:])
    assert I3.shape == (3, 3)


def test_a_conditional_at_a_stack_node_is_read_from_its_messages():
    m = fg.Model("controller")
    x, u = m.normal([1.0], 0.0, name="x"), m.normal([0.0], 1.0, name="u")  # x known exactly
    m.observe(np.array([[1.0, 1.0]]) @ fg.stack([x, u]), 0.0, cov=0.5)
    post = m.infer()
    c = post.conditional(u, x)  # u | x: N(-x / 1.5, 1 / 3)
    close(c.K, [[-1.0 / 1.5]])
    close(c.k, [0.0])
    close(c.cov, [[1.0 / 3.0]])


def test_a_variable_in_three_factors_gets_its_equality_node_and_generated_names_cannot_clash():
    m = fg.Model("names")
    x1 = m.normal([0.0], 1.0, name="x1")  # the name of an equality node's interface
    m.observe(x1, 1.0, cov=1.0, name="x2")
    m.observe(2.0 * x1, 1.0, cov=1.0)
    g = m.build()
    assert g.nodes["x1.="].degree == 3
    generated = [n for n in list(g.nodes) + list(g.edges) if n not in ("x1", "x2")]
    assert all(":" in n or "#" in n or n.endswith(".=") for n in generated)
    for bad in ("w:1", "w.=", "w#2", "", "1w"):
        with pytest.raises(GraphError, match="Python identifier"):
            m.normal([0.0], 1.0, name=bad)
    with pytest.raises(GraphError, match="already has a variable or factor named 'x2'"):
        m.vague(1, name="x2")


# --------------------------------------------------------------------------- time-indexed models
def test_a_kalman_smoother_in_ten_lines_is_kalman_smoother():
    from kalman import LGSSM, kalman_smoother

    A, C, Q, R = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[1.0, 0.0]]), 0.05 * np.eye(2), np.array([[0.3]])
    m0, P0 = np.zeros(2), np.eye(2)
    y = np.random.default_rng(0).normal(size=(30, 1))
    y[[3, 17]] = np.nan
    ref = kalman_smoother(LGSSM(A=A, C=C, Q=Q, R=R, m0=m0, P0=P0), y)

    m = fg.Model("kalman")
    x = m.normal(m0, P0, name="x")
    m.observe(C @ x, y[0], cov=R)

    def step(x, y_t):
        x_next = A @ x + m.normal(np.zeros(2), Q)
        m.observe(C @ x_next, y_t, cov=R)
        return x_next

    xs = m.chain(step, x, fg.per_step(y[1:]))
    post = m.infer()
    close(post[xs].mean, ref.smoothed_means)
    close(post[xs].cov, ref.smoothed_covs)
    close(post.log_evidence, ref.log_likelihood)
    assert isinstance(m.build(), fg.Chain)


def test_an_lqr_in_ten_lines_is_solve_lqr():
    import i2c

    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])
    Q, R, Qf, x0, T = np.diag([1.0, 0.1]), np.array([[0.01]]), 10 * np.eye(2), np.array([1.0, 0.0]), 25
    sol = i2c.solve_lqr(i2c.LQRProblem(A=A, B=B, Q=Q, R=R, Qf=Qf, x0=x0, horizon=T))

    m = fg.Model("lqr")
    x = m.vague(2, name="x")
    m.clamp(x, x0)

    def step(x):
        u = m.vague(1, name="u")                       # costs are pseudo-observations of zero
        m.observe(x, np.zeros(2), precision=Q)
        m.observe(u, np.zeros(1), precision=R)
        return np.hstack([A, B]) @ fg.stack([x, u]), u

    xs, us = m.chain(step, x, length=T)
    m.observe(xs.last, np.zeros(2), precision=Qf)
    post = m.infer()
    controller = post.conditional(us, xs)             # p(u[t] | x[t]): u = K x + k
    close(controller.K, sol.K)
    close(controller.k, sol.k)
    close(post[xs].mean, sol.xs)
    close(post[us].mean, sol.us)


def test_a_linear_i2c_estep_in_ten_lines_is_i2c_estep():
    from i2c.graph import I2CPriors, LinearGaussianDynamics
    from i2c.inference import estep
    from i2c.lqr import CostObservation, LQRProblem

    prob = LQRProblem(A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], Q=np.diag([1.0, 0.1]), R=[[0.01]],
                      Qf=10 * np.eye(2), x0=[1.0, 0.0], horizon=15, x_goal=[0.5, 0.0])
    dyn = LinearGaussianDynamics.from_lqr(prob, Sigma_eta=1e-3 * np.eye(2))
    cost = CostObservation.from_lqr(prob)
    priors = I2CPriors.from_lqr(prob, Sigma_u=2.0, Sigma_x0=0.01 * np.eye(2),
                                mu_u=0.1 * np.random.default_rng(1).normal(size=(15, 1)))
    alpha = 3.0
    ref = estep(dyn, cost, priors, alpha)

    m = fg.Model("i2c")
    x = m.normal(priors.x0_mean, priors.x0_cov, name="x")

    def step(x, u_mean, u_cov, z, W):
        u = m.normal(u_mean, u_cov, name="u")
        s = fg.stack([x, u])
        m.observe(np.hstack([cost.E[0], cost.F[0]]) @ s, z, precision=W)    # the cost observation
        return np.hstack([dyn.A[0], dyn.B[0]]) @ s + m.normal(dyn.a[0], dyn.Sigma_eta[0]), u

    P = fg.per_step
    xs, us = m.chain(step, x, P(priors.u_mean), P(priors.u_cov), P(cost.z - cost.e), P(alpha * cost.Theta))
    m.observe(cost.E_f @ xs.last, cost.z_f - cost.e_f, precision=alpha * cost.Theta_f)
    post = m.infer()
    close(post[xs].mean, ref.x_mean)
    close(post[xs].cov, ref.x_cov)
    close(post[us].mean, ref.u_mean)
    close(post[us].cov, ref.u_cov)
    close(post.log_evidence, ref.log_evidence)


def test_the_head_and_tail_of_a_chain_are_read_with_the_chains_messages():
    m = fg.Model("walk")
    x = m.normal([0.0], 1.0, name="x")
    b = m.normal([0.0], 4.0, name="b")  # a bias on the first observation: part of the head
    m.observe(x + b, 1.0, cov=0.5)
    drift = np.array([[0.1], [-0.3], [0.05]])
    xs = m.chain(lambda x, d: x + d + m.normal([0.0], 0.1), x, fg.per_step(drift))  # d: a constant per step
    z = 2.0 * xs.last  # part of the tail
    m.observe(z, 0.4 + 2.0 * drift.sum(), cov=0.2)
    post = m.infer()
    # reference: z = [x0, b, w1, w2, w3]; x3 = x0 + w1 + w2 + w3
    H = np.array([[1.0, 1.0, 0, 0, 0], [2.0, 0, 2.0, 2.0, 2.0]])
    mean, cov, lz = conditioned(np.zeros(5), np.diag([1.0, 4.0, 0.1, 0.1, 0.1]), H, np.array([1.0, 0.4]),
                                np.diag([0.5, 0.2]))
    close(post[b].mean, mean[1:2])
    close(post[b].cov, cov[1:2, 1:2])
    close(post[xs.last].mean, H[1:] @ mean / 2 + drift.sum())
    close(post[xs.first].mean, mean[:1])
    close(post[z].mean, H[1:] @ mean + 2.0 * drift.sum())
    close(post[z].cov, H[1:] @ cov @ H[1:].T)
    close(post.log_evidence, lz)


# --------------------------------------------------------------------------- errors and warnings
def test_a_handle_of_another_model_is_refused_naming_it_and_both_models():
    a, b = fg.Model("a"), fg.Model("b")
    w = a.normal([0.0], 1.0, name="w")
    with pytest.raises(HandleError, match=r"model 'b'.*handle 'w' of another model, 'a'"):
        b.observe(w, 1.0, cov=1.0)
    with pytest.raises(HandleError, match="'w' of another model"):
        b.normal([0.0], 1.0) + w
    a.observe(w, 1.0, cov=1.0)
    post = a.infer()
    with pytest.raises(HandleError, match="'v' belongs to model 'b', not to 'a'"):
        post[b.normal([0.0], 1.0, name="v")]


def test_a_misspelt_name_is_refused_naming_it_and_the_closest_name():
    m = fg.Model("regression")
    weight = m.normal([0.0], 1.0, name="weight")
    m.observe(weight, 1.0, cov=1.0)
    with pytest.raises(HandleError, match="no variable named 'wieght'; did you mean 'weight'"):
        m["wieght"]
    with pytest.raises(HandleError, match="'wieght'"):
        m.infer()["wieght"]
    assert m["weight"] is weight


def test_a_step_that_uses_a_handle_from_outside_it_or_a_step_handle_used_outside_is_refused():
    m = fg.Model("bad chain")
    x, theta = m.normal([0.0], 1.0, name="x"), m.normal([0.0], 1.0, name="theta")
    with pytest.raises(HandleError, match="uses 'theta', a handle of the model outside the step"):
        m.chain(lambda x: x + theta, x, length=3)
    kept = []
    xs = m.chain(lambda x: kept.append(m.normal([0.0], 1.0)) or x + kept[0], x, length=3)
    with pytest.raises(HandleError, match="made in the step of a chain"):
        m.observe(kept[0], 0.0, cov=1.0)
    with pytest.raises(HandleError, match="use its .last"):
        m.observe(xs, 0.0, cov=1.0)
    with pytest.raises(HandleError, match="use its .last"):
        np.eye(1) @ xs
    with pytest.raises(GraphError, match="already has a chain"):
        m.chain(lambda x: x + 1.0, x, length=2)


def test_a_chain_model_refuses_factors_off_the_chain_and_a_loop_around_it():
    m = fg.Model("off the chain")
    x = m.normal([0.0], 1.0, name="x")
    xs = m.chain(lambda x: 0.5 * x, x, length=2)
    m.observe(m.normal([0.0], 1.0, name="stray"), 1.0, cov=1.0)
    with pytest.raises(GraphError, match=r"variables \['stray'\] are connected neither to x\[0\]"):
        m.infer()
    m = fg.Model("loop")
    x = m.normal([0.0], 1.0, name="x")
    xs = m.chain(lambda x: 0.5 * x, x, length=2)
    m.observe(xs.last - x, 0.0, cov=1.0)
    with pytest.raises(GraphError, match="connect x\\[0\\] \\('x'\\) and x\\[T\\]"):
        m.infer()


def test_a_posterior_is_immutable():
    m = fg.Model("fixed")
    m.observe(m.normal([0.0], 1.0, name="w"), 1.0, cov=1.0)
    post = m.infer()
    with pytest.raises(AttributeError, match="immutable"):
        post.method = "exact"


def test_a_step_must_return_a_new_state_and_the_length_must_agree_with_the_data():
    m = fg.Model("chain")
    x = m.normal([0.0], 1.0, name="x")
    with pytest.raises(GraphError, match="must return the handle of the next state"):
        m.chain(lambda x: x, x, length=2)
    with pytest.raises(GraphError, match="different numbers of steps"):
        m.chain(lambda x, y: x + y, x, fg.per_step(np.zeros((4, 1))), length=3)
    with pytest.raises(GraphError, match="needs length="):
        m.chain(lambda x: 2.0 * x, x)
    with pytest.raises(DimensionError, match="dimension 2, but x\\[0\\]"):
        m.chain(lambda x: fg.stack([x, x]), x, length=2)


def test_bad_expressions_name_the_handle_and_the_shapes():
    m = fg.Model("shapes")
    x = m.normal(np.zeros(3), 1.0, name="x")
    with pytest.raises(DimensionError, match=r"columns of matrix 'A' \(shape \(2, 2\)\).*'x' has dimension 3"):
        np.eye(2) @ x
    with pytest.raises(DimensionError, match="dimensions 3 and 2 differ"):
        x + m.normal(np.zeros(2), 1.0)
    with pytest.raises(DimensionError, match="takes a scalar c"):
        np.ones(3) * x
    with pytest.raises(DimensionError, match="cannot be indexed"):
        x[5]
    with pytest.raises(DimensionError, match="has 2 components, but 'x' has dimension 3"):
        m.observe(x, [1.0, 2.0], cov=1.0)
    with pytest.raises(fg.ParameterError, match="needs cov= or precision=; an exact observation is clamp"):
        m.observe(x, [1.0, 2.0, 3.0])


def test_a_model_of_two_components_warns():
    m = fg.Model("two")
    weight = m.normal([0.0], 1.0, name="weight")
    m.observe(weight, 1.0, cov=1.0)
    other = m.normal([0.0], 1.0, name="wieght")  # the typo of issue 15: a second component
    m.observe(other, 2.0, cov=1.0)
    with pytest.warns(fg.DisconnectedModelWarning, match="falls into 2 unconnected parts"):
        m.infer()


def test_a_variable_in_a_single_factor_warns():
    m = fg.Model("unused")
    w = m.normal([0.0, 0.0], 1.0, name="w")
    m.observe(w, [1.0, 1.0], cov=1.0)
    np.eye(2) @ w  # made and never used
    with pytest.warns(fg.SingleFactorWarning, match="'matmul:1' \\(only in 'matmul:1'\\)") as caught:
        m.infer()
    assert caught[0].filename == __file__  # the warning points at the user's line


def test_displays():
    m = fg.Model("shown")
    w = m.normal([0.0], 1.0, name="w")
    m.observe(w, 1.0, cov=1.0)
    post = m.infer()
    assert "posterior of model" in post._repr_html_() and "<table" in post[w]._repr_html_()  # (test_html.py)
    assert repr(m) == "<Model 'shown': 2 factors>"


def test_the_readme_example_of_the_front_end_runs_as_written():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    block = text.split("## Models as Python expressions")[1].split("```python\n")[1].split("```")[0]
    env = {}
    exec(compile(block, "README.md", "exec"), env)
    X, y = env["X"], env["y"]
    S = np.linalg.solve(np.eye(2) + X.T @ X / 0.1, np.eye(2))
    close(env["post"][env["w"]].mean, S @ X.T @ y / 0.1)
