"""Finite-horizon LQR as message passing on a factor graph.

The problem (seed paper, Appendix A)::

    minimise   sum_{t<T} (x_t - xg_t)' Q_t (x_t - xg_t) + (u_t - ug_t)' R_t (u_t - ug_t)
               + (x_T - xg_T)' Qf (x_T - xg_T)
    subject to x_{t+1} = A_t x_t + B_t u_t + a_t,   x_0 given.

As a factor graph (:func:`lqr_graph`) the dynamics are a chain of deterministic nodes and every cost term is
a Gaussian pseudo-observation: ``exp(-alpha (x - xg)' Q (x - xg) / 2)`` is the likelihood of observing the
goal ``xg`` with noise precision ``alpha Q`` (given with ``precision=``, since ``Q`` may be singular). The
inputs have vague (zero-precision) priors and ``x_0`` is clamped. Then

* the **backward messages are the Riccati recursion** (seed Table 1, Section B.5): the backward message on
  ``x_t`` is ``exp(-alpha (x' P_t x + 2 p_t' x) / 2)``, so its precision is ``alpha P_t`` and its
  precision-weighted mean is ``-alpha p_t``;
* the **controller** ``u_t = K_t x_t + k_t`` is the mean of the posterior conditional ``p(u_t | x_t)``,
  read at the stack node ``s_t = [x_t; u_t]``;
* the **optimal trajectory** is the posterior mean (the forward pass from the clamped ``x_0`` combined
  with the backward messages), because the posterior is Gaussian and its mean is its mode.

:func:`solve_lqr` builds the graph, runs the engine and reads these off into an :class:`LQRSolution`.
By default it builds the same model as a :class:`fgraph.Chain` (:func:`lqr_chain`): one section, the
graph of one step below, repeated ``T`` times with per-step parameters, which the engine runs by scans
vectorised over time and, for a sequence of problems, over the batch of problems too.

One graph per step (names with the step ``t``)::

    x_t --[=]-- xs_t --[stack]-- s_t --[A_t B_t]-- y_t --[+]-- x_{t+1}
           |                 |                           |
          xq_t              us_t                        w_t = N(a_t, 0)   (a point mass)
           |                 |
      obs(xg_t, alpha Q_t)  [=]-- u_t -- vague prior
                             |
                            uq_t -- obs(ug_t, alpha R_t)

The state cost sits on the state edge and the input cost on the input edge, not on ``s_t`` through
``[E F]``: with ``x_0`` clamped and vague input priors, the forward message of ``s_t`` would be a point
mass in ``x`` and flat in ``u``, which has neither a moment nor a canonical form. With the input cost on
``u_t``, the forward message into the stack is the proper ``N(ug_t, (alpha R_t)^-1)`` and every message of
the forward pass exists. The general cost observation ``z = E x + F u + e`` (:class:`CostObservation`) is
what I2C (:mod:`i2c.graph`), with its proper input priors, consumes.

Examples
--------
>>> import numpy as np
>>> from i2c.lqr import LQRProblem, solve_lqr
>>> prob = LQRProblem(A=[[1.0]], B=[[1.0]], Q=[[1.0]], R=[[1.0]], x0=[1.0], horizon=1, Qf=[[0.0]])
>>> sol = solve_lqr(prob)
>>> sol.K.shape, abs(float(sol.K[0, 0, 0])), float(sol.P[0, 0, 0])  # no future cost: do nothing
((1, 1, 1), 0.0, 1.0)
>>> prob = LQRProblem(A=[[1.0]], B=[[1.0]], Q=[[1.0]], R=[[1.0]], x0=[1.0], horizon=1)
>>> sol = solve_lqr(prob)
>>> [round(float(v), 12) for v in (sol.K[0, 0, 0], sol.P[0, 0, 0], sol.cost)]  # K = -P_1/(R+P_1), P_0 = 1 + 1/2
[-0.5, 1.5, 1.5]
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

import fgraph as fg
from fgraph._validate import check_matrix, check_psd, check_vector
from fgraph.exceptions import DimensionError, ParameterError
from fgraph.rules.equality import marginal as _edge_marginal
from fgraph.chain.scans import affine_recurrence

__all__ = ["CostObservation", "LQRChain", "LQRGraph", "LQRProblem", "LQRSolution", "lqr_chain", "lqr_graph",
           "solve_lqr"]


# --------------------------------------------------------------------------- validation helpers
def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


def _same_at_every_step(x: np.ndarray) -> bool:
    return bool((x == x[:1]).all())


def _per_step(value, T: int, ndim: int, what: str) -> np.ndarray:
    """``value`` with a leading time axis of length ``T`` (a constant is repeated)."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == ndim:
        return np.broadcast_to(arr, (T,) + arr.shape)
    if arr.ndim == ndim + 1 and arr.shape[0] == T:
        return arr
    raise DimensionError(
        f"{what}: expected a {'vector' if ndim == 1 else 'matrix'} or one per time step (leading axis {T}), "
        f"got shape {arr.shape}"
    )


