"""High-precision references for small models: a Kalman filter and RTS smoother, and the LQR Riccati
recursion, in 50-digit decimal arithmetic.

Written from the textbook recursions in plain Python ``decimal`` (no numpy, nothing of the toolkit), so
that a hard regime (near-singular noise, extreme cost ratios, long horizons) is checked against numbers
that cancellation in double precision cannot reach. Inputs are floats (converted exactly); outputs are
float arrays.
"""

from __future__ import annotations

from decimal import Decimal, localcontext

import numpy as np

DIGITS = 50
_PI = Decimal("3.14159265358979323846264338327950288419716939937510582097494459")


def _d(a) -> list:
    """A float array as nested lists of exact Decimals."""
    a = np.asarray(a, float)
    if a.ndim == 1:
        return [Decimal(float(v)) for v in a]
    return [[Decimal(float(v)) for v in row] for row in a]


def _f(a) -> np.ndarray:
    return np.array([[float(v) for v in row] for row in a] if isinstance(a[0], list) else [float(v) for v in a])


def _mm(A, B):
    return [[sum(A[i][k] * B[k][j] for k in range(len(B))) for j in range(len(B[0]))] for i in range(len(A))]


def _mv(A, x):
    return [sum(a * b for a, b in zip(row, x)) for row in A]


def _t(A):
    return [list(r) for r in zip(*A)]


def _add(A, B, s=1):
    if isinstance(A[0], list):
        return [[a + s * b for a, b in zip(ra, rb)] for ra, rb in zip(A, B)]
    return [a + s * b for a, b in zip(A, B)]


def _lu(A):
    """LU with partial pivoting of a square matrix: (LU in place, permutation, sign)."""
    n = len(A)
    M = [list(r) for r in A]
    perm, sign = list(range(n)), 1
    for k in range(n):
        p = max(range(k, n), key=lambda i: abs(M[i][k]))
        if M[p][k] == 0:
            raise ZeroDivisionError("singular matrix in the decimal reference")
        if p != k:
            M[k], M[p] = M[p], M[k]
            perm[k], perm[p] = perm[p], perm[k]
            sign = -sign
        for i in range(k + 1, n):
            M[i][k] /= M[k][k]
            for j in range(k + 1, n):
                M[i][j] -= M[i][k] * M[k][j]
    return M, perm, sign


def _solve(A, B):
    """``A^{-1} B`` for a matrix ``B`` (list of rows)."""
    M, perm, _ = _lu(A)
    n = len(A)
    cols = _t(B)
    out = []
    for b in cols:
        y = [b[perm[i]] for i in range(n)]
        for i in range(n):
            y[i] -= sum(M[i][j] * y[j] for j in range(i))
        for i in reversed(range(n)):
            y[i] = (y[i] - sum(M[i][j] * y[j] for j in range(i + 1, n))) / M[i][i]
        out.append(y)
    return _t(out)


def _logdet(A):
    M, _, sign = _lu(A)
    prod = Decimal(sign)
    for i in range(len(A)):
        prod *= M[i][i]
    if prod <= 0:
        raise ValueError("the decimal reference met a matrix that is not positive definite")
    return prod.ln()


def kalman(A, C, Q, R, m0, P0, y, b=None):
    """Filter and RTS-smooth ``x[t+1] = A x[t] + b + w``, ``y[t] = C x[t] + v`` in 50 digits.

    Parameters
    ----------
    A : (n, n); C : (m, n); Q : (n, n); R : (m, m); m0 : (n,); P0 : (n, n)
    y : (T, m)
        Every entry observed.
    b : (n,), optional

    Returns
    -------
    dict
        ``predicted_means`` (T, n) and ``predicted_covs`` (T, n, n) (the prior at ``t = 0``),
        ``filtered_means``, ``filtered_covs``, ``smoothed_means``, ``smoothed_covs``, ``log_likelihood``
        (float).
    """
    with localcontext() as ctx:
        ctx.prec = DIGITS
        A, C, Q, R, m, P = _d(A), _d(C), _d(Q), _d(R), _d(m0), _d(P0)
        b = _d(np.zeros(len(m))) if b is None else _d(b)
        y = [_d(row) for row in np.asarray(y, float)]
        At, Ct = _t(A), _t(C)
        ll = Decimal(0)
        two_pi = 2 * _PI
        fm, fc, pm, pc = [], [], [], []
        for t, yt in enumerate(y):
            if t > 0:
                m = _add(_mv(A, m), b)
                P = _add(_mm(_mm(A, P), At), Q)
            pm.append(m)
            pc.append(P)
            S = _add(_mm(_mm(C, P), Ct), R)
            v = _add(yt, _mv(C, m), -1)
            PCt = _mm(P, Ct)
            K = _t(_solve(S, _t(PCt)))  # P C' S^-1 (S symmetric)
            Sv = [r[0] for r in _solve(S, [[vi] for vi in v])]
            ll -= (len(v) * two_pi.ln() + _logdet(S) + sum(a * c for a, c in zip(v, Sv))) / 2
            m = _add(m, _mv(K, v))
            P = _add(P, _mm(K, _t(PCt)), -1)
            P = [[(P[i][j] + P[j][i]) / 2 for j in range(len(P))] for i in range(len(P))]
            fm.append(m)
            fc.append(P)
        sm, sc = [fm[-1]], [fc[-1]]
        for t in range(len(y) - 2, -1, -1):
            G = _t(_solve(pc[t + 1], _mm(A, fc[t])))  # Pf A' Pp^-1
            ms = _add(fm[t], _mv(G, _add(sm[0], pm[t + 1], -1)))
            Ps = _add(fc[t], _mm(_mm(G, _add(sc[0], pc[t + 1], -1)), _t(G)))
            sm.insert(0, ms)
            sc.insert(0, Ps)
        return {
            "predicted_means": np.array([_f(v) for v in pm]),
            "predicted_covs": np.array([_f(M) for M in pc]),
            "filtered_means": np.array([_f(v) for v in fm]),
            "filtered_covs": np.array([_f(M) for M in fc]),
            "smoothed_means": np.array([_f(v) for v in sm]),
            "smoothed_covs": np.array([_f(M) for M in sc]),
            "log_likelihood": float(ll),
        }


def riccati(A, B, Q, R, QT, T):
    """Finite-horizon LQR of ``sum_t x'Qx + u'Ru + x_T' QT x_T`` under ``x[t+1] = A x[t] + B u[t]`` in
    50 digits: the gains ``K[t]`` (``u = K x``) and cost-to-go matrices ``P[t]``.

    Returns
    -------
    K : ndarray, shape (T, m, n)
    P : ndarray, shape (T + 1, n, n)
    """
    with localcontext() as ctx:
        ctx.prec = DIGITS
        A, B, Q, R, P = _d(A), _d(B), _d(Q), _d(R), _d(QT)
        At, Bt = _t(A), _t(B)
        Ks, Ps = [], [P]
        for _ in range(T):
            BtP = _mm(Bt, P)
            K = _solve(_add(R, _mm(BtP, B)), _mm(BtP, A))
            K = [[-k for k in row] for row in K]
            AtP = _mm(At, P)
            P = _add(_add(Q, _mm(AtP, A)), _mm(_mm(AtP, B), K))
            P = [[(P[i][j] + P[j][i]) / 2 for j in range(len(P))] for i in range(len(P))]
            Ks.insert(0, K)
            Ps.insert(0, P)
        return np.array([_f(K) for K in Ks]), np.array([_f(P) for P in Ps])
