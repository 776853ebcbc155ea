"""Sigma-point and posterior-linearisation smoothers: the nonlinear model as a chain of nonlinear nodes.

The model of :class:`~kalman.nonlinear.NonlinearSSM` becomes a :class:`fgraph.Chain` whose section holds two
:class:`fgraph.Nonlinear` nodes: the carry ``x[t]`` (the state before ``y[t]`` is seen) meets the
observation function ``h`` at an equality node, the transition ``f`` and its noise lead to ``x[t+1]``::

    x[t] --=-- f --+-- x[t+1]
           |       |
           h       w ~ N(0, Q)
           |
          y[t] ~ N(h(x[t]), R)

The engine linearises the nodes per step (:mod:`fgraph.chain.linearize`): first about the filter's
densities, ``h`` about the predicted and ``f`` about the filtered one, so the chain's posterior is the
unscented (:func:`unscented_smoother`), cubature (:func:`cubature_smoother`) or Gauss-Hermite
(:func:`gauss_hermite_smoother`) Rauch-Tung-Striebel smoother (Sarkka 2008; 2013, Ch. 9); then, with
``iterations``, about the smoothed posterior until it stops moving: the iterated posterior linearisation
smoother (:func:`posterior_linearization_smoother`; Garcia-Fernandez, Svensson & Sarkka 2017), whose passes
run time-parallel. Inputs ``u`` enter both nodes as clamped (point-mass) inputs per step.

Examples
--------
>>> import numpy as np
>>> from kalman import NonlinearSSM, unscented_smoother
>>> model = NonlinearSSM(f=lambda x: x + 0.1 * np.sin(x), h=lambda x: x ** 3, Q=0.01, R=0.1, m0=[1.0], P0=0.1)
>>> res = unscented_smoother(model, [[1.0], [1.3], [1.1]])
>>> res.smoothed_means.shape, res.filtered_means.shape
((3, 1), (3, 1))
"""

from __future__ import annotations

import numpy as np

import fgraph as fg
from kalman.graph import _precision_embedding
from kalman.model import LGSSM, check_count, check_tolerance
from kalman.nonlinear import (NonlinearSmootherResult, NonlinearSSM, _broadcasts, _check, _looped,
                              _objective_or_nan)

__all__ = ["build_nonlinear_chain", "sigma_point_smoother", "unscented_smoother", "cubature_smoother",
           "gauss_hermite_smoother", "posterior_linearization_smoother"]


def _batched(model: NonlinearSSM, which: str, u):
    """``f`` or ``h`` on arrays of points: the user's function itself where it broadcasts, else one call per
    point."""
    fun = model.f if which == "f" else model.h
    if not _broadcasts(model, which, u):
        loop = _looped(model, which)
        return loop if u is not None else (lambda x: loop(x))
    return (lambda x, uu: np.asarray(fun(x, uu))) if u is not None else (lambda x: np.asarray(fun(x)))


def _steps(v, T):
    """A per-step parameter of ``T`` steps (a constant one repeated)."""
    a = np.asarray(v, float)
    return a if a.shape[0] == T else np.concatenate([a, a[-1:].repeat(T - a.shape[0], 0)])


