"""Time-varying linear-Gaussian controllers read from the posterior of an LQR or I2C graph.

The controller is the posterior conditional ``p(u_t | x_t) = N(K_t x_t + k_t, Sigma_k_t)`` (Watson et al. 2019, Sec. 2.1,
"the conditional distribution p(u | x) can be found and used as a policy"). In a graph where ``x_t`` and
``u_t`` meet at a stack node ``s_t = [x_t; u_t]`` it depends only on the messages around that node: the
forward message of ``u_t`` (prior times its own cost terms) and the backward message of ``s_t`` (cost and
future); the forward message of ``x_t`` drops out because ``x_t`` is given. Two ways to read it:

* :func:`gains_from_messages` (the default everywhere) combines the two canonical messages in closed form:
  ``W = W_s[u, u] + W_u``, ``K = -W^-1 W_s[u, x]``, ``k = W^-1 (xi_s[u] + xi_u)``, ``Sigma_k = W^-1``;
* :func:`gains_from_conditional` asks the engine (:meth:`fgraph.Posterior.conditional`, exact dense
  elimination on the node's region, composites expanded). It gives the same numbers, but it is the slow
  general path: for ``n = 20, m = 5, T = 60`` it took 0.3 s against 0.02 s single-threaded, and 6 s with a
  multi-threaded BLAS on a loaded two-core machine (an SVD per node; ``benchmarks/lqr.py``).

:class:`LinearGaussianPolicy` holds the result; :func:`rollout` runs a policy on linear dynamics. The seed
paper's own closed forms (eqs. 7-9, with the scale matrices Gamma and Psi) are in :func:`paper_controller`,
which reads them from the factorised graph of :func:`i2c.graph.i2c_graph` (``layout="factorised"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from fgraph import linalg as la
from fgraph.validate import check_vector
from fgraph.exceptions import DimensionError, GraphError, ParameterError

__all__ = [
    "LinearGaussianPolicy",
    "TurnOffFactors",
    "controller",
    "gains_from_conditional",
    "gains_from_messages",
    "paper_controller",
    "stack_gains",
    "rollout",
    "turn_off_factors",
]


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class LinearGaussianPolicy:
    """A time-varying linear-Gaussian controller ``u_t ~ N(K_t x_t + k_t, cov_t)``.

    Attributes
    ----------
    K : ndarray, shape (T, m, n)
    k : ndarray, shape (T, m)
    cov : ndarray, shape (T, m, m)
    """

    K: np.ndarray
    k: np.ndarray
    cov: np.ndarray

    def __post_init__(self):
        K, k, cov = (np.asarray(v, float) for v in (self.K, self.k, self.cov))
        if K.ndim != 3 or k.shape != K.shape[:2] or cov.shape != K.shape[:2] + (K.shape[1],):
            raise DimensionError(f"policy: expected K (T, m, n), k (T, m), cov (T, m, m), got {K.shape}, "
                                 f"{k.shape}, {cov.shape}")
        for name, v in (("K", K), ("k", k), ("cov", cov)):
            object.__setattr__(self, name, _frozen(v))

    @property
    def horizon(self) -> int:
        """Number of steps ``T``."""
        return self.K.shape[0]

    def mean(self, t: int, x) -> np.ndarray:
        """``K_t x + k_t`` for ``x`` of shape ``(..., n)``."""
        return np.asarray(x, float) @ self.K[t].T + self.k[t]

    def sample(self, t: int, x, rng: np.random.Generator) -> np.ndarray:
        """One draw of ``u_t`` given ``x`` (the covariance may be singular)."""
        w, U = np.linalg.eigh(self.cov[t])
        root = U * np.sqrt(np.clip(w, 0.0, None))
        return self.mean(t, x) + root @ rng.standard_normal(self.K.shape[1])


class PolicyGains:
    """Mixin for result records with a ``policy`` (:class:`LinearGaussianPolicy`): its gains as attributes."""

    @property
    def K(self) -> np.ndarray:
        """Feedback gains ``(T, m, n)``."""
        return self.policy.K

    @property
    def k(self) -> np.ndarray:
        """Feedforward gains ``(T, m)``."""
        return self.policy.k

    @property
    def Sigma_k(self) -> np.ndarray:
        """Controller covariances ``(T, m, m)``."""
        return self.policy.cov


def _gather(rows):
    K = np.stack([r[0] for r in rows])
    k = np.stack([r[1] for r in rows])
    cov = np.stack([0.5 * (r[2] + np.swapaxes(r[2], -1, -2)) for r in rows])
    return K, k, cov


def gains_from_conditional(post, stack_nodes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``K, k, Sigma_k`` of ``p(u_t | x_t)`` from the engine's conditional at each stack node.

    Parameters
    ----------
    post : fgraph.Posterior
    stack_nodes : sequence of str
        Stack nodes ``s_t = [x_t; u_t]`` (interfaces ``in1 = x_t``, ``in2 = u_t``).

    Returns
    -------
    K : ndarray, shape (T, m, n)
    k : ndarray, shape (T, m)
    cov : ndarray, shape (T, m, m)
    """
    rows = []
    for node in stack_nodes:
        c = post.conditional(node, target="in2", given="in1")
        rows.append((c.K, c.k, c.cov))
    return _gather(rows)


