"""The factor graph of linear-Gaussian Input Inference for Control (Watson et al. 2019 Section 2.1, Figure 2).

The model (Watson et al. 2019, eqs. 2-3)::

    x_{t+1} = A_t x_t + B_t u_t + a_t + eta_t,      eta_t ~ N(0, Sigma_eta_t)      (dynamics)
    z_t     = E_t x_t + F_t u_t + e_t + xi_t,       xi_t  ~ N(0, (alpha Theta_t)^-1) (cost observation)
    u_t ~ N(mu_u_t, Sigma_u_t),   x_0 ~ N(mu_x0, Sigma_x0)                            (priors)

with the desired values ``z_t`` observed. The records :class:`LinearGaussianDynamics` and :class:`I2CPriors`
(with :class:`i2c.lqr.CostObservation`) hold one linear(ised) model per time step, so that the nonlinear
I2C only has to supply the linearisation. :func:`i2c_graph` builds the graph in one of two layouts:

``"stacked"`` (default; any cost)
    ``x_t`` and ``u_t`` meet in a stack node ``s_t = [x_t; u_t]``, which feeds, through an equality node,
    the cost branch ``c_t = [E_t F_t] s_t`` (observed as ``z_t - e_t`` with precision ``alpha Theta_t``)
    and the dynamics branch ``x_{t+1} = [A_t B_t] s_t + w_t`` with ``w_t ~ N(a_t, Sigma_eta_t)``::

        x_t --[stack]-- s_t --[=]-- sd_t --[A B]-- y_t --[+]-- x_{t+1}
        u_t ----'               |                        |
                               sc_t --[E F]-- c_t --obs  w_t = N(a_t, Sigma_eta_t)

    It is a tree even for a joint cost (``z = E x + F u`` with ``E' Theta F != 0``), whereas Figure 2 of
    Watson et al. (2019), which sums an ``E x`` branch and an ``F u`` branch into one ``z``, has a cycle. The
    controller ``p(u_t | x_t)`` is read at the stack node; the forward message on ``sd_t`` is the
    *filtered* joint of ``(x_t, u_t)`` (after the cost innovation).

``"factorised"`` (separable costs, ``E_t' Theta_t F_t = 0``)
    Figure 2 of Watson et al. (2019) without its cycle, with its intermediate variables as edges: ``x_t`` passes an
    equality node with the state cost branch ``E_t x_t`` to ``x'_t`` (edge ``xf_t``), then
    ``x''_t = A_t x'_t`` (``xa_t``), ``x'''_t = x''_t + w_t`` (``xp_t``); ``u_t`` passes the input cost
    branch ``F_t u_t`` to ``u'_t`` (``uf_t``), ``u''_t = B_t u'_t`` (``ub_t``), and
    ``x_{t+1} = x'''_t + u''_t``. Here the messages of Watson et al. 2019, Section B (eqs. 18-45) are the engine's
    messages on these edges, and the scale matrices Gamma and Psi of Section B.4 can be formed from them
    (:func:`i2c.policy.turn_off_factors`). Both branches observe the full ``z_t - e_t`` with the full
    weight; for a separable cost this changes the graph's function only by a constant factor, so the
    marginals are the same as in the stacked layout (the log evidence is not).

The terminal step observes ``z_f = E_f x_T + e_f`` with precision ``alpha Theta_f``.

Examples
--------
>>> import numpy as np
>>> from i2c.lqr import LQRProblem, CostObservation
>>> from i2c.graph import LinearGaussianDynamics, I2CPriors, i2c_graph
>>> prob = LQRProblem(A=[[1.0]], B=[[1.0]], Q=[[1.0]], R=[[1.0]], x0=[1.0], horizon=3)
>>> ig = i2c_graph(LinearGaussianDynamics.from_lqr(prob), CostObservation.from_lqr(prob),
...                I2CPriors.from_lqr(prob, Sigma_u=10.0), alpha=1.0)
>>> ig.x, ig.stack
(('x0', 'x1', 'x2', 'x3'), ('stack0', 'stack1', 'stack2'))
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import fgraph as fg
from fgraph.validate import check_matrix, check_psd, check_vector
from fgraph.exceptions import DimensionError, ParameterError

from i2c.lqr import CostObservation, LQRProblem
from i2c.checks import frozen, step_matrices, step_psd, step_vectors

__all__ = ["LAYOUTS", "I2CGraph", "I2CPriors", "LinearGaussianDynamics", "i2c_graph"]

#: The graph layouts of :func:`i2c_graph`.
LAYOUTS = ("stacked", "factorised")


def _horizon(T) -> int:
    if isinstance(T, bool) or not isinstance(T, (int, np.integer)) or T < 1:
        raise ParameterError(f"horizon must be a positive integer, got {T!r}")
    return int(T)


@dataclass(frozen=True, eq=False)
class LinearGaussianDynamics:
    """Linear-Gaussian dynamics ``x[t+1] = A_t x_t + B_t u_t + a_t + eta_t`` (Watson et al. 2019, eq. 2), one model per step.

    Parameters
    ----------
    A : array_like, shape (n, n) or (T, n, n)
    B : array_like, shape (n, m) or (T, n, m)
    horizon : int
    a : array_like, shape (n,) or (T, n), optional
        Affine term (default zero).
    Sigma_eta : array_like, shape (n, n) or (T, n, n), optional
        Process noise covariance (default zero: deterministic dynamics).
    """

    A: np.ndarray
    B: np.ndarray
    horizon: int
    a: np.ndarray | None = None
    Sigma_eta: np.ndarray | None = None

    def __post_init__(self):
        T = _horizon(self.horizon)
        A = step_matrices(self.A, T, "dynamics matrix A")
        n = A.shape[1]
        if A.shape[2] != n:
            raise DimensionError(f"dynamics matrix A must be square, got shape {A.shape[1:]}")
        B = step_matrices(self.B, T, "input matrix B", rows=n)
        a = np.zeros((T, n)) if self.a is None else step_vectors(self.a, T, "affine term a", n)
        S = np.zeros((T, n, n)) if self.Sigma_eta is None else step_psd(self.Sigma_eta, T, "process noise Sigma_eta", n)
        for name, val in (("A", A), ("B", B), ("a", a), ("Sigma_eta", S)):
            object.__setattr__(self, name, frozen(val))
        object.__setattr__(self, "horizon", T)

    @classmethod
    def from_lqr(cls, problem: LQRProblem, Sigma_eta=None) -> LinearGaussianDynamics:
        """The dynamics of an LQR problem with process noise ``Sigma_eta`` (default zero)."""
        return cls(A=problem.A, B=problem.B, horizon=problem.horizon, a=problem.a, Sigma_eta=Sigma_eta)

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[1]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.B.shape[2]


@dataclass(frozen=True, eq=False)
class I2CPriors:
    """The priors of I2C: ``x_0 ~ N(x0_mean, x0_cov)`` and ``u_t ~ N(u_mean_t, u_cov_t)``.

    Parameters
    ----------
    x0_mean : array_like, shape (n,)
    x0_cov : array_like, shape (n, n)
        Positive semidefinite (zero: ``x_0`` known exactly).
    u_mean : array_like, shape (m,) or (T, m)
    u_cov : array_like, shape (m, m) or (T, m, m)
        Positive definite.
    horizon : int
    """

    x0_mean: np.ndarray
    x0_cov: np.ndarray
    u_mean: np.ndarray
    u_cov: np.ndarray
    horizon: int

    def __post_init__(self):
        T = _horizon(self.horizon)
        x0 = check_vector(self.x0_mean, "prior mean of x0")
        if x0.ndim != 1:
            raise DimensionError(f"prior mean of x0: expected a vector, got shape {x0.shape}")
        n = x0.shape[0]
        V0 = check_psd(check_matrix(self.x0_cov, "prior covariance of x0"), "prior covariance of x0", n)
        if V0.ndim != 2:
            raise DimensionError(f"prior covariance of x0: expected shape ({n}, {n}), got {V0.shape}")
        Su = step_matrices(self.u_cov, T, "input prior covariance Sigma_u")
        m = Su.shape[1]
        Su = step_psd(Su, T, "input prior covariance Sigma_u", m, definite=True)
        mu = step_vectors(self.u_mean, T, "input prior mean mu_u", m)
        for name, val in (("x0_mean", x0), ("x0_cov", V0), ("u_mean", mu), ("u_cov", Su)):
            object.__setattr__(self, name, frozen(val))
        object.__setattr__(self, "horizon", T)

    @classmethod
    def from_lqr(cls, problem: LQRProblem, Sigma_u, *, Sigma_x0=None, mu_u=None) -> I2CPriors:
        """Priors for an LQR problem: ``x_0 ~ N(problem.x0, Sigma_x0)`` (default exact) and
        ``u_t ~ N(mu_u, Sigma_u)`` (``mu_u`` default zero; scalars allowed for ``Sigma_u``)."""
        m, n, T = problem.m, problem.n, problem.horizon
        Su = np.asarray(Sigma_u, float)
        if Su.ndim == 0:
            Su = Su * np.eye(m)
        V0 = np.zeros((n, n)) if Sigma_x0 is None else np.asarray(Sigma_x0, float)
        if V0.ndim == 0:
            V0 = V0 * np.eye(n)
        mu = np.zeros(m) if mu_u is None else mu_u
        return cls(x0_mean=problem.x0, x0_cov=V0, u_mean=mu, u_cov=Su, horizon=T)

    def replace(self, **changes) -> I2CPriors:
        """A copy with some fields changed."""
        kw = dict(x0_mean=self.x0_mean, x0_cov=self.x0_cov, u_mean=self.u_mean, u_cov=self.u_cov,
                  horizon=self.horizon)
        kw.update(changes)
        return I2CPriors(**kw)


@dataclass(frozen=True, eq=False)
class I2CGraph:
    """The I2C factor graph of one E-step and the names of its parts.

    Attributes
    ----------
    graph : fgraph.Graph
    dynamics : LinearGaussianDynamics
    cost : CostObservation
    priors : I2CPriors
    alpha : float
    layout : {"stacked", "factorised"}
    x : tuple of str
        State edges ``x_0 .. x_T``.
    u : tuple of str
        Input edges ``u_0 .. u_{T-1}`` (their forward message is the prior).
    filtered : tuple of str
        Edges whose forward message is the filtered belief after the cost innovation: the joint
        ``[x'_t; u'_t]`` (``sd_t``) in the stacked layout, ``x'_t`` (``xf_t``) in the factorised one.
    cost_edges : tuple of tuple of str
        Per step (and the terminal step last, if it has a cost) the edges observed by the cost, whose
        marginals sum to ``E x + F u``: ``(c_t,)`` stacked, ``(cx_t, cu_t)`` factorised.
    stack : tuple of str
        Stack nodes ``s_t = [x_t; u_t]`` (stacked layout; empty otherwise).
    s : tuple of str
        Stacked edges (stacked layout; empty otherwise).
    x_pre, u_in : tuple of str
        Factorised layout: ``x'''_t`` (``xp_t``, the state before the input is added) and ``u''_t = B u'_t``
        (``ub_t``); empty in the stacked layout.
    """

    graph: fg.Graph
    dynamics: LinearGaussianDynamics
    cost: CostObservation
    priors: I2CPriors
    alpha: float
    layout: str
    x: tuple
    u: tuple
    filtered: tuple
    cost_edges: tuple
    stack: tuple = ()
    s: tuple = ()
    x_pre: tuple = ()
    u_in: tuple = ()

    @property
    def horizon(self) -> int:
        """Number of steps ``T``."""
        return self.dynamics.horizon

    @property
    def targets(self) -> list:
        """Edges whose marginals the E-step reads (every edge in the factorised layout)."""
        if self.layout == "factorised":
            return list(self.graph.edges)
        out = list(self.x) + list(self.u) + list(self.s) + list(self.filtered)
        return out + [e for group in self.cost_edges for e in group]


def _check_inputs(dynamics, cost, priors, alpha):
    if not isinstance(dynamics, LinearGaussianDynamics):
        raise ParameterError(f"dynamics must be a LinearGaussianDynamics, got {type(dynamics).__name__}")
    if not isinstance(cost, CostObservation):
        raise ParameterError(f"cost must be a CostObservation, got {type(cost).__name__}")
    if not isinstance(priors, I2CPriors):
        raise ParameterError(f"priors must be I2CPriors, got {type(priors).__name__}")
    T, n, m = dynamics.horizon, dynamics.n, dynamics.m
    if cost.horizon != T or priors.horizon != T:
        raise DimensionError(f"horizons differ: dynamics {T}, cost {cost.horizon}, priors {priors.horizon}")
    if cost.E.shape[2] != n or cost.F.shape[2] != m:
        raise DimensionError(f"cost observation for (n, m) = {(cost.E.shape[2], cost.F.shape[2])}, dynamics "
                             f"have (n, m) = {(n, m)}")
    if priors.x0_mean.shape[0] != n or priors.u_mean.shape[1] != m:
        raise DimensionError(f"priors for (n, m) = {(priors.x0_mean.shape[0], priors.u_mean.shape[1])}, "
                             f"dynamics have (n, m) = {(n, m)}")
    alpha = float(alpha)
    if not np.isfinite(alpha) or alpha <= 0:
        raise ParameterError(f"alpha must be a positive finite number, got {alpha!r}")
    return alpha


def i2c_graph(dynamics: LinearGaussianDynamics, cost: CostObservation, priors: I2CPriors, alpha: float, *,
              layout: str = "stacked") -> I2CGraph:
    """Build the I2C factor graph of one E-step (see the module docstring for the layouts).

    Parameters
    ----------
    dynamics : LinearGaussianDynamics
    cost : CostObservation
    priors : I2CPriors
    alpha : float
        Scale of the cost precision ``alpha Theta`` (Watson et al. 2019, Sec. 2.1).
    layout : {"stacked", "factorised"}

    Returns
    -------
    I2CGraph

    Raises
    ------
    ParameterError
        For a non-positive ``alpha``, an unknown layout, or the factorised layout with a cost that has a
        state-input cross term.
    DimensionError
        When the records do not fit together.
    """
    alpha = _check_inputs(dynamics, cost, priors, alpha)
    if layout not in LAYOUTS:
        raise ParameterError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    if layout == "factorised" and not cost.separable:
        raise ParameterError("the factorised layout needs a separable cost (E_t' Theta_t F_t = 0 for every t); "
                             "use layout='stacked' for a cost with a state-input cross term")
    T = dynamics.horizon
    g = fg.Graph(f"I2C ({layout})")
    d, c, pr = dynamics, cost, priors
    g.source("x0", pr.x0_mean, pr.x0_cov, name="x0prior")
    xs, us, filt, cedges, stacks, ss, xpre, uin = [], [], [], [], [], [], [], []
    for t in range(T):
        x, u, nxt = f"x{t}", f"u{t}", f"x{t + 1}"
        target = c.z[t] - c.e[t]
        W = alpha * c.Theta[t]
        g.source(u, pr.u_mean[t], pr.u_cov[t], name=f"uprior{t}")
        g.source(f"w{t}", d.a[t], d.Sigma_eta[t], name=f"noise{t}")
        if layout == "stacked":
            s, sc, sd = f"s{t}", f"sc{t}", f"sd{t}"
            g.stack(s, x, u, name=f"stack{t}")
            g.equality(s, sc, sd, name=f"s{t}.=")
            g.matmul(np.hstack([c.E[t], c.F[t]]), f"c{t}", sc, name=f"EF{t}", label="[E F]")
            g.observe(f"c{t}", target, precision=W, name=f"cost{t}")
            g.matmul(np.hstack([d.A[t], d.B[t]]), f"y{t}", sd, name=f"AB{t}", label="[A B]")
            g.addition(nxt, f"y{t}", f"w{t}", name=f"plus{t}")
            stacks.append(f"stack{t}")
            ss.append(s)
            filt.append(sd)
            cedges.append((f"c{t}",))
        else:
            g.equality(x, f"xc{t}", f"xf{t}", name=f"x{t}.=")
            g.matmul(c.E[t], f"cx{t}", f"xc{t}", name=f"E{t}", label="E")
            g.observe(f"cx{t}", target, precision=W, name=f"costx{t}")
            g.matmul(d.A[t], f"xa{t}", f"xf{t}", name=f"A{t}", label="A")
            g.addition(f"xp{t}", f"xa{t}", f"w{t}", name=f"noise_plus{t}")
            g.equality(u, f"uc{t}", f"uf{t}", name=f"u{t}.=")
            g.matmul(c.F[t], f"cu{t}", f"uc{t}", name=f"F{t}", label="F")
            g.observe(f"cu{t}", target, precision=W, name=f"costu{t}")
            g.matmul(d.B[t], f"ub{t}", f"uf{t}", name=f"B{t}", label="B")
            g.addition(nxt, f"xp{t}", f"ub{t}", name=f"plus{t}")
            filt.append(f"xf{t}")
            cedges.append((f"cx{t}", f"cu{t}"))
            xpre.append(f"xp{t}")
            uin.append(f"ub{t}")
        xs.append(x)
        us.append(u)
    xs.append(f"x{T}")
    if c.E_f.shape[0]:
        g.matmul(c.E_f, f"c{T}", f"x{T}", name=f"Ef{T}", label="E_f")
        g.observe(f"c{T}", c.z_f - c.e_f, precision=alpha * c.Theta_f, name=f"cost{T}")
        cedges.append((f"c{T}",))
    return I2CGraph(graph=g, dynamics=d, cost=c, priors=pr, alpha=alpha, layout=layout, x=tuple(xs), u=tuple(us),
                    filtered=tuple(filt), cost_edges=tuple(cedges), stack=tuple(stacks), s=tuple(ss),
                    x_pre=tuple(xpre), u_in=tuple(uin))
