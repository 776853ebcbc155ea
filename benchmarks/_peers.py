"""The Kalman peers and the random model shared by the benchmark scripts.

Kept apart from ``benchmarks/kalman.py`` (whose name is the package's) so that other scripts can import
them without shadowing the ``kalman`` package.
"""

from __future__ import annotations

import time

import numpy as np

from kalman import LGSSM


def best_of(f, repeat: int):
    """``(seconds, result)``: the fastest of ``repeat`` calls of ``f()`` and the last call's result."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return min(times), out


def random_model(n, m, seed):
    rng = np.random.default_rng(seed)
    Qo, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A = 0.95 * Qo
    M = rng.standard_normal((n, n))
    Q = 0.1 * (M @ M.T / n + 0.5 * np.eye(n))
    M = rng.standard_normal((m, m))
    R = M @ M.T / m + 0.5 * np.eye(m)
    return LGSSM(A=A, C=rng.standard_normal((m, n)), Q=Q, R=R, m0=np.zeros(n), P0=np.eye(n))


def numpy_rts(A, C, Q, R, m0, P0, y):
    """Textbook Kalman filter + RTS smoother (the reference loop); ``A`` of shape (T - 1, n, n) is a
    transition per step (``x[t+1] = A[t] x[t]``)."""
    T, n = y.shape[0], len(m0)
    A = np.asarray(A)
    step = (lambda t: A[t]) if A.ndim == 3 else (lambda t: A)
    mf = np.zeros((T, n))
    Pf = np.zeros((T, n, n))
    mp = np.zeros((T, n))
    Pp = np.zeros((T, n, n))
    m, P = m0, P0
    for t in range(T):
        if t:
            At = step(t - 1)
            m = At @ m
            P = At @ P @ At.T + Q
        mp[t], Pp[t] = m, P
        S = C @ P @ C.T + R
        K = np.linalg.solve(S, C @ P).T
        m = m + K @ (y[t] - C @ m)
        P = P - K @ S @ K.T
        mf[t], Pf[t] = m, P
    ms, Ps = mf.copy(), Pf.copy()
    for t in range(T - 2, -1, -1):
        G = np.linalg.solve(Pp[t + 1], step(t) @ Pf[t]).T
        ms[t] = mf[t] + G @ (ms[t + 1] - mp[t + 1])
        Ps[t] = Pf[t] + G @ (Ps[t + 1] - Pp[t + 1]) @ G.T
    return ms, Ps


def run_filterpy(model, y):
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=model.n, dim_z=model.m)
    kf.F, kf.H, kf.Q, kf.R = model.A, model.C, model.Q, model.R
    kf.x, kf.P = model.m0.copy(), model.P0.copy()
    mu, cov, _, _ = kf.batch_filter(y, update_first=True)
    xs, _, _, _ = kf.rts_smoother(mu, cov)
    return xs


def run_pykalman(model, y):
    from pykalman import KalmanFilter

    kf = KalmanFilter(
        transition_matrices=model.A,
        observation_matrices=model.C,
        transition_covariance=model.Q,
        observation_covariance=model.R,
        initial_state_mean=model.m0,
        initial_state_covariance=model.P0,
    )
    return kf.smooth(y)[0]