def _matrix(value, T, what, rows=None, cols=None) -> np.ndarray:
    m = check_matrix(value, what)
    if m.ndim > 3:
        raise DimensionError(f"{what}: expected shape (r, c) or ({T}, r, c), got {m.shape}")
    m = _per_step(m, T, 2, what)
    if rows is not None and m.shape[1] != rows:
        raise DimensionError(f"{what}: expected {rows} rows, got shape {m.shape[1:]}")
    if cols is not None and m.shape[2] != cols:
        raise DimensionError(f"{what}: expected {cols} columns, got shape {m.shape[1:]}")
    return m


def _psd(value, T, what, n, definite=False) -> np.ndarray:
    m = _matrix(value, T, what, n, n)
    return check_psd(np.array(m), what, n, definite=definite)


def _vector(value, T, what, n) -> np.ndarray:
    v = check_vector(value, what)
    if v.ndim > 2:
        raise DimensionError(f"{what}: expected shape ({n},) or ({T}, {n}), got {v.shape}")
    v = _per_step(v, T, 1, what)
    if v.shape[1] != n:
        raise DimensionError(f"{what}: expected vectors of length {n}, got shape {v.shape[1:]}")
    return v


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
        For NaN/inf, an indefinite ``Q``/``Qf`` or a ``R`` that is not positive definite.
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
        A = _matrix(self.A, T, "dynamics matrix A")
        n = A.shape[1]
        if A.shape[2] != n:
            raise DimensionError(f"dynamics matrix A must be square, got shape {A.shape[1:]}")
        B = _matrix(self.B, T, "input matrix B", rows=n)
        m = B.shape[2]
        Q = _psd(self.Q, T, "state cost weight Q", n)
        R = _psd(self.R, T, "input cost weight R", m, definite=True)
        Qf = Q[-1] if self.Qf is None else check_psd(check_matrix(self.Qf, "terminal weight Qf"),
                                                     "terminal weight Qf", n)
        if Qf.ndim != 2:
            raise DimensionError(f"terminal weight Qf: expected shape ({n}, {n}), got {Qf.shape}")
        x0 = check_vector(self.x0, "initial state x0", n)
        if x0.ndim != 1:
            raise DimensionError(f"initial state x0: expected shape ({n},), got {x0.shape}")
        a = np.zeros((T, n)) if self.a is None else _vector(self.a, T, "affine term a", n)
        xg = np.zeros((T + 1, n)) if self.x_goal is None else _vector(self.x_goal, T + 1, "state goal x_goal", n)
        ug = np.zeros((T, m)) if self.u_goal is None else _vector(self.u_goal, T, "input goal u_goal", m)
        for name, val in (("A", A), ("B", B), ("Q", Q), ("R", R), ("x0", x0), ("a", a), ("Qf", Qf),
                          ("x_goal", xg), ("u_goal", ug)):
            object.__setattr__(self, name, _frozen(val))
        object.__setattr__(self, "horizon", T)
        # the per-step parameters that do not change over the T steps, found once (the arrays are read-only):
        # a chain built from the problem keeps them once instead of per step
        object.__setattr__(self, "_constant", frozenset(
            name for name in ("A", "B", "Q", "R", "a", "x_goal", "u_goal")
            if _same_at_every_step(getattr(self, name)[:T])))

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
        """The same costs as a :class:`CostObservation` ``z = [x; u]`` (seed eq. 3)."""
        return CostObservation.from_lqr(self)


