"""The LQR factor graph: the unrolled graph (:func:`lqr_graph`) and the chain of one section per step
(:func:`lqr_chain`), for one problem or a batch of problems stacked along a leading axis."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

import fgraph as fg
from fgraph.exceptions import DimensionError, ParameterError

from i2c.checks import number_option
from i2c.lqr.problem import LQRProblem, _trajectory_cost

__all__ = ["LQRChain", "LQRGraph", "lqr_chain", "lqr_graph"]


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



def _precision_scale(alpha, problems) -> float:
    """``alpha`` as a float, checked positive and such that ``alpha Q``, ``alpha R``, ``alpha Qf`` (the
    cost precisions of the graph) are finite for every problem."""
    alpha = number_option(alpha, "alpha")
    big = max(p._weight_scale for p in problems)
    if not np.isfinite(alpha * big):
        raise ParameterError(f"alpha = {alpha:.3g} times the largest cost weight {big:.3g} (of Q, R, Qf) overflows; "
                             f"expected alpha * max|Q, R, Qf| below {np.finfo(float).max:.3g}")
    return alpha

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
    alpha = _precision_scale(alpha, (problem,))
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
    expected = "expected an LQRProblem or a non-empty sequence of LQRProblems"
    try:
        probs = tuple(problems)
    except TypeError:  # not iterable (None, a number, ...)
        raise ParameterError(f"problem: {expected}, got {type(problems).__name__}") from None
    if not probs or not all(isinstance(p, LQRProblem) for p in probs):
        got = "an empty sequence" if not probs else \
            f"a sequence holding {type(next(p for p in probs if not isinstance(p, LQRProblem))).__name__}"
        raise ParameterError(f"problem: {expected}, got {got}")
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
    alpha = _precision_scale(alpha, probs)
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

