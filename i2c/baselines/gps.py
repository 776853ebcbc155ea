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
   when none exists). It is found by a vectorised bracketing search in ``log eta`` (33 multipliers per round,
   backward and forward passes batched over them: first a window of +-2 decades around the previous
   multiplier, then 3 rounds over the whole range if the root is not there; the bracket end that satisfies
   the bound is kept, about 1 % from the root in ``eta``),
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

from i2c.checks import integer_option
from i2c.envs.base import Env
from i2c.progress import Progress
from i2c.baselines.common import ControlResult, quadratize, scaled_cost

__all__ = ["GPSIterate", "gps"]

_GRID = 33  # multipliers per round of the dual search
_ROUNDS = 3  # rounds over the full range (1 after a bracket in the warm-start window)
_WINDOW = 2.0 * np.log(10.0)  # warm-start window: +-2 decades around the previous multiplier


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
    AT, BT = A.swapaxes(-1, -2), B.swapaxes(-1, -2)
    Pb = np.linalg.solve(Sb, np.broadcast_to(np.eye(du), Sb.shape))  # previous controller's precision
    Pb = 0.5 * (Pb + Pb.swapaxes(-1, -2))
    logdet_Sb = np.linalg.slogdet(Sb)[1]
    # absolute-coordinate quadratic cost 1/2 [x;u]' C [x;u] + c' [x;u], divided by eta, plus
    # -log p_bar(u|x) = 1/2 (u - Kb x - kb)' Pb (u - Kb x - kb) + const; all steps at once
    ie = (1.0 / etas)[:, None, None, None]
    cx = gx - np.einsum("tij,tj->ti", Gxx, xs)
    cu = gu - np.einsum("tij,tj->ti", Guu, us)
    PK = Pb @ Kb  # (H, du, dx)
    Pk = (Pb @ kb[..., None])[..., 0]
    Cxx = Gxx[:H] * ie + (Kb.swapaxes(-1, -2) @ PK)  # (G, H, dx, dx)
    Cuu = Guu * ie + Pb
    qx0 = cx[:H] * ie[..., 0] + (Kb.swapaxes(-1, -2) @ Pk[..., None])[..., 0]  # (G, H, dx)
    qu0 = cu * ie[..., 0] - Pk
    Kn = np.empty((G, H, du, dx))
    kn = np.empty((G, H, du))
    Sn = np.empty((G, H, du, du))
    logdet_Sn = np.empty((G, H))
    ok = np.ones(G, dtype=bool)
    V = Gxx[H] * ie[:, 0]
    v = cx[H] * ie[:, 0, 0]
    eye = np.eye(du)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for t in range(H - 1, -1, -1):
            VA = V @ A[t]
            VB = V @ B[t]
            vv = v + V @ c[t]
            Qux = BT[t] @ VA - PK[t]
            Quu = Cuu[:, t] + BT[t] @ VB
            qu = qu0[:, t] + vv @ B[t]
            if du == 1:
                q = Quu[:, 0, 0]
                okt = np.isfinite(q) & (q > 0)
                q = np.where(okt, q, 1.0)
                Kt = -Qux / q[:, None, None]
                kt = -qu / q[:, None]
                S = (1.0 / q)[:, None, None]
                logdet_Quu = np.log(q)
            else:
                Quu = 0.5 * (Quu + Quu.swapaxes(-1, -2))
                rhs = np.concatenate([np.broadcast_to(eye, (G, du, du)), Qux, qu[..., None]], axis=-1)
                sol, logdet_Quu, okt = _solve_psd_batch(Quu, rhs)
                S, Kt, kt = sol[..., :du], -sol[..., du : du + dx], -sol[..., -1]
                S = 0.5 * (S + S.swapaxes(-1, -2))
            ok &= okt
            Kn[:, t], kn[:, t], Sn[:, t] = Kt, kt, S
            logdet_Sn[:, t] = -logdet_Quu
            QuxT = Qux.swapaxes(-1, -2)
            V = Cxx[:, t] + AT[t] @ VA + QuxT @ Kt
            V = 0.5 * (V + V.swapaxes(-1, -2))
            v = qx0[:, t] + vv @ A[t] + (QuxT @ kt[..., None])[..., 0]
        # forward pass of the new controllers on the linearised model
        mu = np.broadcast_to(env.x0, (G, dx)).copy()
        Sx = np.broadcast_to(env.sigma_x0, (G, dx, dx)).copy()
        mu_x = np.empty((G, H + 1, dx))
        mu_u = np.empty((G, H, du))
        Sx_all = np.empty((G, H, dx, dx))
        mu_x[:, 0] = mu
        for t in range(H):
            Kt = Kn[:, t]
            Sx_all[:, t] = Sx
            mu_ut = (Kt @ mu[..., None])[..., 0] + kn[:, t]
            mu_u[:, t] = mu_ut
            KS = Kt @ Sx  # (G, du, dx)
            Su = KS @ Kt.swapaxes(-1, -2) + Sn[:, t]
            cross = A[t] @ KS.swapaxes(-1, -2) @ BT[t]  # A Sx K' B'
            Sx = A[t] @ Sx @ AT[t] + cross + cross.swapaxes(-1, -2) + B[t] @ Su @ BT[t] + env.sigma_eta
            Sx = 0.5 * (Sx + Sx.swapaxes(-1, -2))
            mu = mu @ AT[t] + mu_ut @ BT[t] + c[t]
            mu_x[:, t + 1] = mu
        # sum_t E_{x_t}[KL(p(u|x_t) || p_bar(u|x_t))], all steps at once
        dK = Kn - Kb  # (G, H, du, dx)
        dm = (dK @ mu_x[:, :H, :, None])[..., 0] + kn - kb
        kl_t = 0.5 * (
            np.sum(Pb * Sn.swapaxes(-1, -2), axis=(-2, -1))
            - du
            + logdet_Sb
            - logdet_Sn
            + np.sum((dm[..., None, :] @ Pb)[..., 0, :] * dm, axis=-1)
            + np.sum(dK * (Pb @ dK @ Sx_all), axis=(-2, -1))
        )
        kl = kl_t.sum(axis=1)
    ok &= np.isfinite(kl) & np.all(np.isfinite(mu_x.reshape(G, -1)), axis=1)
    kl = np.where(ok, kl, np.inf)
    return Kn, kn, Sn, kl, mu_x, mu_u, ok


