"""Filtering, smoothing and sampling by message passing.

Kalman filtering, smoothing and posterior sampling as message passing on the chain graph.

Nothing here is a Kalman recursion: :func:`kalman.graph.build_chain` assembles the model from :mod:`fgraph`
nodes as a chain of sections, :func:`fgraph.run` computes its messages (by parallel scans over time), and
every number is read from the run's :class:`fgraph.ChainPosterior`. A single step, or a graph built with
:func:`kalman.build_graph` and passed as ``chain=``, runs on the unrolled graph and is read from its
:class:`fgraph.Posterior` instead; the two are the same factors.

* The **filter** is the forward messages: on ``xp[t]`` the one-step prediction, after the measurement
  block, on the carry edge ``x[t]``, the filtered density; the log-likelihood ``log p(y)`` is the evidence
  of the graph (``log_evidence``).
* The **smoother** is the marginals of the state edges. ``method="rts"`` schedules the backward messages
  in canonical form (``backward="canonical"``; an information-form backward pass, equivalent to the RTS
  smoother); ``method="dual"`` in the dual form ``(xi_tilde, W_tilde)`` (``backward="dual"``, the modified
  Bryson-Frazier smoother, which needs no inversion and is safe for unobservable systems).
* The **lag-one cross-covariances** ``Cov(x[t+1], x[t] | y)`` are the chain posterior's
  :meth:`~fgraph.ChainPosterior.cross_cov` (transposed), or on the unrolled graph the joint of the two
  state edges (:meth:`fgraph.Posterior.joint`).
* **Posterior samples** are the chain posterior's :meth:`~fgraph.ChainPosterior.sample` (backward
  sampling). Where that sampler cannot run (one step, or singular predicted covariances), they are drawn
  forward in time from ``p(x[0] | y)`` and the conditionals ``p(x[t+1] | A_t x[t], y)`` that the unrolled
  graph's posterior reads around each sum node (:meth:`fgraph.Posterior.conditional`).

Examples
--------
>>> import numpy as np
>>> from kalman import LGSSM, kalman_filter, kalman_smoother
>>> model = LGSSM(A=1.0, C=1.0, Q=1.0, R=1.0, m0=[0.0], P0=1.0)
>>> y = [[1.0], [2.0]]
>>> kf = kalman_filter(model, y)
>>> kf.filtered_means[:, 0]      # 1/2, then (1/2 + 3/2 * 2) / (1 + 3/2)
array([0.5, 1.4])
>>> ks = kalman_smoother(model, y)
>>> ks.smoothed_means[:, 0]        # 0.5 + (1/2) / (3/2) * (1.4 - 0.5)
array([0.8, 1.4])
>>> round(float(ks.log_likelihood), 6)   # log N(1; 0, 2) + log N(2; 0.5, 2.5)
-3.342596
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

import fgraph as fg
from fgraph import linalg as la
from fgraph.chain import check_method

from kalman.graph import ChainGraph, KalmanChain, build_chain, build_graph
from kalman.model import LGSSM, check_count, rng_from

__all__ = [
    "METHODS",
    "FilterResult",
    "SmootherResult",
    "chain_schedule",
    "kalman_filter",
    "kalman_smoother",
    "sample_posterior",
]

#: Smoother variants and the backward form the engine's schedule uses for each.
METHODS = {"rts": "canonical", "dual": "dual"}


@dataclass(frozen=True, eq=False)
class FilterResult:
    """Filtered and predicted densities, and the log-likelihood.

    Attributes
    ----------
    filtered_means : ndarray, shape (..., T, n)
        Means of ``p(x[t] | y[0:t])``.
    filtered_covs : ndarray, shape (..., T, n, n)
        Covariances of ``p(x[t] | y[0:t])``.
    predicted_means : ndarray, shape (..., T, n)
        Means of ``p(x[t] | y[0:t-1])`` (the prior mean ``m0`` at ``t = 0``).
    predicted_covs : ndarray, shape (..., T, n, n)
        Covariances of ``p(x[t] | y[0:t-1])`` (``P0`` at ``t = 0``). On the chain path both are computed
        when first read (from the filtered densities through one batched run of the transition).
    log_likelihood : ndarray, shape (...)
        ``log p(y)`` of the observed entries (a float array of shape ``()`` for one sequence).
    plan : fgraph.ChainPlan or None
        How the chain path ran (its strategy, why, and any fallback); None for a run on the unrolled graph.
    """

    filtered_means: np.ndarray
    filtered_covs: np.ndarray
    _predicted: object = field(repr=False)  # (means, covs), or a function giving them on first use
    log_likelihood: np.ndarray
    plan: fg.ChainPlan | None = None

    @property
    def predicted_means(self) -> np.ndarray:
        return self._predictions()[0]

    @property
    def predicted_covs(self) -> np.ndarray:
        return self._predictions()[1]

    def _predictions(self):
        if callable(self._predicted):  # the chain path computes them when first read
            object.__setattr__(self, "_predicted", self._predicted())
        return self._predicted


@dataclass(frozen=True, eq=False)
class SmootherResult:
    """Smoothed densities, cross-covariances, log-likelihood.

    Attributes
    ----------
    smoothed_means : ndarray, shape (..., T, n)
        Means of ``p(x[t] | y)``.
    smoothed_covs : ndarray, shape (..., T, n, n)
        Covariances of ``p(x[t] | y)``.
    cross_covs : ndarray, shape (..., T-1, n, n)
        ``cross_covs[t] = Cov(x[t+1], x[t] | y)`` (pykalman's ``pairwise_covariances[t+1]``).
    log_likelihood : ndarray, shape (...)
        ``log p(y)`` of the observed entries.
    filter : FilterResult
        The forward messages of the same run.
    method : str
        ``"rts"`` or ``"dual"``.
    plan : fgraph.ChainPlan or None
        How the chain path ran (its strategy, why, and any fallback); None for a run on the unrolled graph.
    """

    smoothed_means: np.ndarray
    smoothed_covs: np.ndarray
    cross_covs: np.ndarray
    log_likelihood: np.ndarray
    filter: FilterResult
    method: str
    plan: fg.ChainPlan | None = None


def chain_schedule(chain: ChainGraph, method: str | None = "rts") -> fg.Schedule:
    """The engine's schedule of the filter or a smoother.

    Parameters
    ----------
    chain : ChainGraph
    method : {"rts", "dual", None}
        Smoother variant; None schedules only the forward messages (the filter).
    """
    _check_chain(chain)
    if method is None:
        return fg.schedule(chain.graph, messages=chain.forward_messages())
    _check_method(method)
    return fg.schedule(
        chain.graph, targets=list(chain.state), messages=chain.forward_messages(), backward=METHODS[method]
    )


def _check_method(method) -> str:
    if not isinstance(method, str) or method not in METHODS:
        raise fg.ScheduleError(f"unknown smoother method {method!r}; the methods are {sorted(METHODS)}")
    return method


def _check_chain(chain) -> None:
    if not isinstance(chain, ChainGraph):
        raise fg.ParameterError(f"chain= takes a ChainGraph from kalman.build_graph, got {type(chain).__name__}")


def _moments(msg: fg.Gaussian, batch: tuple):
    m, V = msg.mean, msg.cov
    n = m.shape[-1]
    return np.broadcast_to(m, batch + (n,)), np.broadcast_to(V, batch + (n, n))


def _fwd(chain: ChainGraph, post: fg.Posterior, edge: str) -> fg.Gaussian:
    """The forward message on ``edge``."""
    return post.message(*chain.graph.edges[edge].tail_end())


def _read_filter(chain: ChainGraph, post: fg.Posterior) -> FilterResult:
    batch = chain.batch_shape
    fm, fc, pm, pc = [], [], [], []
    for t in range(chain.T):
        pred = _fwd(chain, post, chain.predicted[t])
        filt = _fwd(chain, post, chain.filtered[t])
        a, b = _moments(pred, batch)
        pm.append(a)
        pc.append(b)
        a, b = _moments(filt, batch)
        fm.append(a)
        fc.append(b)
    ll = np.broadcast_to(np.asarray(post.log_evidence, float), batch)
    return FilterResult(
        filtered_means=np.stack(fm, -2),
        filtered_covs=np.stack(fc, -3),
        _predicted=(np.stack(pm, -2), np.stack(pc, -3)),
        log_likelihood=np.array(ll),
    )


def _prepare(model, y, u, chain):
    if chain is None:
        if not isinstance(model, LGSSM):
            raise fg.ParameterError(f"expected an LGSSM model first, got {type(model).__name__}")
        chain = build_graph(model, y, u)
    _check_chain(chain)
    return chain


def kalman_filter(model: LGSSM, y, u=None, *, chain: ChainGraph | None = None, strategy: str = "auto",
                  block: int | None = None) -> FilterResult:
    """Filter: the forward messages of the chain graph.

    Parameters
    ----------
    model : LGSSM
    y : array_like, shape (..., T, m)
        Observations; NaN marks missing entries; leading dimensions are a batch of sequences.
    u : array_like, shape (..., T, p), optional
        Known inputs.
    chain : ChainGraph, optional
        A graph already built with :func:`kalman.build_graph` for these data (``model``, ``y``, ``u``
        are then ignored).
    strategy : {"auto", "sequential", "parallel", "steady-state", "blocked"}
        How the chain path runs (:func:`fgraph.chain.plan_chain`); ``"auto"`` chooses from the model's
        shape. The result's ``plan`` says what ran. Not used on the unrolled graph (``chain=`` given, or
        a single step).
    block : int, optional
        Sections per block of the ``"blocked"`` strategy.

    Returns
    -------
    FilterResult

    Examples
    --------
    >>> from kalman import LGSSM, kalman_filter
    >>> res = kalman_filter(LGSSM(A=1.0, C=1.0, Q=1.0, R=1.0, m0=[0.0], P0=1.0), [[1.0]])
    >>> res.filtered_means, res.predicted_covs
    (array([[0.5]]), array([[[1.]]]))
    """
    check_method(strategy, block)
    if chain is None and _use_chain(model, y):
        kc = build_chain(model, y, u)
        return _chain_filter(kc, fg.run(kc.chain, smooth=False, method=strategy, block=block))
    chain = _prepare(model, y, u, chain)
    post = fg.run(chain.graph, chain_schedule(chain, None))
    return _read_filter(chain, post)


def _use_chain(model, y) -> bool:
    """The chain path (one section, parallel scans) serves every model with at least two steps."""
    return isinstance(model, LGSSM) and np.shape(y)[-2] >= 2 if np.ndim(y) >= 2 else False


def _steps_last(a: np.ndarray, nb: int, core: int) -> np.ndarray:
    """Chain results are stacked over steps first: move that axis behind the batch axes."""
    return np.moveaxis(a, 0, nb) if nb else a


def _full(a, shape) -> np.ndarray:
    """``a`` with the full ``shape``: itself when it has it, else a read-only broadcast view (a batch of
    sequences through one model shares its covariances: they are not copied once per sequence)."""
    a = np.asarray(a)
    return a if a.shape == shape else np.broadcast_to(a, shape)


def _chain_filter(kc: KalmanChain, post) -> FilterResult:
    nb, batch = len(kc.batch_shape), kc.batch_shape
    n, model = kc.n, kc.model
    filt = post.forward()  # the carry edges x[0..T-1]

    def moments(msg, T, first=None):
        msg = msg.to("moments") if msg.form != "moments" else msg
        m = _full(msg.mean, (T,) + batch + (n,))
        V = _full(msg.cov, (T,) + batch + (n, n))
        if first is not None:
            m = np.concatenate([np.broadcast_to(first[0], (1,) + batch + (n,)), m])
            V = np.concatenate([np.broadcast_to(first[1], (1,) + batch + (n, n)), V])
        return _steps_last(m, nb, 1), _steps_last(V, nb, 2)

    def predictions():
        pred = post.forward_message("xp")  # the sections' predictions x[1..T-1]; x[0]'s is the prior
        return moments(pred, kc.T - 1, (np.asarray(model.m0, float), np.asarray(model.P0, float)))

    fm, fc = moments(filt, kc.T)
    ll = np.broadcast_to(np.asarray(post.log_evidence, float), batch)
    return FilterResult(filtered_means=fm, filtered_covs=fc, _predicted=predictions,
                        log_likelihood=np.array(ll), plan=post.plan)


def _chain_smoother(kc: KalmanChain, post, method: str) -> SmootherResult:
    nb, batch, n = len(kc.batch_shape), kc.batch_shape, kc.n
    marg = post.marginal("x")
    sm = _steps_last(_full(marg.mean, (kc.T,) + batch + (n,)), nb, 1)
    sc = _steps_last(_full(marg.cov, (kc.T,) + batch + (n, n)), nb, 2)
    cc = np.swapaxes(post.cross_cov(), -1, -2)  # Cov(x[t+1], x[t])
    cc = _steps_last(_full(cc, (kc.T - 1,) + batch + (n, n)), nb, 2)
    filt = _chain_filter(kc, post)
    return SmootherResult(smoothed_means=sm, smoothed_covs=sc, cross_covs=cc,
                          log_likelihood=filt.log_likelihood, filter=filt, method=method, plan=post.plan)


def _cross_covs(chain: ChainGraph, post: fg.Posterior) -> np.ndarray:
    """``Cov(x[t+1], x[t] | y)`` from the posterior's joint of the two state edges (one region per step)."""
    n = chain.n
    out = np.zeros(chain.batch_shape + (max(chain.T - 1, 0), n, n))
    for t in range(chain.T - 1):
        J = post.joint(edges=[chain.state[t], chain.state[t + 1]]).cov
        out[..., t, :, :] = J[..., n:, :n]
    return out


