"""Extended and iterated extended Kalman smoothing.

For nonlinear state-space models with additive Gaussian noise.

The model::

    x[t+1] = f(x[t], u[t]) + w_t,   w_t ~ N(0, Q_t)
    y[t]   = h(x[t], u[t]) + v_t,   v_t ~ N(0, R_t),      x[0] ~ N(m0, P0)

(``f(x)`` and ``h(x)`` when there are no inputs). About a nominal trajectory ``xbar`` the model is
linearised to the :class:`~kalman.model.LGSSM` with ``A_t = df/dx(xbar[t])``,
``b_t = f(xbar[t]) - A_t xbar[t]``, ``C_t = dh/dx(xbar[t])``, ``d_t = h(xbar[t]) - C_t xbar[t]``
(:func:`linearize`), whose chain graph the linear smoother runs on.

* :func:`extended_smoother` linearises once, about a given trajectory (default: the prior mean propagated
  through ``f``), and smooths.
* :func:`iterated_extended_smoother` relinearises about the current smoothed trajectory until it stops
  moving. The smoothed mean of the linearised model minimises the linearised MAP objective, so each
  iteration is a Gauss-Newton step on the MAP objective (:func:`map_objective`; Bell 1994); a
  backtracking line search on the objective keeps the iteration descending (Sarkka & Svensson 2020).
  At convergence the trajectory is a stationary point of the MAP objective.

Jacobians come from the user (``f_jac``, ``h_jac``) or are computed by :mod:`fgraph.jacobians`: ``"fd"``
central finite differences, ``"complex"`` the complex step (exact to round-off for functions that are analytic in the
real sense and accept complex input: no ``abs``, comparisons or ``np.real``), ``"autograd"`` when the
`autograd` package is installed and the functions use ``autograd.numpy``. ``"auto"`` takes the user's
Jacobians, then the complex step where the functions carry complex input through, then central differences.

Examples
--------
>>> import numpy as np
>>> from kalman import NonlinearSSM, iterated_extended_smoother
>>> model = NonlinearSSM(f=lambda x: np.array([x[0] + 0.1 * np.sin(x[0])]), h=lambda x: x ** 3,
...                      Q=0.01, R=0.1, m0=[1.0], P0=0.1)
>>> res = iterated_extended_smoother(model, [[1.0], [1.3], [1.1]], jacobian="complex")
>>> res.converged, res.smoothed_means.shape
(True, (3, 1))
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

import fgraph as fg
from fgraph import linalg as la
from fgraph.jacobians import jacobian
from fgraph.validate import real_array

from kalman.model import LGSSM, check_count, check_observations, check_tolerance
from kalman.smoother import SmootherResult, kalman_smoother

__all__ = [
    "JACOBIANS",
    "NonlinearSSM",
    "NonlinearSmootherResult",
    "extended_smoother",
    "iterated_extended_smoother",
    "linearize",
    "map_objective",
]

#: Ways to compute Jacobians.
JACOBIANS = ("auto", "fd", "complex", "autograd")

#: Relative round-off of an evaluation of the MAP objective (a sum of many squares): 1000 ulp.
_ROUNDOFF = 1000 * np.finfo(float).eps


@dataclass(frozen=True, eq=False)
class NonlinearSSM:
    """A nonlinear state-space model with additive Gaussian noise.

    Parameters
    ----------
    f : callable
        Transition ``f(x)`` (or ``f(x, u)`` when inputs are given), ``(n,) -> (n,)``.
    h : callable
        Observation ``h(x)`` (or ``h(x, u)``), ``(n,) -> (m,)``.
    Q : array_like, shape (n, n) or (T-1, n, n)
        Transition noise covariances.
    R : array_like, shape (m, m) or (T, m, m)
        Observation noise covariances.
    m0 : array_like, shape (n,)
    P0 : array_like, shape (n, n)
    f_jac, h_jac : callable, optional
        Jacobians ``df/dx`` of shape ``(n, n)`` and ``dh/dx`` of shape ``(m, n)``, same arguments as
        ``f`` and ``h``.

    Attributes
    ----------
    n, m : int
        State and observation dimensions.
    """

    f: Callable
    h: Callable
    Q: np.ndarray
    R: np.ndarray
    m0: np.ndarray
    P0: np.ndarray
    f_jac: Callable | None = None
    h_jac: Callable | None = None
    n: int = field(init=False)
    m: int = field(init=False)

    def __post_init__(self):
        for name in ("f", "h"):
            if not callable(getattr(self, name)):
                raise fg.ParameterError(f"NonlinearSSM: {name} must be callable, got {getattr(self, name)!r}")
        for name in ("f_jac", "h_jac"):
            v = getattr(self, name)
            if v is not None and not callable(v):
                raise fg.ParameterError(f"NonlinearSSM: {name} must be callable or None, got {v!r}")
        m0 = np.atleast_1d(np.asarray(self.m0, float)) if np.ndim(self.m0) == 0 else self.m0
        R = self.R
        m = (
            np.atleast_2d(np.asarray(R, float)).shape[-1]
            if not isinstance(R, (list, tuple))
            else np.atleast_2d(np.asarray(R[0], float)).shape[-1]
        )
        n = np.shape(m0)[-1]
        # the linear record validates the noise and prior parameters (shapes, NaN, PSD, time steps)
        ref = LGSSM(A=np.eye(n), C=np.zeros((m, n)), Q=self.Q, R=self.R, m0=m0, P0=self.P0)
        for name in ("Q", "R", "m0", "P0"):
            object.__setattr__(self, name, getattr(ref, name))
        object.__setattr__(self, "n", ref.n)
        object.__setattr__(self, "m", ref.m)
        object.__setattr__(self, "_noise", ref)

    @property
    def horizon(self):
        """``T`` implied by per-step noise covariances, or None."""
        return self._noise.horizon

    def call(self, which: str, x, u=None) -> np.ndarray:
        """Evaluate ``f`` or ``h``, checking shape and finiteness."""
        fun = self.f if which == "f" else self.h
        out = np.asarray(fun(x) if u is None else fun(x, u))
        k = self.n if which == "f" else self.m
        if out.shape == () and k == 1:
            out = out.reshape(1)
        if out.shape != (k,):
            raise fg.DimensionError(f"NonlinearSSM: {which}(x) returned shape {out.shape}, expected ({k},)")
        if not np.all(np.isfinite(out)):
            raise fg.NumericalError(f"NonlinearSSM: {which}(x) returned non-finite values at x={x}")
        return out


def _jac_fn(model: NonlinearSSM, which: str, method: str):
    """A function ``(x, u) -> Jacobian`` for ``f`` or ``h`` (:func:`fgraph.jacobians.jacobian`)."""
    if method not in JACOBIANS:
        raise fg.ParameterError(f"unknown Jacobian method {method!r}; the methods are {JACOBIANS}")
    user = model.f_jac if which == "f" else model.h_jac
    fun = model.f if which == "f" else model.h
    k = model.n if which == "f" else model.m

    def bound(u):
        return (lambda x: np.reshape(fun(x), (k,))) if u is None else (lambda x: np.reshape(fun(x, u), (k,)))

    if user is not None and method == "auto":

        def jf(x, u):
            J = np.asarray(user(x) if u is None else user(x, u), float)
            J = J.reshape(k, model.n) if J.size == k * model.n else J
            if J.shape != (k, model.n):
                raise fg.DimensionError(
                    f"NonlinearSSM: {which}_jac returned shape {J.shape}, expected ({k}, {model.n})"
                )
            return J

        return jf
    if method == "auto":
        # the complex step where f carries complex input through (exact), else central differences;
        # autograd only when asked for: on code written with plain numpy it returns zeros with a warning

        def jauto(x, u):
            try:
                return jacobian(bound(u), x, method="complex", vectorized=False)
            except (fg.ParameterError, TypeError, ValueError):
                return jacobian(bound(u), x, method="fd", vectorized=False)

        return jauto
    return lambda x, u: jacobian(bound(u), x, method=method, vectorized=False)


def _nominal(model: NonlinearSSM, T: int, u) -> np.ndarray:
    """The prior mean propagated: ``m0, f(m0), f(f(m0)), ...``."""
    x = np.zeros((T, model.n))
    x[0] = model.m0
    for t in range(1, T):
        x[t] = model.call("f", x[t - 1], None if u is None else u[t - 1])
    return x


def _check(model: NonlinearSSM, y, u, x_init=None):
    if not isinstance(model, NonlinearSSM):
        raise fg.ParameterError(f"expected a NonlinearSSM model first, got {type(model).__name__}")
    y = check_observations(model._noise, y)
    if y.ndim != 2:
        raise fg.DimensionError(f"nonlinear smoothing takes one sequence y of shape (T, m), got {y.shape}")
    T = y.shape[0]
    if u is not None:
        u = real_array(u, "inputs u")
        if u.ndim != 2 or u.shape[0] not in (T, T - 1):
            raise fg.DimensionError(f"inputs u: expected shape (T, p) with T={T}, got {u.shape}")
        if u.shape[0] == T - 1:
            u = np.concatenate([u, u[-1:]], axis=0)
    if x_init is not None:
        x_init = real_array(x_init, "initial trajectory x_init")
        if x_init.shape != (T, model.n):
            raise fg.DimensionError(
                f"initial trajectory x_init: expected shape ({T}, {model.n}), got {x_init.shape}"
            )
    return y, u, x_init


def linearize(model: NonlinearSSM, x, u=None, jacobian: str = "auto") -> LGSSM:
    """The first-order expansion of the model about ``x``.

    Parameters
    ----------
    model : NonlinearSSM
    x : array_like, shape (T, n)
        Nominal trajectory.
    u : array_like, shape (T, p), optional
    jacobian : {"auto", "fd", "complex", "autograd"}

    Returns
    -------
    LGSSM
        With per-step ``A, b`` (``T - 1`` steps) and ``C, d`` (``T`` steps).

    Examples
    --------
    >>> import numpy as np
    >>> from kalman import NonlinearSSM, linearize
    >>> model = NonlinearSSM(f=lambda x: 2 * x, h=np.sin, Q=1.0, R=1.0, m0=[0.0], P0=1.0)
    >>> lin = linearize(model, np.zeros((3, 1)), jacobian="complex")
    >>> lin.A[:, 0, 0], lin.C[:, 0, 0]
    (array([2., 2.]), array([1., 1., 1.]))
    """
    if not isinstance(model, NonlinearSSM):
        raise fg.ParameterError(f"expected a NonlinearSSM model first, got {type(model).__name__}")
    x = real_array(x, "nominal trajectory x")
    if x.ndim != 2 or x.shape[1] != model.n or x.shape[0] < 1:
        raise fg.DimensionError(f"nominal trajectory x: expected shape (T, {model.n}), got {x.shape}")
    T, n = x.shape
    if u is not None:
        u = real_array(u, "inputs u")
        if u.ndim != 2 or u.shape[0] not in (T, T - 1):
            raise fg.DimensionError(f"inputs u: expected shape (T, p) with T={T}, got {u.shape}")
        if u.shape[0] == T - 1:
            u = np.concatenate([u, u[-1:]], axis=0)
    jf, jh = _jac_fn(model, "f", jacobian), _jac_fn(model, "h", jacobian)
    A = np.zeros((T - 1, n, n))
    b = np.zeros((T - 1, n))
    C = np.zeros((T, model.m, n))
    d = np.zeros((T, model.m))
    for t in range(T):
        ut = None if u is None else u[t]
        C[t] = jh(x[t], ut)
        d[t] = model.call("h", x[t], ut) - C[t] @ x[t]
        if t < T - 1:
            A[t] = jf(x[t], ut)
            b[t] = model.call("f", x[t], ut) - A[t] @ x[t]
    return LGSSM(A=A, C=C, Q=model.Q, R=model.R, m0=model.m0, P0=model.P0, b=b, d=d)


def _looped(model: NonlinearSSM, which: str):
    k = model.n if which == "f" else model.m

    def call(x, *u):
        flat = x.reshape(-1, x.shape[-1])
        uf = [np.broadcast_to(v, x.shape[:-1] + v.shape[-1:]).reshape(-1, v.shape[-1]) for v in u]
        rows = [model.call(which, flat[i], *(v[i] for v in uf)) for i in range(flat.shape[0])]
        return np.stack(rows).reshape(x.shape[:-1] + (k,))

    return call


def _broadcasts(model: NonlinearSSM, which: str, u) -> bool:
    """Whether the user's ``f`` (or ``h``), written for one vector, also maps arrays of points row by row:
    tried on a (2, 3, n) probe around the prior mean against one call per point."""
    fun = model.f if which == "f" else model.h
    k = model.n if which == "f" else model.m
    rng = np.random.default_rng(0)
    x = model.m0 + 0.1 * rng.standard_normal((2, 3, model.n))
    args = () if u is None else (np.broadcast_to(u[0], (2, 3) + u.shape[-1:]),)
    try:
        with np.errstate(all="ignore"):
            out = np.asarray(fun(x, *args), float)
    except Exception:  # noqa: BLE001 - any failure means: not written for arrays of points
        return False
    if out.shape != (2, 3, k):
        return False
    want = _looped(model, which)(x, *args)
    return bool(np.allclose(out, want, rtol=1e-12, atol=1e-12))


def _quad_sum(V, r, what) -> float:
    """``sum_k r_k' V_k^-1 r_k`` over a stack (``V (K, d, d)``, ``r (K, d)``) by Cholesky factors; a factor
    that fails is named by its step (``what[t]``)."""
    if not len(r):
        return 0.0
    try:
        L = la.chol(V, what)
    except fg.NumericalError:
        for t in range(len(V)):  # the first step that fails, for the message
            la.chol(V[t], f"{what}[{t}]")
        raise
    z = np.linalg.solve(L, r[..., None])[..., 0]
    return float(np.sum(z * z))


def _rows(model: NonlinearSSM, which: str, x, u) -> np.ndarray:
    """``f`` or ``h`` on every row of ``x`` (with the row of ``u``): one call on all rows where the user's
    function maps arrays of points row by row (tried on a probe), else one checked call per row."""
    k = model.n if which == "f" else model.m
    if not len(x):
        return np.zeros((0, k))
    if _broadcasts(model, which, u):
        fun = model.f if which == "f" else model.h
        with np.errstate(all="ignore"):
            out = np.asarray(fun(x) if u is None else fun(x, u), float).reshape(len(x), k)
        bad = ~np.isfinite(out).all(axis=1)
        if not bad.any():
            return out
        t = int(np.flatnonzero(bad)[0])
        raise fg.NumericalError(f"NonlinearSSM: {which}(x) returned non-finite values at x={x[t]} (step {t})")
    return _looped(model, which)(x, *(() if u is None else (u,)))


def map_objective(model: NonlinearSSM, x, y, u=None) -> float:
    """The negative log posterior of a trajectory (MAP objective).

    ``J(x) = |x0 - m0|^2_P0 / 2 + sum_t |x[t+1] - f(x[t])|^2_Q / 2 + sum_t |y[t] - h(x[t])|^2_R / 2``
    over the observed entries (``|r|^2_V = r' V^-1 r``).

    Parameters
    ----------
    model : NonlinearSSM
        ``Q``, ``R`` (observed blocks) and ``P0`` must be positive definite.
    x : array_like, shape (T, n)
    y : array_like, shape (T, m)
    u : array_like, shape (T, p), optional

    Examples
    --------
    >>> from kalman import NonlinearSSM, map_objective
    >>> model = NonlinearSSM(f=lambda x: x, h=lambda x: x, Q=1.0, R=1.0, m0=[0.0], P0=1.0)
    >>> map_objective(model, [[1.0], [1.0]], [[1.0], [3.0]])   # (1 + 0 + 0 + 4) / 2
    2.5
    """
    y, u, x = _check(model, y, u, x)
    T = y.shape[0]
    ms = model._noise
    J = _quad_sum(np.asarray(model.P0, float)[None], (x[0] - model.m0)[None], "prior covariance P0")
    r = y - _rows(model, "h", x, u)
    obs = ~np.isnan(y)
    R = np.stack([ms.param("R", t) for t in range(T)])
    full = obs.all(axis=1)
    J += _quad_sum(R[full], r[full], "observation covariance R")
    for t in np.flatnonzero(~full & obs.any(axis=1)):  # steps observed in part: their observed block
        o = obs[t]
        J += _quad_sum(R[t][np.ix_(o, o)][None], r[t, o][None], f"observation covariance R[{t}]")
    if T > 1:
        Q = np.stack([ms.param("Q", t) for t in range(T - 1)])
        J += _quad_sum(Q, x[1:] - _rows(model, "f", x[:-1], None if u is None else u[:-1]),
                       "transition covariance Q")
    return 0.5 * J


@dataclass(frozen=True, eq=False)
class NonlinearSmootherResult:
    """The result of (iterated) extended smoothing.

    Attributes
    ----------
    smoothed_means : ndarray, shape (T, n)
        The smoothed trajectory (for the iterated smoother, the MAP estimate).
    smoothed_covs : ndarray, shape (T, n, n)
        Smoothed covariances of the last linearised model.
    cross_covs : ndarray, shape (T-1, n, n)
        ``Cov(x[t+1], x[t] | y)`` of the last linearised model.
    log_likelihood : float
        ``log p(y)`` of the last linearised model (an approximation of the evidence).
    linearized : LGSSM
        The last linearised model.
    objective : ndarray, shape (k,)
        The MAP objective at the initial trajectory and after each iteration.
    n_iter : int
        Number of linearisations (smoother runs).
    converged : bool
        Whether the trajectory stopped moving within ``tol`` (always True for one linearisation).
    filtered_means, filtered_covs : ndarray, shape (T, n) and (T, n, n), or None
        The first pass's filtered densities (the sigma-point smoothers of :mod:`kalman.sigma`).
    convergence : fgraph.inference.Convergence or None
        The record of the relinearisations (:mod:`kalman.sigma` with ``iterations``).
    """

    smoothed_means: np.ndarray
    smoothed_covs: np.ndarray
    cross_covs: np.ndarray
    log_likelihood: float
    linearized: LGSSM
    objective: np.ndarray
    n_iter: int
    converged: bool
    filtered_means: np.ndarray | None = None
    filtered_covs: np.ndarray | None = None
    convergence: object = None


def _lin_smooth(model, y, u, x, jacobian, method):
    lin = linearize(model, x, u, jacobian)
    return lin, kalman_smoother(lin, y, method=method)


def _objective_or_nan(model, x, y, u):
    try:
        return map_objective(model, x, y, u)
    except fg.NumericalError:
        return np.nan


def extended_smoother(
    model: NonlinearSSM, y, u=None, *, x_init=None, jacobian: str = "auto", method: str = "rts"
) -> NonlinearSmootherResult:
    """Extended Kalman smoother about a nominal trajectory.

    Linearise about ``x_init`` and smooth the linearised model.

    Parameters
    ----------
    model : NonlinearSSM
    y : array_like, shape (T, m)
        Observations (NaN = missing).
    u : array_like, shape (T, p), optional
    x_init : array_like, shape (T, n), optional
        Trajectory to linearise about (default: ``m0`` propagated through ``f``).
    jacobian : {"auto", "fd", "complex", "autograd"}
    method : {"rts", "dual"}

    Returns
    -------
    NonlinearSmootherResult
    """
    y, u, x_init = _check(model, y, u, x_init)
    x = _nominal(model, y.shape[0], u) if x_init is None else x_init
    lin, res = _lin_smooth(model, y, u, x, jacobian, method)
    obj = np.array([_objective_or_nan(model, x, y, u), _objective_or_nan(model, res.smoothed_means, y, u)])
    return _result(res, lin, obj, 1, True)


def _result(res: SmootherResult, lin, obj, k, conv, means=None):
    return NonlinearSmootherResult(
        smoothed_means=res.smoothed_means if means is None else means,
        smoothed_covs=res.smoothed_covs,
        cross_covs=res.cross_covs,
        log_likelihood=float(res.log_likelihood),
        linearized=lin,
        objective=np.asarray(obj, float),
        n_iter=k,
        converged=conv,
    )


def iterated_extended_smoother(
    model: NonlinearSSM,
    y,
    u=None,
    *,
    x_init=None,
    max_iter: int = 50,
    tol: float = 1e-10,
    line_search: bool = True,
    jacobian: str = "auto",
    method: str = "rts",
) -> NonlinearSmootherResult:
    """Iterated extended Kalman smoother (Gauss-Newton, MAP).

    Each iteration linearises the model about the current trajectory, runs the linear smoother on the
    linearised chain graph and moves to its smoothed means (halving the step while the MAP objective
    does not decrease, when ``line_search``).

    Parameters
    ----------
    model : NonlinearSSM
        With positive definite ``Q``, ``R`` and ``P0`` (the objective needs them).
    y : array_like, shape (T, m)
    u : array_like, shape (T, p), optional
    x_init : array_like, shape (T, n), optional
        Starting trajectory (default: ``m0`` propagated through ``f``).
    max_iter : int
        Most linearisations.
    tol : float
        Stop when ``max |x_new - x| <= tol * (1 + max |x|)``.
    line_search : bool
        Backtrack on the MAP objective (without it, plain Gauss-Newton).
    jacobian : {"auto", "fd", "complex", "autograd"}
    method : {"rts", "dual"}

    Returns
    -------
    NonlinearSmootherResult
    """
    y, u, x_init = _check(model, y, u, x_init)
    max_iter = check_count(max_iter, "max_iter")
    tol = check_tolerance(tol, "tol", allow_none=False)
    x = _nominal(model, y.shape[0], u) if x_init is None else x_init.copy()
    J = map_objective(model, x, y, u)
    history = [J]
    converged = False
    lin = res = None
    for k in range(1, max_iter + 1):
        lin, res = _lin_smooth(model, y, u, x, jacobian, method)
        step = res.smoothed_means - x
        alpha, x_new, J_new = 1.0, res.smoothed_means, None
        if line_search:
            # objective values within round-off of the current one count as no increase, so that the
            # full Gauss-Newton step is taken near the optimum, where J is flat to machine precision
            slack = _ROUNDOFF * abs(J)
            for _ in range(40):
                x_new = x + alpha * step
                J_new = _objective_or_nan(model, x_new, y, u)
                if np.isfinite(J_new) and J_new <= J + slack:
                    break
                alpha *= 0.5
            else:
                x_new, J_new = x, J  # no descent along the Gauss-Newton direction: stationary
        else:
            J_new = _objective_or_nan(model, x_new, y, u)
        moved = np.max(np.abs(x_new - x))
        x, J = x_new, J_new
        history.append(J)
        if moved <= tol * (1.0 + np.max(np.abs(x))):
            converged = True
            break
    return _result(res, lin, history, k, converged, means=x)
