"""Nonlinear I2C by approximate inference (Watson et al. 2019 Section 2.2, Algorithm 1).

For ``x[t+1] ~ N(f(x[t], u[t]), Sigma_eta)`` with the cost observation ``z_t = g(x_t, u_t) = [phi(x_t); u_t]``,
every EM iteration

1. gives the **nonlinear nodes** ``f`` and ``g`` of the I2C section (:mod:`i2c.approximate`; ``phi(x_T)`` in
   the tail) an affine model per step about the beliefs of the previous E-step: ``f ~ A_t s + b_t + e_t``,
   ``e_t ~ N(0, Omega_t)``, with ``s = [x; u]``. The paper's linearisation (Jacobians at the means,
   ``Omega = 0``) or a statistical linear regression by cubature, Gauss-Hermite or the unscented transform,
   optionally relinearised about the E-step's own posterior (``inference=``). At the first iteration the
   linearisation is about the noiseless rollout of the prior input means from ``x_0``;
2. runs the **E-step**: message passing on the linearised chain (one section, parallel scans over time);
3. takes the **M-step**: ``alpha`` by Watson et al. 2019, eq. 6 with the update-ratio bound ``delta_alpha`` of
   eq. 10, and the input priors ``mu_u, Sigma_u`` set to the posterior's.

Where the authors' code differs (``../shared/reference/i2c-reference-setup.md`` Section 2): it linearises
``g`` at the prior means and ``f`` at the filtered means *during* its forward pass (an extended-Kalman
forward pass) and propagates the means through the nonlinear ``f``. Linearising about the previous E-step's
beliefs before the pass (``about="filtered"`` takes the same points one E-step behind) makes each E-step
exact message passing on a linear graph (the engine's parallel scans apply) and is the Gauss-Newton view of
the same fixed point. The predicted cost is the cost of the posterior mean trajectory under the nonlinear
cost, terminal step included (the authors' "planned cost").

Jacobians are by complex step (exact to round-off; ``jacobians="env"`` or ``"complex"``), central finite
differences or autograd (``"fd"``, ``"autograd"``).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from fgraph.exceptions import NumericalError, ParameterError
from fgraph.validate import check_psd

from i2c.graph import I2CPriors, LinearGaussianDynamics
from i2c.approximate import beliefs, env_chain, estep_env, inference_method
from i2c.inference import EStep, update_alpha, update_priors
from i2c.lqr import CostObservation
from i2c.checks import frozen, integer_option, number_option
from i2c.envs.base import Env
from i2c.policy import LinearGaussianPolicy, PolicyGains, controller
from i2c.progress import Progress

__all__ = ["NonlinearI2CResult", "i2c_solve", "linearised_models", "planning_noise"]


@dataclass(frozen=True, eq=False)
class NonlinearI2CResult(PolicyGains):
    """The result of nonlinear I2C on an environment.

    Attributes
    ----------
    task, variant : str
    policy : LinearGaussianPolicy
        ``u_t ~ N(K_t x_t + k_t, Sigma_k_t)`` from the last E-step.
    x_mean, x_cov : ndarray, shapes (H + 1, dx), (H + 1, dx, dx)
        Posterior state means and covariances of the last E-step.
    u_mean, u_cov : ndarray, shapes (H, du), (H, du, du)
    alpha : ndarray, shape (n_iter,)
        ``alpha`` of each E-step (the paper's convention: cost precision ``alpha Theta``).
    predicted_cost : ndarray, shape (n_iter,)
        Cost of the posterior mean trajectory under the nonlinear cost, terminal included, per iteration.
    expected_cost : ndarray, shape (n_iter,)
        Posterior expectation of the linearised cost, per iteration.
    seconds_per_iteration : float
    n_iter : int
    converged : bool
        Whether the convergence test ended the loop before the iteration limit.
    inference : str
        The inference method of the E-steps (:mod:`i2c.approximate`).
    restart_costs : ndarray, shape (restarts,), optional
        With ``restarts > 1`` (:func:`i2c_solve`): the final predicted cost of every start, the kept plan's the
        least; ``None`` for a single start.
    """

    task: str
    variant: str
    policy: LinearGaussianPolicy
    x_mean: np.ndarray
    x_cov: np.ndarray
    u_mean: np.ndarray
    u_cov: np.ndarray
    alpha: np.ndarray
    predicted_cost: np.ndarray
    expected_cost: np.ndarray
    seconds_per_iteration: float
    n_iter: int
    converged: bool
    estep: EStep = field(repr=False, default=None)
    inference: str = "linearization"
    restart_costs: np.ndarray | None = None

    @property
    def final_cost(self) -> float:
        """The predicted cost of the last iteration."""
        return float(self.predicted_cost[-1])


def planning_noise(env, sigma_eta=None) -> np.ndarray:
    """The process-noise covariance I2C plans with on ``env``.

    Parameters
    ----------
    env : i2c.envs.Env
    sigma_eta : array_like, shape (dx, dx), or "simulator", optional
        Default: the task's setting (``env.i2c.sigma_eta``), and where it has none ``env.sigma_eta`` (the
        paper's reading). ``"simulator"``: :attr:`~i2c.envs.Env.simulator_cov`, the covariance of the
        noise :meth:`~i2c.envs.Env.rollout` adds.

    Returns
    -------
    ndarray, shape (dx, dx)

    Raises
    ------
    ParameterError, DimensionError
        For a covariance that is not positive semidefinite or not ``(dx, dx)``.

    Notes
    -----
    The E-step's posterior is also one over the process noise ``w_t``: its mean moves the planned state
    at the price ``w' Sigma_eta^-1 w``, an actuator the simulator does not provide. Where the planned
    input is beyond the limit (``B = 0``) it is the plan's only one. On the paper's pendulum the
    planners read ``sigma_eta = diag(1e-12, 1e-3)`` as a covariance while the simulator draws noise of
    covariance ``diag(1e-24, 1e-6)``; planning with the latter keeps the plans' controllers on their
    plans (README, "Table 2 over planning seeds").
    """
    s = env.i2c.sigma_eta if sigma_eta is None and env.i2c is not None else sigma_eta
    if s is None:
        return np.asarray(env.sigma_eta, float)
    if isinstance(s, str):
        if s != "simulator":
            raise ParameterError(f"sigma_eta must be a covariance or 'simulator', got {s!r}")
        return np.asarray(env.simulator_cov, float)
    return check_psd(s, f"I2C on {env.name!r}: sigma_eta", env.dim_x)


def _jacobian_model(env, method: str):
    """``(linearise f, linearise phi)`` with the chosen Jacobians."""
    if method == "env":
        return env.linearize, env.feature_jacobian
    if method not in ("complex", "fd", "autograd"):
        raise ParameterError(f"jacobians must be 'env', 'complex', 'fd' or 'autograd', got {method!r}")
    from fgraph.jacobians import jacobian, linearize

    def lin(x, u):
        return linearize(env.dynamics, x, u, method=method)

    def feat(x):
        return jacobian(env.features, x, method=method)

    return lin, feat


def linearised_models(env, x_bar, u_bar, Sigma_eta, *, jacobians: str = "env", terminal: bool = True,
                      x_obs=None):
    """The affine dynamics and cost observation of every step about the trajectory ``(x_bar, u_bar)``.

    Parameters
    ----------
    env : i2c.envs.Env
    x_bar : ndarray, shape (H + 1, dx)
    u_bar : ndarray, shape (H, du)
    Sigma_eta : ndarray, shape (dx, dx)
    jacobians : {"env", "complex", "fd", "autograd"}
    terminal : bool
        Add the terminal cost ``(phi(x_H) - phi_g)' Q (...)`` (``Qf = Q``, as in the paper's experiments).
    x_obs : ndarray, shape (H + 1, dx), optional
        A separate linearisation point for the cost observation (default ``x_bar``).

    Returns
    -------
    (LinearGaussianDynamics, CostObservation)
    """
    H = u_bar.shape[0]
    lin_f, jac_phi = _jacobian_model(env, jacobians)
    A, B, a = lin_f(x_bar[:H], u_bar)
    dphi, du = env.dim_phi, env.dim_u
    xo = x_bar if x_obs is None else x_obs
    Ephi = jac_phi(xo)  # (H + 1, dphi, dx)
    phi = env.features(xo)
    E = np.zeros((H, dphi + du, env.dim_x))
    E[:, :dphi] = Ephi[:H]
    F = np.zeros((H, dphi + du, du))
    F[:, dphi:] = np.eye(du)
    z = env.observe(xo[:H], u_bar)
    e = z - np.einsum("tij,tj->ti", E, xo[:H]) - np.einsum("tij,tj->ti", F, u_bar)
    dyn = LinearGaussianDynamics(A=A, B=B, horizon=H, a=a, Sigma_eta=Sigma_eta)
    kw = dict(E=E, F=F, e=e, z=np.broadcast_to(env.z_goal, (H, dphi + du)), Theta=env.Theta, horizon=H)
    if terminal:
        Ef = Ephi[H]
        kw.update(E_f=Ef, Theta_f=env.Q, z_f=env.phi_goal, e_f=phi[H] - Ef @ xo[H])
    return dyn, CostObservation(**kw)


def _next_beliefs(env, step, about: str, x0):
    """What the next E-step linearises about (``about`` of :func:`i2c_solve`), and ``at``."""
    if about == "filtered":
        return step.posterior, "forward"
    if about == "posterior":
        return step.posterior, "posterior"
    pol = controller(step.graph, step.posterior)
    # the noiseless rollout of u_t = K_t x_t + k_t: the dynamically consistent trajectory the controller predicts
    ro = env.rollout(pol.K, pol.k, trials=1, noise=False, x0=x0)
    xs, us = ro.xs[0], ro.us[0]
    s_cov = step.posterior.sections().marginal("s").cov
    return beliefs(xs, us, s_cov=np.array(s_cov), xT_cov=np.array(step.x_cov[-1]),
                   terminal=step.graph.Theta_f is not None), "posterior"


def i2c_solve(env, *, iterations: int | None = None, alpha: float | None = None, delta_alpha: float | None = None,
              sigma_u0=None, sigma_eta=None, sigma_x0=None, x0=None, jacobians: str = "env", terminal: bool = True,
              tol: float = 1e-5, patience: int = 5, init_noise: float = 0.0, seed=0, progress: bool = True,
              callback=None, about: str | None = None, method: str = "auto", inference="linearization",
              relinearizations: int | None = None, settle: bool = True, Qf=None, Q=None,
              u_init=None, restarts: int = 1) -> NonlinearI2CResult:
    """Nonlinear I2C (Watson et al. 2019, Algorithm 1) on an environment of :mod:`i2c.envs`.

    Parameters
    ----------
    env : i2c.envs.Env
    iterations : int, optional
        Iteration limit (default: the task's, ``env.i2c.iterations``).
    alpha : float, optional
        Initial ``alpha`` (paper convention; default ``env.i2c.alpha``).
    delta_alpha : float, optional
        Bound on the ``alpha`` update ratio (default ``1 / env.i2c.alpha_update_tol``, the authors' ``tau``).
    sigma_u0, sigma_x0, x0 : array_like, optional
        Initial input prior covariance, initial state covariance and mean (defaults from the environment).
    sigma_eta : array_like, shape (dx, dx), or "simulator", optional
        The planning process-noise covariance (default: the task's, :func:`planning_noise`; the pendulum
        plans with the simulator's noise, the cartpoles with ``env.sigma_eta``).
    jacobians : {"env", "complex", "fd", "autograd"}
        How ``f`` and ``phi`` are differentiated.
    terminal : bool
        Include the terminal cost (weight ``Qf``).
    Qf : array_like, shape (d_phi, d_phi), optional
        The planner's terminal weight on ``phi(x_H)`` (default: the task's, ``env.i2c.Qf``; ``None`` there is
        the planner's running weight, as in the paper). The predicted cost is always the task's cost
        (:meth:`Env.trajectory_cost`, terminal weight ``Q``), so plans with another ``Qf`` are costed like any
        other.
    Q : array_like, shape (d_phi, d_phi), optional
        The planner's running weight on ``phi(x_t)`` (default: the task's, ``env.i2c.Q``; ``None`` there is
        ``env.Q``, the paper's). As with ``Qf``, the predicted cost stays the task's.
    tol, patience : float, int
        Stop early when the predicted cost changes by less than ``tol`` (relative) for ``patience``
        consecutive iterations.
    init_noise : float
        Standard deviation of a seeded random initial input prior mean (0: the symmetric start of the paper).
    u_init : float or array_like, shape (H, du), optional
        A deterministic initial input prior mean, added to the seeded one. From the symmetric start
        (``init_noise=0``) a constant ``u_init`` breaks the mirror symmetry of the swing-ups deterministically:
        the task's mirror image (the cart's position, every pole's angle from hanging, the velocities and ``u``
        change sign) has the same cost, so
        the sign only chooses which of two mirrored plans is found (``-u_init`` finds the mirror image).
    seed : int
    restarts : int
        Deterministic multi-start (default 1: one plan). With ``K > 1`` the planner runs ``K`` times from the
        initial input means of the seeds ``seed, [seed, 1], ..., [seed, K - 1]`` (numpy seed sequences; start 0
        is the single plan of ``seed``) and keeps the plan with the least predicted task cost (the returned
        ``restart_costs`` lists them all). It costs ``K`` plans' time; ``seed`` must be an int.
    progress : bool
        Progress bar on stderr.
    callback : callable, optional
        ``callback(iteration, estep, alpha, predicted_cost)`` after every E-step.
    about : {"filtered", "posterior", "rollout"}, optional
        The linearisation points of the next E-step (default: the task's, ``env.i2c.about``): the filtered
        (dynamics) and predicted (cost) means of the last E-step, as the authors' forward pass (it explores
        best: pendulum 13.5e3 against 19.7e3 for "posterior", medians of seeds 20-29 planned with the
        simulator's noise; cartpole 1.07e5 against 1.65e5); the posterior
        means (iterated smoothing, Gauss-Newton: the most consistent plan at its fixed point, the double
        cartpole's default, which reproduces Table 2 with it); or the noiseless rollout of the posterior's
        controller (iLQR-like: the cartpole's default, whose controller's rollouts then follow the plan).
    method : {"auto", "parallel", "sequential"}
        How the engine runs each E-step's chain (:func:`fgraph.run`): the time-parallel scans (chosen by
        ``"auto"`` when the sections fit them) or the sequential sweep; the answers agree to round-off.
    inference : str or Approximation
        How the nonlinear nodes of the section are approximated (:mod:`i2c.approximate`):
        ``"linearization"`` (the paper), ``"cubature"``, ``"gauss-hermite"``, ``"unscented"`` or
        ``"posterior-linearization"``.
    relinearizations : int, optional
        Relinearisations about each E-step's own posterior (default: 3 for ``"posterior-linearization"``,
        else 0).
    settle : bool
        With a sigma-point rule and no relinearisations: relinearise the last E-step once about its own
        posterior before the controller is read (the result's posterior is then that E-step's). A regression
        about the forward beliefs averages the dynamics over their spread, and its controller does not hold
        the pendulum upright under the true dynamics (0 of 20 noisy rollouts, against 20 of 20 settled).

    Returns
    -------
    NonlinearI2CResult
    """
    restarts = integer_option(restarts, "restarts")
    if restarts > 1:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ParameterError(f"i2c_solve: restarts > 1 derives its starts from an int seed, got {seed!r}")
        kw = dict(iterations=iterations, alpha=alpha, delta_alpha=delta_alpha, sigma_u0=sigma_u0,
                  sigma_eta=sigma_eta, sigma_x0=sigma_x0, x0=x0, jacobians=jacobians, terminal=terminal, tol=tol,
                  patience=patience, init_noise=init_noise, progress=progress, callback=callback, about=about,
                  method=method, inference=inference, relinearizations=relinearizations, settle=settle, Qf=Qf, Q=Q,
                  u_init=u_init)
        runs = [i2c_solve(env, seed=int(seed) if k == 0 else [int(seed), k], **kw) for k in range(restarts)]
        costs = np.array([r.final_cost for r in runs])
        best = runs[int(np.argmin(costs))]
        spi = sum(r.seconds_per_iteration * r.n_iter for r in runs) / sum(r.n_iter for r in runs)
        return dataclasses.replace(best, restart_costs=frozen(costs), seconds_per_iteration=spi)
    if not isinstance(env, Env):
        raise ParameterError(f"i2c_solve: env must be an environment of i2c.envs (i2c.make(name)), "
                             f"got {type(env).__name__}")
    s = env.i2c
    if s is None:
        raise ParameterError(f"i2c_solve: env {env.name!r} has no I2C settings (Env.i2c is None); give them "
                             f"with env.replace(i2c=I2CSettings(...))")
    about = s.about if about is None else about
    if about not in ("filtered", "posterior", "rollout"):
        raise ParameterError(f"about must be 'filtered', 'posterior' or 'rollout', got {about!r}")
    iterations = s.iterations if iterations is None else integer_option(iterations, "iterations")
    alpha = number_option(s.alpha if alpha is None else alpha, "alpha")
    delta_alpha = 1.0 / s.alpha_update_tol if delta_alpha is None else number_option(delta_alpha, "delta_alpha")
    tol = number_option(tol, "tol", positive=False, minimum=0.0)
    patience = integer_option(patience, "patience")
    init_noise = number_option(init_noise, "init_noise", positive=False, minimum=0.0)
    H, du = env.horizon, env.dim_u
    Su0 = np.asarray(s.sigma_u0 if sigma_u0 is None else sigma_u0, float)
    if Su0.ndim == 0:
        Su0 = Su0 * np.eye(du)
    Seta = planning_noise(env, sigma_eta)
    Sx0 = np.asarray(s.sigma_x0 if sigma_x0 is None else sigma_x0, float)
    x0 = np.asarray(env.x0 if x0 is None else x0, float)
    Qf = s.Qf if Qf is None else check_psd(Qf, "i2c_solve: Qf")
    if Qf is not None and Qf.shape != env.Q.shape:
        raise ParameterError(f"i2c_solve: Qf must have the shape of Q, {env.Q.shape}, got {Qf.shape}")
    Qrun = s.Q if Q is None else check_psd(Q, "i2c_solve: Q")
    if Qrun is not None and Qrun.shape != env.Q.shape:
        raise ParameterError(f"i2c_solve: Q must have the shape of the task's Q, {env.Q.shape}, got {Qrun.shape}")
    # the planner's cost (running weight Qrun): its chains are built on a copy of the task with that weight,
    # the predicted cost stays the task's (mean_cost=env.trajectory_cost)
    plan_env = env if Qrun is None else env.replace(Q=np.asarray(Qrun, float))
    try:
        rng = np.random.default_rng(seed)
    except (TypeError, ValueError):
        raise ParameterError(f"seed must be an int, a sequence of ints or a numpy Generator, got {seed!r}") from None
    mu = init_noise * rng.standard_normal((H, du)) if init_noise else np.zeros((H, du))
    if u_init is not None:
        try:
            mu = mu + np.broadcast_to(np.asarray(u_init, float), (H, du))
        except ValueError:
            raise ParameterError(f"i2c_solve: u_init must be a number or have shape {(H, du)}, got shape "
                                 f"{np.shape(u_init)}") from None
    inf = inference_method(inference, jacobians=jacobians, relinearizations=relinearizations)
    priors = I2CPriors(x0_mean=x0, x0_cov=Sx0, u_mean=mu, u_cov=np.broadcast_to(Su0, (H, du, du)), horizon=H)
    # the first E-step regresses about the noiseless rollout of the prior means, with the input prior's
    # spread (a point mass for the linearisation), all steps in one call
    n = env.dim_x
    s_cov = np.zeros((H, n + du, n + du))
    s_cov[:, n:, n:] = Su0
    about_next = beliefs(env.open_loop(mu, x0=x0), mu, s_cov=s_cov, terminal=terminal)
    at = "posterior"
    alphas, predicted, expected = [], [], []
    step = None
    converged = False
    calm = 0
    t0 = time.perf_counter()
    with Progress(iterations, f"I2C {env.name}", unit="EM iterations", enabled=progress) as bar:
        for it in range(iterations):
            ic = env_chain(plan_env, priors, alpha, Seta, inference=inf, terminal=terminal, Qf=Qf)
            step = estep_env(ic, inf, about_next, at=at, method=method, mean_cost=env.trajectory_cost)
            pc = step.mean_cost
            if not np.isfinite(pc):
                raise NumericalError(f"I2C on {env.name}: the predicted cost became {pc} at iteration {it}")
            alphas.append(alpha)
            predicted.append(pc)
            expected.append(step.expected_cost)
            bar.update(it + 1, cost=pc, alpha=alpha)
            if callback is not None:
                callback(it, step, alpha, pc)
            if it > 0 and abs(predicted[-1] - predicted[-2]) <= tol * abs(predicted[-2]):
                calm += 1
                if calm >= patience:
                    converged = True
                    break
            else:
                calm = 0
            if it == iterations - 1:
                break
            alpha = update_alpha(step, alpha, delta_alpha=delta_alpha)
            priors = update_priors(step)
            about_next, at = _next_beliefs(env, step, about, x0)
    elapsed = time.perf_counter() - t0
    if not inf.is_linearization and not inf.relinearizations and settle:
        # the controller of a regression about the forward beliefs sends the system elsewhere than the plan
        # (the averaged dynamics are not the system's about the posterior): relinearise the last E-step about
        # its own posterior before reading p(u | x)
        ic = step.graph
        step = estep_env(env_chain(plan_env, ic.priors, ic.alpha, Seta, inference=inf, terminal=terminal, Qf=Qf), inf,
                         step.posterior, at="posterior", method=method, mean_cost=env.trajectory_cost)
    pol = controller(step.graph, step.posterior)
    return NonlinearI2CResult(
        task=env.name, variant=env.variant, policy=pol, x_mean=step.x_mean, x_cov=step.x_cov,
        u_mean=step.u_mean, u_cov=step.u_cov, alpha=frozen(alphas), predicted_cost=frozen(predicted),
        expected_cost=frozen(expected), seconds_per_iteration=elapsed / len(alphas), n_iter=len(alphas),
        converged=converged, estep=step, inference=inf.name,
    )