def stack_gains(back, fwd_u, n: int, *, node: str = "stack", cov: bool = True) -> tuple:
    """``K, k, Sigma_k`` of ``p(u | x)`` from the two messages at a stack node ``s = [x; u]``, batched.

    With the backward message on ``s`` in canonical form ``(xi_s, W_s)`` and the forward message on the
    input ``(xi_u, W_u)``, ``p(u | x) ∝ exp(-[x; u]' W_s [x; u] / 2 + xi_s' [x; u]) exp(-u' W_u u / 2 + xi_u' u)``,
    so ``W = W_s[u, u] + W_u``, ``K = -W^-1 W_s[u, x]``, ``k = W^-1 (xi_s[u] + xi_u)``, ``Sigma_k = W^-1``.

    Parameters
    ----------
    back : fgraph.Gaussian, batch (...), dimension n + m
    fwd_u : fgraph.Gaussian, batch (...), dimension m
    n : int
        Dimension of ``x``.
    node : str
        The stack node's name (for errors).
    cov : bool
        Also return ``Sigma_k`` (False: None in its place, one solve with ``m`` columns fewer).

    Returns
    -------
    K : ndarray, shape (..., m, n)
    k : ndarray, shape (..., m)
    cov : ndarray, shape (..., m, m), or None

    Raises
    ------
    NumericalError
        When ``W`` is not positive definite (the input is not determined given the state).
    """
    xi_s, W_s = back.xi, back.precision
    W = la.sym(W_s[..., n:, n:] + fwd_u.precision)
    la.chol(W, f"precision of p(u | x) at stack node {node!r} (the input is not determined by the messages)")
    m = W.shape[-1]
    parts = [-W_s[..., n:, :n], (xi_s[..., n:] + fwd_u.xi)[..., None]]
    rhs = np.concatenate(parts + [np.broadcast_to(np.eye(m), W.shape)] if cov else parts, axis=-1)
    sol = la.solve(W, np.broadcast_to(rhs, W.shape[:-2] + rhs.shape[-2:]))
    return sol[..., :n], sol[..., n], la.sym(sol[..., n + 1:]) if cov else None