# --------------------------------------------------------------------------- the cost observation
@dataclass(frozen=True, eq=False)
class CostObservation:
    """The cost as a pseudo-observation ``z_t = E_t x_t + F_t u_t + e_t`` (seed eq. 3).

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
        E = _matrix(self.E, T, "cost observation matrix E")
        d, n = E.shape[1:]
        F = _matrix(self.F, T, "cost observation matrix F", rows=d)
        Theta = _psd(self.Theta, T, "cost weight Theta", d)
        z = _vector(self.z, T, "desired observation z", d)
        e = np.zeros((T, d)) if self.e is None else _vector(self.e, T, "cost observation offset e", d)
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
            Theta_f = check_psd(self.Theta_f, "terminal cost weight Theta_f", df)
            z_f = np.zeros(df) if self.z_f is None else check_vector(self.z_f, "terminal desired value z_f", df)
            e_f = np.zeros(df) if self.e_f is None else check_vector(self.e_f, "terminal offset e_f", df)
            if Theta_f.ndim != 2 or z_f.ndim != 1 or e_f.ndim != 1:
                raise DimensionError("terminal cost: Theta_f, z_f and e_f must not have a time axis")
        for name, val in (("E", E), ("F", F), ("Theta", Theta), ("z", z), ("e", e), ("E_f", E_f),
                          ("Theta_f", Theta_f), ("z_f", z_f), ("e_f", e_f)):
            object.__setattr__(self, name, _frozen(val))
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


# --------------------------------------------------------------------------- the graph
@dataclass(frozen=True, eq=False)
class LQRGraph:
    """The LQR factor graph and the names of its parts.

    Attributes
    ----------
    graph : fgraph.Graph
    problem : LQRProblem
    alpha : float
        Scale of the cost precisions (the backward precision on ``x_t`` is ``alpha P_t``).
    x : tuple of str
        State edges ``x_0 .. x_T`` (backward messages: the value functions).
    u : tuple of str
        Input edges ``u_0 .. u_{T-1}``.
    s : tuple of str
        Stacked edges ``s_t = [x_t; u_t]``.
    stack : tuple of str
        The stack nodes (where ``p(u_t | x_t)`` is read).
    x_in, u_in : tuple of str
        The edges entering the stack nodes (branches of the state and input equality nodes).
    value : tuple of (str, str)
        The messages ``(node, interface)`` that carry the value functions: the backward messages on
        ``x_0 .. x_T`` (named by the node they leave, so that the direction of the clamped ``x_0`` edge
        does not matter).
    """

    graph: fg.Graph
    problem: LQRProblem
    alpha: float
    x: tuple
    u: tuple
    s: tuple
    stack: tuple
    x_in: tuple
    u_in: tuple
    value: tuple

    @property
    def targets(self) -> list:
        """The edges whose messages :func:`solve_lqr` reads."""
        return list(self.x) + list(self.u) + list(self.s) + list(self.x_in) + list(self.u_in)


def lqr_graph(problem: LQRProblem, *, alpha: float = 1.0) -> LQRGraph:
    """Build the factor graph of an LQR problem (see the module docstring for its layout).

    Parameters
    ----------
    problem : LQRProblem
    alpha : float
        Scale of the cost precisions ``alpha Q``, ``alpha R``, ``alpha Qf`` (the controller does not depend
        on it; the backward messages scale with it).

    Returns
    -------
    LQRGraph
    """
    if not isinstance(problem, LQRProblem):
        raise ParameterError(f"lqr_graph() takes an LQRProblem, got {type(problem).__name__}")
    alpha = float(alpha)
    if not np.isfinite(alpha) or alpha <= 0:
        raise ParameterError(f"alpha must be a positive finite number, got {alpha!r}")
    p = problem
    n, m, T = p.n, p.m, p.horizon
    g = fg.Graph("LQR")
    xs, us, ss, stacks, xin, uin = [], [], [], [], [], []
    g.clamp("x0", p.x0, name="x0clamp")
    for t in range(T):
        x, xq, xsn = f"x{t}", f"xq{t}", f"xs{t}"
        u, uq, usn = f"u{t}", f"uq{t}", f"us{t}"
        s, y, w = f"s{t}", f"y{t}", f"w{t}"
        g.equality(x, xq, xsn, name=f"x{t}.=")
        g.observe(xq, p.x_goal[t], precision=alpha * p.Q[t], name=f"costx{t}")
        g.vague(u, m, name=f"uprior{t}")
        g.equality(u, uq, usn, name=f"u{t}.=")
        g.observe(uq, p.u_goal[t], precision=alpha * p.R[t], name=f"costu{t}")
        g.stack(s, xsn, usn, name=f"stack{t}")
        g.matmul(np.hstack([p.A[t], p.B[t]]), y, s, name=f"AB{t}", label="[A B]")
        g.source(w, p.a[t], np.zeros((n, n)), name=f"affine{t}")
        g.addition(f"x{t + 1}", y, w, name=f"plus{t}")
        xs.append(x)
        us.append(u)
        ss.append(s)
        stacks.append(f"stack{t}")
        xin.append(xsn)
        uin.append(usn)
    xs.append(f"x{T}")
    g.observe(f"x{T}", p.x_goal[T], precision=alpha * p.Qf, name=f"costx{T}")
    value = tuple((f"x{t}.=", "x1") for t in range(T)) + ((f"costx{T}", "in"),)
    return LQRGraph(graph=g, problem=p, alpha=alpha, x=tuple(xs), u=tuple(us), s=tuple(ss),
                    stack=tuple(stacks), x_in=tuple(xin), u_in=tuple(uin), value=value)


@dataclass(frozen=True, eq=False)
class LQRChain:
    """The LQR factor graph as a chain: one step's section repeated over the horizon.

    The section has the nodes of one step of :func:`lqr_graph` without the step in their names
    (``x.=``, ``costx``, ``uprior``, ``u.=``, ``costu``, ``stack``, ``AB``, ``affine``, ``plus``) and carries
    ``x`` to ``x_next``; the head clamps ``x_0``, the tail is the terminal cost ``costT``.

    Attributes
    ----------
    chain : fgraph.Chain
    problems : tuple of LQRProblem
        One problem, or the batch of problems that share ``n``, ``m`` and ``T``.
    alpha : float
    batch_shape : tuple
        ``()`` for one problem, ``(B,)`` for a batch: the messages carry it after the step axis.
    stacks : callable
        ``stacks(name)``: the problems' attribute ``name`` stacked along the batch axis, made once (the
        chain's parameters, the rollout and the costs share them).
    """

    chain: fg.Chain
    problems: tuple
    alpha: float
    batch_shape: tuple
    stacks: "_Stacks" = field(repr=False)

    @property
    def problem(self) -> LQRProblem:
        """The problem (the first of a batch)."""
        return self.problems[0]


def _stacked(arrays: list) -> np.ndarray:
    """``np.stack`` of equal-shaped float arrays (the problems' validated parameters): ``np.array`` does it
    in C, in about half the time for 1,000 small arrays."""
    return np.array(arrays, dtype=float)


class _Stacks:
    """The problems' arrays stacked along a leading batch axis, each once (a batch of 1,000 problems pays
    for every stack); for one problem its own arrays."""

    def __init__(self, problems: tuple, batched: bool):
        self.problems, self.batched, self._done = problems, batched, {}

    def __call__(self, name: str) -> np.ndarray:
        """``(B, ...)``, or the one problem's array; a parameter that no problem changes over its steps is
        a view of the stack of first steps (:meth:`first`), not a copy of every step."""
        if not self.batched:
            return getattr(self.problems[0], name)
        if name not in self._done:
            T = self.problems[0].horizon
            if self.constant(name) and getattr(self.problems[0], name).shape[0] == T:  # (x_goal has T + 1)
                first = self.first(name)
                self._done[name] = np.broadcast_to(first[:, None], first.shape[:1] + (T,) + first.shape[1:])
            else:
                self._done[name] = _stacked([getattr(p, name) for p in self.problems])
        return self._done[name]

    def constant(self, *names: str) -> bool:
        """Whether every problem has the same value at every step for each of ``names``
        (:attr:`LQRProblem._constant`)."""
        return all(name in p._constant for p in self.problems for name in names)

    def first(self, name: str) -> np.ndarray:
        """The first step's value of a per-step parameter: ``(B, ...)``, or the one problem's."""
        if not self.batched:
            return getattr(self.problems[0], name)[0]
        key = ("first", name)
        if key not in self._done:
            self._done[key] = _stacked([getattr(p, name)[0] for p in self.problems])
        return self._done[key]

    def steps(self, name: str) -> np.ndarray:
        """A per-step array with the step axis first: ``(T, ...)``, or ``(T, B, ...)`` (a view)."""
        x = self(name)
        return np.moveaxis(x, 0, 1) if self.batched else x


def _stack_problems(problems) -> tuple:
    if isinstance(problems, LQRProblem):
        return (problems,), ()
    probs = tuple(problems)
    if not probs or not all(isinstance(p, LQRProblem) for p in probs):
        raise ParameterError("expected an LQRProblem or a non-empty sequence of LQRProblems")
    first = probs[0]
    for i, p in enumerate(probs):
        if (p.n, p.m, p.horizon) != (first.n, first.m, first.horizon):
            raise DimensionError(f"problem {i} of the batch has n, m, T = {p.n}, {p.m}, {p.horizon}; "
                                 f"problem 0 has {first.n}, {first.m}, {first.horizon}")
    return probs, (len(probs),)


def lqr_chain(problem, *, alpha: float = 1.0) -> LQRChain:
    """Build the LQR factor graph as a :class:`fgraph.Chain` (the layout of :func:`lqr_graph`, one section
    per step).

    Parameters
    ----------
    problem : LQRProblem or sequence of LQRProblem
        A sequence (all with the same ``n``, ``m`` and ``T``) builds one chain whose parameters carry a
        batch axis, so that all problems are solved in one vectorised pass.
    alpha : float
        Scale of the cost precisions.

    Returns
    -------
    LQRChain
    """
    probs, batch = _stack_problems(problem)
    alpha = float(alpha)
    if not np.isfinite(alpha) or alpha <= 0:
        raise ParameterError(f"alpha must be a positive finite number, got {alpha!r}")
    p0 = probs[0]
    n, m, T = p0.n, p0.m, p0.horizon
    stacks = _Stacks(probs, bool(batch))
    steps = stacks.steps  # (T, ...) for one problem, (T, B, ...) for a batch

    constant = stacks.constant  # the same value at every step, in every problem (LQRProblem found it once)

    def param(name, scale=1.0):
        same = constant(name)
        x = stacks.first(name) if same else steps(name)[:T]
        x = scale * x if scale != 1.0 else x
        return x if same else fg.per_step(x)

    once = stacks  # no step axis: (...) or (B, ...)

    xg = steps("x_goal")
    sec = fg.Graph("LQR section")
    sec.equality("x", "xq", "xs", name="x.=")
    sec.observe("xq", param("x_goal"), precision=param("Q", alpha), name="costx")
    sec.vague("u", m, name="uprior")
    sec.equality("u", "uq", "us", name="u.=")
    sec.observe("uq", param("u_goal"), precision=param("R", alpha), name="costu")
    sec.stack("s", "xs", "us", name="stack")
    if constant("A", "B"):
        AB = np.concatenate([stacks.first("A"), stacks.first("B")], axis=-1)
    else:
        AB = fg.per_step(np.concatenate([steps("A"), steps("B")], axis=-1))
    sec.matmul(AB, "y", "s", name="AB", label="[A B]")
    sec.source("w", param("a"), np.zeros((n, n)), name="affine")
    sec.addition("x_next", "y", "w", name="plus")
    head = fg.Graph("LQR start")
    head.clamp("x", once("x0"), name="x0clamp")
    tail = fg.Graph("LQR terminal cost")
    tail.observe("x_next", xg[T], precision=alpha * once("Qf"), name="costT")
    chain = fg.Chain(sec, T, carry=("x", "x_next"), head=head, tail=tail, name=f"LQR chain of {T} steps")
    return LQRChain(chain=chain, problems=probs, alpha=alpha, batch_shape=batch, stacks=stacks)


def _batch_cost(stack: _Stacks, xs: np.ndarray, us: np.ndarray) -> np.ndarray:
    """:meth:`LQRProblem.cost` of each problem's trajectory ``xs[i], us[i]`` in one vectorised pass (read-only)."""
    cost = _trajectory_cost(xs - stack("x_goal"), us - stack("u_goal"), stack("Q"), stack("Qf"), stack("R"))
    cost.flags.writeable = False
    return cost