def _smooth(chain: ChainGraph, method: str):
    try:
        post = fg.run(chain.graph, chain_schedule(chain, method))
    except fg.RuleNotFoundError:  # canonical backward messages without a Gaussian form (as a chain run does)
        if method != "rts":
            raise
        post = fg.run(chain.graph, chain_schedule(chain, "dual"))
    return _read_smoother(chain, post, method), post


def _read_smoother(chain: ChainGraph, post: fg.Posterior, method: str) -> SmootherResult:
    """Marginals, cross-covariances and the forward messages of a smoother run on the unrolled graph."""
    batch = chain.batch_shape
    sm, sc = [], []
    for t in range(chain.T):
        a, b = _moments(post.marginal(chain.state[t]), batch)
        sm.append(a)
        sc.append(b)
    filt = _read_filter(chain, post)
    return SmootherResult(
        smoothed_means=np.stack(sm, -2),
        smoothed_covs=np.stack(sc, -3),
        cross_covs=_cross_covs(chain, post),
        log_likelihood=filt.log_likelihood,
        filter=filt,
        method=method,
    )


def kalman_smoother(
    model: LGSSM, y, u=None, method: str = "rts", *, chain: ChainGraph | None = None, strategy: str = "auto",
    block: int | None = None,
) -> SmootherResult:
    """Smooth the observations: the marginals of the chain graph.

    Parameters
    ----------
    model : LGSSM
    y : array_like, shape (..., T, m)
        Observations; NaN marks missing entries; leading dimensions are a batch of sequences (one
        graph, batched messages).
    u : array_like, shape (..., T, p), optional
        Known inputs.
    method : {"rts", "dual"}
        ``"rts"``: backward messages in canonical form; ``"dual"``: backward messages in the dual form
        ``(xi_tilde, W_tilde)`` (modified Bryson-Frazier). The marginals are the same.
    chain : ChainGraph, optional
        A graph already built with :func:`kalman.build_graph`.
    strategy : {"auto", "sequential", "parallel", "steady-state", "blocked"}
        How the chain path runs (:func:`fgraph.chain.plan_chain`); ``"auto"`` chooses from the model's
        shape. The result's ``plan`` says what ran. Not used on the unrolled graph (``chain=`` given, or
        a single step).
    block : int, optional
        Sections per block of the ``"blocked"`` strategy.

    Returns
    -------
    SmootherResult

    Examples
    --------
    >>> import numpy as np
    >>> from kalman import LGSSM, kalman_smoother
    >>> model = LGSSM(A=[[1.0, 1.0], [0.0, 1.0]], C=[[1.0, 0.0]], Q=0.1 * np.eye(2), R=[[1.0]],
    ...               m0=[0.0, 0.0], P0=np.eye(2))
    >>> y = np.array([[0.0], [1.1], [np.nan], [2.9]])
    >>> rts, mbf = kalman_smoother(model, y), kalman_smoother(model, y, method="dual")
    >>> bool(np.allclose(rts.smoothed_means, mbf.smoothed_means)), rts.cross_covs.shape
    (True, (3, 2, 2))
    """
    _check_method(method)
    check_method(strategy, block)
    if chain is None and _use_chain(model, y):
        kc = build_chain(model, y, u)
        post = fg.run(kc.chain, backward=METHODS[method], method=strategy, block=block)
        return _chain_smoother(kc, post, method)
    chain = _prepare(model, y, u, chain)
    return _smooth(chain, method)[0]


