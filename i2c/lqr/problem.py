"""The LQR problem record and the cost as a pseudo-observation (Watson et al. 2019, Appendix A and eq. 3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgraph.validate import check_matrix, check_vector
from fgraph.exceptions import DimensionError, ParameterError
from fgraph.chain import affine_recurrence

from i2c.checks import check_weight, frozen, same_at_every_step, step_matrices, step_psd, step_vectors

__all__ = ["CostObservation", "LQRProblem"]


def _rollout(A, B, a, x0, K, k) -> tuple[np.ndarray, np.ndarray]:
    """States ``(T + 1, ..., n)`` and inputs ``(T, ..., m)`` of ``x[t+1] = A x + B u + a`` under
    ``u = K x + k`` (all arrays time-first, any batch axes after it): the closed-loop recurrence
    ``x[t+1] = (A + B K) x + (B k + a)`` for all steps at once."""
    xs = affine_recurrence(A + B @ K, (B @ k[..., None])[..., 0] + a, x0)
    us = (K @ xs[:-1, ..., None])[..., 0] + k
    return xs, us


def _trajectory_cost(dx, du, Q, Qf, R) -> np.ndarray:
    """``sum_t dx_t' Q_t dx_t + dx_T' Qf dx_T + sum_t du_t' R_t du_t`` for deviations ``dx (..., T + 1, n)``
    and ``du (..., T, m)`` from the goals, any leading batch axes (one per problem)."""
    last = dx[..., -1, :]
    return (_quad_sum(dx[..., :-1, :], Q) + np.einsum("...i,...ij,...j->...", last, Qf, last)
            + _quad_sum(du, R))


def _quad_sum(d: np.ndarray, W: np.ndarray) -> np.ndarray:
    """``sum_t d_t' W_t d_t`` over the step axis (the last but one of ``d``), for any leading batch axes."""
    return np.einsum("...ti,...tij,...tj->...", d, W, d)