def build_nonlinear_chain(model: NonlinearSSM, y, u=None, approximation="unscented") -> fg.Chain:
    """The model and its observations as a chain of nonlinear nodes (see the module docstring).

    Parameters
    ----------
    model : NonlinearSSM
    y : array_like, shape (T, m)
        Observations (NaN: missing).
    u : array_like, shape (T, p) or (T-1, p), optional
    approximation : str or fgraph approximation
        For both nodes (``"unscented"``, ``"cubature"``, ``"gauss-hermite"``, ``"linearization"`` or an
        instance such as ``fg.Unscented(alpha=0.5, beta=2.0)``).

    Returns
    -------
    Chain
        ``T`` sections; the carry marginals ``x[0..T-1]`` are the smoothed states (``x[T]`` is one step
        predicted beyond the data).
    """
    y, u, _ = _check(model, y, u)
    T, n, m = y.shape[0], model.n, model.m
    ns = model._noise
    sec = fg.Graph("nonlinear step")
    sec.equality("x", "xh", "xf", name="eq")
    with_u = u is not None
    p = u.shape[1] if with_u else 0
    dims_h = (n, p) if with_u else n
    sec.add(fg.Nonlinear(_batched(model, "h", u), m, dims_h, approximation=approximation, label="h"),
            "hx", "xh", *(("uh",) if with_u else ()), name="h")
    observed = ~np.isnan(y)
    R = np.stack([ns.param("R", t) for t in range(T)])
    if observed.all():
        sec.observe("hx", fg.per_step(y), fg.per_step(R), name="y")
    else:
        W = np.stack([_precision_embedding(R[t], observed[t], f"step {t}") for t in range(T)])
        sec.observe("hx", fg.per_step(np.where(observed, y, 0.0)), precision=fg.per_step(W), name="y")
    sec.add(fg.Nonlinear(_batched(model, "f", u), n, (n, p) if with_u else n, approximation=approximation,
                         label="f"), "fx", "xf", *(("uf",) if with_u else ()), name="f")
    Q = _steps(np.stack([ns.param("Q", t) for t in range(max(T - 1, 1))]), T)
    sec.source("w", np.zeros(n), fg.per_step(Q), name="w")
    sec.addition("x_next", "fx", "w", name="plus")
    if with_u:
        zero = fg.per_step(np.zeros((T, p, p)))
        sec.source("uh", fg.per_step(u), zero, name="u_h")
        sec.source("uf", fg.per_step(u), zero, name="u_f")
    head = fg.Graph("prior")
    head.source("x", model.m0, model.P0, name="prior")
    return fg.Chain(sec, T, carry=("x", "x_next"), head=head, name="nonlinear smoother")


def _linearized_model(model, chain: fg.Chain, T: int) -> LGSSM:
    """The LGSSM of the last linearisation: ``A, b`` and ``Q + Omega_f``; ``C, d`` and ``R + Omega_h``
    (input columns folded into the offsets)."""
    sec = chain.section
    n = model.n
    f, h = sec.nodes["f"], sec.nodes["h"]
    ns = model._noise
    A, b, Of = np.asarray(f.A), np.asarray(f.b), np.asarray(f.Omega)
    C, d, Oh = np.asarray(h.A), np.asarray(h.b), np.asarray(h.Omega)
    if A.shape[-1] > n:  # inputs are point masses: their columns times u fold into the offsets
        uf = np.asarray(sec.nodes["u_f"].message.mean)
        uh = np.asarray(sec.nodes["u_h"].message.mean)
        b = b + np.einsum("tij,tj->ti", A[..., n:], uf)
        d = d + np.einsum("tij,tj->ti", C[..., n:], uh)
        A, C = A[..., :n], C[..., :n]
    Q = np.stack([ns.param("Q", t) for t in range(T - 1)]) + Of[:T - 1] if T > 1 else None
    R = np.stack([ns.param("R", t) for t in range(T)]) + Oh
    if T == 1:
        return LGSSM(A=np.eye(n), C=C, Q=model.Q, R=R, m0=model.m0, P0=model.P0, d=d)
    return LGSSM(A=A[:T - 1], C=C, Q=Q, R=R, m0=model.m0, P0=model.P0, b=b[:T - 1], d=d)