def _batch_first(a: np.ndarray, nb: int) -> np.ndarray:
    """``(T, *batch, ...)`` to ``(*batch, T, ...)``."""
    return np.moveaxis(a, 0, nb) if nb else a


# --------------------------------------------------------------------------- the solution
@dataclass(frozen=True, eq=False)
class LQRSolution:
    """The solution of an LQR problem, read from the messages of its factor graph.

    For a batch of ``B`` problems (:func:`solve_lqr` given a sequence) every array has a leading axis of
    length ``B`` and ``cost`` is an array of shape ``(B,)``.

    Attributes
    ----------
    K : ndarray, shape (T, m, n)
        Feedback gains of ``u_t = K_t x_t + k_t``.
    k : ndarray, shape (T, m)
        Feedforward gains.
    P : ndarray, shape (T + 1, n, n)
        Value matrices: the cost-to-go from ``x`` at step ``t`` is ``x' P_t x + 2 p_t' x + const``.
    p : ndarray, shape (T + 1, n)
    xs : ndarray, shape (T + 1, n), or None
        Optimal states from ``x0`` (None when :func:`solve_lqr` was asked for the controller alone,
        ``trajectory=None``).
    us : ndarray, shape (T, m), or None
        Optimal inputs.
    cost : float or ndarray of shape (B,), or None
        Cost of the optimal trajectory, terminal step included.
    graph : LQRChain or LQRGraph
        The model the engine ran (``layout="chain"`` or ``"graph"``).
    posterior : fgraph.ChainPosterior or fgraph.Posterior
        The run's messages: after a closed-loop solve on the chain, the backward messages only (marginals
        need ``trajectory="marginal"``).
    """

    K: np.ndarray
    k: np.ndarray
    P: np.ndarray
    p: np.ndarray
    xs: np.ndarray
    us: np.ndarray
    cost: float | np.ndarray
    graph: LQRChain | LQRGraph = field(repr=False)
    posterior: object = field(repr=False)


