"""Independent references for the kalman tests.

Dense joint posteriors and a plain numpy RTS loop.

Nothing here uses fgraph or kalman's graph code: the model's parameters are read off the LGSSM record
(a plain container) and the posterior is computed directly.

* :func:`dense_precision` builds the block-tridiagonal precision of the state trajectory ``x[0:T]``
  (prior, transitions and the observed entries of ``y``) and solves it.
* :func:`dense_covariance` writes the trajectory as a linear map of ``(x0, w_0, ..., w_{T-2})`` and
  conditions the joint Gaussian of ``(x, y_obs)`` in covariance form (singular ``Q`` or ``P0`` allowed).
* :func:`numpy_rts` is the textbook filter and RTS smoother with a Python loop (whole-row missing only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LOG2PI = np.log(2 * np.pi)


@dataclass
class Dense:
    mean: np.ndarray  # (T, n)
    cov: np.ndarray  # (T*n, T*n)
    loglik: float
    n: int

    def marginal_cov(self, t):
        n = self.n
        return self.cov[t * n : (t + 1) * n, t * n : (t + 1) * n]

    def covs(self):
        return np.stack([self.marginal_cov(t) for t in range(self.mean.shape[0])])

    def cross(self, t):
        """Cov(x[t+1], x[t])."""
        n = self.n
        return self.cov[(t + 1) * n : (t + 2) * n, t * n : (t + 1) * n]

    def crosses(self):
        return (
            np.stack([self.cross(t) for t in range(self.mean.shape[0] - 1)])
            if self.mean.shape[0] > 1
            else np.zeros((0, self.n, self.n))
        )


def _p(model, name, t):
    v = getattr(model, name)
    return v[t] if name in model.per_step else v


def _offsets(model, T, u):
    n, m = model.n, model.m
    c = np.zeros((T - 1, n))
    e = np.zeros((T, m))
    for t in range(T):
        if model.d is not None:
            e[t] += _p(model, "d", t)
        if model.D is not None:
            e[t] += _p(model, "D", t) @ u[t]
        if t < T - 1:
            if model.b is not None:
                c[t] += _p(model, "b", t)
            if model.B is not None:
                c[t] += _p(model, "B", t) @ u[t]
    return c, e


def _logpdf(r, S):
    L = np.linalg.cholesky(S)
    z = np.linalg.solve(L, r)
    return -0.5 * (len(r) * LOG2PI + 2 * np.sum(np.log(np.diag(L))) + z @ z)


def _observed_stack(model, y, e, upto, n, T):
    """Rows, values and noise of the observed entries up to ``upto``."""
    rows, vals, blocks = [], [], []
    for t in range(min(T, upto + 1)):
        o = np.flatnonzero(~np.isnan(y[t]))
        if o.size == 0:
            continue
        C = _p(model, "C", t)[o]
        H = np.zeros((o.size, T * n))
        H[:, t * n : (t + 1) * n] = C
        rows.append(H)
        vals.append(y[t, o] - e[t, o])
        blocks.append(_p(model, "R", t)[np.ix_(o, o)])
    if not rows:
        return np.zeros((0, T * n)), np.zeros(0), np.zeros((0, 0))
    k = sum(b.shape[0] for b in blocks)
    Rb = np.zeros((k, k))
    i = 0
    for b in blocks:
        Rb[i : i + len(b), i : i + len(b)] = b
        i += len(b)
    return np.vstack(rows), np.concatenate(vals), Rb


def dense_precision(model, y, u=None, upto=None) -> Dense:
    """Posterior of x[0:T] from the block-tridiagonal precision.

    Given the observed entries of y[0:upto+1]."""
    y = np.asarray(y, float)
    T, n = y.shape[0], model.n
    upto = T - 1 if upto is None else upto
    c, e = _offsets(model, T, u)
    N = T * n
    J = np.zeros((N, N))
    h = np.zeros(N)
    P0i = np.linalg.solve(model.P0, np.eye(n))
    J[:n, :n] += P0i
    h[:n] += P0i @ model.m0
    for t in range(T - 1):
        A, Q = _p(model, "A", t), _p(model, "Q", t)
        Qi = np.linalg.solve(Q, np.eye(n))
        a, b = slice(t * n, (t + 1) * n), slice((t + 1) * n, (t + 2) * n)
        J[a, a] += A.T @ Qi @ A
        J[a, b] -= A.T @ Qi
        J[b, a] -= Qi @ A
        J[b, b] += Qi
        h[a] -= A.T @ Qi @ c[t]
        h[b] += Qi @ c[t]
    Jp, hp = J.copy(), h.copy()
    H, v, Rb = _observed_stack(model, y, e, upto, n, T)
    if H.shape[0]:
        Rbi = np.linalg.solve(Rb, np.eye(len(Rb)))
        J += H.T @ Rbi @ H
        h += H.T @ Rbi @ v
    cov = np.linalg.solve(J, np.eye(N))
    cov = 0.5 * (cov + cov.T)
    mean = cov @ h
    # evidence from the prior trajectory
    cov_p = np.linalg.solve(Jp, np.eye(N))
    mean_p = cov_p @ hp
    ll = _logpdf(v - H @ mean_p, H @ cov_p @ H.T + Rb) if H.shape[0] else 0.0
    return Dense(mean.reshape(T, n), cov, float(ll), n)


def dense_covariance(model, y, u=None, upto=None) -> Dense:
    """The same posterior in covariance form (singular Q allowed)."""
    y = np.asarray(y, float)
    T, n = y.shape[0], model.n
    upto = T - 1 if upto is None else upto
    c, e = _offsets(model, T, u)
    K = n * T  # xi = (x0, w_0, ..., w_{T-2})
    G = np.zeros((T * n, K))
    g = np.zeros(T * n)
    G[:n, :n] = np.eye(n)
    g[:n] = model.m0
    Lam = np.zeros((K, K))
    Lam[:n, :n] = model.P0
    for t in range(T - 1):
        A = _p(model, "A", t)
        G[(t + 1) * n : (t + 2) * n] = A @ G[t * n : (t + 1) * n]
        G[(t + 1) * n : (t + 2) * n, (t + 1) * n : (t + 2) * n] += np.eye(n)
        g[(t + 1) * n : (t + 2) * n] = A @ g[t * n : (t + 1) * n] + c[t]
        Lam[(t + 1) * n : (t + 2) * n, (t + 1) * n : (t + 2) * n] = _p(model, "Q", t)
    mu = g
    Sig = G @ Lam @ G.T
    H, v, Rb = _observed_stack(model, y, e, upto, n, T)
    if H.shape[0]:
        S = H @ Sig @ H.T + Rb
        Kg = np.linalg.solve(S, H @ Sig).T
        mean = mu + Kg @ (v - H @ mu)
        cov = Sig - Kg @ H @ Sig
        ll = _logpdf(v - H @ mu, S)
    else:
        mean, cov, ll = mu, Sig, 0.0
    return Dense(mean.reshape(T, n), 0.5 * (cov + cov.T), float(ll), n)


def dense_filter(model, y, u=None, dense=dense_precision):
    """Filtered and predicted moments from dense posteriors."""
    T = np.asarray(y).shape[0]
    fm, fc, pm, pc = [], [], [], []
    for t in range(T):
        d = dense(model, y, u, upto=t)
        fm.append(d.mean[t])
        fc.append(d.marginal_cov(t))
        d = dense(model, y, u, upto=t - 1)
        pm.append(d.mean[t])
        pc.append(d.marginal_cov(t))
    return np.array(fm), np.array(fc), np.array(pm), np.array(pc)


def numpy_rts(A, C, Q, R, m0, P0, y):
    """Plain Kalman filter + RTS smoother loop (means, covs).

    Constant parameters; NaN rows are skipped."""
    T, n = y.shape[0], len(m0)
    mf = np.zeros((T, n))
    Pf = np.zeros((T, n, n))
    mp = np.zeros((T, n))
    Pp = np.zeros((T, n, n))
    m, P = m0, P0
    for t in range(T):
        if t:
            m = A @ m
            P = A @ P @ A.T + Q
        mp[t], Pp[t] = m, P
        if not np.any(np.isnan(y[t])):
            S = C @ P @ C.T + R
            K = np.linalg.solve(S, C @ P).T
            m = m + K @ (y[t] - C @ m)
            P = P - K @ S @ K.T
        mf[t], Pf[t] = m, P
    ms, Ps = mf.copy(), Pf.copy()
    for t in range(T - 2, -1, -1):
        G = np.linalg.solve(Pp[t + 1], A @ Pf[t]).T
        ms[t] = mf[t] + G @ (ms[t + 1] - mp[t + 1])
        Ps[t] = Pf[t] + G @ (Ps[t + 1] - Pp[t + 1]) @ G.T
    return ms, Ps