def sigma_point_smoother(model: NonlinearSSM, y, u=None, *, approximation="unscented", iterations: int = 0,
                         tol: float = 1e-9, method: str | None = None) -> NonlinearSmootherResult:
    """A Gaussian smoother of a nonlinear model by the engine's nonlinear nodes.

    Parameters
    ----------
    model : NonlinearSSM
    y : array_like, shape (T, m)
        Observations (NaN = missing).
    u : array_like, shape (T, p), optional
    approximation : str or fgraph approximation
        ``"unscented"`` (positive weights by default), ``"cubature"``, ``"gauss-hermite"``,
        ``"linearization"`` (the extended smoother) or an instance with its parameters.
    iterations : int
        Relinearisations about the smoothed posterior after the first pass (0: the sigma-point RTS
        smoother; more: iterated posterior linearisation).
    tol : float
        Stop relinearising when no smoothed mean or covariance moves by more than ``tol`` (relative).
    method : str, optional
        The chain strategy (``"auto"``, ``"sequential"``, ``"parallel"``, ...) for every pass.

    Returns
    -------
    NonlinearSmootherResult
        With the filtered densities of the first pass, the last linearised model and the convergence
        record (``n_iter`` passes).
    """
    iterations = check_count(iterations, "iterations", minimum=0)
    tol = check_tolerance(tol, "tol", allow_none=False)
    y_checked, u_checked, _ = _check(model, y, u)
    T = y_checked.shape[0]
    chain = build_nonlinear_chain(model, y_checked, u_checked, approximation)
    options = {} if method is None else {"method": method}
    first = fg.chain.linearize_chain(chain)
    post1 = fg.run(first, **options)
    filtered = _filtered(post1, T)
    res = fg.chain.iterate_chain(chain, iterations=iterations, tol=tol, run=fg.run, start=(first, post1),
                                 **options) if iterations else None
    post, lin = (post1, first) if res is None else (res.posterior, res.graph)
    marg = post.marginal()
    means, covs = marg.mean[:T], marg.cov[:T]
    cross = np.swapaxes(post.cross_cov(), -1, -2)[:T - 1]
    obj = np.array([_objective_or_nan(model, means, y_checked, u_checked)])
    conv = None if res is None else res.convergence
    return NonlinearSmootherResult(
        smoothed_means=means, smoothed_covs=covs, cross_covs=cross, log_likelihood=float(post.log_evidence),
        linearized=_linearized_model(model, lin, T), objective=obj,
        n_iter=1 + (0 if conv is None else conv.iterations),
        converged=True if conv is None else conv.converged,
        filtered_means=filtered[0], filtered_covs=filtered[1], convergence=conv)


def _filtered(post, T):
    """The filtered densities: the forward messages into the transition (``x[t]`` given ``y[0..t]``)."""
    fwd = post.sections().messages_on("xf")[0].to("moments")
    return fwd.mean[:T], fwd.cov[:T]


def unscented_smoother(model: NonlinearSSM, y, u=None, *, alpha: float = 1.0, beta: float = 0.0,
                       kappa: float | None = None, **options) -> NonlinearSmootherResult:
    """The unscented Rauch-Tung-Striebel smoother (:func:`sigma_point_smoother` with
    ``fg.Unscented(alpha, beta, kappa)``; the defaults keep every weight non-negative)."""
    return sigma_point_smoother(model, y, u, approximation=fg.Unscented(alpha, beta, kappa), **options)


def cubature_smoother(model: NonlinearSSM, y, u=None, **options) -> NonlinearSmootherResult:
    """The cubature Rauch-Tung-Striebel smoother (spherical-radial rule, ``2n`` points)."""
    return sigma_point_smoother(model, y, u, approximation=fg.Cubature(), **options)


def gauss_hermite_smoother(model: NonlinearSSM, y, u=None, *, degree: int = 3,
                           **options) -> NonlinearSmootherResult:
    """The Gauss-Hermite Rauch-Tung-Striebel smoother (``degree^n`` points)."""
    return sigma_point_smoother(model, y, u, approximation=fg.GaussHermite(degree), **options)


def posterior_linearization_smoother(model: NonlinearSSM, y, u=None, *, approximation="cubature",
                                     iterations: int = 10, tol: float = 1e-9,
                                     **options) -> NonlinearSmootherResult:
    """The iterated posterior linearisation smoother (IPLS): the sigma-point smoother, then up to
    ``iterations`` relinearisations about the smoothed posterior, each pass time-parallel."""
    return sigma_point_smoother(model, y, u, approximation=approximation, iterations=iterations, tol=tol,
                                **options)