def _solution(K, k, P, p, graph, posterior, xs=None, us=None, cost=None) -> LQRSolution:
    """An :class:`LQRSolution` of read-only arrays (without a trajectory: ``xs``, ``us``, ``cost`` None)."""
    xs, us = (None if a is None else _frozen(a) for a in (xs, us))
    return LQRSolution(K=_frozen(K), k=_frozen(k), P=_frozen(P), p=_frozen(p), xs=xs, us=us, cost=cost, graph=graph,
                       posterior=posterior)


def solve_lqr(problem, *, method: str = "messages", trajectory: str | None = "closed_loop", alpha: float = 1.0,
              layout: str = "chain") -> LQRSolution:
    """Solve a finite-horizon LQR problem by message passing on its factor graph.

    Parameters
    ----------
    problem : LQRProblem or sequence of LQRProblem
        A sequence of problems with the same ``n``, ``m`` and ``T`` is solved in one vectorised pass
        (``layout="chain"`` only); the solution's arrays then carry a leading batch axis.
    method : {"messages", "conditional"}
        How the conditional ``p(u_t | x_t)`` is read at each stack node: ``"messages"`` (default) forms it
        from the canonical backward message on ``s_t`` and the forward message on the input edge in closed
        form (:func:`i2c.policy.stack_gains`); ``"conditional"`` asks the engine
        (:meth:`fgraph.Posterior.conditional`). The numbers agree to round-off.
    trajectory : {"closed_loop", "marginal"} or None
        None: the controller alone (gains and value functions, as a Riccati loop gives them, e.g. for
        feedback from states other than ``x0``); ``xs``, ``us`` and ``cost`` are then None, and the
        engine runs the backward messages only. Otherwise how the optimal trajectory is read:
        ``"closed_loop"`` (default) rolls the posterior conditionals ``u_t = K_t x_t + k_t`` out from ``x_0`` through ``x_{t+1} = A_t x_t + B_t u_t + a_t`` (all steps at
        once, :func:`fgraph.chain.scans.affine_recurrence`); with ``layout="chain"`` and ``method="messages"``
        the engine then runs the backward messages only (``fgraph.run(chain, forward=False)``: the Riccati
        recursion), since no forward message on the states is needed. ``"marginal"`` takes the posterior
        marginal means (forward message from the clamped ``x_0`` times backward message, on every edge):
        the same numbers in exact arithmetic, but the forward messages are the open-loop prior predictive
        (inputs ``N(ug, (alpha R)^-1)``), whose covariance grows like ``rho(A)^2t`` where no running state
        cost holds it, so for an open-loop unstable system with a singular ``Q`` and a long horizon the
        marginal means lose precision (or a message update fails).
    alpha : float
        Scale of the cost precisions (the result does not depend on it).
    layout : {"chain", "graph"}
        ``"chain"`` (default): the model as a :class:`fgraph.Chain` (:func:`lqr_chain`), run by the engine's
        time-parallel scans; ``"graph"``: the unrolled graph of :func:`lqr_graph` (every node of every step
        named, for drawing and teaching).

    Returns
    -------
    LQRSolution
    """
    if method not in ("conditional", "messages"):
        raise ParameterError(f"method must be 'conditional' or 'messages', got {method!r}")
    if trajectory not in ("marginal", "closed_loop", None):
        raise ParameterError(f"trajectory must be 'marginal', 'closed_loop' or None, got {trajectory!r}")
    if layout == "chain":
        return _solve_chain(problem, method, trajectory, alpha)
    if layout != "graph":
        raise ParameterError(f"layout must be 'chain' or 'graph', got {layout!r}")
    if not isinstance(problem, LQRProblem):
        raise ParameterError("layout='graph' solves one LQRProblem; use layout='chain' for a batch")
    return _solve_graph(problem, method, trajectory, alpha)


