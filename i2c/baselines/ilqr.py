"""iLQR with Levenberg-Marquardt regularisation and a backtracking line search (the paper's Table 5).

The algorithm of Tassa, Erez and Todorov (IROS 2012) as in the reference code's trajopt ``iLQR``, without box
constraints in the backward pass:

1. Linearise the dynamics about the nominal ``(x_ref, u_ref)`` (complex step, all time steps at once) and
   quadratise the scaled cost by Gauss-Newton on the features (:func:`~i2c.baselines.common.quadratize`),
   the cost applied at all ``H + 1`` steps with ``u = 0`` at the last.
2. Backward pass with ``lambda I`` added to ``Q_uu``: ``k = -Q_uu_reg^-1 Q_u``, ``K = -Q_uu_reg^-1 Q_ux`` and
   the value update with the unregularised ``Q_uu``. If ``Q_uu_reg`` is not positive definite the pass fails:
   ``dlambda <- max(dlambda m, m)``, ``lambda <- max(lambda dlambda, lambda_min)``, retry (stop when
   ``lambda > lambda_max``).
3. Stop when ``mean_t max_i |k_t,i| / (|u_t,i| + 1) < tolgrad`` and ``lambda < 1e-5``.
4. Line search over the step sizes ``alphas`` (all candidates simulated at once, the first in the list that
   is accepted wins): ``u = clip(u_ref + alpha k + K (x - x_ref), +-u_limit)`` through the nonlinear
   dynamics; accept when actual / expected improvement ``> min_imp``, the expected improvement being
   ``-alpha (dV1 + alpha dV2)`` (``sign(actual)`` when that is not positive).
5. Accepted: ``dlambda <- min(dlambda / m, 1 / m)``, ``lambda <- lambda dlambda [lambda > lambda_min]``; stop
   when the improvement is below ``tolfun``. Rejected: increase ``lambda`` as in step 2.

The initial nominal inputs are ``init_noise * N(0, 1)`` (seeded), clipped to ``+-u_limit``. The deterministic
controller is ``K`` of the last backward pass with ``k = u_ref - K x_ref`` about the final nominal (the control
law of the last line search, centred on its result), as the authors' evaluation extracts it.
Known behaviour: where a nominal input sits exactly on the limit, the linearised model has ``B = 0`` (the
convention of autograd's ``clip``, which the reference code differentiates), so the expected improvement of a
step that moves such an input inward is wrong. On the cartpole (paper settings, seed 0) 116 of the 1000
nominal inputs end on the limit and from iteration ~85 every one of the 50 line-search steps is rejected, so
the cost stays at a plateau (1.668e5) while ``lmbda`` grows.
"""

from __future__ import annotations

import time

import numpy as np

from fgraph.exceptions import DimensionError, ParameterError
from fgraph.validate import check_matrix

from i2c.checks import integer_option
from i2c.envs.base import Env
from i2c.progress import Progress
from i2c.baselines.common import ControlResult, quadratize, scaled_cost

__all__ = ["ilqr"]


def _backward(A, B, gx, Gxx, gu, Guu, lmbda):
    """One regularised backward pass; returns ``(ok, K, kff, dV)`` (``dV = (sum k'Q_u, sum k'Q_uu k / 2)``)."""
    H, dx, du = B.shape[0], A.shape[-1], B.shape[-1]
    K = np.empty((H, du, dx))
    kff = np.empty((H, du))
    Vx, Vxx = gx[H], Gxx[H]
    dV1 = dV2 = 0.0
    eye = np.eye(du)
    for t in range(H - 1, -1, -1):
        At, Bt = A[t], B[t]
        VA = Vxx @ At
        VB = Vxx @ Bt
        Qx = gx[t] + At.T @ Vx
        Qu = gu[t] + Bt.T @ Vx
        Qxx = Gxx[t] + At.T @ VA
        Qux = Bt.T @ VA
        Quu = Guu[t] + Bt.T @ VB
        Quu_reg = Quu + lmbda * eye
        rhs = np.concatenate([Qu[:, None], Qux], axis=1)
        if du == 1:  # scalar Q_uu: positivity is definiteness
            q = Quu_reg[0, 0]
            if not (q > 0.0 and np.isfinite(q)):
                return False, None, None, None
            sol = rhs / q
        else:
            try:
                L = np.linalg.cholesky(Quu_reg)
            except np.linalg.LinAlgError:
                return False, None, None, None
            if not np.all(np.isfinite(L)):
                return False, None, None, None
            sol = np.linalg.solve(Quu_reg, rhs)
        kt, Kt = -sol[:, 0], -sol[:, 1:]
        K[t], kff[t] = Kt, kt
        dV1 += kt @ Qu
        dV2 += 0.5 * kt @ Quu @ kt
        KQ = Kt.T @ Quu
        Vx = Qx + KQ @ kt + Kt.T @ Qu + Qux.T @ kt
        Vxx = Qxx + KQ @ Kt + Kt.T @ Qux + Qux.T @ Kt
        Vxx = 0.5 * (Vxx + Vxx.T)
    return True, K, kff, (dV1, dV2)


