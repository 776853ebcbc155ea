"""Common machinery of the swing-up environments: settings records, the Env base, rollouts, drawing.

An environment is a discrete-time system ``x[t+1] = f(x[t], clip(u[t]))`` with a cost observation
``z = [phi(x); u]``, goal ``z_g = [phi(x_goal); 0]`` and weight ``Theta = blockdiag(Q, R)``; the cost of a step
is ``(z - z_g)' Theta (z - z_g)``. Subclasses give the one-step map ``_step(x, u, xp)`` (``u`` already clipped,
``xp`` the array namespace: numpy, or ``autograd.numpy`` when autograd traces it) and the feature map as a
table ``feature_spec`` of ``("x", i)``, ``("sin", i)``, ``("cos", i)`` entries.

The dynamics are complex-step safe (the input clip is written with ``where`` on the real part), so
:func:`fgraph.jacobians.jacobian` with ``method="complex"`` differentiates them exactly; :meth:`Env.jacobians` uses
exactly that internally (complex step, vectorised over any batch), and the feature Jacobian is analytic. Where
the input is clipped (also exactly at the bound), ``B = 0``, as autograd's ``clip`` gives.

Two variants of every task exist (see each module): ``"paper"`` reproduces the authors' CoRL 2019 code with its
slips, ``"corrected"`` is the physically right model. The stochastic simulator :meth:`Env.rollout` adds process
noise ``w[t]`` after each step: ``"paper"`` draws ``w = sigma_eta @ n`` with ``n ~ N(0, I)`` (the authors' code
uses ``sigV`` as a standard-deviation matrix, so the simulated covariance is ``sigma_eta @ sigma_eta'``), while
``"corrected"`` draws ``w ~ N(0, sigma_eta)`` (the field ``simulator_noise`` overrides the law). The planners always read ``sigma_eta`` as a covariance. The
initial state of a rollout is exactly ``x0`` (no sampling), as in the authors' evaluation.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from fgraph.validate import check_matrix, check_psd, check_vector
from fgraph.exceptions import DimensionError, ParameterError

from i2c.checks import check_weight, integer_option, number_option
from i2c.envs.arrays import array_namespace, complex_safe_clip, frozen, stack_last, traced
from i2c.envs.render import render_trajectory
from i2c.envs.settings import GPSSettings, I2CSettings, ILQRSettings
from fgraph.jacobians import linearize

# the settings and array helpers live in their own modules; they stay importable from here, where the
# environments' users import them
__all__ = [
    "NOISE_LAWS",
    "VARIANTS",
    "Env",
    "GPSSettings",
    "I2CSettings",
    "ILQRSettings",
    "Rollout",
    "complex_safe_clip",
    "stack_last",
]

#: The model variants every environment offers.
VARIANTS = ("paper", "corrected")

#: Laws of the simulator's process noise (see :class:`Env`).
NOISE_LAWS = ("std_matrix", "covariance")


@dataclass(frozen=True, eq=False)
class Rollout:
    """Trajectories of a simulated controller.

    Attributes
    ----------
    xs : ndarray, shape (N, H+1, dx)
        States, ``xs[:, 0] = x0``.
    us : ndarray, shape (N, H, du)
        Commanded inputs ``K_t x_t + k_t`` (before the dynamics clip them; the cost uses these).
    costs : ndarray, shape (N,)
        Trajectory costs (:meth:`Env.trajectory_cost`, terminal step with ``u = 0``).
    """

    xs: np.ndarray
    us: np.ndarray
    costs: np.ndarray


@dataclass(frozen=True, eq=False)
class Env:
    """A swing-up task: dynamics, cost observation, settings and a seeded simulator.

    Build one with :func:`i2c.envs.make`; fields can be changed with ``make(name, variant, **changes)``
    or :func:`dataclasses.replace` (validated again).

    Attributes
    ----------
    name : str
        ``"pendulum"``, ``"cartpole"``, ``"double_cartpole"`` (or a user's name).
    variant : {"paper", "corrected"}
        Model variant (see the module docstrings).
    dt : float
        Time step in seconds.
    horizon : int
        ``H``, the number of inputs; trajectories have ``H + 1`` states.
    x0 : ndarray, shape (dx,)
        Initial state.
    sigma_x0 : ndarray, shape (dx, dx)
        Initial state covariance of the planners.
    sigma_eta : ndarray, shape (dx, dx)
        Process-noise covariance of the planners (``sigV`` of the authors' code).
    u_low, u_high : ndarray, shape (du,)
        Input limits, applied by clipping inside the dynamics.
    Q : ndarray, shape (d_phi, d_phi)
        Feature cost weight (also the terminal weight).
    R : ndarray, shape (du, du)
        Input cost weight.
    i2c, ilqr, gps : I2CSettings, ILQRSettings, GPSSettings
        Algorithm settings of the paper's runs.
    params : record
        Physical constants of the task.
    x_goal : ndarray, shape (dx,), optional
        Goal state (default 0, upright); ``z_goal = [phi(x_goal); 0]``.
    simulator_noise : {"std_matrix", "covariance"}, optional
        Law of the simulator's process noise: ``"std_matrix"`` draws ``sigma_eta @ n`` (the authors' code),
        ``"covariance"`` draws ``N(0, sigma_eta)``. Default: ``"std_matrix"`` for the ``"paper"`` variant,
        ``"covariance"`` for ``"corrected"``. Override it to separate the noise law from the dynamics.
    """

    name: str
    variant: str
    dt: float
    horizon: int
    x0: np.ndarray
    sigma_x0: np.ndarray
    sigma_eta: np.ndarray
    u_low: np.ndarray
    u_high: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    i2c: I2CSettings | None = None
    ilqr: ILQRSettings | None = None
    gps: GPSSettings | None = None
    params: Any = None
    x_goal: np.ndarray | None = None
    simulator_noise: str | None = None

    #: Feature map: ("x", i) -> x_i, ("sin", i) -> sin x_i, ("cos", i) -> cos x_i.
    feature_spec: ClassVar[tuple] = ()
    state_names: ClassVar[tuple] = ()
    input_names: ClassVar[tuple] = ("u",)
    feature_names: ClassVar[tuple] = ()

    _noise_root: np.ndarray = field(init=False, repr=False)
    _E_const: np.ndarray = field(init=False, repr=False)

    # ------------------------------------------------------------------ construction
    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)
        if self.variant not in VARIANTS:
            raise ParameterError(
                f"env {self.name!r}: variant must be one of {VARIANTS}, got {self.variant!r}"
            )
        set_("dt", number_option(self.dt, f"env {self.name!r}: dt"))
        set_("horizon", integer_option(self.horizon, f"env {self.name!r}: horizon"))
        x0 = check_vector(self.x0, f"env {self.name!r}: x0")
        if x0.ndim != 1:
            raise DimensionError(f"env {self.name!r}: x0 must be a vector, got shape {x0.shape}")
        dx = x0.shape[0]
        set_("x0", frozen(x0))
        for k in ("sigma_x0", "sigma_eta"):
            set_(k, frozen(check_psd(getattr(self, k), f"env {self.name!r}: {k}", dx)))
        lo = check_vector(self.u_low, f"env {self.name!r}: u_low")
        hi = check_vector(self.u_high, f"env {self.name!r}: u_high", lo.shape[-1])
        if np.any(lo >= hi):
            raise ParameterError(f"env {self.name!r}: need u_low < u_high, got {lo} and {hi}")
        set_("u_low", frozen(lo))
        set_("u_high", frozen(hi))
        du = lo.shape[0]
        if self.feature_spec:
            for kind, i in self.feature_spec:
                if kind not in ("x", "sin", "cos") or not 0 <= i < dx:
                    raise ParameterError(f"env {self.name!r}: bad feature_spec entry {(kind, i)!r}")
        dphi = len(self.feature_spec)
        # definiteness of R by the engine's rule (i2c.checks): an ill-conditioned R is definite
        set_("Q", frozen(check_weight(self.Q, f"env {self.name!r}: Q", dphi)))
        set_("R", frozen(check_weight(self.R, f"env {self.name!r}: R", du, definite=True)))
        xg = (
            np.zeros(dx)
            if self.x_goal is None
            else check_vector(self.x_goal, f"env {self.name!r}: x_goal", dx)
        )
        set_("x_goal", frozen(xg))
        law = self.simulator_noise or ("std_matrix" if self.variant == "paper" else "covariance")
        if law not in NOISE_LAWS:
            raise ParameterError(
                f"env {self.name!r}: simulator_noise must be one of {NOISE_LAWS}, got {law!r}"
            )
        set_("simulator_noise", law)
        if law == "std_matrix":  # simulator: w = sigV @ n (sigV read as a standard-deviation matrix)
            root = self.sigma_eta
        else:  # w ~ N(0, sigma_eta)
            w, V = np.linalg.eigh(self.sigma_eta)
            root = V * np.sqrt(np.clip(w, 0.0, None))
        set_("_noise_root", frozen(root))
        E = np.zeros((dphi, dx))
        for r, (kind, i) in enumerate(self.feature_spec):
            if kind == "x":
                E[r, i] = 1.0
        set_("_E_const", frozen(E))

    # ------------------------------------------------------------------ sizes and cost records
    @property
    def dim_x(self) -> int:
        """State dimension ``dx``."""
        return self.x0.shape[0]

    @property
    def dim_u(self) -> int:
        """Input dimension ``du``."""
        return self.u_low.shape[0]

    @property
    def dim_phi(self) -> int:
        """Feature dimension ``d_phi``."""
        return len(self.feature_spec)

    @property
    def dim_z(self) -> int:
        """Cost-observation dimension ``dz = d_phi + du``."""
        return self.dim_phi + self.dim_u

    @property
    def simulator_cov(self) -> np.ndarray:
        """Covariance of the process noise the simulator adds (:meth:`rollout`), shape (dx, dx).

        ``sigma_eta @ sigma_eta'`` under the ``"std_matrix"`` law (the authors' code: on the paper's pendulum
        ``diag(1e-24, 1e-6)``, where the planners read ``sigma_eta = diag(1e-12, 1e-3)``), ``sigma_eta``
        itself under ``"covariance"``.
        """
        if self.simulator_noise == "covariance":
            return self.sigma_eta
        return frozen(self.sigma_eta @ self.sigma_eta.T)

    @property
    def H(self) -> int:
        """The horizon (alias of :attr:`horizon`)."""
        return self.horizon

    @property
    def Theta(self) -> np.ndarray:
        """Cost weight ``blockdiag(Q, R)``, shape (dz, dz)."""
        dphi, du = self.dim_phi, self.dim_u
        T = np.zeros((dphi + du, dphi + du))
        T[:dphi, :dphi] = self.Q
        T[dphi:, dphi:] = self.R
        return T

    @property
    def z_goal(self) -> np.ndarray:
        """Goal observation ``[phi(x_goal); 0]``, shape (dz,)."""
        return np.concatenate([self.features(self.x_goal), np.zeros(self.dim_u)])

    @property
    def phi_goal(self) -> np.ndarray:
        """Goal features ``phi(x_goal)``, shape (d_phi,)."""
        return self.features(self.x_goal)

    # ------------------------------------------------------------------ validation helpers
    def _arg(self, a, dim, what):
        if traced(a):
            return a
        arr = np.asarray(a)
        if arr.dtype.kind not in "fciub":
            raise ParameterError(f"env {self.name!r}: {what} must be numeric, got dtype {arr.dtype}")
        if arr.ndim == 0:
            arr = arr[None]
        if arr.shape[-1] != dim:
            raise DimensionError(f"env {self.name!r}: {what} must have shape (..., {dim}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ParameterError(f"env {self.name!r}: {what} contains NaN or inf")
        return arr if arr.dtype.kind in "fc" else arr.astype(float)

    def _xu(self, x, u):
        x = self._arg(x, self.dim_x, "x")
        u = self._arg(u, self.dim_u, "u")
        if not (traced(x) or traced(u)):
            try:
                np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
            except ValueError:
                raise DimensionError(
                    f"env {self.name!r}: batch shapes of x {x.shape} and u {u.shape} do not broadcast"
                ) from None
        return x, u

    # ------------------------------------------------------------------ dynamics
    def _step(self, x, u, xp):  # pragma: no cover - abstract
        raise NotImplementedError

    def _f(self, x, u):
        xp = array_namespace(x, u)
        return self._step(x, complex_safe_clip(u, self.u_low, self.u_high, xp), xp)

    def dynamics(self, x, u):
        """One step ``x' = f(x, clip(u))``, batched.

        Parameters
        ----------
        x : array_like, shape (..., dx)
            States (real, or complex for the complex step).
        u : array_like, shape (..., du)
            Inputs, clipped to ``[u_low, u_high]`` inside.

        Returns
        -------
        ndarray, shape (..., dx)
        """
        x, u = self._xu(x, u)
        return self._f(x, u)

    def linearize(self, x, u):
        """Affine model ``f(x, u) ~ A x + B u + a`` about ``(x, u)``, by complex step.

        Parameters
        ----------
        x : array_like, shape (..., dx)
        u : array_like, shape (..., du)

        Returns
        -------
        A : ndarray, shape (..., dx, dx)
        B : ndarray, shape (..., dx, du)
            Zero where ``u`` is clipped.
        a : ndarray, shape (..., dx)
        """
        x, u = self._xu(x, u)
        return linearize(self._f, np.real(x), np.real(u), method="complex")

    def jacobians(self, x, u):
        """Dynamics Jacobians ``(A, B)`` at ``(x, u)``, by complex step.

        Exact to machine precision; ``B = 0`` where ``u`` is clipped (as autograd gives).

        Parameters
        ----------
        x : array_like, shape (..., dx)
        u : array_like, shape (..., du)

        Returns
        -------
        A : ndarray, shape (..., dx, dx)
        B : ndarray, shape (..., dx, du)
        """
        A, B, _ = self.linearize(x, u)
        return A, B

    # ------------------------------------------------------------------ features, observation, cost
    def _phi(self, x, xp):
        cols = []
        for kind, i in self.feature_spec:
            xi = x[..., i]
            cols.append(xi if kind == "x" else (xp.sin(xi) if kind == "sin" else xp.cos(xi)))
        return stack_last(xp, cols)

    def features(self, x):
        """Features ``phi(x)``, shape (..., d_phi)."""
        x = self._arg(x, self.dim_x, "x")
        return self._phi(x, array_namespace(x))

    def feature_jacobian(self, x):
        """Analytic Jacobian of the features, shape (..., d_phi, dx)."""
        x = np.real(self._arg(x, self.dim_x, "x"))
        J = np.broadcast_to(self._E_const, x.shape[:-1] + self._E_const.shape).copy()
        for r, (kind, i) in enumerate(self.feature_spec):
            if kind == "sin":
                J[..., r, i] = np.cos(x[..., i])
            elif kind == "cos":
                J[..., r, i] = -np.sin(x[..., i])
        return J

    def observe(self, x, u):
        """Cost observation ``z = [phi(x); u]`` (``u`` unclipped), shape (..., dz)."""
        x, u = self._xu(x, u)
        xp = array_namespace(x, u)
        phi = self._phi(x, xp)
        batch = np.broadcast_shapes(np.shape(phi)[:-1], np.shape(u)[:-1])
        return xp.concatenate(
            [xp.broadcast_to(phi, batch + (self.dim_phi,)), xp.broadcast_to(u, batch + (self.dim_u,))],
            axis=-1,
        )

    def observe_jacobians(self, x, u):
        """Observation Jacobians ``E = dz/dx`` (..., dz, dx) and ``F = dz/du`` (..., dz, du)."""
        x, u = self._xu(x, u)
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        dx, du, dphi = self.dim_x, self.dim_u, self.dim_phi
        E = np.zeros(batch + (dphi + du, dx))
        E[..., :dphi, :] = self.feature_jacobian(x)
        F = np.zeros(batch + (dphi + du, du))
        F[..., dphi:, :] = np.eye(du)
        return E, F

    def cost(self, x, u):
        """Step cost ``(z - z_g)' Theta (z - z_g)``, shape (...)."""
        x, u = self._xu(x, u)
        return self._cost(x, u)

    def _cost(self, x, u):
        dphi = self.phi_goal
        ex = self._phi(x, array_namespace(x)) - dphi
        cx = np.einsum("...i,ij,...j->...", ex, self.Q, ex)
        cu = np.einsum("...i,ij,...j->...", u, self.R, u)
        return cx + cu

    def trajectory_cost(self, xs, us):
        """Cost of trajectories, terminal step with ``u = 0``.

        Parameters
        ----------
        xs : array_like, shape (..., T+1, dx)
        us : array_like, shape (..., T, du)

        Returns
        -------
        ndarray, shape (...)
            ``sum_{t<T} cost(x_t, u_t) + cost(x_T, 0)``.
        """
        xs = self._arg(xs, self.dim_x, "xs")
        us = self._arg(us, self.dim_u, "us")
        if xs.ndim < 2 or us.ndim < 2 or xs.shape[-2] != us.shape[-2] + 1:
            raise DimensionError(
                f"env {self.name!r}: trajectory_cost needs xs (..., T+1, dx) and us (..., T, du), "
                f"got {xs.shape} and {us.shape}"
            )
        running = self._cost(xs[..., :-1, :], us).sum(axis=-1)
        return running + self._cost(xs[..., -1, :], np.zeros(self.dim_u))

    # ------------------------------------------------------------------ simulation
    def rollout(self, K, k, *, trials: int = 1, seed=0, noise: bool = True, x0=None) -> Rollout:
        """Simulate ``u_t = K_t x_t + k_t`` on the stochastic system, vectorised over trials.

        Parameters
        ----------
        K : array_like, shape (T, du, dx)
            Feedback gains (``T`` is usually the horizon).
        k : array_like, shape (T, du)
            Feedforward terms.
        trials : int
            Number of independent trials ``N``.
        seed : int or numpy.random.Generator
            Seed of the process noise (``numpy.random.default_rng``).
        noise : bool
            Add process noise (the variant's law, see the module docstring); without it all trials agree.
        x0 : array_like, shape (dx,), optional
            Initial state (default :attr:`x0`); it is not sampled.

        Returns
        -------
        Rollout
            ``xs (N, T+1, dx)``, ``us (N, T, du)`` (commanded, unclipped), ``costs (N,)``.
        """
        dx, du = self.dim_x, self.dim_u
        K = check_matrix(K, f"env {self.name!r}: K")
        k = check_vector(k, f"env {self.name!r}: k", du)
        if K.ndim != 3 or K.shape[1:] != (du, dx) or k.ndim != 2 or k.shape[0] != K.shape[0]:
            raise DimensionError(
                f"env {self.name!r}: rollout needs K (T, {du}, {dx}) and k (T, {du}), got {K.shape} and {k.shape}"
            )
        trials = integer_option(trials, f"env {self.name!r}: trials")
        T = K.shape[0]
        x = np.broadcast_to(self.x0 if x0 is None else check_vector(x0, "x0", dx), (trials, dx)).copy()
        xs = np.empty((trials, T + 1, dx))
        us = np.empty((trials, T, du))
        xs[:, 0] = x
        if noise:
            w = self.process_noise(T, trials, seed)
        for t in range(T):
            u = x @ K[t].T + k[t]
            us[:, t] = u
            x = self._f(x, u)
            if noise:
                x = x + w[t]
            xs[:, t + 1] = x
        return Rollout(xs=xs, us=us, costs=self.trajectory_cost(xs, us))

    def process_noise(self, steps: int, trials: int = 1, seed=0) -> np.ndarray:
        """The simulator's process noise ``w[t]`` of :meth:`rollout` (the variant's law), seeded.

        A closed-loop simulation that adds ``w[t, n]`` after step ``t`` of trial ``n`` sees the noise that
        :meth:`rollout` with the same ``trials`` and ``seed`` adds.

        Parameters
        ----------
        steps : int
            Number of steps ``T``.
        trials : int
            Number of trials ``N``.
        seed : int or numpy.random.Generator

        Returns
        -------
        ndarray, shape (T, N, dx)
        """
        steps = integer_option(steps, f"env {self.name!r}: steps")
        trials = integer_option(trials, f"env {self.name!r}: trials")
        rng = np.random.default_rng(seed)
        return rng.standard_normal((steps, trials, self.dim_x)) @ self._noise_root.T

    def open_loop(self, us, x0=None) -> np.ndarray:
        """Noiseless rollout of an input sequence.

        Parameters
        ----------
        us : array_like, shape (..., T, du)
            Inputs (clipped inside the dynamics).
        x0 : array_like, shape (..., dx), optional
            Initial state(s), default :attr:`x0`.

        Returns
        -------
        xs : ndarray, shape (..., T+1, dx)
        """
        us = self._arg(us, self.dim_u, "us")
        if us.ndim < 2:
            raise DimensionError(f"env {self.name!r}: open_loop needs us (..., T, du), got {us.shape}")
        x = self.x0 if x0 is None else self._arg(x0, self.dim_x, "x0")
        batch = np.broadcast_shapes(us.shape[:-2], x.shape[:-1])
        x = np.broadcast_to(x, batch + (self.dim_x,))
        T = us.shape[-2]
        xs = np.empty(batch + (T + 1, self.dim_x))
        xs[..., 0, :] = x
        for t in range(T):
            x = self._f(x, us[..., t, :])
            xs[..., t + 1, :] = x
        return xs

    # ------------------------------------------------------------------ drawing
    def _geometry(self, x):
        """``(cart_position or None, points (k, 2))`` of the links for a sketch frame; None: no sketch."""
        return

    def render(self, xs, us=None, path="out/trajectory.png", title=None, frames: int = 6) -> Path:
        """Save a figure of a trajectory: states and input over time, plus sketch frames.

        Parameters
        ----------
        xs : array_like, shape (T+1, dx) or (N, T+1, dx)
            States; several trials are drawn faintly, the first one solid.
        us : array_like, shape (T, du) or (N, T, du), optional
            Inputs.
        path : str or Path
            Output image (directories are created).
        title : str, optional
            Figure title (default: name and variant).
        frames : int
            Number of sketch frames of the system (0 for none).

        Returns
        -------
        Path
            The file written.
        """
        return render_trajectory(self, xs, us, path=path, title=title, frames=frames)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(name={self.name!r}, variant={self.variant!r}, dx={self.dim_x}, "
            f"du={self.dim_u}, dz={self.dim_z}, dt={self.dt}, horizon={self.horizon})"
        )

    def replace(self, **changes) -> Env:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)
