"""EM on the chain graph against pykalman and dense references.

* The iterates match pykalman's ``KalmanFilter.em`` (stepped one iteration at a time) on the same data and
  initialisation, for several selections of parameters and with whole missing rows.
* With partially missing rows (which pykalman cannot take) one EM step equals an EM step written here
  from the dense joint Gaussian of the states and the *complete* observations given the observed entries.
* The log-likelihood never decreases, and the last one agrees with the dense reference.
* On a simulated 2-D model with T = 5,000, EM recovers A and Q within four standard errors of the truth,
  the errors taken from the observed information (a finite-difference Hessian of an independent numpy
  log-likelihood) at the EM estimate, where that log-likelihood's Newton step is negligible.
"""

from __future__ import annotations

import numpy as np
import pytest
from pykalman import KalmanFilter as PykalmanKF

import fgraph as fg
from kalman import LGSSM, em, simulate
from kalman.em import PYKALMAN_NAMES, em_step
from tests.kalman.reference import dense_precision
from tests.kalman.test_smoother import assert_rel, data, random_model, spd

RTOL = 1e-8

PYKALMAN_CASES = [  # n, m, em_vars, fraction of missing rows
    (2, 1, "all", 0.0),
    (3, 2, ("A", "C", "Q", "R", "m0", "P0"), 0.2),
    (2, 2, ("Q", "R"), 0.0),
    (4, 3, ("A", "C", "b", "d"), 0.1),
    (1, 1, ("A", "Q", "R", "m0", "P0"), 0.1),
]


def initial_guess(rng, truth: LGSSM):
    n, m = truth.n, truth.m
    return truth.replace(
        A=0.5 * np.eye(n),
        C=truth.C + 0.3 * rng.standard_normal((m, n)),
        Q=spd(rng, n),
        R=spd(rng, m),
        m0=np.zeros(n),
        P0=2 * np.eye(n),
        b=np.zeros(n),
        d=np.zeros(m),
    )


@pytest.mark.parametrize("n,m,em_vars,whole", PYKALMAN_CASES)
def test_iterates_match_pykalman(n, m, em_vars, whole):
    rng = np.random.default_rng(400 + 10 * n + m)
    T = 60
    truth = random_model(rng, n, m, T)
    y = data(rng, truth, T, whole=whole)
    init = initial_guess(rng, truth)
    k = 3
    fit = em(init, y, n_iter=k, em_vars=em_vars)
    assert fit.n_iter == k and len(fit.iterates) == k + 1
    names = list(PYKALMAN_NAMES.values()) if em_vars == "all" else [PYKALMAN_NAMES[v] for v in em_vars]
    pk = PykalmanKF(
        transition_matrices=init.A,
        observation_matrices=init.C,
        transition_covariance=init.Q,
        observation_covariance=init.R,
        initial_state_mean=init.m0,
        initial_state_covariance=init.P0,
        transition_offsets=init.b,
        observation_offsets=init.d,
    )
    Z = np.ma.masked_invalid(y)
    for it in range(1, k + 1):
        pk.em(Z, n_iter=1, em_vars=names)
        ours = fit.iterates[it]
        for ours_name, pk_name in PYKALMAN_NAMES.items():
            ref = np.asarray(getattr(pk, pk_name))
            assert_rel(getattr(ours, ours_name)[None], ref[None], RTOL, what=f"{ours_name} at iteration {it}")
        ll = pk.loglikelihood(Z)
        assert abs(fit.log_likelihoods[it] - ll) <= RTOL * abs(ll)