def _dual_search(env, cost, lin, old, target, bounds, center=None):
    """The multiplier with ``KL(eta) = target`` (or a bound), by vectorised bracketing in ``log eta``.

    With ``center`` (the previous multiplier) a window of +-2 decades around it is tried first.
    """

    def run(lo, hi):
        grid = np.exp(np.linspace(lo, hi, _GRID))
        res = _kl_step(env, cost, lin, old, grid)
        return grid, res, res[3] > target  # KL decreases with eta: True for small eta

    def pick(grid, res, i):
        return grid[i], tuple(r[i] for r in res)

    lo, hi = np.log(bounds[0]), np.log(bounds[1])
    rounds, best = _ROUNDS, None
    if center is not None:
        wlo, whi = max(lo, np.log(center) - _WINDOW), min(hi, np.log(center) + _WINDOW)
        grid, res, over = run(wlo, whi)
        if over[0] and not over[-1]:  # bracketed: refine once
            i = int(np.flatnonzero(~over)[0])
            best = pick(grid, res, i)
            lo, hi, rounds = np.log(grid[i - 1]), np.log(grid[i]), 1
        elif not over[0]:
            if wlo <= lo:  # slack even at the smallest multiplier
                return pick(grid, res, 0)
            hi = wlo
        else:
            if whi >= hi:  # violated even at the largest multiplier
                return pick(grid, res, -1)
            lo = whi
    for _ in range(rounds):
        grid, res, over = run(lo, hi)
        if not over[0]:
            return pick(grid, res, 0)
        if over[-1]:
            return best if best is not None else pick(grid, res, -1)
        i = int(np.flatnonzero(~over)[0])  # first multiplier that satisfies the bound
        best = pick(grid, res, i)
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
    if not isinstance(env, Env):
        raise ParameterError(f"gps: env must be an environment of i2c.envs (i2c.make(name)), got {type(env).__name__}")
    st = env.gps if settings is None else settings
    if st is None:
        raise ParameterError(f"gps: env {env.name!r} has no GPS settings; pass settings=GPSSettings(...)")
    iters = st.iterations if iterations is None else iterations
    iters = integer_option(iters, "gps: iterations", minimum=0)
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
    with Progress(iters, f"GPS {env.name}", enabled=progress) as bar:
        for it in range(1, iters + 1):
            gx, Gxx, gu, Guu = quadratize(env, xs, us, s)
            target = H * eps
            eta, (Kn, kn, Sn, kl, mu_x, mu_u, ok) = _dual_search(
                env,
                (gx, Gxx, gu, Guu, xs, us),
                (A, B, c),
                (K, k, S),
                target,
                st.eta_bounds,
                center=etas[-1] if etas else None,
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
            bar.update(it, cost=J / s, kl=float(kl))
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