def _solve_graph(problem: LQRProblem, method: str, trajectory: str, alpha: float) -> LQRSolution:
    from .policy import gains_from_conditional, gains_from_messages

    lg = lqr_graph(problem, alpha=alpha)
    if trajectory == "marginal":
        sched = fg.schedule(lg.graph, lg.targets)
    else:
        g = lg.graph
        into_stack = [g.other_end(s, i) for s in lg.stack for i in ("in1", "in2")]
        sched = fg.schedule(lg.graph, list(lg.s), messages=list(lg.value) + into_stack)
    post = fg.run(lg.graph, sched)
    if method == "messages":
        K, k, _ = gains_from_messages(post, lg.stack)
    else:
        K, k, _ = gains_from_conditional(post, lg.stack)
    P = np.empty((problem.horizon + 1, problem.n, problem.n))
    p = np.empty((problem.horizon + 1, problem.n))
    for t, (node, iface) in enumerate(lg.value):
        back = post.message(node, iface)
        P[t] = 0.5 * (back.precision + back.precision.T) / lg.alpha
        p[t] = -back.xi / lg.alpha
    if trajectory is None:
        return _solution(K, k, P, p, lg, post)
    if trajectory == "marginal":
        xs = np.stack([post.marginal(e).mean for e in lg.x])
        us = np.stack([post.marginal(e).mean for e in lg.u])
    else:
        xs, us = problem.closed_loop(K, k)
    return _solution(K, k, P, p, lg, post, xs, us, problem.cost(xs, us))


