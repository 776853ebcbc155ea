"""Closed-loop model-predictive control: receding-horizon I2C and iLQR-MPC on the noisy simulator.

A receding-horizon controller plans over ``H`` steps, applies the start of its plan, lets the stochastic
simulator (:meth:`i2c.envs.Env.process_noise`, the noise of :meth:`~i2c.envs.Env.rollout`) return the next
state, and replans from it. Here every replan is a **warm start** from the previous plan shifted by the
``s`` steps that were applied (``s = replan_every``):

* I2C (:class:`I2CPlanner`): the input priors of the next E-step (the M-step's, i.e. the last posterior's
  means and covariances) shifted by ``s`` with the last one repeated, the prior of ``x_0`` centred on the
  measured state, ``alpha`` carried over, the linearisation points shifted likewise (their start replaced by
  the measured state); then ``iterations`` EM iterations (linearise, E-step, M-step) of
  :mod:`i2c.nonlinear`'s algorithm. :meth:`I2CPlanner.iterate` is the one place that runs them.
* iLQR (:class:`ILQRPlanner`): the nominal inputs shifted likewise and ``iterations`` iterations of
  :func:`i2c.baselines.ilqr.ilqr` from the measured state, its regularisation ``lmbda`` carried over.

The first plan of every episode is the offline plan from ``env.x0`` (the initial state of a rollout is
exactly ``x0``, so it is the same for every episode and is computed once): :meth:`I2CPlanner.plan` runs the
task's full I2C, whose controller, applied without replanning, is the open-loop time-varying controller of
the paper's evaluation.

What is applied between replans (``apply``):

* ``"feedback"`` (default): ``u_t = K_j x_t + k_j`` (``j`` steps after the replan) with the gains of the
  last E-step (I2C: the posterior's conditional ``p(u_j | x_j)``; iLQR: ``K`` about its nominal). At the
  replan itself (``j = 0``) this equals the posterior input mean up to the prior covariance of ``x_0``
  (``E[u_0 | x_0 = m_0] = E[u_0]``), and between replans (``replan_every > 1``) it keeps the loop closed
  through the gains.
* ``"mean"``: the planned inputs (I2C: posterior means ``u_mean``; iLQR: the nominal ``us``), open loop
  between replans.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from fgraph.exceptions import DimensionError, ParameterError
from fgraph.validate import check_matrix, check_vector

from i2c.checks import check_weight, frozen, integer_option, number_option
from i2c.envs.base import Env
from i2c.graph import I2CPriors
from i2c.inference import EStep, estep_chain, update_alpha, update_priors
from i2c.nonlinear import i2c_solve, linearised_models, planning_noise
from i2c.policy import LinearGaussianPolicy, PolicyGains, controller
from i2c.progress import Progress

__all__ = ["ABOUT", "APPLY", "I2CPlan", "I2CPlanner", "ILQRPlan", "ILQRPlanner", "MPCEpisodes", "closed_loop",
           "shift_steps"]

#: What the loop applies between replans (see the module docstring).
APPLY = ("feedback", "mean")

#: Where I2C-MPC linearises the next E-step (as :func:`i2c.nonlinear.i2c_solve`'s ``about``).
ABOUT = ("filtered", "posterior")


def shift_steps(a, steps: int) -> np.ndarray:
    """``a`` advanced by ``steps`` along its first (time) axis, the last entry repeated to keep the length.

    Parameters
    ----------
    a : array_like, shape (T, ...)
    steps : int
        ``0 <= steps < T``.

    Returns
    -------
    ndarray, shape (T, ...)
        ``out[t] = a[t + steps]`` for ``t < T - steps``, ``out[t] = a[T - 1]`` after.

    Examples
    --------
    >>> shift_steps([1.0, 2.0, 3.0, 4.0], 2).tolist()
    [3.0, 4.0, 4.0, 4.0]
    """
    a = np.asarray(a, float)
    T = a.shape[0] if a.ndim else 0
    steps = integer_option(steps, "shift_steps: steps", minimum=0)
    if steps >= T:
        raise ParameterError(f"shift_steps: steps must be below the length {T} of the time axis, got {steps}")
    return np.concatenate([a[steps:], np.repeat(a[-1:], steps, axis=0)])


def _state(env, x, what="state") -> np.ndarray:
    x = check_vector(x, f"{what} of {env.name!r}", env.dim_x)
    if x.ndim != 1:
        raise DimensionError(f"{what} of {env.name!r}: expected shape ({env.dim_x},), got {x.shape}")
    return x


def _check_steps(steps, horizon: int) -> int:
    steps = integer_option(steps, "replan steps")
    if steps >= horizon:
        raise ParameterError(f"replan steps must be below the planning horizon {horizon}, got {steps}")
    return steps


# --------------------------------------------------------------------------- I2C
@dataclass(frozen=True, eq=False)
class I2CPlan(PolicyGains):
    """An I2C plan and the warm start of its next E-step.

    Attributes
    ----------
    priors : I2CPriors
        The priors of the next E-step (the last M-step's: the posterior's input means and covariances).
    alpha : float
        ``alpha`` of the next E-step (the last M-step's).
    x_lin : ndarray, shape (H + 1, dx)
        Where the next E-step linearises the dynamics.
    u_lin : ndarray, shape (H, du)
    x_obs : ndarray, shape (H + 1, dx), or None
        Where it linearises the cost observation (None: ``x_lin``).
    policy : LinearGaussianPolicy
        ``p(u_t | x_t)`` of the last E-step, ``K (H, du, dx)``, ``k (H, du)``, ``cov (H, du, du)``.
    u_mean : ndarray, shape (H, du)
        Posterior input means of the last E-step.
    x_mean : ndarray, shape (H + 1, dx)
        Posterior state means of the last E-step.
    predicted_cost : float
        Cost of the posterior mean trajectory under the nonlinear cost.
    """

    priors: I2CPriors
    alpha: float
    x_lin: np.ndarray
    u_lin: np.ndarray
    x_obs: np.ndarray | None
    policy: LinearGaussianPolicy
    u_mean: np.ndarray
    x_mean: np.ndarray
    predicted_cost: float

    @property
    def horizon(self) -> int:
        """Number of planned steps ``H``."""
        return self.u_mean.shape[0]

    def shifted(self, steps: int, x, *, u_cov=None) -> I2CPlan:
        """The warm start after ``steps`` applied steps, from the measured state ``x``.

        Every per-step array is advanced by ``steps`` with its last entry repeated (:func:`shift_steps`);
        the prior of ``x_0`` is centred on ``x`` (its covariance kept), and so are the first linearisation
        points; ``alpha`` is kept.

        Parameters
        ----------
        steps : int
            ``1 <= steps < H``.
        x : array_like, shape (dx,)
        u_cov : array_like, shape (du, du), optional
            Replace the shifted input prior covariances by this one at every step (default: shifted).

        Returns
        -------
        I2CPlan
        """
        steps = _check_steps(steps, self.horizon)
        x = check_vector(x, "measured state", self.x_lin.shape[1])
        sh = lambda a: shift_steps(a, steps)
        cov = sh(self.priors.u_cov) if u_cov is None else np.broadcast_to(u_cov, self.priors.u_cov.shape)
        priors = self.priors.replace(x0_mean=x, u_mean=sh(self.priors.u_mean), u_cov=cov)
        x_lin = sh(self.x_lin)
        x_lin[0] = x
        x_obs = None
        if self.x_obs is not None:
            x_obs = sh(self.x_obs)
            x_obs[0] = x
        pol = LinearGaussianPolicy(K=sh(self.policy.K), k=sh(self.policy.k), cov=sh(self.policy.cov))
        return I2CPlan(priors=priors, alpha=self.alpha, x_lin=frozen(x_lin), u_lin=frozen(sh(self.u_lin)),
                       x_obs=None if x_obs is None else frozen(x_obs), policy=pol, u_mean=frozen(sh(self.u_mean)),
                       x_mean=frozen(sh(self.x_mean)), predicted_cost=self.predicted_cost)


@dataclass(frozen=True, eq=False)
class I2CPlanner:
    """Receding-horizon I2C: the offline plan and the warm-started replans (see the module docstring).

    Parameters
    ----------
    env : i2c.envs.Env
        The planning model (its horizon is the planning horizon ``H``; its ``i2c`` settings give the
        defaults).
    iterations : int
        EM iterations per replan (default 1).
    offline_iterations : int, optional
        EM iterations of the offline plan (default the task's, ``env.i2c.iterations``).
    about : {"filtered", "posterior"}, optional
        Linearisation points of the next E-step (default the task's, ``env.i2c.about``; the posterior means
        where the task's is the controller's rollout, the cartpole's offline default, which the replans'
        linearised models do not take).
    delta_alpha : float, optional
        Bound ``>= 1`` on the ``alpha`` update ratio (default ``1 / env.i2c.alpha_update_tol``; 1 fixes alpha).
    u_cov : array_like, shape (du, du), optional
        Reset the input prior covariance to this at every replan instead of shifting the last posterior's.
    init_noise : float
        Scale of the seeded random initial input prior mean of the offline plan (as ``i2c_solve``).
    seed : int
        Seed of the offline plan.
    method : {"auto", "parallel", "sequential"}
        How the engine runs each E-step (:func:`i2c.inference.estep_chain`).
    """

    env: Env
    iterations: int = 1
    offline_iterations: int | None = None
    about: str | None = None
    delta_alpha: float | None = None
    u_cov: np.ndarray | None = None
    init_noise: float = 1e-2
    seed: int = 0
    method: str = "auto"
    name: str = field(default="i2c-mpc", init=False)

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)
        if not isinstance(self.env, Env) or self.env.i2c is None:
            raise ParameterError(f"I2CPlanner: env must be an environment of i2c.envs with I2C settings, "
                                 f"got {self.env!r}")
        s = self.env.i2c
        set_("iterations", integer_option(self.iterations, "I2CPlanner: iterations"))
        off = s.iterations if self.offline_iterations is None else self.offline_iterations
        set_("offline_iterations", integer_option(off, "I2CPlanner: offline_iterations"))
        about = s.about if self.about is None else self.about
        if self.about is None and about not in ABOUT:
            about = "posterior"
        if about not in ABOUT:
            raise ParameterError(f"I2CPlanner: about must be one of {ABOUT}, got {about!r}")
        set_("about", about)
        da = 1.0 / s.alpha_update_tol if self.delta_alpha is None else self.delta_alpha
        da = number_option(da, "I2CPlanner: delta_alpha")
        if da < 1.0:
            raise ParameterError(f"I2CPlanner: delta_alpha must be >= 1 (a bound on alpha_new / alpha_old), "
                                 f"got {da!r}")
        set_("delta_alpha", da)
        if self.u_cov is not None:
            du = self.env.dim_u
            c = check_matrix(self.u_cov, "I2CPlanner: u_cov", du, du)
            if c.shape != (du, du):
                raise DimensionError(f"I2CPlanner: u_cov must have shape ({du}, {du}), got {c.shape}")
            set_("u_cov", frozen(check_weight(c, "I2CPlanner: u_cov", du, definite=True)))
        set_("init_noise", number_option(self.init_noise, "I2CPlanner: init_noise", positive=False, minimum=0.0))
        if self.method not in ("auto", "parallel", "sequential"):
            raise ParameterError(f"I2CPlanner: method must be 'auto', 'parallel' or 'sequential', "
                                 f"got {self.method!r}")

    @property
    def horizon(self) -> int:
        """The planning horizon ``H``."""
        return self.env.horizon

    def plan(self, x0=None, *, progress: bool = False) -> I2CPlan:
        """The offline plan from ``x0`` (default ``env.x0``): the task's full nonlinear I2C, then its M-step.

        Parameters
        ----------
        x0 : array_like, shape (dx,), optional
        progress : bool

        Returns
        -------
        I2CPlan
        """
        x0 = self.env.x0 if x0 is None else _state(self.env, x0, "x0")
        # the paper's terminal weight Q, which the replans' cost models (linearised_models) use too
        r = i2c_solve(self.env, iterations=self.offline_iterations, x0=x0, about=self.about, Qf=self.env.Q,
                      delta_alpha=self.delta_alpha, init_noise=self.init_noise, seed=self.seed, patience=10**9,
                      progress=progress, method=self.method)
        return self._next(r.estep, float(r.alpha[-1]), x0, r.policy, r.final_cost)

    def replan(self, plan: I2CPlan, x, steps: int = 1) -> I2CPlan:
        """Replan from the measured state ``x`` after ``steps`` applied steps of ``plan``.

        Parameters
        ----------
        plan : I2CPlan
        x : array_like, shape (dx,)
        steps : int

        Returns
        -------
        I2CPlan
        """
        return self.iterate(plan.shifted(steps, x, u_cov=self.u_cov), self.iterations)

    def iterate(self, plan: I2CPlan, iterations: int) -> I2CPlan:
        """``iterations`` EM iterations from the warm start ``plan`` (linearise, E-step, M-step).

        Parameters
        ----------
        plan : I2CPlan
        iterations : int

        Returns
        -------
        I2CPlan
        """
        iterations = integer_option(iterations, "I2CPlanner.iterate: iterations")
        env = self.env
        priors, alpha = plan.priors, plan.alpha
        x_lin, u_lin, x_obs = plan.x_lin, plan.u_lin, plan.x_obs
        step = None
        for it in range(iterations):
            if it:
                priors, alpha = update_priors(step), update_alpha(step, alpha, delta_alpha=self.delta_alpha)
                x_lin, u_lin, x_obs = self._points(step, priors.x0_mean)
            dyn, cost = linearised_models(env, x_lin, u_lin, planning_noise(env), x_obs=x_obs)
            step = estep_chain(dyn, cost, priors, alpha, method=self.method)
        pol = controller(step.graph, step.posterior)
        pc = float(env.trajectory_cost(step.x_mean, step.u_mean))
        return self._next(step, alpha, priors.x0_mean, pol, pc)

    def _points(self, step: EStep, x0):
        if self.about == "filtered":  # f at the filtered means, the cost at the predicted ones (i2c_solve)
            x_lin = np.concatenate([step.filtered_mean, step.predicted_mean[-1:]])
            return x_lin, np.array(step.filtered_u_mean), np.concatenate([x0[None], step.predicted_mean])
        return np.array(step.x_mean), np.array(step.u_mean), None

    def _next(self, step: EStep, alpha: float, x0, policy, predicted) -> I2CPlan:
        """The plan of ``step`` with its M-step taken: the warm start of the next E-step."""
        x_lin, u_lin, x_obs = self._points(step, np.asarray(x0, float))
        return I2CPlan(priors=update_priors(step), alpha=update_alpha(step, alpha, delta_alpha=self.delta_alpha),
                       x_lin=frozen(x_lin), u_lin=frozen(u_lin), x_obs=None if x_obs is None else frozen(x_obs),
                       policy=policy, u_mean=step.u_mean, x_mean=step.x_mean, predicted_cost=float(predicted))


# --------------------------------------------------------------------------- iLQR
@dataclass(frozen=True, eq=False)
class ILQRPlan:
    """An iLQR plan: the controller ``u = K_t x + k_t`` about the nominal, and the regularisation to go on.

    Attributes
    ----------
    K : ndarray, shape (H, du, dx)
    k : ndarray, shape (H, du)
    xs : ndarray, shape (H + 1, dx)
        Nominal states.
    us : ndarray, shape (H, du)
        Nominal inputs (the planned inputs, ``"mean"`` mode).
    lmbda : float
        Levenberg-Marquardt regularisation after the last iteration.
    predicted_cost : float
    """

    K: np.ndarray
    k: np.ndarray
    xs: np.ndarray
    us: np.ndarray
    lmbda: float
    predicted_cost: float

    @property
    def u_mean(self) -> np.ndarray:
        """The planned inputs (the nominal), ``(H, du)``."""
        return self.us

    @property
    def horizon(self) -> int:
        """Number of planned steps ``H``."""
        return self.us.shape[0]


@dataclass(frozen=True, eq=False)
class ILQRPlanner:
    """iLQR-MPC: the offline iLQR plan and warm-started replans (see the module docstring).

    Parameters
    ----------
    env : i2c.envs.Env
        The planning model (its horizon is ``H``, its ``ilqr`` settings the defaults).
    iterations : int
        iLQR iterations per replan (default 1).
    offline_iterations : int, optional
        Iterations of the offline plan (default ``env.ilqr.iterations``).
    seed : int
        Seed of the offline plan's random initial inputs.
    """

    env: Env
    iterations: int = 1
    offline_iterations: int | None = None
    seed: int = 0
    name: str = field(default="ilqr-mpc", init=False)

    def __post_init__(self):
        if not isinstance(self.env, Env) or self.env.ilqr is None:
            raise ParameterError(f"ILQRPlanner: env must be an environment of i2c.envs with iLQR settings, "
                                 f"got {self.env!r}")
        object.__setattr__(self, "iterations", integer_option(self.iterations, "ILQRPlanner: iterations"))
        off = self.env.ilqr.iterations if self.offline_iterations is None else self.offline_iterations
        object.__setattr__(self, "offline_iterations", integer_option(off, "ILQRPlanner: offline_iterations"))

    @property
    def horizon(self) -> int:
        """The planning horizon ``H``."""
        return self.env.horizon

    def plan(self, x0=None, *, progress: bool = False) -> ILQRPlan:
        """The offline iLQR plan from ``x0`` (default ``env.x0``)."""
        from i2c.baselines.ilqr import ilqr

        x0 = None if x0 is None else _state(self.env, x0, "x0")
        return self._plan(ilqr(self.env, self.offline_iterations, seed=self.seed, progress=progress, x0=x0))

    def replan(self, plan: ILQRPlan, x, steps: int = 1) -> ILQRPlan:
        """``iterations`` iLQR iterations from the measured state ``x``, the nominal inputs shifted by ``steps``."""
        from i2c.baselines.ilqr import ilqr

        steps = _check_steps(steps, self.horizon)
        x0 = _state(self.env, x, "measured state")
        K, k = shift_steps(plan.K, steps), shift_steps(plan.k, steps)
        us = np.empty(plan.us.shape)
        x = x0
        f = self.env._f  # the unvalidated step (x0 and the gains are checked): iLQR's own forward pass uses it
        for t in range(us.shape[0]):  # the shifted controller in closed loop from x0: the nominal to improve
            us[t] = x @ K[t].T + k[t]
            x = f(x, us[t])
        st = dataclasses.replace(self.env.ilqr, lmbda_init=plan.lmbda)
        return self._plan(ilqr(self.env, self.iterations, progress=False, settings=st, us_init=us, x0=x0))

    @staticmethod
    def _plan(r) -> ILQRPlan:
        lm = r.info["lmbda"]  # empty only after zero iterations: then 1, the default start value
        return ILQRPlan(K=r.K, k=r.k, xs=r.xs, us=r.us, lmbda=float(lm[-1]) if len(lm) else 1.0,
                        predicted_cost=float(r.predicted_cost))


# --------------------------------------------------------------------------- the loop
@dataclass(frozen=True, eq=False)
class MPCEpisodes:
    """Closed-loop episodes of a receding-horizon controller on the noisy simulator.

    Attributes
    ----------
    planner : str
        ``"i2c-mpc"`` or ``"ilqr-mpc"``.
    xs : ndarray, shape (N, T + 1, dx)
        States, ``xs[:, 0] = env.x0``.
    us : ndarray, shape (N, T, du)
        Applied (commanded, unclipped) inputs.
    costs : ndarray, shape (N,)
        Closed-loop costs (:meth:`i2c.envs.Env.trajectory_cost`).
    plan_seconds : ndarray, shape (N, R)
        Wall time of each of the ``R`` replans of each episode (shift, linearisation, iterations, controller).
    first_plan : I2CPlan or ILQRPlan
        The offline plan every episode starts from.
    apply : {"feedback", "mean"}
    replan_every : int
    seed : int or None
        Seed of the process noise (:meth:`i2c.envs.Env.process_noise`; None when a Generator was given).
    """

    planner: str
    xs: np.ndarray
    us: np.ndarray
    costs: np.ndarray
    plan_seconds: np.ndarray
    first_plan: object = field(repr=False)
    apply: str = "feedback"
    replan_every: int = 1
    seed: int | None = 0

    @property
    def mean_cost(self) -> float:
        """Mean closed-loop cost over the episodes."""
        return float(np.mean(self.costs))

    @property
    def plan_ms_per_step(self) -> float:
        """Median wall time of a replan, in milliseconds (NaN without replans)."""
        return float(np.median(self.plan_seconds) * 1e3) if self.plan_seconds.size else float("nan")


def closed_loop(env, planner, *, episodes: int = 1, seed=0, apply: str = "feedback", replan_every: int = 1,
                first_plan=None, progress: bool = False) -> MPCEpisodes:
    """Run ``episodes`` noisy closed-loop episodes of receding-horizon control.

    Episode ``n`` starts at ``env.x0`` from the offline plan and, at every ``replan_every``-th step,
    replans from the simulated state (:meth:`planner.replan <I2CPlanner.replan>`); the simulator adds
    ``w[t, n]`` of :meth:`env.process_noise(T, episodes, seed) <i2c.envs.Env.process_noise>` after step
    ``t``, the noise :meth:`env.rollout(K, k, trials=episodes, seed=seed) <i2c.envs.Env.rollout>` adds:
    the same seed gives every controller the same noise.

    Parameters
    ----------
    env : i2c.envs.Env
        The simulator; an episode has ``T = env.horizon`` steps.
    planner : I2CPlanner or ILQRPlanner
    episodes : int
    seed : int or numpy.random.Generator
        Seed of the process noise.
    apply : {"feedback", "mean"}
        What is applied (see the module docstring).
    replan_every : int
        Steps between replans (``1 <= replan_every <= H``; ``>= T``: never, the offline plan's controller
        in closed loop).
    first_plan : I2CPlan or ILQRPlan, optional
        The offline plan (default ``planner.plan()``).
    progress : bool
        Progress bar over the episodes on stderr.

    Returns
    -------
    MPCEpisodes
    """
    if not isinstance(env, Env):
        raise ParameterError(f"closed_loop: env must be an environment of i2c.envs, got {type(env).__name__}")
    if not isinstance(planner, (I2CPlanner, ILQRPlanner)):
        raise ParameterError(f"closed_loop: planner must be an I2CPlanner or an ILQRPlanner, "
                             f"got {type(planner).__name__}")
    if planner.env.dim_x != env.dim_x or planner.env.dim_u != env.dim_u:
        raise DimensionError(f"closed_loop: the planner's model {planner.env!r} does not fit the simulator {env!r}")
    if apply not in APPLY:
        raise ParameterError(f"closed_loop: apply must be one of {APPLY}, got {apply!r}")
    episodes = integer_option(episodes, "closed_loop: episodes")
    replan_every = integer_option(replan_every, "closed_loop: replan_every")
    H, T, dx, du = planner.horizon, env.horizon, env.dim_x, env.dim_u
    if replan_every > H or (replan_every == H and T > H):
        raise ParameterError(f"closed_loop: replan_every must be below the planning horizon {H} (or equal to it "
                             f"when the episode is no longer), got {replan_every}")
    if T > H and replan_every >= T:
        raise ParameterError(f"closed_loop: an episode of {T} steps outlasts the plan of {H} without replans")
    plan0 = planner.plan() if first_plan is None else first_plan
    w = env.process_noise(T, episodes, seed)
    xs = np.empty((episodes, T + 1, dx))
    us = np.empty((episodes, T, du))
    n_replans = len(range(replan_every, T, replan_every))
    secs = np.empty((episodes, n_replans))
    with Progress(episodes, f"{planner.name} {env.name}", enabled=progress, unit="episodes") as bar:
        for n in range(episodes):
            plan, x, r = plan0, np.array(env.x0), 0
            xs[n, 0] = x
            for t in range(T):
                j = t % replan_every
                if t and j == 0:
                    tic = time.perf_counter()
                    plan = planner.replan(plan, x, replan_every)
                    secs[n, r] = time.perf_counter() - tic
                    r += 1
                u = x @ plan.K[j].T + plan.k[j] if apply == "feedback" else np.array(plan.u_mean[j])
                us[n, t] = u
                x = env.dynamics(x, u) + w[t, n]
                xs[n, t + 1] = x
            bar.update(n + 1, cost=float(env.trajectory_cost(xs[n], us[n])))
            if progress and not bar.tty and (n + 1) % max(1, episodes // 10) == 0 and n + 1 < episodes:
                # a log (no terminal) gets a line every tenth of the run
                ms = np.median(secs[: n + 1]) * 1e3 if n_replans else float("nan")
                print(f"{planner.name} {env.name}: {n + 1}/{episodes} episodes, mean cost "
                      f"{np.mean(env.trajectory_cost(xs[: n + 1], us[: n + 1])):.6g}, {ms:.1f} ms/replan",
                      file=sys.stderr, flush=True)
    return MPCEpisodes(planner=planner.name, xs=frozen(xs), us=frozen(us), costs=frozen(env.trajectory_cost(xs, us)),
                       plan_seconds=frozen(secs), first_plan=plan0, apply=apply, replan_every=replan_every,
                       seed=int(seed) if isinstance(seed, (int, np.integer)) else None)
