"""Solving an LQR problem by message passing: the controller, value functions and trajectory read from the
messages of its factor graph (:func:`solve_lqr`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

import fgraph as fg
from fgraph.exceptions import NumericalError, ParameterError
from fgraph.messages.products import marginal as _edge_marginal

from i2c.lqr.build import LQRChain, LQRGraph, _batch_cost, _stack_problems, lqr_chain, lqr_graph
from i2c.checks import frozen
from i2c.lqr.problem import LQRProblem, _rollout
from i2c.policy import gains_from_conditional, gains_from_messages, stack_gains

__all__ = ["LQRSolution", "solve_lqr"]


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
    xs, us = (None if a is None else _read_only(a) for a in (xs, us))
    return LQRSolution(K=_read_only(K), k=_read_only(k), P=_read_only(P), p=_read_only(p), xs=xs, us=us, cost=cost,
                       graph=graph, posterior=posterior)


def _read_only(a: np.ndarray) -> np.ndarray:
    """``a`` itself where the solver made it read-only already and it holds its own float data (an array
    made for this solution, e.g. ``W / alpha``), else a read-only copy: the value matrices of a long or wide
    problem are not copied twice."""
    if isinstance(a, np.ndarray) and a.dtype == float and a.flags.owndata and not a.flags.writeable:
        return a
    return frozen(a)


def _fresh(a: np.ndarray) -> np.ndarray:
    """Mark an array that the solver just computed (nothing else holds it) read-only, for :func:`_read_only`."""
    a.flags.writeable = False
    return a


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
        once, :func:`fgraph.chain.affine_recurrence`); with ``layout="chain"`` and ``method="messages"`` the
        engine then runs the backward messages only (``fgraph.run(chain, forward=False)``: the Riccati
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

    Raises
    ------
    ParameterError
        ``problem`` is not an LQRProblem or a non-empty sequence of them, an option is unknown, or ``alpha`` is
        not a positive number whose products with the cost weights are finite.
    NumericalError
        The message passing failed or the value functions overflowed on cost weights near the largest double
        (above its square root), naming the weights' scale.
    """
    if method not in ("conditional", "messages"):
        raise ParameterError(f"method must be 'conditional' or 'messages', got {method!r}")
    if trajectory not in ("marginal", "closed_loop", None):
        raise ParameterError(f"trajectory must be 'marginal', 'closed_loop' or None, got {trajectory!r}")
    if layout not in ("chain", "graph"):
        raise ParameterError(f"layout must be 'chain' or 'graph', got {layout!r}")
    if layout == "graph" and not isinstance(problem, LQRProblem):
        raise ParameterError("layout='graph' solves one LQRProblem; use layout='chain' for a batch")
    solve = _solve_chain if layout == "chain" else _solve_graph
    big = max(p._weight_scale for p in _stack_problems(problem)[0])  # (and refuses what is not problems)
    if big < _HUGE_WEIGHT:
        return solve(problem, method, trajectory, alpha)
    # weights this large may overflow in the recursion: let the overflow become the engine's non-finite
    # message error (not a warning), and blame it, or values that overflowed, on the weights' scale
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            sol = solve(problem, method, trajectory, alpha)
    except NumericalError as exc:
        raise NumericalError(_too_large(big, alpha, f"the message passing failed ({exc})")) from exc
    if not all(np.isfinite(a).all() for a in (sol.K, sol.k, sol.P, sol.p)):
        raise NumericalError(_too_large(big, alpha, "the value functions overflow"))
    return sol


#: Cost weights above this (the square root of the largest double) make the Riccati recursion's products of
#: weights overflow: a failure of the engine on such a problem is blamed on the weights' scale.
_HUGE_WEIGHT = float(np.sqrt(np.finfo(float).max))


def _too_large(big: float, alpha, what: str) -> str:
    return (f"solve_lqr: {what}: the LQRProblem's cost weights Q, R, Qf reach {big:.3g} (alpha = {alpha!r}); "
            f"expected weights well below {_HUGE_WEIGHT:.3g} for double precision: scale Q, R and Qf down by a "
            f"common factor (the controller does not change)")


def _solve_graph(problem: LQRProblem, method: str, trajectory: str, alpha: float) -> LQRSolution:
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
    lc = lqr_chain(problem, alpha=alpha)
    ch = lc.chain
    nb = len(lc.batch_shape)
    T = ch.length
    # the gains, and a closed-loop trajectory from them, need the backward messages only (the Riccati recursion)
    backward_only = trajectory != "marginal" and method == "messages"
    g = ch.section
    x_iface = next(i for i, e in g.conn["x.="].items() if e == "x")
    want = []
    if method == "messages":  # only the messages the gains, values and inputs need, for all steps at once
        u_ends = [g.edges["u"].tail_end(), g.edges["u"].head_end()] if trajectory == "marginal" else []
        # the values are the backward messages on x_t (the cost-to-go from step t), which a backward-only
        # run has on the carry edges; after a smoother scan they are read in the section
        value_end = [] if backward_only else [("x.=", x_iface)]
        want = [g.other_end("stack", "out"), g.other_end("stack", "in2")] + value_end + u_ends
    # the values need no log-scales; a sequential sweep keeps the messages the gains are read from
    post = fg.run(ch, forward=not backward_only, scales=not backward_only, keep=want)
    if method == "messages":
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
    K, k, W, xi = (_batch_first(a, nb) for a in (K, k, W, xi))
    P = _fresh(W / lc.alpha)  # symmetric already: the messages' precisions are symmetrised where they are formed
    p = _fresh(xi / -lc.alpha)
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
