"""Expectation maximisation for linear-Gaussian I2C (Watson et al. 2019 Section 2.1, Algorithm 1).

**E-step** (:func:`estep`): build the graph of :func:`i2c.graph.i2c_graph` for the current priors and
``alpha`` and let the engine pass the messages (the forward pass is the "filter" with input innovations,
Watson et al. 2019, eqs. 18-29; the backward pass gives the smoothed marginals, eqs. 30-45). The E-step takes one linear
model per time step (:class:`~i2c.graph.LinearGaussianDynamics`, :class:`~i2c.lqr.CostObservation`), so a
nonlinear I2C supplies its linearisation and reuses it unchanged.

**M-step**: :func:`update_alpha` (Watson et al. 2019, eq. 6 with the update-ratio bound of eq. 10) and
:func:`update_priors` (``mu_u <- posterior mean``, ``Sigma_u <- posterior covariance``).

**Loop** (:func:`run_em`, :func:`solve_i2c`): E-step, convergence check, M-step, with an iteration limit and
a progress bar; the controller (:func:`i2c.policy.controller`) is read from the last E-step. The result is
an immutable :class:`I2CResult`.

Choices where the authors' code (``../shared/reference/i2c-reference-setup.md``) and the paper differ; we
follow the paper and say so:

* ``alpha`` is the paper's precision scale (cost precision ``alpha Theta``); the code uses
  ``alpha_c = 1 / alpha``.
* The M-step for ``alpha`` is the exact maximiser of the expected log-likelihood (eq. 6):
  ``alpha = N / E[sum_t (z_t - E_t x_t - F_t u_t - e_t)' Theta_t (...)]`` with the expectation under the
  joint posterior of ``(x_t, u_t)`` (its cross-covariance included, which eq. 6 leaves out; it vanishes for
  separable costs) and ``N`` the number of observed dimensions, ``sum_t rank(Theta_t)``. The terminal
  observation is included in both sums (eq. 6 sums ``t = 0..T`` but counts ``T d_z``; the code leaves the
  terminal step out of both).
* The bound of eq. 10 is a bound ``delta_alpha >= 1`` on the update ratio,
  ``1 / delta_alpha <= alpha_new / alpha_old <= delta_alpha`` (the KL divergence between successive
  observation models is monotone in the ratio; :func:`kl_ratio_bound` converts a KL bound into it). The
  code clips ``alpha_c`` to ``[tau, 2 - tau]`` times its old value, which bounds increases of ``alpha`` by
  ``1 / tau``; take ``delta_alpha = 1 / tau`` for the same limit on increases.
* The forward and backward passes run on the exact tree (joint state-input innovation, joint marginals);
  the code factorises the state and input updates, which is exact only for separable costs.
* The controller is the conditional of the joint posterior ``p(u_t | x_t)`` (Watson et al. 2019, Sec. 2.1); ``Sigma_k`` is
  its covariance by default, or the marginal posterior covariance of ``u_t`` (eq. 9 as written, and the
  code) with ``covariance="marginal"``. See :mod:`i2c.policy` for the paper's closed forms (eqs. 7-9).
* A convergence test on the relative change of the expected cost and of ``alpha`` ends the loop early
  (the code runs a fixed number of iterations); the terminal cost weight is the cost observation's own
  ``Theta_f`` (the code reuses the running ``Q``).

Examples
--------
>>> import numpy as np
>>> from i2c.lqr import LQRProblem, CostObservation
>>> from i2c.graph import LinearGaussianDynamics, I2CPriors
>>> from i2c.inference import solve_i2c
>>> prob = LQRProblem(A=[[1.0]], B=[[1.0]], Q=[[1.0]], R=[[1.0]], x0=[1.0], horizon=5)
>>> res = solve_i2c(LinearGaussianDynamics.from_lqr(prob), CostObservation.from_lqr(prob),
...                 I2CPriors.from_lqr(prob, Sigma_u=1e6), alpha=1e6, max_iter=1, progress=False)
>>> res.K.shape, res.n_iter
((5, 1, 1), 1)
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize as so

import fgraph as fg
from fgraph.exceptions import NumericalError, ParameterError

from i2c.graph import I2CGraph, I2CPriors, LinearGaussianDynamics, i2c_graph
from i2c.lqr import CostObservation
from i2c.checks import frozen
from i2c.policy import LinearGaussianPolicy, PolicyGains, controller
from i2c.progress import Progress

__all__ = [
    "EStep",
    "I2CChain",
    "I2CResult",
    "chain_controller",
    "estep_chain",
    "read_estep",
    "i2c_chain",
    "alpha_kl",
    "estep",
    "expected_cost",
    "kl_ratio_bound",
    "run_em",
    "solve_i2c",
    "update_alpha",
    "update_priors",
]


@dataclass(frozen=True, eq=False)
class EStep:
    """The posterior of one E-step.

    Attributes
    ----------
    graph : I2CGraph
    posterior : fgraph.Posterior
    x_mean : ndarray, shape (T + 1, n)
        Posterior (smoothed) state means.
    x_cov : ndarray, shape (T + 1, n, n)
    u_mean : ndarray, shape (T, m)
        Posterior input means.
    u_cov : ndarray, shape (T, m, m)
    xu_cov : ndarray, shape (T, n, m) or None
        Posterior state-input cross-covariances (stacked layout).
    filtered_mean, filtered_cov : ndarray, shapes (T, n), (T, n, n)
        The state after the cost innovation of its own step (Watson et al. 2019: ``x'_t``; "Filtered" in Figure 3).
    predicted_mean, predicted_cov : ndarray, shapes (T, n), (T, n, n)
        The forward message on ``x_{t+1}`` (Watson et al. 2019: ``x_{t+1}`` forward; "Prediction" in Figure 3).
    expected_cost : float
        Posterior expectation of the cost ``sum_t (z_t - E_t x_t - F_t u_t - e_t)' Theta_t (...)``, terminal
        step included (in cost units, without ``alpha``).
    mean_cost : float
        The cost of the posterior mean trajectory.
    dof : int
        Number of observed cost dimensions, ``sum_t rank(Theta_t)`` (terminal included).
    log_evidence : float or None
        Log evidence of the graph (None in the factorised layout, whose function differs by a constant).
    filtered_u_mean : ndarray, shape (T, m), or None
        The input part of the filtered joint (chain E-step only).
    """

    graph: I2CGraph = field(repr=False)
    posterior: fg.Posterior = field(repr=False)
    x_mean: np.ndarray
    x_cov: np.ndarray
    u_mean: np.ndarray
    u_cov: np.ndarray
    xu_cov: np.ndarray | None
    filtered_mean: np.ndarray
    filtered_cov: np.ndarray
    predicted_mean: np.ndarray
    predicted_cov: np.ndarray
    expected_cost: float
    mean_cost: float
    dof: int
    log_evidence: float | None
    filtered_u_mean: np.ndarray | None = None


def _sym(a):
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def expected_cost(graph: I2CGraph, post) -> float:
    """Posterior expectation of the cost (the ``tr(Theta Sigma_xi_hat)`` of Watson et al. 2019, eq. 6), terminal included.

    Reads the marginals of the observed edges ``c_t = E_t x_t + F_t u_t`` (stacked layout: one edge, the
    exact joint; factorised: the sum of the ``E x`` and ``F u`` branches, whose cross term does not enter
    the trace for a separable cost).
    """
    c = graph.cost
    total = 0.0
    T = graph.horizon
    for t, group in enumerate(graph.cost_edges):
        margs = [post.marginal(e) for e in group]
        mean = sum(mg.mean for mg in margs)
        cov = sum(mg.cov for mg in margs)
        if t < T:
            r, W = c.z[t] - c.e[t] - mean, c.Theta[t]
        else:
            r, W = c.z_f - c.e_f - mean, c.Theta_f
        total += float(r @ W @ r + np.sum(W * cov))
    return total


def _dof(Theta, Theta_f) -> int:
    """Number of observed cost dimensions, ``sum_t rank(Theta_t)``, terminal included."""
    terminal = int(np.linalg.matrix_rank(Theta_f)) if Theta_f is not None and Theta_f.size else 0
    Theta = np.asarray(Theta)
    if Theta.ndim == 3 and (Theta == Theta[:1]).all():  # the same weights every step: one rank, not T
        return Theta.shape[0] * int(np.linalg.matrix_rank(Theta[0])) + terminal
    return int(np.sum(np.linalg.matrix_rank(Theta))) + terminal


def _log_evidence(post):
    """The posterior's log evidence as a float, or None where the engine cannot form it."""
    try:
        return float(post.log_evidence)
    except fg.FGraphError:
        return None


def estep(dynamics: LinearGaussianDynamics, cost: CostObservation, priors: I2CPriors, alpha: float, *,
          layout: str = "stacked") -> EStep:
    """One E-step: the posterior of states and inputs by message passing on the I2C graph.

    Parameters
    ----------
    dynamics : LinearGaussianDynamics
        One linear(ised) dynamics model per step.
    cost : CostObservation
        One linear(ised) cost observation per step.
    priors : I2CPriors
    alpha : float
        Scale of the cost precision.
    layout : {"stacked", "factorised"}
        Graph layout (see :mod:`i2c.graph`).

    Returns
    -------
    EStep
    """
    ig = i2c_graph(dynamics, cost, priors, alpha, layout=layout)
    sched = fg.schedule(ig.graph, ig.targets)
    post = fg.run(ig.graph, sched)
    n = dynamics.n
    xm = [post.marginal(e) for e in ig.x]
    um = [post.marginal(e) for e in ig.u]
    xu = None
    if ig.layout == "stacked":
        xu = np.stack([post.marginal(e).cov[:n, n:] for e in ig.s])
    filt = [post.messages_on(e)[0] for e in ig.filtered]
    pred = [post.messages_on(e)[0] for e in ig.x[1:]]
    x_mean = np.stack([g.mean for g in xm])
    u_mean = np.stack([g.mean for g in um])
    evidence = None
    if ig.layout == "stacked":
        evidence = _log_evidence(post)
    return EStep(
        graph=ig, posterior=post,
        x_mean=frozen(x_mean), x_cov=frozen(_sym(np.stack([g.cov for g in xm]))),
        u_mean=frozen(u_mean), u_cov=frozen(_sym(np.stack([g.cov for g in um]))),
        xu_cov=None if xu is None else frozen(xu),
        filtered_mean=frozen(np.stack([f.mean[:n] for f in filt])),
        filtered_cov=frozen(_sym(np.stack([f.cov[:n, :n] for f in filt]))),
        predicted_mean=frozen(np.stack([f.mean for f in pred])),
        predicted_cov=frozen(_sym(np.stack([f.cov for f in pred]))),
        expected_cost=expected_cost(ig, post), mean_cost=cost.cost(x_mean, u_mean), dof=_dof(cost.Theta, cost.Theta_f),
        log_evidence=evidence,
    )


# --------------------------------------------------------------------------- the E-step on a chain
@dataclass(frozen=True, eq=False)
class I2CChain:
    """The stacked I2C graph as an :class:`fgraph.Chain` (one section, parameters per step).

    The section is the stacked layout of :mod:`i2c.graph` for one step: ``s = [x; u]`` with the input prior
    on ``u``, the cost branch (``[E F] s``, or the features ``h(s)`` as a nonlinear node,
    :mod:`i2c.approximate`) observed with precision ``alpha Theta``, and the dynamics branch
    (``x_next = [A B] s + w``, ``w ~ N(a, Sigma_eta)``, or ``f(s) + w``); the head is the prior on ``x_0``, the
    tail the terminal cost on the edge ``cf``. Running it costs one section's schedule whatever the horizon,
    in parallel over time.

    Attributes
    ----------
    chain : fgraph.Chain
    priors : I2CPriors
    alpha : float
    target : ndarray, shape (T, dz)
        What the cost edge ``c`` is observed at (``z - e`` of a linear cost).
    Theta : ndarray, shape (T, dz, dz)
        The cost weights (precision ``alpha Theta``).
    target_f, Theta_f : ndarray or None
        The same for the terminal cost edge ``cf`` (None without one).
    dynamics, cost : LinearGaussianDynamics, CostObservation or None
        The linear models it was built from (:func:`i2c_chain`).
    """

    chain: fg.Chain
    priors: I2CPriors
    alpha: float
    target: np.ndarray
    Theta: np.ndarray
    target_f: np.ndarray | None = None
    Theta_f: np.ndarray | None = None
    dynamics: LinearGaussianDynamics | None = None
    cost: CostObservation | None = None
    layout: str = "chain"

    @property
    def horizon(self) -> int:
        """Number of steps ``T``."""
        return self.priors.horizon

    @property
    def n(self) -> int:
        """State dimension."""
        return self.priors.x0_mean.shape[-1]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.priors.u_mean.shape[-1]

    @property
    def dof(self) -> int:
        """Number of observed cost dimensions, ``sum_t rank(Theta_t)`` (terminal included)."""
        return _dof(self.Theta, self.Theta_f)

    def replace(self, **changes) -> "I2CChain":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


def i2c_chain(dynamics: LinearGaussianDynamics, cost: CostObservation, priors: I2CPriors,
              alpha: float) -> I2CChain:
    """Build the I2C graph of one E-step as a chain (see :class:`I2CChain`)."""
    from i2c.graph import _check_inputs

    alpha = _check_inputs(dynamics, cost, priors, alpha)
    d, c, pr = dynamics, cost, priors
    n = d.n
    P = fg.per_step
    sec = fg.Graph("I2C section")
    sec.variable("x", n)
    sec.source("u", P(pr.u_mean), P(pr.u_cov), name="uprior")
    sec.stack("s", "x", "u", name="stack")
    sec.equality("s", "sc", "sd", name="s.=")
    sec.matmul(P(np.concatenate([c.E, c.F], axis=-1)), "c", "sc", name="EF", label="[E F]")
    sec.observe("c", P(c.z - c.e), precision=P(alpha * c.Theta), name="cost")
    sec.matmul(P(np.concatenate([d.A, d.B], axis=-1)), "y", "sd", name="AB", label="[A B]")
    sec.source("w", P(d.a), P(d.Sigma_eta), name="noise")
    sec.addition("x_next", "y", "w", name="plus")
    head = fg.Graph("x0 prior")
    head.source("x", pr.x0_mean, pr.x0_cov, name="x0prior")
    tail = None
    terminal = bool(c.E_f.shape[0])
    if terminal:
        tail = fg.Graph("terminal cost")
        tail.matmul(c.E_f, "cf", "x_next", name="Ef", label="E_f")
        tail.observe("cf", c.z_f - c.e_f, precision=alpha * c.Theta_f, name="cost_f")
    chain = fg.Chain(sec, d.horizon, carry=("x", "x_next"), head=head, tail=tail, name="I2C")
    return I2CChain(chain=chain, priors=pr, alpha=alpha, target=c.z - c.e, Theta=c.Theta,
                    target_f=c.z_f - c.e_f if terminal else None, Theta_f=c.Theta_f if terminal else None,
                    dynamics=d, cost=c)


def read_estep(ic: I2CChain, post, *, mean_cost=None) -> EStep:
    """The :class:`EStep` of a run of an I2C chain.

    Parameters
    ----------
    ic : I2CChain
        The chain that ran (``ic.chain`` is ``post.chain``).
    post : fgraph.chain.ChainPosterior
    mean_cost : callable, optional
        ``mean_cost(x_mean, u_mean) -> float``, the cost of the posterior mean trajectory (default: the
        linear cost model's).

    Returns
    -------
    EStep
    """
    sections = post.sections()
    n, T = ic.n, ic.horizon
    xm = post.marginal("x")
    um = sections.marginal("u")
    sm = sections.marginal("s")
    cm = sections.marginal("c")
    filt = sections.messages_on("sd")[0].to("moments")
    pred = post.forward()
    x_mean = np.array(xm.mean)
    u_mean = np.array(um.mean)
    r = ic.target - cm.mean
    total = float(np.einsum("ti,tij,tj->", r, ic.Theta, r) + np.sum(ic.Theta * cm.cov))
    if ic.Theta_f is not None:
        if ic.cost is not None:  # a linear terminal cost: cf = E_f x_T
            Ef, mT, VT = ic.cost.E_f, xm.mean[T], xm.cov[T]
            cf_mean, cf_cov = Ef @ mT, Ef @ VT @ Ef.T
        else:
            cf = fg.chain.tail_posterior(post).marginal("cf")
            cf_mean, cf_cov = cf.mean, cf.cov
        rf = ic.target_f - cf_mean
        total += float(rf @ ic.Theta_f @ rf + np.sum(ic.Theta_f * cf_cov))
    if mean_cost is None:
        if ic.cost is None:
            raise ParameterError("read_estep: a chain built from nonlinear nodes has no linear cost model: give "
                                 "mean_cost(x_mean, u_mean)")
        mean_cost = ic.cost.cost
    return EStep(
        graph=ic, posterior=post,
        x_mean=frozen(x_mean), x_cov=frozen(_sym(np.array(xm.cov))),
        u_mean=frozen(u_mean), u_cov=frozen(_sym(np.array(um.cov))),
        xu_cov=frozen(np.array(sm.cov[:, :n, n:])),
        filtered_mean=frozen(np.array(filt.mean[:, :n])),
        filtered_cov=frozen(_sym(np.array(filt.cov[:, :n, :n]))),
        predicted_mean=frozen(np.array(pred.mean[1:])),
        predicted_cov=frozen(_sym(np.array(pred.cov[1:]))),
        expected_cost=total, mean_cost=float(mean_cost(x_mean, u_mean)), dof=ic.dof,
        log_evidence=_log_evidence(post), filtered_u_mean=frozen(np.array(filt.mean[:, n:])),
    )


def estep_chain(dynamics: LinearGaussianDynamics, cost: CostObservation, priors: I2CPriors, alpha: float,
                *, method: str = "auto") -> EStep:
    """One E-step on the chain form of the stacked graph (the same posterior as :func:`estep`)."""
    ic = i2c_chain(dynamics, cost, priors, alpha)
    return read_estep(ic, fg.run(ic.chain, method=method))


def chain_controller(step: EStep, *, covariance: str = "conditional") -> LinearGaussianPolicy:
    """``p(u_t | x_t)`` of a chain E-step, batched over the steps (the stack node's conditional)."""
    return controller(step.graph, step.posterior, covariance=covariance)


# --------------------------------------------------------------------------- M-step
def alpha_kl(ratio, dz: int):
    """KL divergence between successive cost observation models for ``alpha_new / alpha_old = ratio``.

    With ``Sigma_xi = (alpha Theta)^-1``, ``KL(N(0, Sigma_old) || N(0, Sigma_new)) = dz (r - 1 - log r) / 2``
    (Watson et al. 2019, eq. 10), zero at ``r = 1`` and increasing in ``r`` for ``r > 1``.
    """
    r = np.asarray(ratio, float)
    return 0.5 * dz * (r - 1.0 - np.log(r))


def kl_ratio_bound(delta_xi: float, dz: int) -> float:
    """The update-ratio bound ``delta_alpha > 1`` that keeps an increase of ``alpha`` within KL ``delta_xi``.

    Examples
    --------
    >>> r = kl_ratio_bound(0.01, 3)
    >>> round(float(r), 4), round(float(alpha_kl(r, 3)), 6)
    (1.12, 0.01)
    """
    if not delta_xi > 0 or dz < 1:
        raise ParameterError(f"kl_ratio_bound needs delta_xi > 0 and dz >= 1, got {delta_xi!r}, {dz!r}")
    hi = 2.0
    while alpha_kl(hi, dz) < delta_xi:
        hi *= 2.0
    return float(so.brentq(lambda r: alpha_kl(r, dz) - delta_xi, 1.0 + 1e-15, hi, xtol=1e-14, rtol=1e-14))


def update_alpha(step: EStep, alpha: float, *, delta_alpha: float | None = None) -> float:
    """The M-step for ``alpha`` (Watson et al. 2019, eq. 6), with the update-ratio bound of eq. 10.

    Parameters
    ----------
    step : EStep
    alpha : float
        The value used in the E-step.
    delta_alpha : float, optional
        Bound ``>= 1`` on the ratio: ``alpha / delta_alpha <= alpha_new <= alpha delta_alpha``.

    Returns
    -------
    float
        ``dof / expected_cost``, clipped to the bound.
    """
    if step.expected_cost <= 0 or not np.isfinite(step.expected_cost):
        raise NumericalError(f"the expected cost is {step.expected_cost!r}; alpha = dof / expected cost needs it "
                             f"positive and finite")
    new = step.dof / step.expected_cost
    if delta_alpha is not None:
        if not delta_alpha >= 1.0:
            raise ParameterError(f"delta_alpha must be >= 1 (a bound on alpha_new / alpha_old), got {delta_alpha!r}")
        new = float(np.clip(new, alpha / delta_alpha, alpha * delta_alpha))
    return float(new)


def update_priors(step: EStep) -> I2CPriors:
    """The M-step for the input priors: ``mu_u <- posterior mean``, ``Sigma_u <- posterior covariance``."""
    return step.graph.priors.replace(u_mean=step.u_mean, u_cov=step.u_cov)


# --------------------------------------------------------------------------- the loop
@dataclass(frozen=True, eq=False)
class I2CResult(PolicyGains):
    """The result of I2C: the controller, the EM history and the final posterior.

    Attributes
    ----------
    policy : LinearGaussianPolicy
        ``u_t ~ N(K_t x_t + k_t, Sigma_k_t)`` from the last E-step.
    alpha : ndarray, shape (n_iter,)
        The ``alpha`` of each E-step.
    expected_cost : ndarray, shape (n_iter,)
        Posterior expected cost of each E-step.
    mean_cost : ndarray, shape (n_iter,)
        Cost of the posterior mean trajectory of each E-step.
    log_evidence : ndarray, shape (n_iter,)
        Log evidence (marginal likelihood) of each E-step; EM does not decrease it (NaN where the layout
        gives none).
    x_mean, x_cov, u_mean, u_cov : ndarray
        Posterior of the last E-step (see :class:`EStep`).
    priors : I2CPriors
        The priors of the last E-step.
    estep : EStep
        The last E-step.
    n_iter : int
        Number of E-steps.
    converged : bool
        Whether the convergence test (not the iteration limit) ended the loop.
    """

    policy: LinearGaussianPolicy
    alpha: np.ndarray
    expected_cost: np.ndarray
    mean_cost: np.ndarray
    log_evidence: np.ndarray
    x_mean: np.ndarray
    x_cov: np.ndarray
    u_mean: np.ndarray
    u_cov: np.ndarray
    priors: I2CPriors = field(repr=False)
    estep: EStep = field(repr=False)
    n_iter: int = 0
    converged: bool = False


def _relchange(new, old):
    return abs(new - old) / max(abs(old), np.finfo(float).tiny)


def run_em(model, priors: I2CPriors, alpha: float, *, max_iter: int = 100, tol: float = 1e-6,
           delta_alpha: float | None = None, learn_alpha: bool = True, learn_priors: bool = True,
           layout: str = "chain", covariance: str = "conditional", method: str = "messages",
           progress: bool = True) -> I2CResult:
    """Run I2C's EM loop (Watson et al. 2019, Algorithm 1) on linear(ised) models.

    Parameters
    ----------
    model : (LinearGaussianDynamics, CostObservation) or callable
        The models of every step, or ``model(last) -> (dynamics, cost)`` called before each E-step with the
        previous :class:`EStep` (None at first): the hook where a nonlinear I2C relinearises.
    priors : I2CPriors
    alpha : float
        Initial ``alpha``.
    max_iter : int
        Largest number of E-steps (``1``: a single forward-backward pass, no M-step).
    tol : float
        Stop when the relative changes of the expected cost and of ``alpha`` between E-steps are both
        below ``tol``.
    delta_alpha : float, optional
        Bound on the ``alpha`` update ratio (eq. 10); None: unbounded.
    learn_alpha, learn_priors : bool
        Which M-step updates to make.
    layout : {"chain", "stacked", "factorised"}
        Graph layout: ``"chain"`` is the stacked graph as an :class:`fgraph.Chain` (one section scheduled
        once, run by parallel scans; the fast default for long horizons); ``"stacked"`` and ``"factorised"``
        unroll it (see :mod:`i2c.graph`). The controller needs ``"chain"`` or ``"stacked"``.
    covariance : {"conditional", "marginal"}
        ``Sigma_k`` of the controller (see :func:`i2c.policy.controller`).
    method : {"messages", "conditional"}
        How the controller is read (see :func:`i2c.policy.controller`).
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    I2CResult
    """
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ParameterError(f"max_iter must be a positive integer, got {max_iter!r}")
    if not tol >= 0:
        raise ParameterError(f"tol must be non-negative, got {tol!r}")
    if callable(model):
        get_model: Callable = model
    else:
        try:
            dyn, cst = model
        except (TypeError, ValueError):
            raise ParameterError("model must be (dynamics, cost) or a callable returning them") from None
        get_model = lambda last: (dyn, cst)
    alpha = float(alpha)
    alphas, costs, mcosts, evid = [], [], [], []
    last = None
    converged = False
    with Progress(max_iter, "I2C EM", enabled=progress and max_iter > 1) as bar:
        for it in range(max_iter):
            dynamics, cost = get_model(last)
            if layout == "chain":
                step = estep_chain(dynamics, cost, priors, alpha)
            else:
                step = estep(dynamics, cost, priors, alpha, layout=layout)
            alphas.append(alpha)
            costs.append(step.expected_cost)
            mcosts.append(step.mean_cost)
            evid.append(np.nan if step.log_evidence is None else step.log_evidence)
            last = step
            bar.update(it + 1, alpha=alpha, cost=step.mean_cost)
            if it > 0 and _relchange(costs[-1], costs[-2]) <= tol and _relchange(alphas[-1], alphas[-2]) <= tol:
                converged = True
                break
            if it == max_iter - 1:
                break
            if learn_alpha:
                alpha = update_alpha(step, alpha, delta_alpha=delta_alpha)
            if learn_priors:
                priors = update_priors(step)
    if layout == "chain":
        pol = chain_controller(last, covariance=covariance)
    else:
        pol = controller(last.graph, last.posterior, covariance=covariance, method=method)
    return I2CResult(policy=pol, alpha=frozen(alphas), expected_cost=frozen(costs), mean_cost=frozen(mcosts),
                     log_evidence=frozen(evid), x_mean=last.x_mean, x_cov=last.x_cov, u_mean=last.u_mean,
                     u_cov=last.u_cov, priors=priors, estep=last, n_iter=len(alphas), converged=converged)


def solve_i2c(dynamics: LinearGaussianDynamics, cost: CostObservation, priors: I2CPriors, alpha: float,
              **options) -> I2CResult:
    """Linear-Gaussian I2C: :func:`run_em` on fixed linear models (options as for :func:`run_em`)."""
    return run_em((dynamics, cost), priors, alpha, **options)
