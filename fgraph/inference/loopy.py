"""Loopy Gaussian belief propagation for graphs with cycles.

Exact inference (:func:`fgraph.schedule`) refuses graphs with cycles; :func:`loopy_bp` iterates the same
message-update rules instead.

The schedule
    Every message of the graph (both directions of every full edge, and the message out onto each half edge)
    is ordered by a breadth-first traversal of the nodes from the first node added. One iteration is a
    *sweep* through that list followed by a sweep through it in reverse (forward-backward, Gauss-Seidel:
    each message is computed from the latest inbound messages). All messages start vague. For every message
    the rule is chosen from the current forms and statuses of its inbound messages, as in the exact scheduler;
    a message whose inputs do not yet allow any rule (e.g. still vague in front of a wide matrix) keeps its
    previous value until they do.
Damping
    With ``damping = d`` the new message replaces the old one by ``(1 - d) new + d old`` in canonical
    parameters (when both are convertible), which helps on strongly coupled loops.
Convergence
    The residual of an iteration is the largest change of any edge marginal's mean and covariance,
    relative to ``1 + |value|``. Iteration stops when it falls below ``tol`` or after ``max_iter``
    iterations; :class:`LoopyResult` reports which. For Gaussian models, the means at a fixed point are exact
    (Weiss and Freeman 2001); the variances are in general not.

Examples
--------
>>> import numpy as np, fgraph as fg
>>> g = fg.Graph("triangle")
>>> for v in "abc":
...     _ = g.source(v, [1.0], [[1.0]], name="p" + v)
>>> for u, v in ["ab", "bc", "ca"]:
...     _ = g.matmul([[0.3]], f"{u}{v}", u, name=f"m{u}{v}")
...     _ = g.source(f"w{u}{v}", [0.0], [[1.0]], name=f"w{u}{v}")
...     _ = g.addition(v, f"{u}{v}", f"w{u}{v}", name=f"s{u}{v}")
>>> res = fg.loopy_bp(g, tol=1e-12)
>>> res.converged
True
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from fgraph.inference.compute import vague_for as _vague_for
from fgraph.exceptions import FGraphError, GraphError, NumericalError, RuleNotFoundError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.graph import Graph
from fgraph.model.nodes import covariance_status
from fgraph.messages.products import marginal as _edge_marginal
from fgraph.inference.schedule import Inbound, _Planner

__all__ = ["loopy_bp", "LoopyResult"]


@dataclass(frozen=True)
class LoopyResult:
    """Result of loopy belief propagation.

    Attributes
    ----------
    graph : Graph
    messages : mapping of (node, interface) to Gaussian
        The final messages.
    order : tuple of (str, str)
        The message order of one sweep (the documented schedule).
    converged : bool
    iterations : int
    residuals : tuple of float
        The residual after each iteration.
    """

    graph: Graph
    messages: object
    order: tuple
    converged: bool
    iterations: int
    residuals: tuple
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def messages_on(self, edge: str) -> tuple[Gaussian, Gaussian]:
        """``(forward, backward)`` messages on ``edge``."""
        return _messages_on(self.graph, self.messages, edge)

    def marginal(self, edge: str) -> Gaussian:
        """Belief (approximate marginal) of ``edge``: exact mean at convergence for Gaussian models."""
        if edge not in self.graph.edges:
            raise GraphError(f"no edge {edge!r} in graph {self.graph.name!r}")
        got = self._cache.get(edge)
        if got is None:
            got = self._cache[edge] = _edge_marginal(*self.messages_on(edge), edge)
        return got

    def marginals(self, edges=None) -> dict:
        """``{edge: belief}`` (default: all edges)."""
        return {e: self.marginal(e) for e in (self.graph.edges if edges is None else edges)}

    def report(self) -> str:
        """One line on convergence."""
        state = "converged" if self.converged else "did not converge"
        last = self.residuals[-1] if self.residuals else float("nan")
        return f"loopy BP {state} after {self.iterations} iterations (residual {last:.3g})"


def _messages_on(g: Graph, msgs, edge):
    e = g.edges[edge]
    if e.is_half:
        (n, i), = e.ends
        inside = msgs[(n, i)]
        outside = _vague_for(g, edge)
        return (inside, outside) if e.tail == 0 else (outside, inside)
    tail, head = e.ends[e.tail], e.ends[1 - e.tail]
    return msgs[tail], msgs[head]


def _sweep_order(g: Graph) -> list:
    """Messages in breadth-first node order from the first node."""
    order, seen = [], set()
    for start in g.nodes:
        if start in seen:
            continue
        queue = deque([start])
        seen.add(start)
        while queue:
            n = queue.popleft()
            for i in g.nodes[n].interfaces:
                order.append((n, i))
                other = g.other_end(n, i)
                if other is not None and other[0] not in seen:
                    seen.add(other[0])
                    queue.append(other[0])
    return order


def _damp(new: Gaussian, old: Gaussian, d: float) -> Gaussian:
    if d == 0.0 or old is None:
        return new
    try:
        a, b = new.to("canonical"), old.to("canonical")
    except FGraphError:
        return new
    ls = None if a.log_scale is None or b.log_scale is None else (1 - d) * a.log_scale + d * b.log_scale
    return Gaussian("canonical", (1 - d) * a.xi + d * b.xi, (1 - d) * a.precision + d * b.precision, ls)


def loopy_bp(graph: Graph, *, max_iter: int = 200, tol: float = 1e-10, damping: float = 0.0) -> LoopyResult:
    """Loopy Gaussian belief propagation with the documented forward-backward sweep schedule.

    Parameters
    ----------
    graph : Graph
        Any graph (cycles allowed).
    max_iter : int
        Iteration limit (one iteration = a sweep through all messages and back).
    tol : float
        Convergence threshold on the largest relative change of an edge marginal.
    damping : float
        In ``[0, 1)``; the weight of the old message in canonical parameters.

    Returns
    -------
    LoopyResult
    """
    if not isinstance(graph, Graph):
        raise GraphError(f"loopy_bp() takes a Graph first, got {type(graph).__name__}")
    if not 0.0 <= damping < 1.0:
        raise FGraphError(f"damping must be in [0, 1), got {damping}")
    graph.check_complete()
    g = graph
    planner = _Planner(g, prefer=None, backward="canonical", boundary={})
    order = _sweep_order(g)
    msgs: dict = {}
    status: dict = {}
    choices: dict = {}
    for m in order:
        msgs[m] = Gaussian.vague(g.edges[g.conn[m[0]][m[1]]].dim)
        status[m] = "zero"
    residuals = []
    prev_marg = None
    converged = False
    it = 0
    sweep = order + order[::-1]
    for it in range(1, max_iter + 1):
        for n, i in sweep:
            node = g.nodes[n]
            avail = {}
            for k in node.interfaces:
                if k == i:
                    continue
                src = g.other_end(n, k)
                if src is None:
                    avail[k] = Inbound("canonical", "zero", False)
                else:
                    avail[k] = Inbound(msgs[src].form, status[src], False)
            key = (n, i, tuple(sorted(avail.items())))
            choice = choices.get(key)
            if choice is None:
                try:
                    choice = planner.choose(node, i, avail, not g.is_forward(n, i))
                except RuleNotFoundError:
                    choice = False
                choices[key] = choice
            if choice is False:
                continue
            rule, inputs, _, st, form = choice
            args = []
            for k, f in inputs:
                src = g.other_end(n, k)
                m = _vague_for(g, g.conn[n][k]) if src is None else msgs[src]
                args.append(m if m.form == f else m.to(f))
            try:
                new = rule(node, *args, out=i)
            except NumericalError:
                continue
            if not new.is_finite():
                continue
            msgs[(n, i)] = _damp(new, msgs[(n, i)], damping)
            status[(n, i)] = st if damping == 0.0 or msgs[(n, i)].form == form else covariance_status(
                msgs[(n, i)].native()[1])
        marg = {}
        for e in g.edges:
            try:
                marg[e] = _edge_marginal(*_messages_on(g, msgs, e), e)
            except FGraphError:
                marg[e] = None
        if prev_marg is not None and all(v is not None for v in marg.values()):
            res = 0.0
            for e, m in marg.items():
                p = prev_marg[e]
                if p is None:
                    res = np.inf
                    break
                res = max(res, float(np.max(np.abs(m.mean - p.mean) / (1 + np.abs(m.mean)))),
                          float(np.max(np.abs(m.cov - p.cov) / (1 + np.abs(m.cov)))))
            residuals.append(res)
            if res < tol:
                converged = True
                prev_marg = marg
                break
        else:
            residuals.append(float("inf"))
        prev_marg = marg
    missing = [m for m in order if status[m] == "zero" and msgs[m].is_vague() and _needs(g, m)]
    if missing and not converged:
        n, i = missing[0]
        raise RuleNotFoundError(f"loopy BP could not compute the message {n}.{i} (edge {g.conn[n][i]!r}) "
                                f"with any rule from the messages available")
    return LoopyResult(graph=g, messages=MappingProxyType(msgs), order=tuple(order), converged=converged,
                       iterations=it, residuals=tuple(residuals))


def _needs(g, m) -> bool:
    """Messages that should not stay vague: those out of nodes with inbound information."""
    return g.other_end(*m) is not None