# ------------------------------------------------------------------------------- dense EM step
def dense_joint_states_and_observations(model: LGSSM, y):
    """Posterior of (x, y) given the observed entries."""
    T, n, m = y.shape[0], model.n, model.m
    c, e = model.offsets(T)
    N = T * (n + m)
    # xi = (x0, w_0..w_{T-2}, v_0..v_{T-1}); s = (x, y) = M xi + s0
    K = n + (T - 1) * n + T * m
    M = np.zeros((N, K))
    s0 = np.zeros(N)
    Lam = np.zeros((K, K))
    Lam[:n, :n] = model.P0
    Gx = np.zeros((T * n, K))
    gx = np.zeros(T * n)
    Gx[:n, :n] = np.eye(n)
    gx[:n] = model.m0
    for t in range(T - 1):
        A = model.param("A", t)
        Gx[(t + 1) * n : (t + 2) * n] = A @ Gx[t * n : (t + 1) * n]
        Gx[(t + 1) * n : (t + 2) * n, n + t * n : n + (t + 1) * n] += np.eye(n)
        gx[(t + 1) * n : (t + 2) * n] = A @ gx[t * n : (t + 1) * n] + c[t]
        Lam[n + t * n : n + (t + 1) * n, n + t * n : n + (t + 1) * n] = model.param("Q", t)
    M[: T * n] = Gx
    s0[: T * n] = gx
    vo = n + (T - 1) * n
    for t in range(T):
        C = model.param("C", t)
        rows = slice(T * n + t * m, T * n + (t + 1) * m)
        M[rows] = C @ Gx[t * n : (t + 1) * n]
        M[rows, vo + t * m : vo + (t + 1) * m] += np.eye(m)
        s0[rows] = C @ gx[t * n : (t + 1) * n] + e[t]
        Lam[vo + t * m : vo + (t + 1) * m, vo + t * m : vo + (t + 1) * m] = model.param("R", t)
    mu, S = s0, M @ Lam @ M.T
    obs = T * n + np.flatnonzero(~np.isnan(y.ravel()))
    Kg = np.linalg.solve(S[np.ix_(obs, obs)], S[obs]).T
    mean = mu + Kg @ (y.ravel()[obs - T * n] - mu[obs])
    cov = S - Kg @ S[obs]
    return mean, 0.5 * (cov + cov.T)


def dense_em_step(model: LGSSM, y):
    """One EM step from the dense joint of (x, y)."""
    T, n, m = y.shape[0], model.n, model.m
    c, e = model.offsets(T)
    mean, cov = dense_joint_states_and_observations(model, y)
    xi = lambda t: np.arange(t * n, (t + 1) * n)
    yi = lambda t: T * n + np.arange(t * m, (t + 1) * m)

    def E(a, b):  # E[s_a s_b']
        return cov[np.ix_(a, b)] + np.outer(mean[a], mean[b])

    used = [t for t in range(T) if not np.all(np.isnan(y[t]))]
    num = sum(E(yi(t), xi(t)) - np.outer(e[t], mean[xi(t)]) for t in used)
    den = sum(E(xi(t), xi(t)) for t in used)
    C = np.linalg.solve(den.T, num.T).T
    R = np.zeros((m, m))
    for t in used:  # w = y - e - C x = L s - e with L = [-C, I]
        idx = np.concatenate([xi(t), yi(t)])
        L = np.hstack([-C, np.eye(m)])
        wm = L @ mean[idx] - e[t]
        R += L @ cov[np.ix_(idx, idx)] @ L.T + np.outer(wm, wm)
    R /= len(used)
    num = sum(E(xi(t + 1), xi(t)) - np.outer(c[t], mean[xi(t)]) for t in range(T - 1))
    den = sum(E(xi(t), xi(t)) for t in range(T - 1))
    A = np.linalg.solve(den.T, num.T).T
    Q = np.zeros((n, n))
    for t in range(T - 1):
        idx = np.concatenate([xi(t), xi(t + 1)])
        L = np.hstack([-A, np.eye(n)])
        wm = L @ mean[idx] - c[t]
        Q += L @ cov[np.ix_(idx, idx)] @ L.T + np.outer(wm, wm)
    Q /= T - 1
    m0 = mean[xi(0)]
    P0 = cov[np.ix_(xi(0), xi(0))]
    return {"A": A, "C": C, "Q": Q, "R": R, "m0": m0, "P0": P0}