def _line_search(env, xs, us, K, kff, alphas, u_limit):
    """Forward passes for all step sizes at once: states (nA, H+1, dx) and clipped inputs (nA, H, du)."""
    H = us.shape[0]
    nA = alphas.shape[0]
    X = np.empty((nA, H + 1, xs.shape[-1]))
    U = np.empty((nA, H, us.shape[-1]))
    x = np.broadcast_to(xs[0], X[:, 0].shape).copy()
    X[:, 0] = x
    a = alphas[:, None]
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(H):
            u = us[t] + a * kff[t] + (x - xs[t]) @ K[t].T
            u = np.clip(u, -u_limit, u_limit)
            U[:, t] = u
            x = env._f(x, u)
            X[:, t + 1] = x
    return X, U


def ilqr(
    env, iterations: int | None = None, *, seed=0, progress: bool = True, settings=None, us_init=None, x0=None
) -> ControlResult:
    """Optimise a deterministic time-varying linear controller by iLQR.

    Parameters
    ----------
    env : Env
        The task (:func:`i2c.envs.make`); its horizon, dynamics and cost are used.
    iterations : int, optional
        Iteration limit (default ``env.ilqr.iterations``, the paper's runs).
    seed : int or numpy.random.Generator
        Seed of the initial feedforward ``init_noise * N(0, 1)``.
    progress : bool
        Show a progress bar on stderr.
    settings : ILQRSettings, optional
        Replaces ``env.ilqr``.
    us_init : array_like, shape (H, du), optional
        Initial nominal inputs (clipped to ``+-u_limit``) in place of the seeded random ones: a warm start.
    x0 : array_like, shape (dx,), optional
        Initial state (default ``env.x0``).

    Returns
    -------
    ControlResult
        ``K``, ``k = u_ref - K x_ref``, the nominal ``xs``/``us``, the nominal cost before the first and after
        every iteration (unscaled). ``info`` holds ``lmbda`` (after each iteration), ``alpha`` (accepted step,
        0 when rejected) and ``stop`` (why it stopped: ``"iterations"``, ``"tolgrad"``, ``"tolfun"``,
        ``"lmbda_max"``).

    Examples
    --------
    >>> from i2c.envs import make
    >>> env = make("pendulum", horizon=30)
    >>> res = ilqr(env, 5, progress=False)
    >>> res.K.shape, res.k.shape, len(res.costs) <= 6, bool(res.costs[-1] <= res.costs[0])
    ((30, 1, 2), (30, 1), True, True)
    """
    if not isinstance(env, Env):
        raise ParameterError(f"ilqr: env must be an environment of i2c.envs (i2c.make(name)), got {type(env).__name__}")
    st = env.ilqr if settings is None else settings
    if st is None:
        raise ParameterError(f"ilqr: env {env.name!r} has no iLQR settings; pass settings=ILQRSettings(...)")
    iters = st.iterations if iterations is None else iterations
    iters = integer_option(iters, "ilqr: iterations", minimum=0)
    H, dx, du = env.horizon, env.dim_x, env.dim_u
    s, m = st.cost_scale, st.mult_lmbda
    alphas = np.asarray(st.alphas, dtype=float)
    if alphas.ndim != 1 or alphas.size == 0 or np.any(alphas <= 0):
        raise ParameterError(
            f"ilqr: alphas must be a non-empty list of positive step sizes, got {st.alphas!r}"
        )
    if us_init is None:
        rng = np.random.default_rng(seed)
        us = st.init_noise * rng.standard_normal((H, du))
    else:
        us = check_matrix(us_init, "ilqr: us_init")
        if us.shape != (H, du):
            raise DimensionError(f"ilqr: us_init must have shape ({H}, {du}), got {us.shape}")
    us = np.clip(us, -st.u_limit, st.u_limit)
    xs = env.open_loop(us, x0=x0)
    J = float(scaled_cost(env, xs, us, s))
    lmbda, dlmbda = st.lmbda_init, st.dlmbda_init
    K = np.zeros((H, du, dx))
    costs, lmbdas, accepted = [J / s], [], []
    stop = "iterations"
    relinearize = True
    t0 = time.perf_counter()
    it = 0
    with Progress(iters, f"iLQR {env.name}", enabled=progress) as bar:
        for it in range(1, iters + 1):
            if relinearize:
                A, B, _ = env.linearize(xs[:-1], us)
                gx, Gxx, gu, Guu = quadratize(env, xs, us, s)
                relinearize = False
            ok = False
            while True:
                ok, K_new, kff, dV = _backward(A, B, gx, Gxx, gu, Guu, lmbda)
                if ok:
                    break
                dlmbda = max(dlmbda * m, m)
                lmbda = max(lmbda * dlmbda, st.lmbda_min)
                if lmbda > st.lmbda_max:
                    break
            if not ok:
                stop = "lmbda_max"
                costs.append(J / s), lmbdas.append(lmbda), accepted.append(0.0)
                break
            K = K_new
            gnorm = float(np.mean(np.max(np.abs(kff) / (np.abs(us) + 1.0), axis=1)))
            if gnorm < st.tolgrad and lmbda < 1e-5:
                dlmbda = min(dlmbda / m, 1.0 / m)
                lmbda = lmbda * dlmbda * (lmbda > st.lmbda_min)
                stop = "tolgrad"
                costs.append(J / s), lmbdas.append(lmbda), accepted.append(0.0)
                break
            X, U = _line_search(env, xs, us, K, kff, alphas, st.u_limit)
            # a step whose rollout leaves the finite numbers is refused like one that raises the cost (the
            # task refuses to evaluate a state of NaN or inf)
            finite = np.isfinite(X).all(axis=(1, 2))
            Jn = np.full(alphas.shape, np.inf)
            if finite.any():
                with np.errstate(over="ignore", invalid="ignore"):
                    Jn[finite] = scaled_cost(env, X[finite], U[finite], s)
            dcost = J - Jn
            expected = -alphas * (dV[0] + alphas * dV[1])
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.where(expected > 0, dcost / np.where(expected > 0, expected, 1.0), np.sign(dcost))
            good = np.flatnonzero(np.isfinite(Jn) & (z > st.min_imp))
            if good.size:
                i = good[0]
                dlmbda = min(dlmbda / m, 1.0 / m)
                lmbda = lmbda * dlmbda * (lmbda > st.lmbda_min)
                xs, us, J = X[i], U[i], float(Jn[i])
                relinearize = True
                costs.append(J / s), lmbdas.append(lmbda), accepted.append(float(alphas[i]))
                bar.update(it, cost=J / s, lmbda=float(lmbda))
                if dcost[i] < st.tolfun:
                    stop = "tolfun"
                    break
            else:
                dlmbda = max(dlmbda * m, m)
                lmbda = max(lmbda * dlmbda, st.lmbda_min)
                costs.append(J / s), lmbdas.append(lmbda), accepted.append(0.0)
                bar.update(it, cost=J / s, lmbda=float(lmbda))
                if lmbda > st.lmbda_max:
                    stop = "lmbda_max"
                    break
    elapsed = time.perf_counter() - t0
    n_it = len(costs) - 1
    k = us - np.einsum("tij,tj->ti", K, xs[:-1])
    return ControlResult(
        name="ilqr",
        K=K,
        k=k,
        xs=xs,
        us=us,
        costs=np.array(costs),
        predicted_cost=float(costs[-1]),
        seconds_per_iteration=elapsed / max(n_it, 1),
        iterations=n_it,
        info={"lmbda": np.array(lmbdas), "alpha": np.array(accepted), "stop": stop},
    )