def sample_posterior(model: LGSSM, y, n: int, seed=None, u=None) -> np.ndarray:
    """Draw state trajectories from the posterior ``p(x[0:T] | y)``.

    ``x[0]`` is drawn from its smoothed marginal, then ``x[t+1]`` from the conditional
    ``p(x[t+1] | A_t x[t], y)`` the engine reads around the sum node of section ``t``.

    Parameters
    ----------
    model : LGSSM
    y : array_like, shape (..., T, m)
    n : int
        Number of trajectories.
    seed : int or numpy.random.Generator, optional
    u : array_like, shape (..., T, p), optional

    Returns
    -------
    ndarray, shape (n, ..., T, n_x)

    Examples
    --------
    >>> from kalman import LGSSM, sample_posterior
    >>> model = LGSSM(A=0.9, C=1.0, Q=1.0, R=1.0, m0=[0.0], P0=1.0)
    >>> sample_posterior(model, [[1.0], [0.5], [0.2]], 4, seed=0).shape
    (4, 3, 1)
    """
    check_count(n, "the number of samples n")
    rng = rng_from(seed)
    if _use_chain(model, y):
        kc = build_chain(model, y, u)
        try:
            draws = fg.run(kc.chain).sample(n, rng)  # (n, T, ..., nx): backward sampling, the RTS elements
        except (fg.NumericalError, fg.RuleNotFoundError):
            draws = None
        if draws is not None:
            return np.moveaxis(draws, 1, 1 + len(kc.batch_shape))
    # one step, predicted covariances too singular for the chain's backward sampler, or sections without an
    # element form (noise-free sensors): draw forward in time
    # from the unrolled graph's posterior, x[0] from its marginal, x[t+1] from p(x[t+1] | A_t x[t], y)
    chain = _prepare(model, y, u, None)
    _, post = _smooth(chain, "rts")
    try:
        return _forward_draws(chain, post, n, rng)
    except fg.NumericalError:  # a conditional the messages do not give (states fixed exactly by the data)
        return _joint_draws(chain, n, rng)