def _solve_chain(problem, method: str, trajectory: str, alpha: float) -> LQRSolution:
    from .policy import stack_gains

    lc = lqr_chain(problem, alpha=alpha)
    ch = lc.chain
    nb = len(lc.batch_shape)
    T = ch.length
    # the gains, and a closed-loop trajectory from them, need the backward messages only (the Riccati recursion)
    backward_only = trajectory != "marginal" and method == "messages"
    post = fg.run(ch, forward=not backward_only, scales=not backward_only)  # the values need no log-scales
    g = ch.section
    x_iface = next(i for i, e in g.conn["x.="].items() if e == "x")
    if method == "messages":  # only the messages the gains, values and inputs need, for all steps at once
        u_ends = [g.edges["u"].tail_end(), g.edges["u"].head_end()] if trajectory == "marginal" else []
        # the values are the backward messages on x_t (the cost-to-go from step t), which a backward-only
        # run has on the carry edges; after a smoother scan they are read in the section
        value_end = [] if backward_only else [("x.=", x_iface)]
        want = [g.other_end("stack", "out"), g.other_end("stack", "in2")] + value_end + u_ends
        got = post.section_messages(want)
        K, k, _ = stack_gains(got[want[0]], got[want[1]], lc.problem.n, node="stack", cov=False)
        value = post.backward() if backward_only else got[value_end[0]]

        def u_marginal():
            return _edge_marginal(got[u_ends[0]], got[u_ends[1]], "u")
    else:
        sec = post.sections()
        c = sec.conditional("stack", target="in2", given="in1")
        K, k = c.K, c.k
        value = sec.message("x.=", x_iface)

        def u_marginal():
            return sec.marginal("u")
    K = np.broadcast_to(K, (T,) + lc.batch_shape + K.shape[-2:])
    k = np.broadcast_to(k, (T,) + lc.batch_shape + k.shape[-1:])
    n = lc.problem.n
    if backward_only:  # x_0 .. x_T, the terminal cost's message included
        W = np.broadcast_to(value.precision, (T + 1,) + lc.batch_shape + (n, n))
        xi = np.broadcast_to(value.xi, (T + 1,) + lc.batch_shape + (n,))
    else:
        last = post.tail_message  # the terminal cost
        W = np.concatenate([np.broadcast_to(value.precision, (T,) + lc.batch_shape + (n, n)),
                            np.broadcast_to(last.precision, lc.batch_shape + (n, n))[None]])
        xi = np.concatenate([np.broadcast_to(value.xi, (T,) + lc.batch_shape + (n,)),
                             np.broadcast_to(last.xi, lc.batch_shape + (n,))[None]])
    P = W / lc.alpha  # symmetric already: the messages' precisions are symmetrised where they are formed
    p = -xi / lc.alpha
    K, k, P, p = (_batch_first(a, nb) for a in (K, k, P, p))
    if trajectory is None:
        return _solution(K, k, P, p, lc, post)
    if trajectory == "marginal":
        xs = _batch_first(post.marginal("x").mean, nb)
        us = _batch_first(u_marginal().mean, nb)
        xs = np.broadcast_to(xs, lc.batch_shape + (T + 1, lc.problem.n))
        us = np.broadcast_to(us, lc.batch_shape + (T, lc.problem.m))
    else:  # the rollout of u = K x + k, all problems of a batch at once
        Kt, kt = (np.moveaxis(a, nb, 0) if nb else a for a in (K, k))
        xs, us = (_batch_first(a, nb) for a in _rollout(lc.stacks.steps("A"), lc.stacks.steps("B"),
                                                        lc.stacks.steps("a"), lc.stacks("x0"), Kt, kt))
    if nb:
        cost = _batch_cost(lc.stacks, xs, us)
    else:
        cost = lc.problem.cost(xs, us)
    return _solution(K, k, P, p, lc, post, xs, us, cost)