@pytest.mark.parametrize("n,m", [(2, 2), (3, 4)])
def test_step_with_partial_rows_matches_dense_em(n, m):
    rng = np.random.default_rng(500 + n)
    T = 12
    model = random_model(rng, n, m, T, tv=True, tv_noise=True)
    y = data(rng, model, T, whole=0.15, partial=0.3)
    assert np.any(np.isnan(y).any(1) & ~np.isnan(y).all(1))  # some partial rows
    new, _ = em_step(model, y, em_vars=("A", "C", "Q", "R", "m0", "P0"))
    ref = dense_em_step(model, y)
    for name, val in ref.items():
        assert_rel(getattr(new, name)[None], val[None], RTOL, what=name)


def test_log_likelihood_never_decreases():
    """Monotone on a batch with missing rows, all parameters."""
    rng = np.random.default_rng(600)
    T = 30
    truth = random_model(rng, 3, 2, T, offsets=True)
    ys = np.stack([data(rng, truth, T, whole=0.1, partial=0.2) for _ in range(3)])
    fit = em(initial_guess(rng, truth), ys, n_iter=12, em_vars="all")
    lls = fit.log_likelihoods
    assert np.all(np.diff(lls) >= -1e-9 * np.abs(lls[1:])), np.diff(lls)
    assert lls[-1] > lls[0] + 1.0
    ref = sum(dense_precision(fit.model, ys[k]).loglik for k in range(3))
    assert abs(lls[-1] - ref) <= RTOL * abs(ref)


def test_tolerance_stops_and_errors():
    truth = LGSSM(A=0.8, C=1.0, Q=1.0, R=0.5, m0=[0.0], P0=1.0)
    y = simulate(truth, 50, seed=1).y
    fit = em(truth, y, n_iter=100, em_vars=("Q", "R"), tol=1e-3)
    assert fit.converged and fit.n_iter < 100
    assert not em(truth, y, n_iter=2, em_vars=("Q",)).converged
    with pytest.raises(fg.ParameterError, match="EM cannot learn"):
        em(truth, y, em_vars=("B",))
    with pytest.raises(fg.ParameterError, match="n_iter"):
        em(truth, y, n_iter=-1)
    assert em(truth, y, n_iter=0).log_likelihoods.shape == (1,)


# ------------------------------------------------------------------------------- recovery (T = 5,000)
def batched_loglik(thetas, y, R):
    """Log-likelihoods of many (A, Q) of a 2-D model with C = I, m0 = 0, P0 = I (a plain numpy loop).

    ``thetas`` has rows ``(A11, A12, A21, A22, Q11, Q21, Q22)``; the filter runs once with the parameter
    sets as a batch, so finite-difference derivatives cost one pass.
    """
    K, T = len(thetas), len(y)
    A = thetas[:, :4].reshape(K, 2, 2)
    Q = np.stack([thetas[:, [4, 5]], thetas[:, [5, 6]]], axis=1)
    m = np.zeros((K, 2))
    P = np.broadcast_to(np.eye(2), (K, 2, 2)).copy()
    ll = np.zeros(K)
    for t in range(T):
        if t:
            m = np.einsum("kij,kj->ki", A, m)
            P = A @ P @ np.swapaxes(A, 1, 2) + Q
        S = P + R
        r = y[t] - m
        Sr = np.linalg.solve(S, r[..., None])[..., 0]
        ll -= 0.5 * (2 * np.log(2 * np.pi) + np.linalg.slogdet(S)[1] + np.sum(r * Sr, 1))
        G = np.swapaxes(np.linalg.solve(S, P), 1, 2)  # P S^-1
        m = m + np.einsum("kij,kj->ki", G, r)
        P = P - G @ S @ np.swapaxes(G, 1, 2)
    return ll


def gradient_and_hessian(fun, x, h):
    """Central finite differences of ``fun`` (evaluated on a batch of points) at ``x``."""
    k = len(x)
    E = np.diag(h)
    pts = [x] + [x + E[i] for i in range(k)] + [x - E[i] for i in range(k)]
    pairs = [(i, j) for i in range(k) for j in range(i)]
    for i, j in pairs:
        pts += [x + E[i] + E[j], x + E[i] - E[j], x - E[i] + E[j], x - E[i] - E[j]]
    f = fun(np.array(pts))
    f0, fp, fm = f[0], f[1 : k + 1], f[k + 1 : 2 * k + 1]
    g = (fp - fm) / (2 * h)
    H = np.diag((fp - 2 * f0 + fm) / h**2)
    for n, (i, j) in enumerate(pairs):
        a, b, c, d = f[2 * k + 1 + 4 * n : 2 * k + 5 + 4 * n]
        H[i, j] = H[j, i] = (a - b - c + d) / (4 * h[i] * h[j])
    return g, H