def _forward_draws(chain: ChainGraph, post: fg.Posterior, n: int, rng) -> np.ndarray:
    x = post.marginal(chain.state[0]).sample(rng, (n,))
    x = np.broadcast_to(x, (n,) + chain.batch_shape + x.shape[-1:])
    out = [x]
    for t in range(chain.T - 1):
        cond = post.conditional(chain.transition[t], target="out", given="in1")
        mean = la.mv(cond.K, la.mv(chain.model.param("A", t), x)) + cond.k
        x = fg.Gaussian("moments", mean, cond.cov, None).sample(rng)
        out.append(x)
    return np.stack(out, axis=-2)


#: The largest number of state entries (T n) drawn from their joint posterior at once.
JOINT_DRAW_LIMIT = 4000


def _joint_draws(chain: ChainGraph, n: int, rng) -> np.ndarray:
    """Draws from the joint posterior of every state (the exact method), for a posterior so degenerate
    (noise-free sensors) that neither the backward sampler nor the conditionals around the sum nodes exist;
    its covariance may be singular (the sampler draws in its range)."""
    size = chain.T * chain.n
    if size > JOINT_DRAW_LIMIT:
        raise fg.NumericalError(f"sample_posterior: the posterior is degenerate (states fixed exactly by the "
                                f"data), so the trajectories are drawn from the joint of all {size} state entries, "
                                f"more than JOINT_DRAW_LIMIT = {JOINT_DRAW_LIMIT}")
    joint = fg.infer(chain.graph, list(chain.state), method="exact").joint(list(chain.state))
    x = joint.sample(rng, (n,))
    return x.reshape(x.shape[:-1] + (chain.T, chain.n))
