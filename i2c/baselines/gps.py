"""GPS trajectory optimisation: maximum-entropy iLQG with a KL bound on each update (the paper's Table 6).

The model-based trajectory step of guided policy search (Levine and Abbeel, NIPS 2014), as in the reference
code's trajopt ``MBGPS``. The controller is linear-Gaussian, ``p(u_t | x_t) = N(K_t x_t + k_t, Sigma_t)``; each
iteration

1. runs the EKF mean of the current controller ``p_bar`` through the nonlinear dynamics
   (``mu_{t+1} = f(mu_t, K_t mu_t + k_t)``), linearises the dynamics about it (complex step, all steps at
   once: ``x' ~ A x + B u + c``, noise ``Sigma_eta``) and quadratises the scaled cost by Gauss-Newton on the
   features (:func:`~i2c.baselines.common.quadratize`), cost at all ``H + 1`` steps with ``u = 0`` at the last;
2. solves ``min_p E_p[cost] s.t. KL(p || p_bar) <= H epsilon`` on that linear-Gaussian model through its dual:
   for a multiplier ``eta > 0`` the minimiser of ``E_p[cost] + eta KL(p || p_bar)`` is the maximum-entropy LQR
   solution for the cost ``cost / eta - log p_bar(u | x)`` (backward pass: ``K = -Q_uu^-1 Q_ux``,
   ``k = -Q_uu^-1 q_u``, ``Sigma = Q_uu^-1``). The dual is concave with derivative ``KL(eta) - H epsilon``,
   ``KL(eta)`` decreasing, so its maximiser is the root of ``KL(eta) = H epsilon`` in ``eta_bounds`` (or a bound
   when none exists). It is found by a vectorised bracketing search in ``log eta`` (17 multipliers per round,
   backward and forward passes batched over them, 4 rounds, the bracket end that satisfies the bound is kept),
   a robust replacement of the reference code's L-BFGS-B on the same dual. ``KL`` is
   ``sum_t E_{x_t ~ p}[KL(p(u | x_t) || p_bar(u | x_t))]`` with the state marginals of ``p`` propagated through
   the linearised dynamics (the linear-Gaussian forward pass);
3. accepts the new controller when its KL is within ``kl_accept_tol`` (10 %) of ``H epsilon`` or below, and
   adapts the bound: with ``last`` the cost of the old EKF mean, ``actual`` that of the new EKF mean and
   ``expected`` that of the new controller's mean on the linearised model,
   ``mult = clip(exp_imp / (2 max(1e-4, exp_imp - act_imp)), 0.1, 5)``,
   ``kl_mult = clip(mult kl_mult, kl_mult_min, kl_mult_max)``, ``epsilon = kl_bound kl_mult``.

The initial controller is ``K = 0``, ``k = init_noise * N(0, 1)`` (seeded), ``Sigma = init_ctl_sigma I``. The
dynamics clip the inputs at the task's limit (equal to Table 6's ``u_limit``); the planned cost penalises the
unclipped mean input, exactly what the deterministic controller ``(K, k)`` is then evaluated on. The predicted
cost is the cost of the EKF mean trajectory (the noiseless rollout of ``(K, k)``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from fgraph.exceptions import NumericalError, ParameterError

from .common import ControlResult, ProgressBar, quadratize, scaled_cost

__all__ = ["GPSIterate", "gps"]

_GRID = 17
_ROUNDS = 4


@dataclass(frozen=True, eq=False)
class GPSIterate:
    """What one GPS iteration did (given to ``callback``).

    Attributes
    ----------
    iteration : int
        1-based iteration number.
    eta : float
        Chosen Lagrange multiplier of the KL constraint.
    kl : float
        ``KL(p || p_bar)`` of the new trajectory distribution on the linearised model.
    kl_bound : float
        The total bound ``H epsilon`` in force.
    accepted : bool
        Whether the new controller replaced the old one.
    old, new : tuple of ndarray
        ``(K (H, du, dx), k (H, du), Sigma (H, du, du))`` of the previous and the proposed controller.
    A, B, c : ndarray
        The linearised dynamics ``x' = A x + B u + c`` (shapes (H, dx, dx), (H, dx, du), (H, dx)) about the
        previous EKF mean, on which ``kl`` was computed (with ``sigma_eta`` and ``x0 ~ N(x0, sigma_x0)``).
    cost : float
        Planned (EKF mean) cost after the iteration, unscaled.
    """

    iteration: int
    eta: float
    kl: float
    kl_bound: float
    accepted: bool
    old: tuple
    new: tuple
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    cost: float


def _ekf_mean(env, K, k):
    """Mean trajectory of ``u = K x + k`` through the nonlinear dynamics, and the linearisation about it."""
    H = k.shape[0]
    xs = np.empty((H + 1, env.dim_x))
    us = np.empty((H, env.dim_u))
    x = np.array(env.x0)
    xs[0] = x
    for t in range(H):
        u = K[t] @ x + k[t]
        us[t] = u
        x = env._f(x, u)
        xs[t + 1] = x
    if not np.all(np.isfinite(xs)):
        raise NumericalError(f"gps: the mean trajectory on env {env.name!r} is not finite")
    A, B, c = env.linearize(xs[:-1], us)
    return xs, us, A, B, c


def _solve_psd_batch(M, rhs):
    """``M^-1 rhs`` and ``log det M`` for a batch of symmetric matrices; ``ok`` False where not PD."""
    du = M.shape[-1]
    if du == 1:
        q = M[..., 0, 0]
        ok = np.isfinite(q) & (q > 0)
        qs = np.where(ok, q, 1.0)
        return rhs / qs[..., None, None], np.log(qs), ok
    w = np.linalg.eigvalsh(M)
    ok = np.all(np.isfinite(w), axis=-1) & (w[..., 0] > 0)
    Ms = np.where(ok[..., None, None], M, np.eye(du))
    L = np.linalg.cholesky(Ms)
    logdet = 2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1)
    return np.linalg.solve(Ms, rhs), logdet, ok


def _kl_step(env, cost, lin, old, etas):
    """Max-ent LQR with the KL-augmented cost for each ``eta``, its forward pass and KL; batched over etas.

    Returns ``(K, k, Sigma, kl (G,), mu_x (G, H+1, dx), mu_u (G, H, du), ok (G,))``.
    """
    gx, Gxx, gu, Guu, xs, us = cost
    A, B, c = lin
    Kb, kb, Sb = old
    H, du, dx = kb.shape[0], kb.shape[1], A.shape[-1]
    G = etas.shape[0]
    Pb = np.linalg.solve(Sb, np.broadcast_to(np.eye(du), Sb.shape))  # previous controller's precision
    Pb = 0.5 * (Pb + np.swapaxes(Pb, -1, -2))
    logdet_Sb = np.linalg.slogdet(Sb)[1]
    # absolute-coordinate quadratic cost: 1/2 [x;u]' C [x;u] + c' [x;u]
    cx = gx - np.einsum("tij,tj->ti", Gxx, xs)
    cu = gu - np.einsum("tij,tj->ti", Guu, us)
    PK = Pb @ Kb  # (H, du, dx)
    Pk = np.einsum("tij,tj->ti", Pb, kb)
    # -log p_bar(u|x) = 1/2 (u - Kb x - kb)' Pb (u - Kb x - kb) + const
    Cxx_kl = np.swapaxes(Kb, -1, -2) @ PK
    cx_kl = np.einsum("tji,tj->ti", Kb, Pk)
    inv_eta = (1.0 / etas)[:, None, None]
    ie = 1.0 / etas[:, None]
    Kn = np.empty((G, H, du, dx))
    kn = np.empty((G, H, du))
    Sn = np.empty((G, H, du, du))
    logdet_Sn = np.empty((G, H))
    ok = np.ones(G, dtype=bool)
    V = Gxx[H][None] * inv_eta
    v = cx[H][None] * ie
    eye = np.eye(du)
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(H - 1, -1, -1):
            At, Bt = A[t], B[t]
            VA = V @ At
            VB = V @ Bt
            vv = v + np.einsum("gij,j->gi", V, c[t])
            Qxx = Gxx[t] * inv_eta + Cxx_kl[t] + At.T @ VA
            Qux = -PK[t] + Bt.T @ VA
            Quu = Guu[t] * inv_eta + Pb[t] + Bt.T @ VB
            Quu = 0.5 * (Quu + np.swapaxes(Quu, -1, -2))
            qx = cx[t] * ie + cx_kl[t] + vv @ At
            qu = cu[t] * ie - Pk[t] + vv @ Bt
            rhs = np.concatenate([np.broadcast_to(eye, (G, du, du)), Qux, qu[..., None]], axis=-1)
            sol, logdet_Quu, okt = _solve_psd_batch(Quu, rhs)
            ok &= okt
            S, Kt, kt = sol[..., :du], -sol[..., du : du + dx], -sol[..., -1]
            Kn[:, t], kn[:, t] = Kt, kt
            Sn[:, t] = 0.5 * (S + np.swapaxes(S, -1, -2))
            logdet_Sn[:, t] = -logdet_Quu
            QuxT = np.swapaxes(Qux, -1, -2)
            V = Qxx + QuxT @ Kt
            V = 0.5 * (V + np.swapaxes(V, -1, -2))
            v = qx + np.einsum("gij,gj->gi", QuxT, kt)
        # forward pass of the new controllers on the linearised model, and their KL to the old one
        mu = np.broadcast_to(env.x0, (G, dx)).copy()
        Sx = np.broadcast_to(env.sigma_x0, (G, dx, dx)).copy()
        mu_x = np.empty((G, H + 1, dx))
        mu_u = np.empty((G, H, du))
        mu_x[:, 0] = mu
        kl = np.zeros(G)
        for t in range(H):
            Kt, kt, St = Kn[:, t], kn[:, t], Sn[:, t]
            mu_ut = np.einsum("gij,gj->gi", Kt, mu) + kt
            mu_u[:, t] = mu_ut
            dK = Kt - Kb[t]
            dm = np.einsum("gij,gj->gi", dK, mu) + kt - kb[t]
            PdK = Pb[t] @ dK
            kl += 0.5 * (
                np.einsum("ij,gji->g", Pb[t], St)
                - du
                + logdet_Sb[t]
                - logdet_Sn[:, t]
                + np.einsum("gi,ij,gj->g", dm, Pb[t], dm)
                + np.einsum("gji,gjk,gki->g", dK, PdK, Sx)
            )
            KS = Kt @ Sx  # (G, du, dx)
            Su = KS @ np.swapaxes(Kt, -1, -2) + St
            cross = A[t] @ np.swapaxes(KS, -1, -2) @ B[t].T  # A Sx K' B'
            Sx = A[t] @ Sx @ A[t].T + cross + np.swapaxes(cross, -1, -2) + B[t] @ Su @ B[t].T + env.sigma_eta
            Sx = 0.5 * (Sx + np.swapaxes(Sx, -1, -2))
            mu = mu @ A[t].T + mu_ut @ B[t].T + c[t]
            mu_x[:, t + 1] = mu
    ok &= np.isfinite(kl) & np.all(np.isfinite(mu_x.reshape(G, -1)), axis=1)
    kl = np.where(ok, kl, np.inf)
    return Kn, kn, Sn, kl, mu_x, mu_u, ok


def _dual_search(env, cost, lin, old, target, bounds):
    """The multiplier with ``KL(eta) = target`` (or a bound), by vectorised bracketing in ``log eta``."""
    lo, hi = np.log(bounds[0]), np.log(bounds[1])
    best = None
    for _ in range(_ROUNDS):
        grid = np.exp(np.linspace(lo, hi, _GRID))
        res = _kl_step(env, cost, lin, old, grid)
        kl = res[3]
        over = kl > target  # decreasing in eta: True for small eta
        if not over[0]:  # the constraint is slack even at the smallest eta
            return grid[0], tuple(r[0] for r in res)
        if over[-1]:
            if best is None:  # even the largest eta violates it
                return grid[-1], tuple(r[-1] for r in res)
            return best
        i = int(np.flatnonzero(~over)[0])  # first multiplier that satisfies the bound
        best = (grid[i], tuple(r[i] for r in res))
        lo, hi = np.log(grid[i - 1]), np.log(grid[i])
    return best


def gps(
    env, iterations: int | None = None, *, seed=0, progress: bool = True, settings=None, callback=None
) -> ControlResult:
    """Optimise a time-varying linear-Gaussian controller by KL-constrained max-entropy iLQG.

    Parameters
    ----------
    env : Env
        The task (:func:`i2c.envs.make`).
    iterations : int, optional
        Iterations (default ``env.gps.iterations``, the paper's runs).
    seed : int or numpy.random.Generator
        Seed of the initial feedforward ``init_noise * N(0, 1)``.
    progress : bool
        Show a progress bar on stderr.
    settings : GPSSettings, optional
        Replaces ``env.gps``.
    callback : callable, optional
        Called as ``callback(GPSIterate)`` after every iteration.

    Returns
    -------
    ControlResult
        The deterministic part ``(K, k)`` of the final controller, its EKF mean trajectory and its cost before
        the first and after every iteration (unscaled). ``info`` holds ``Sigma`` (H, du, du) of the final
        stochastic controller and per-iteration ``eta``, ``kl``, ``kl_bound`` (total ``H epsilon``),
        ``accepted``.

    Examples
    --------
    >>> from i2c.envs import make
    >>> env = make("pendulum", horizon=30)
    >>> res = gps(env, 3, progress=False)
    >>> res.K.shape, res.k.shape, res.costs.shape, bool(res.info["kl"][0] <= 1.1 * res.info["kl_bound"][0])
    ((30, 1, 2), (30, 1), (4,), True)
    """
    st = env.gps if settings is None else settings
    if st is None:
        raise ParameterError(f"gps: env {env.name!r} has no GPS settings; pass settings=GPSSettings(...)")
    iters = st.iterations if iterations is None else iterations
    if int(iters) != iters or iters < 0:
        raise ParameterError(f"gps: iterations must be a non-negative integer, got {iters!r}")
    iters = int(iters)
    if not (st.kl_bound > 0 and st.init_ctl_sigma > 0):
        raise ParameterError(
            f"gps: kl_bound and init_ctl_sigma must be positive, got {st.kl_bound}, {st.init_ctl_sigma}"
        )
    H, dx, du = env.horizon, env.dim_x, env.dim_u
    s = st.cost_scale
    rng = np.random.default_rng(seed)
    K = np.zeros((H, du, dx))
    k = st.init_noise * rng.standard_normal((H, du))
    S = np.broadcast_to(st.init_ctl_sigma * np.eye(du), (H, du, du)).copy()
    xs, us, A, B, c = _ekf_mean(env, K, k)
    J = float(scaled_cost(env, xs, us, s))
    kl_mult, eps = 1.0, st.kl_bound
    costs, etas, kls, bounds, accepted = [J / s], [], [], [], []
    t0 = time.perf_counter()
    with ProgressBar(iters, f"GPS {env.name}", enabled=progress) as bar:
        for it in range(1, iters + 1):
            gx, Gxx, gu, Guu = quadratize(env, xs, us, s)
            target = H * eps
            eta, (Kn, kn, Sn, kl, mu_x, mu_u, ok) = _dual_search(
                env, (gx, Gxx, gu, Guu, xs, us), (A, B, c), (K, k, S), target, st.eta_bounds
            )
            acc = bool(ok and kl - target < st.kl_accept_tol * target)
            old = (K, k, S)
            if acc:
                xs_n, us_n, A_n, B_n, c_n = _ekf_mean(env, Kn, kn)
                J_new = float(scaled_cost(env, xs_n, us_n, s))
                J_exp = float(scaled_cost(env, mu_x, mu_u, s))
                act_imp, exp_imp = J - J_new, J - J_exp
                mult = exp_imp / (2.0 * max(1e-4, exp_imp - act_imp))
                mult = min(max(mult, 0.1), 5.0)
                kl_mult = min(max(mult * kl_mult, st.kl_mult_min), st.kl_mult_max)
                lin_used = (A, B, c)
                K, k, S = Kn, kn, Sn
                xs, us, A, B, c, J = xs_n, us_n, A_n, B_n, c_n, J_new
            else:
                lin_used = (A, B, c)
            etas.append(float(eta)), kls.append(float(kl)), bounds.append(float(target)), accepted.append(acc)
            eps = st.kl_bound * kl_mult
            costs.append(J / s)
            bar.update(cost=J / s, kl=float(kl))
            if callback is not None:
                callback(
                    GPSIterate(
                        iteration=it,
                        eta=float(eta),
                        kl=float(kl),
                        kl_bound=float(target),
                        accepted=acc,
                        old=old,
                        new=(Kn, kn, Sn),
                        A=lin_used[0],
                        B=lin_used[1],
                        c=lin_used[2],
                        cost=J / s,
                    )
                )
    elapsed = time.perf_counter() - t0
    return ControlResult(
        name="gps",
        K=K,
        k=k,
        xs=xs,
        us=us,
        costs=np.array(costs),
        predicted_cost=float(costs[-1]),
        seconds_per_iteration=elapsed / max(iters, 1),
        iterations=iters,
        info={
            "Sigma": S,
            "eta": np.array(etas),
            "kl": np.array(kls),
            "kl_bound": np.array(bounds),
            "accepted": np.array(accepted),
        },
    )