def gains_from_messages(post, stack_nodes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``K, k, Sigma_k`` of ``p(u_t | x_t)`` from the two canonical messages at each stack node
    (:func:`stack_gains`).

    Parameters
    ----------
    post : fgraph.Posterior
    stack_nodes : sequence of str

    Raises
    ------
    NumericalError
        When ``W`` is not positive definite (the input is not determined given the state).
    """
    g = post.graph
    rows = []
    for node in stack_nodes:
        n = g.edges[g.conn[node]["in1"]].dim
        back = post.message(*g.other_end(node, "out"))
        fwd_u = post.message(*g.other_end(node, "in2"))
        rows.append(stack_gains(back, fwd_u, n, node=node))
    return _gather(rows)


def controller(graph, post, *, covariance: str = "conditional", method: str = "messages") -> LinearGaussianPolicy:
    """The time-varying linear-Gaussian controller ``p(u_t | x_t)`` of a posterior.

    Parameters
    ----------
    graph : I2CGraph or LQRGraph
        A graph with stack nodes ``s_t = [x_t; u_t]`` (the stacked layout of :func:`i2c.graph.i2c_graph`, or
        :func:`i2c.lqr.lqr_graph`).
    post : fgraph.Posterior
        The engine's result on ``graph.graph``.
    covariance : {"conditional", "marginal"}
        ``Sigma_k``: the covariance of ``p(u_t | x_t)`` (default; the maximum-entropy covariance
        ``(R + B' P_{t+1} B)^-1 / alpha`` in the LQR limit, Watson et al. 2019, Sec. 2.1.1), or the marginal posterior
        covariance of ``u_t`` (Watson et al. 2019, eq. 9 as written, and the authors' code), which adds the posterior
        uncertainty of ``x_t`` seen through the gain.
    method : {"messages", "conditional"}
        :func:`gains_from_messages` (default) or :func:`gains_from_conditional`: the same conditional, in
        closed form from the two messages at the stack node or by the engine's general (dense, 3-30 times
        slower) elimination.

    Returns
    -------
    LinearGaussianPolicy
    """
    if getattr(graph, "layout", None) == "chain":
        return _chain_policy(graph, post, covariance)
    if not getattr(graph, "stack", ()):
        raise GraphError("the controller p(u_t | x_t) is read at the stack nodes s_t = [x_t; u_t]: build the graph "
                         "with layout='stacked' (the factorised layout has paper_controller())")
    if method == "conditional":
        K, k, cov = gains_from_conditional(post, graph.stack)
    elif method == "messages":
        K, k, cov = gains_from_messages(post, graph.stack)
    else:
        raise ParameterError(f"method must be 'conditional' or 'messages', got {method!r}")
    if covariance == "marginal":
        cov = np.stack([post.marginal(e).cov for e in graph.u])
    elif covariance != "conditional":
        raise ParameterError(f"covariance must be 'conditional' or 'marginal', got {covariance!r}")
    return LinearGaussianPolicy(K=K, k=k, cov=0.5 * (cov + np.swapaxes(cov, -1, -2)))


def _chain_policy(graph, post, covariance: str) -> LinearGaussianPolicy:
    """``p(u_t | x_t)`` of a chain E-step: the stack node's conditional, batched over the steps."""
    sections = post.sections()
    cond = sections.conditional("stack", target="in2", given="in1")
    T = graph.horizon
    n, m = graph.n, graph.m
    cov = cond.cov
    if covariance == "marginal":
        cov = sections.marginal("u").cov
    elif covariance != "conditional":
        raise ParameterError(f"covariance must be 'conditional' or 'marginal', got {covariance!r}")
    cov = np.broadcast_to(0.5 * (cov + np.swapaxes(cov, -1, -2)), (T, m, m))
    return LinearGaussianPolicy(K=np.broadcast_to(cond.K, (T, m, n)), k=np.broadcast_to(cond.k, (T, m)), cov=cov)


@dataclass(frozen=True, eq=False)
class TurnOffFactors:
    """The scale matrices of Watson et al. 2019, Section B.4 and the messages they are made of, per step ``t``.

    Notation: ``x'''_t = A_t x'_t + a_t + eta_t`` is the state before the input is added (edge ``xp_t``),
    ``u''_t = B_t u'_t`` the input's contribution (edge ``ub_t``), ``x_{t+1} = x'''_t + u''_t``.

    Attributes
    ----------
    Gamma : ndarray, shape (T, n, n)
        ``Gamma_{t+1} = Lambda_fwd(x'''_t) (Lambda_bwd(x_{t+1}) + Lambda_fwd(x'''_t))^-1`` (eq. 68), computed as
        ``(I + Lambda_bwd(x_{t+1}) Sigma_fwd(x'''_t))^-1`` so that a point-mass forward message is allowed.
    Psi : ndarray, shape (T, n, n)
        ``Psi_{t+1} = Sigma_fwd(x'''_t) (Lambda_fwd(x'''_t) + Lambda_bwd(x'''_t))`` (eq. 76 with eq. 73), i.e.
        ``I + Sigma_fwd(x'''_t) Lambda_bwd(x'''_t)``.
    Sigma_pre : ndarray, shape (T, n, n)
        Forward covariance of ``x'''_t`` ("process uncertainty": the filtered state uncertainty carried
        through the dynamics, plus the process noise).
    Sigma_in : ndarray, shape (T, n, n)
        Forward covariance of ``u''_t`` ("input uncertainty").
    Lambda_pre : ndarray, shape (T, n, n)
        Backward precision of ``x'''_t``, ``(Sigma_bwd(x_{t+1}) + Sigma_fwd(u''_t))^-1``.
    Lambda_next : ndarray, shape (T, n, n)
        Backward precision of ``x_{t+1}`` (``alpha P_{t+1}`` in the LQR limit).
    """

    Gamma: np.ndarray
    Psi: np.ndarray
    Sigma_pre: np.ndarray
    Sigma_in: np.ndarray
    Lambda_pre: np.ndarray
    Lambda_next: np.ndarray


def _need_factorised(graph):
    if getattr(graph, "layout", None) != "factorised":
        raise GraphError("Gamma and Psi live on the intermediate edges x'''_t and u''_t of Figure 2 of Watson et al. "
                         "(2019): build the graph with layout='factorised'")


def turn_off_factors(graph, post) -> TurnOffFactors:
    """Gamma and Psi of Watson et al. 2019, Section B.4 from the engine's messages on the factorised I2C graph.

    Parameters
    ----------
    graph : I2CGraph
        Built with ``layout="factorised"``.
    post : fgraph.Posterior

    Returns
    -------
    TurnOffFactors
    """
    _need_factorised(graph)
    rows = []
    n = graph.dynamics.n
    eye = np.eye(n)
    for t in range(graph.horizon):
        f_pre, b_pre = post.messages_on(graph.x_pre[t])
        b_next = post.messages_on(graph.x[t + 1])[1]
        S_pre = f_pre.cov
        L_pre = 0.5 * (b_pre.precision + b_pre.precision.T)
        L_next = 0.5 * (b_next.precision + b_next.precision.T)
        S_in = post.messages_on(graph.u_in[t])[0].cov
        Gamma = np.linalg.solve(eye + L_next @ S_pre, eye)
        Psi = eye + S_pre @ L_pre
        rows.append((Gamma, Psi, S_pre, S_in, L_pre, L_next))
    arr = [np.stack([r[i] for r in rows]) for i in range(6)]
    return TurnOffFactors(*(_frozen(a) for a in arr))


def paper_controller(graph, post) -> LinearGaussianPolicy:
    """The controller of Watson et al. 2019, eqs. 7-9, from the engine's messages on the factorised I2C graph.

    ``K_t = -Sigma_u_t B_t' Gamma_{t+1} Lambda_bwd(x_{t+1}) Psi_{t+1} A_t`` (eq. 7) with ``Sigma_u_t`` the
    marginal posterior covariance of ``u_t`` (eq. 81); ``k_t = mu_u_t - K_t mu_x_t`` (eq. 8 is eq. 77 with
    the ``mu_x`` term taken out); ``Sigma_k_t = Sigma_u_t`` (eq. 9).

    Gamma and Psi cancel exactly: with the filtered input covariance ``Sigma_u'_t`` (the input after its
    own cost innovation, eq. 19), eq. 7 equals ``-Sigma_u'_t B_t' Lambda_bwd(x'''_t) A_t
    = -(Lambda_u'_t + B_t' Lambda_bwd(x_{t+1}) B_t)^-1 B_t' Lambda_bwd(x_{t+1}) A_t``, the gain of
    ``p(u_t | x'''_t)``: the input given the state *after* the process noise of step ``t``. It is the gain of
    ``p(u_t | x_t)`` (:func:`controller`) when ``Sigma_eta = 0``. With process noise it does not attenuate
    as ``Sigma_eta`` grows, whereas ``p(u_t | x_t)``, whose gain has ``(Sigma_eta + Sigma_bwd(x_{t+1}))^-1``
    in place of ``Lambda_bwd(x_{t+1})``, turns off.

    Parameters
    ----------
    graph : I2CGraph
        Built with ``layout="factorised"``.
    post : fgraph.Posterior

    Returns
    -------
    LinearGaussianPolicy
    """
    _need_factorised(graph)
    f = turn_off_factors(graph, post)
    d = graph.dynamics
    Ks, ks, covs = [], [], []
    for t in range(graph.horizon):
        mu = post.marginal(graph.u[t])
        mx = post.marginal(graph.x[t]).mean
        K = -mu.cov @ d.B[t].T @ f.Gamma[t] @ f.Lambda_next[t] @ f.Psi[t] @ d.A[t]
        Ks.append(K)
        ks.append(mu.mean - K @ mx)
        covs.append(mu.cov)
    return LinearGaussianPolicy(K=np.stack(Ks), k=np.stack(ks), cov=np.stack(covs))


def rollout(dynamics, policy: LinearGaussianPolicy, x0, *, rng: np.random.Generator | None = None,
            noise: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Run a policy on linear dynamics ``x[t+1] = A_t x_t + B_t u_t + a_t (+ eta_t)``.

    Parameters
    ----------
    dynamics : LQRProblem or LinearGaussianDynamics
        Anything with per-step ``A (T, n, n)``, ``B (T, n, m)``, ``a (T, n)`` (and ``Sigma_eta`` when
        ``noise``).
    policy : LinearGaussianPolicy
    x0 : array_like, shape (n,)
    rng : numpy.random.Generator, optional
        Draws the policy's and the process noise when ``noise`` is true.
    noise : bool
        Sample ``u_t`` from the policy and add process noise; otherwise use the policy's mean.

    Returns
    -------
    xs : ndarray, shape (T + 1, n)
    us : ndarray, shape (T, m)
    """
    A, B, a = dynamics.A, dynamics.B, dynamics.a
    T, n, m = A.shape[0], A.shape[1], B.shape[2]
    if policy.horizon != T or policy.K.shape[1:] != (m, n):
        raise DimensionError(f"policy of horizon {policy.horizon} and gains {policy.K.shape[1:]} for dynamics "
                             f"of horizon {T} with (m, n) = {(m, n)}")
    if noise and rng is None:
        raise ParameterError("rollout with noise=True needs rng=")
    if noise and not hasattr(dynamics, "Sigma_eta"):
        raise GraphError("rollout with noise=True needs dynamics with Sigma_eta")
    xs = np.empty((T + 1, n))
    us = np.empty((T, m))
    xs[0] = check_vector(x0, "initial state", n)
    for t in range(T):
        us[t] = policy.sample(t, xs[t], rng) if noise else policy.mean(t, xs[t])
        xs[t + 1] = A[t] @ xs[t] + B[t] @ us[t] + a[t]
        if noise:
            w, U = np.linalg.eigh(dynamics.Sigma_eta[t])
            xs[t + 1] += (U * np.sqrt(np.clip(w, 0.0, None))) @ rng.standard_normal(n)
    return xs, us