@pytest.mark.slow
def test_em_recovers_a_simulated_model():
    """T = 5,000: EM recovers A and Q within 4 standard errors.

    The standard errors come from the observed information (a finite-difference Hessian of an
    independent numpy log-likelihood) at the EM estimate, where that log-likelihood's Newton step must
    also be negligible: EM has reached its maximum. The state is observed directly with little noise
    (C = I, R = 0.05 I known), so that EM converges in a few iterations from a start far away.
    """
    A = np.array([[0.9, 0.2], [-0.1, 0.8]])
    Q = np.array([[1.0, 0.3], [0.3, 0.5]])
    R = 0.05 * np.eye(2)
    truth = LGSSM(A=A, C=np.eye(2), Q=Q, R=R, m0=[0.0, 0.0], P0=np.eye(2))
    T = 5000
    y = simulate(truth, T, seed=2024).y
    fit = em(truth.replace(A=0.5 * np.eye(2), Q=3.0 * np.eye(2)), y, n_iter=7, em_vars=("A", "Q"))
    lls = fit.log_likelihoods
    assert np.all(np.diff(lls) > 0)

    def theta(model):
        return np.r_[model.A.ravel(), model.Q[0, 0], model.Q[1, 0], model.Q[1, 1]]

    est, true, start = theta(fit.model), theta(truth), theta(fit.iterates[0])
    g, H = gradient_and_hessian(lambda th: batched_loglik(th, y, R), est, 1e-3 * np.maximum(np.abs(est), 0.1))
    info = -H
    se = np.sqrt(np.diag(np.linalg.inv(info)))
    assert abs(lls[-1] - batched_loglik(est[None], y, R)[0]) <= 1e-9 * abs(lls[-1])
    assert np.max(np.abs(start - true) / se) > 10
    newton = np.linalg.solve(info, g)
    assert np.all(np.abs(newton) <= 0.1 * se), newton / se
    assert np.all(np.abs(est - true) <= 4 * se), (est - true) / se


def test_initial_state_update_on_a_batch_counts_the_spread_of_the_sequences():
    """m0 and P0 learned from a batch of sequences: the mean of the sequences' smoothed x[0] and, for P0,
    their smoothed covariances plus the spread of those means around m0 (the sequences start apart, so a
    P0 without the spread is visibly too small). Reference: pykalman's smoother run per sequence."""
    rng = np.random.default_rng(11)
    T, n, m = 25, 2, 1
    truth = random_model(rng, n, m, T, offsets=False)
    starts = 3.0 * rng.standard_normal((6, n))  # six sequences from far-apart initial states
    ys = np.stack([simulate(truth.replace(m0=s, P0=0.01 * np.eye(n)), T, seed=rng).y for s in starts])
    new, _ = em_step(truth, ys, em_vars=("m0", "P0"))
    means, covs = [], []
    for y in ys:
        pk = PykalmanKF(transition_matrices=truth.A, observation_matrices=truth.C, transition_covariance=truth.Q,
                        observation_covariance=truth.R, initial_state_mean=truth.m0,
                        initial_state_covariance=truth.P0)
        mu, P = pk.smooth(y)
        means.append(mu[0])
        covs.append(P[0])
    means, covs = np.array(means), np.array(covs)
    m0 = means.mean(0)
    spread = np.mean([np.outer(d, d) for d in means - m0], 0)
    np.testing.assert_allclose(new.m0, m0, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(new.P0, covs.mean(0) + spread, rtol=1e-8, atol=1e-10)
    assert np.trace(spread) > 10 * np.trace(covs.mean(0))  # the spread term is what this test pins
