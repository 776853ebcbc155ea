"""Maximum-likelihood learning of an LGSSM by EM.

The E-step is the smoother on the chain graph (:func:`kalman.kalman_smoother`): smoothed means ``mu_t``,
covariances ``P_t`` and lag-one cross-covariances ``V_t = Cov(x[t+1], x[t] | y)``. The M-step maximises
the expected complete-data log-likelihood in closed form (Shumway & Stoffer 1982; Ghahramani & Hinton
1996) for the selected parameters, in the order pykalman's ``KalmanFilter.em`` uses, so that the
iterates agree with it:

``C``
    ``(sum_t E[z_t x_t']) (sum_t E[x_t x_t'])^-1`` over the steps with an observation, ``z_t = y_t - D_t u_t
    - d_t``;
``R``
    ``(1/|S|) sum_t E[(z_t - C x_t)(z_t - C x_t)']`` with the new ``C``;
``A``
    ``(sum_t E[x_{t+1} x_t'] - c_t mu_t') (sum_t E[x_t x_t'])^-1`` with the known offsets ``c_t = B_t u_t + b_t``;
``Q``
    ``(1/(T-1)) sum_t E[(x_{t+1} - A x_t - c_t)(...)']`` with the new ``A``;
``m0, P0``
    ``mu_0`` and ``P_0 + (mu_0 - m0)(mu_0 - m0)'``;
``b, d`` (offsets, optional)
    the mean residuals with the new ``A`` and ``C``.

Each update maximises the expected log-likelihood over its parameter given the others (an ECM scheme when
offsets are learnt with matrices), so the log-likelihood never decreases. Steps whose observation is
missing altogether are left out of the ``C``, ``R`` and ``d`` sums (as pykalman does); steps with some
entries missing complete the missing entries by their conditional moments given ``x_t`` and the observed
entries (Shumway & Stoffer 2000, section 6.4). Learnt parameters are constant in time; the others keep
their time variation. A batch of sequences ``y`` of shape ``(..., T, m)`` is one data set.

Examples
--------
>>> import numpy as np
>>> from kalman import LGSSM, simulate, em
>>> truth = LGSSM(A=0.8, C=1.0, Q=1.0, R=0.5, m0=[0.0], P0=1.0)
>>> y = simulate(truth, 200, seed=0).y
>>> fit = em(truth.replace(A=0.3, Q=2.0, R=2.0), y, n_iter=5, em_vars=("A", "Q", "R"))
>>> bool(np.all(np.diff(fit.log_likelihoods) >= 0)), fit.model.A.shape
(True, (1, 1))
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import fgraph as fg

from kalman.model import LGSSM, check_count, check_inputs, check_observations, check_tolerance
from kalman.smoother import kalman_filter, kalman_smoother

__all__ = ["EM_VARS", "PYKALMAN_NAMES", "EMResult", "em", "em_step"]

#: Parameters EM can learn.
EM_VARS = ("A", "C", "Q", "R", "m0", "P0", "b", "d")

#: The same parameters under pykalman's names.
PYKALMAN_NAMES = {
    "A": "transition_matrices",
    "C": "observation_matrices",
    "Q": "transition_covariance",
    "R": "observation_covariance",
    "m0": "initial_state_mean",
    "P0": "initial_state_covariance",
    "b": "transition_offsets",
    "d": "observation_offsets",
}


@dataclass(frozen=True, eq=False)
class EMResult:
    """The result of EM.

    Attributes
    ----------
    model : LGSSM
        The last iterate.
    log_likelihoods : ndarray, shape (k + 1,)
        ``log p(y)`` under each iterate, from the initial model to the last (non-decreasing).
    iterates : tuple of LGSSM, length k + 1
        The initial model and the model after each iteration.
    n_iter : int
        Number of iterations ``k`` performed.
    converged : bool
        Whether the log-likelihood gain fell below ``tol`` (False when ``tol`` is None).
    """

    model: LGSSM
    log_likelihoods: np.ndarray
    iterates: tuple
    n_iter: int
    converged: bool


def _solve_right(num: np.ndarray, den: np.ndarray, what: str) -> np.ndarray:
    """``num den^-1`` for a symmetric positive definite ``den``."""
    try:
        L = np.linalg.cholesky(den)
    except np.linalg.LinAlgError:
        raise fg.NumericalError(
            f"EM: the sum of smoothed second moments for {what} is not positive "
            f"definite (too few informative steps?)"
        ) from None
    import scipy.linalg as sla

    return sla.cho_solve((L, True), num.T).T


def _completed(model: LGSSM, y, e, mu, P):
    """Completed observation moments per step.

    Returns ``zhat`` (K, T, m), ``M`` (K, T, m, n) and ``S`` (K, T, m, m) such that, given the data,
    ``z_t = y_t - e_t`` has mean ``zhat``, ``Cov(z_t, x_t) = M P_t`` and ``Cov(z_t) = M P M' + S``; the rows of
    ``M`` and ``S`` vanish on the observed entries. Also ``used`` (K, T): steps with any observation.
    """
    K, T, m = y.shape
    n = mu.shape[-1]
    obs = ~np.isnan(y)
    z = np.where(obs, y - e, 0.0)
    M = np.zeros((K, T, m, n))
    S = np.zeros((K, T, m, m))
    used = obs.any(-1)
    partial = used & ~obs.all(-1)
    for k, t in zip(*np.nonzero(partial)):
        o, u = np.flatnonzero(obs[k, t]), np.flatnonzero(~obs[k, t])
        C, R = model.param("C", t), model.param("R", t)
        Roo = R[np.ix_(o, o)]
        try:
            G = np.linalg.solve(Roo, R[np.ix_(o, u)]).T  # R_uo R_oo^-1
        except np.linalg.LinAlgError:
            raise fg.NumericalError(f"EM: the observed block of R[{t}] is singular") from None
        L = C[u] - G @ C[o]
        z[k, t, u] = L @ mu[k, t] + G @ z[k, t, o]
        M[k, t][np.ix_(u, np.arange(n))] = L
        S[k, t][np.ix_(u, u)] = R[np.ix_(u, u)] - G @ R[np.ix_(o, u)]
    return z, M, S, used


def em_step(model: LGSSM, y, u=None, em_vars=("A", "C", "Q", "R", "m0", "P0"), method: str = "rts"):
    """One EM iteration: ``(new model, old log-likelihood)``.

    Parameters
    ----------
    model : LGSSM
    y : array_like, shape (..., T, m)
    u : array_like, shape (..., T, p), optional
    em_vars : iterable of str
        Parameters to learn, among ``EM_VARS``.
    method : {"rts", "dual"}
        Smoother of the E-step.
    """
    em_vars = _check_vars(em_vars)
    y = check_observations(model, y)
    T = y.shape[-2]
    u = check_inputs(model, u, T)
    res = kalman_smoother(model, y, u, method=method)
    batch = np.broadcast_shapes(y.shape[:-2], () if u is None else u.shape[:-2])
    K = int(np.prod(batch)) if batch else 1
    n, m = model.n, model.m
    mu = np.reshape(res.smoothed_means, (K, T, n))
    P = np.reshape(res.smoothed_covs, (K, T, n, n))
    V = np.reshape(res.cross_covs, (K, T - 1, n, n))
    yk = np.reshape(np.broadcast_to(y, batch + (T, m)), (K, T, m))
    c, e = model.offsets(T, u)
    ck = np.reshape(np.broadcast_to(c, batch + (T - 1, n)), (K, T - 1, n))
    ek = np.reshape(np.broadcast_to(e, batch + (T, m)), (K, T, m))
    c_in = ck - (0.0 if model.b is None else model.stacked("b", T))  # the input part B_t u_t
    Exx = P + mu[..., :, None] * mu[..., None, :]  # (K, T, n, n)
    new = {}

    C = model.C
    R = model.R
    if {"C", "R", "d"} & em_vars:
        z, M, S, used = _completed(model, yk, ek, mu, P)
        n_used = int(used.sum())
        if n_used == 0:
            raise fg.ParameterError("EM: no observations at all, cannot learn C, R or d")
        w = used[..., None, None]
        if "C" in em_vars:
            Ezx = z[..., :, None] * mu[..., None, :] + M @ P
            C = _solve_right(np.sum(w * Ezx, (0, 1)), np.sum(w * Exx, (0, 1)), "C")
            new["C"] = C
        Cs = np.broadcast_to(C, (T, m, n)) if C.ndim == 2 else C
        if "R" in em_vars:
            r = z - np.einsum("tij,ktj->kti", Cs, mu)
            D = M - Cs[None]
            cov = D @ P @ np.swapaxes(D, -1, -2) + S
            R = np.sum(w * (r[..., :, None] * r[..., None, :] + cov), (0, 1)) / n_used
            new["R"] = 0.5 * (R + R.T)
        if "d" in em_vars:
            zd = z + (0.0 if model.d is None else model.stacked("d", T))  # y - D u, completed
            new["d"] = np.sum(used[..., None] * (zd - np.einsum("tij,ktj->kti", Cs, mu)), (0, 1)) / n_used

    A = model.A
    if T > 1 and {"A", "Q", "b"} & em_vars:
        E10 = V + mu[:, 1:, :, None] * mu[:, :-1, None, :]  # E[x_{t+1} x_t']
        if "A" in em_vars:
            num = np.sum(E10 - ck[..., :, None] * mu[:, :-1, None, :], (0, 1))
            A = _solve_right(num, np.sum(Exx[:, :-1], (0, 1)), "A")
            new["A"] = A
        As = np.broadcast_to(A, (T - 1, n, n)) if A.ndim == 2 else A
        if "Q" in em_vars:
            err = mu[:, 1:] - np.einsum("tij,ktj->kti", As, mu[:, :-1]) - ck
            VA = V @ np.swapaxes(As, -1, -2)[None]
            Q = (
                err[..., :, None] * err[..., None, :]
                + As[None] @ P[:, :-1] @ np.swapaxes(As, -1, -2)[None]
                + P[:, 1:]
                - VA
                - np.swapaxes(VA, -1, -2)
            )
            Q = np.sum(Q, (0, 1)) / (K * (T - 1))
            new["Q"] = 0.5 * (Q + Q.T)
        if "b" in em_vars:
            new["b"] = np.sum(mu[:, 1:] - np.einsum("tij,ktj->kti", As, mu[:, :-1]) - c_in, (0, 1)) / (
                K * (T - 1)
            )
    m0 = model.m0
    if "m0" in em_vars:
        m0 = mu[:, 0].mean(0)
        new["m0"] = m0
    if "P0" in em_vars:
        dm = mu[:, 0] - m0
        P0 = np.mean(P[:, 0] + dm[:, :, None] * dm[:, None, :], 0)
        new["P0"] = 0.5 * (P0 + P0.T)
    return model.replace(**new), float(np.sum(res.log_likelihood))


def _check_vars(em_vars) -> frozenset:
    if isinstance(em_vars, str):
        em_vars = EM_VARS if em_vars == "all" else (em_vars,)
    try:
        em_vars = frozenset(em_vars)
    except TypeError:
        raise fg.ParameterError(f"em_vars must be 'all' or an iterable of names among {list(EM_VARS)}, "
                                f"got {em_vars!r}") from None
    bad = em_vars - set(EM_VARS)
    if bad:
        raise fg.ParameterError(f"EM cannot learn {sorted(bad)}; it learns {list(EM_VARS)}")
    return em_vars


def em(
    model: LGSSM,
    y,
    u=None,
    *,
    n_iter: int = 10,
    em_vars=("A", "C", "Q", "R", "m0", "P0"),
    tol: float | None = None,
    method: str = "rts",
) -> EMResult:
    """Learn the selected parameters by EM, starting from ``model``.

    Parameters
    ----------
    model : LGSSM
        Initial parameters (the ones not learnt stay fixed, time variation included).
    y : array_like, shape (..., T, m)
        Observations (NaN = missing); a batch of sequences is one data set.
    u : array_like, shape (..., T, p), optional
    n_iter : int
        Most iterations (0 evaluates the initial model only).
    em_vars : iterable of str or "all"
        Among ``("A", "C", "Q", "R", "m0", "P0", "b", "d")``; "all" learns all eight.
    tol : float, optional
        Stop when the log-likelihood gain of an iteration is below ``tol * (1 + |log p(y)|)``.
    method : {"rts", "dual"}
        Smoother of the E-step.

    Returns
    -------
    EMResult

    Raises
    ------
    ParameterError
        For a bad option (``n_iter`` not a non-negative integer, ``tol`` not a non-negative finite number,
        unknown ``em_vars``), naming it.
    """
    _check_vars(em_vars)
    n_iter = check_count(n_iter, "n_iter", minimum=0)
    tol = check_tolerance(tol, "tol")
    if not isinstance(model, LGSSM):
        raise fg.ParameterError(f"em takes an LGSSM model first, got {type(model).__name__}")
    iterates = [model]
    lls = []
    converged = False
    k = 0
    for k in range(1, n_iter + 1):
        model, ll = em_step(model, y, u, em_vars, method)
        iterates.append(model)
        lls.append(ll)
        if tol is not None and len(lls) >= 2 and lls[-1] - lls[-2] < tol * (1.0 + abs(lls[-1])):
            converged = True
            break
    else:
        k = n_iter
    lls.append(float(np.sum(kalman_filter(model, y, u).log_likelihood)))
    if tol is not None and not converged and len(lls) >= 2 and lls[-1] - lls[-2] < tol * (1.0 + abs(lls[-1])):
        converged = True
    return EMResult(
        model=model, log_likelihoods=np.array(lls), iterates=tuple(iterates), n_iter=k, converged=converged
    )