# --------------------------------------------------------------------------- the problem
@dataclass(frozen=True, eq=False)
class LQRProblem:
    """A finite-horizon linear-quadratic regulator problem.

    Every per-step parameter may be given once (constant) or once per step; the record stores the
    per-step arrays (read-only).

    Parameters
    ----------
    A : array_like, shape (n, n) or (T, n, n)
        Dynamics ``x[t+1] = A_t x[t] + B_t u[t] + a_t``.
    B : array_like, shape (n, m) or (T, n, m)
    Q : array_like, shape (n, n) or (T, n, n)
        State cost weights (positive semidefinite).
    R : array_like, shape (m, m) or (T, m, m)
        Input cost weights (positive definite).
    x0 : array_like, shape (n,)
        Initial state.
    horizon : int
        Number of steps ``T`` (inputs ``u_0 .. u_{T-1}``, states ``x_0 .. x_T``).
    a : array_like, shape (n,) or (T, n), optional
        Affine term of the dynamics (default zero).
    Qf : array_like, shape (n, n), optional
        Terminal weight (default ``Q`` of the last step).
    x_goal : array_like, shape (n,) or (T + 1, n), optional
        State goals (default zero); the last one is the terminal goal.
    u_goal : array_like, shape (m,) or (T, m), optional
        Input goals (default zero).

    Attributes
    ----------
    n, m : int
        State and input dimensions.

    Raises
    ------
    DimensionError
        When shapes do not fit together.
    ParameterError
        For NaN/inf, an indefinite ``Q``/``Qf``, a ``R`` that is not positive definite (singular within
        round-off of its largest eigenvalue, as the engine's nodes decide it: an ill-conditioned ``R`` is
        fine), weights too large to symmetrise in double precision, or a horizon that is not a positive
        integer.
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    x0: np.ndarray
    horizon: int
    a: np.ndarray | None = None
    Qf: np.ndarray | None = None
    x_goal: np.ndarray | None = None
    u_goal: np.ndarray | None = None

    def __post_init__(self):
        T = self.horizon
        if isinstance(T, bool) or not isinstance(T, (int, np.integer)) or T < 1:
            raise ParameterError(f"horizon must be a positive integer, got {T!r}")
        T = int(T)
        A = step_matrices(self.A, T, "dynamics matrix A")
        n = A.shape[1]
        if A.shape[2] != n:
            raise DimensionError(f"dynamics matrix A must be square, got shape {A.shape[1:]}")
        B = step_matrices(self.B, T, "input matrix B", rows=n)
        m = B.shape[2]
        Q = step_psd(self.Q, T, "state cost weight Q", n)
        R = step_psd(self.R, T, "input cost weight R", m, definite=True)
        Qf = Q[-1] if self.Qf is None else check_weight(self.Qf, "terminal weight Qf", n)
        if Qf.ndim != 2:
            raise DimensionError(f"terminal weight Qf: expected shape ({n}, {n}), got {Qf.shape}")
        x0 = check_vector(self.x0, "initial state x0", n)
        if x0.ndim != 1:
            raise DimensionError(f"initial state x0: expected shape ({n},), got {x0.shape}")
        a = np.zeros((T, n)) if self.a is None else step_vectors(self.a, T, "affine term a", n)
        xg = np.zeros((T + 1, n)) if self.x_goal is None else step_vectors(self.x_goal, T + 1, "state goal x_goal", n)
        ug = np.zeros((T, m)) if self.u_goal is None else step_vectors(self.u_goal, T, "input goal u_goal", m)
        for name, val in (("A", A), ("B", B), ("Q", Q), ("R", R), ("x0", x0), ("a", a), ("Qf", Qf),
                          ("x_goal", xg), ("u_goal", ug)):
            object.__setattr__(self, name, frozen(val))
        object.__setattr__(self, "horizon", T)
        # the largest cost weight: the builders check that alpha times it is a finite precision
        object.__setattr__(self, "_weight_scale", max(float(np.abs(w).max(initial=0.0)) for w in (Q, R, Qf)))
        # the per-step parameters that do not change over the T steps, found once (the arrays are read-only):
        # a chain built from the problem keeps them once instead of per step
        object.__setattr__(self, "_constant", frozenset(
            name for name in ("A", "B", "Q", "R", "a", "x_goal", "u_goal")
            if same_at_every_step(getattr(self, name)[:T])))

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[1]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.B.shape[2]

    def step(self, t: int, x, u) -> np.ndarray:
        """``A_t x + B_t u + a_t``, shape ``(..., n)``."""
        x = np.asarray(x, float)
        u = np.asarray(u, float)
        return x @ self.A[t].T + u @ self.B[t].T + self.a[t]

    def simulate(self, us, x0=None) -> np.ndarray:
        """States ``(T + 1, n)`` under the open-loop inputs ``us`` ``(T, m)``."""
        us = np.asarray(us, float)
        if us.shape != (self.horizon, self.m):
            raise DimensionError(f"inputs: expected shape ({self.horizon}, {self.m}), got {us.shape}")
        xs = np.empty((self.horizon + 1, self.n))
        xs[0] = self.x0 if x0 is None else check_vector(x0, "initial state", self.n)
        for t in range(self.horizon):
            xs[t + 1] = self.step(t, xs[t], us[t])
        return xs

    def closed_loop(self, K, k, x0=None) -> tuple[np.ndarray, np.ndarray]:
        """States ``(T + 1, n)`` and inputs ``(T, m)`` under the controller ``u_t = K_t x_t + k_t``."""
        K = np.asarray(K, float)
        k = np.asarray(k, float)
        if K.shape != (self.horizon, self.m, self.n) or k.shape != (self.horizon, self.m):
            raise DimensionError(f"controller: expected K ({self.horizon}, {self.m}, {self.n}) and "
                                 f"k ({self.horizon}, {self.m}), got {K.shape} and {k.shape}")
        x0 = self.x0 if x0 is None else check_vector(x0, "initial state", self.n)
        return _rollout(self.A, self.B, self.a, x0, K, k)

    def cost(self, xs, us) -> float:
        """The cost of a trajectory, terminal step included.

        Parameters
        ----------
        xs : array_like, shape (T + 1, n)
        us : array_like, shape (T, m)
        """
        xs = np.asarray(xs, float)
        us = np.asarray(us, float)
        if xs.shape != (self.horizon + 1, self.n) or us.shape != (self.horizon, self.m):
            raise DimensionError(f"trajectory: expected xs ({self.horizon + 1}, {self.n}) and us "
                                 f"({self.horizon}, {self.m}), got {xs.shape} and {us.shape}")
        return float(_trajectory_cost(xs - self.x_goal, us - self.u_goal, self.Q, self.Qf, self.R))

    def cost_observation(self) -> CostObservation:
        """The same costs as a :class:`CostObservation` ``z = [x; u]`` (Watson et al. 2019, eq. 3)."""
        return CostObservation.from_lqr(self)


# --------------------------------------------------------------------------- the cost observation
@dataclass(frozen=True, eq=False)
class CostObservation:
    """The cost as a pseudo-observation ``z_t = E_t x_t + F_t u_t + e_t`` (Watson et al. 2019, eq. 3).

    The cost of step ``t`` is ``(z_t - E_t x_t - F_t u_t - e_t)' Theta_t (...)`` where ``z_t`` is the
    desired value; the terminal cost is ``(z_f - E_f x_T - e_f)' Theta_f (...)``. For LQR,
    ``z = [xg; ug]``, ``E = [I; 0]``, ``F = [0; I]``, ``e = 0`` and ``Theta = blockdiag(Q, R)``.

    Parameters
    ----------
    E : array_like, shape (d, n) or (T, d, n)
    F : array_like, shape (d, m) or (T, d, m)
    Theta : array_like, shape (d, d) or (T, d, d)
        Cost weights (positive semidefinite).
    z : array_like, shape (d,) or (T, d)
        The desired ("observed") values.
    horizon : int
    e : array_like, shape (d,) or (T, d), optional
        Offsets (default zero); a linearised nonlinear observation puts its offset here.
    E_f : array_like, shape (d_f, n), optional
        Terminal observation matrix (default: no terminal cost, a zero-row observation).
    Theta_f : array_like, shape (d_f, d_f), optional
    z_f, e_f : array_like, shape (d_f,), optional
    """

    E: np.ndarray
    F: np.ndarray
    Theta: np.ndarray
    z: np.ndarray
    horizon: int
    e: np.ndarray | None = None
    E_f: np.ndarray | None = None
    Theta_f: np.ndarray | None = None
    z_f: np.ndarray | None = None
    e_f: np.ndarray | None = None

    def __post_init__(self):
        T = self.horizon
        if isinstance(T, bool) or not isinstance(T, (int, np.integer)) or T < 1:
            raise ParameterError(f"horizon must be a positive integer, got {T!r}")
        T = int(T)
        E = step_matrices(self.E, T, "cost observation matrix E")
        d, n = E.shape[1:]
        F = step_matrices(self.F, T, "cost observation matrix F", rows=d)
        Theta = step_psd(self.Theta, T, "cost weight Theta", d)
        z = step_vectors(self.z, T, "desired observation z", d)
        e = np.zeros((T, d)) if self.e is None else step_vectors(self.e, T, "cost observation offset e", d)
        if self.E_f is None:
            if any(v is not None for v in (self.Theta_f, self.z_f, self.e_f)):
                raise ParameterError("terminal cost: give E_f with Theta_f, z_f and e_f")
            E_f, Theta_f, z_f, e_f = np.zeros((0, n)), np.zeros((0, 0)), np.zeros(0), np.zeros(0)
        else:
            E_f = check_matrix(self.E_f, "terminal observation matrix E_f", cols=n)
            if E_f.ndim != 2:
                raise DimensionError(f"terminal observation matrix E_f: expected shape (d_f, {n}), got {E_f.shape}")
            df = E_f.shape[0]
            if self.Theta_f is None:
                raise ParameterError("terminal cost: E_f needs the weight Theta_f")
            Theta_f = check_weight(self.Theta_f, "terminal cost weight Theta_f", df)
            z_f = np.zeros(df) if self.z_f is None else check_vector(self.z_f, "terminal desired value z_f", df)
            e_f = np.zeros(df) if self.e_f is None else check_vector(self.e_f, "terminal offset e_f", df)
            if Theta_f.ndim != 2 or z_f.ndim != 1 or e_f.ndim != 1:
                raise DimensionError("terminal cost: Theta_f, z_f and e_f must not have a time axis")
        for name, val in (("E", E), ("F", F), ("Theta", Theta), ("z", z), ("e", e), ("E_f", E_f),
                          ("Theta_f", Theta_f), ("z_f", z_f), ("e_f", e_f)):
            object.__setattr__(self, name, frozen(val))
        object.__setattr__(self, "horizon", T)

    @classmethod
    def from_lqr(cls, problem: LQRProblem) -> CostObservation:
        """The LQR costs as ``z = [x; u]`` with ``Theta = blockdiag(Q, R)`` and terminal ``(I, Qf)``."""
        n, m, T = problem.n, problem.m, problem.horizon
        E = np.vstack([np.eye(n), np.zeros((m, n))])
        F = np.vstack([np.zeros((n, m)), np.eye(m)])
        Theta = np.zeros((T, n + m, n + m))
        Theta[:, :n, :n] = problem.Q
        Theta[:, n:, n:] = problem.R
        z = np.concatenate([problem.x_goal[:-1], problem.u_goal], axis=1)
        return cls(E=E, F=F, Theta=Theta, z=z, horizon=T, E_f=np.eye(n), Theta_f=problem.Qf,
                   z_f=problem.x_goal[-1])

    @property
    def dim(self) -> int:
        """Dimension ``d`` of the running observation."""
        return self.E.shape[1]

    @property
    def separable(self) -> bool:
        """True when the cost has no state-input cross term (``E_t' Theta_t F_t = 0`` for every step)."""
        cross = np.einsum("tdi,tde,tej->tij", self.E, self.Theta, self.F)
        scale = max(float(np.max(np.abs(self.Theta))), 1e-300)
        return bool(np.all(np.abs(cross) <= 1e-12 * scale))

    def residuals(self, xs, us) -> tuple[np.ndarray, np.ndarray]:
        """``z_t - E_t x_t - F_t u_t - e_t`` ``(T, d)`` and the terminal residual ``(d_f,)``."""
        xs = np.asarray(xs, float)
        us = np.asarray(us, float)
        T = self.horizon
        if xs.shape != (T + 1, self.E.shape[2]) or us.shape != (T, self.F.shape[2]):
            raise DimensionError(f"trajectory: expected xs ({T + 1}, {self.E.shape[2]}) and us "
                                 f"({T}, {self.F.shape[2]}), got {xs.shape} and {us.shape}")
        r = self.z - np.einsum("tdi,ti->td", self.E, xs[:-1]) - np.einsum("tdj,tj->td", self.F, us) - self.e
        rf = self.z_f - self.E_f @ xs[-1] - self.e_f
        return r, rf

    def cost(self, xs, us) -> float:
        """The cost of a trajectory ``xs (T + 1, n)``, ``us (T, m)``, terminal step included."""
        r, rf = self.residuals(xs, us)
        return float(_quad_sum(r, self.Theta)) + float(rf @ self.Theta_f @ rf)

