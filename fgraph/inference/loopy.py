"""Loopy Gaussian belief propagation for graphs with cycles.

Exact inference (:func:`fgraph.schedule`) refuses graphs with cycles; :func:`loopy_bp` iterates the same
message-update rules instead.

Schedules
    An iteration updates messages in an order given by a schedule, a function of the graph that lists
    ``(node, interface)`` messages (each at least once); every update reads the latest inbound messages
    (Gauss-Seidel). All messages start vague.

    * :func:`colours` (the default): the nodes are coloured greedily in breadth-first order so that no two
      neighbours share a colour, and an iteration updates the messages out of each colour class in turn.
      Messages out of one class read none of each other, so a class is one vectorised step; trees and
      grids take two classes.
    * :func:`sweep`: every message in breadth-first node order from the first node added, then in reverse
      (forward-backward). On a graph without cycles the reverse sweep of the first iteration computes every
      message towards the first node exactly and the forward sweep of the second every other one, so the
      third iteration changes nothing; its updates depend on each other in long chains (as many steps as
      the search is deep), so it vectorises less.
Rules
    Every message is computed by the rule the exact scheduler would choose (:class:`fgraph.schedule`'s
    planner) from what its inbound messages are at that moment: their forms and statuses (zero, definite or
    singular covariance or precision), taken from their values and made more degenerate only where the rule
    that computed them proves it (round-off hides degeneracy; see :mod:`fgraph.inference.batched`). When no
    closed-form rule applies to those statuses, or the chosen one fails on the values, the numeric fallback
    rules (:mod:`fgraph.rules.local`) integrate the node against the actual inbound messages. A message
    whose inputs allow no rule yet (e.g. still vague in front of a wide matrix) keeps its previous value
    and is recorded as missing until a later update computes it.
Running
    The iteration is compiled into levels of groups (:class:`fgraph.inference.batched.LevelPlan`), which
    give exactly the results of running the updates one after another: a group, the messages of one
    level out of like nodes through one interface with like inbound messages, is one call of its rule over
    the stacked messages. Messages live in arrays, one pair per edge dimension. Rules are pure functions of
    the inbound messages, so an update whose inbound messages have not changed since the message was last
    computed is skipped (sources and observations are computed once; with damping, every message with
    inbound messages is updated).
Damping
    With ``damping = d`` the new message replaces the old one by ``(1 - d) new + d old`` in canonical
    parameters (when both are convertible), which helps on strongly coupled loops.
Convergence
    The residual of an iteration is the largest change of any message over the iteration: of its vector
    and of its matrix in its own form, each relative to ``1 + max |value|`` (a message that changed form
    counts as an infinite change). Iteration stops when it falls below ``tol`` or after ``max_iter``
    iterations. ``converged`` is True only when, in addition, the latest update of every message
    succeeded: a message that no rule computes raises :class:`~fgraph.exceptions.RuleNotFoundError`; one
    whose computation failed numerically leaves ``converged`` False with the reason in
    :attr:`LoopyResult.reason`, and the marginals on its edge raise instead of returning a stale value.
    For Gaussian models, the means at a fixed point are exact (Weiss and Freeman 2001); the variances are in
    general not (on a graph without cycles both are exact).
Scale factors
    Loopy BP does not define the evidence of a graph with cycles, so the messages carry no scale factors
    (``log_scale`` is None): they are neither computed nor summed around the loops, where the sums would
    grow without bound.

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

import numpy as np

from fgraph.bulk import paused_collector
from fgraph.exceptions import FGraphError, GraphError, NumericalError, RuleNotFoundError, ScheduleError
from fgraph.inference.batched import LevelPlan
from fgraph.inference.store import FORMS, StoreView
from fgraph.inference.compute import vague_for as _vague_for
from fgraph.messages.gaussian import Gaussian
from fgraph.messages.products import marginal as _edge_marginal
from fgraph.model.graph import Graph

__all__ = ["loopy_bp", "LoopyResult", "colours", "sweep"]


@dataclass(frozen=True)
class LoopyResult:
    """Result of loopy belief propagation.

    Attributes
    ----------
    graph : Graph
    messages : mapping of (node, interface) to Gaussian
        The final messages.
    order : tuple of (str, str)
        Every message once, in the order the schedule first updates it in an iteration.
    updates : tuple of (str, str)
        One iteration of the schedule (a message may appear more than once).
    plan : str
        How the iteration ran: updates, levels and vectorised groups.
    computed : int
        Messages computed over the run (an update whose inbound messages did not change is skipped).
    converged : bool
        The residual fell below the tolerance and the latest update of every message succeeded.
    iterations : int
    residuals : tuple of float
        The residual after each iteration.
    reason : str
        Why the iteration stopped, in words.
    missing : tuple of (str, str)
        Messages whose latest update failed (the beliefs on their edges raise).
    """

    graph: Graph
    messages: object
    order: tuple
    converged: bool
    iterations: int
    residuals: tuple
    reason: str = ""
    missing: tuple = ()
    updates: tuple = ()
    plan: str = ""
    computed: int = 0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def messages_on(self, edge: str) -> tuple[Gaussian, Gaussian]:
        """``(forward, backward)`` messages on ``edge``."""
        return _messages_on(self.graph, self.messages, edge)

    def marginal(self, edge: str) -> Gaussian:
        """Belief (approximate marginal) of ``edge``: exact mean at convergence for Gaussian models.

        Raises NumericalError when a message on the edge could not be computed (see :attr:`missing`)."""
        if edge not in self.graph.edges:
            raise GraphError(f"no edge {edge!r} in graph {self.graph.name!r}")
        got = self._cache.get(edge)
        if got is None:
            bad = [m for m in self.graph.edges[edge].ends if m in self.missing]
            if bad:
                n, i = bad[0]
                raise NumericalError(f"no belief on edge {edge!r}: loopy BP could not compute the message "
                                     f"{n}.{i} ({self.reason})")
            got = self._cache[edge] = _edge_marginal(*self.messages_on(edge), edge)
        return got

    def marginals(self, edges=None) -> dict:
        """``{edge: belief}`` (default: all edges)."""
        return {e: self.marginal(e) for e in (self.graph.edges if edges is None else edges)}

    def report(self) -> str:
        """One line on convergence."""
        state = "converged" if self.converged else "did not converge"
        last = self.residuals[-1] if self.residuals else float("nan")
        text = f"loopy BP {state} after {self.iterations} iterations (residual {last:.3g})"
        return text if self.converged or not self.reason else f"{text}: {self.reason}"


def _messages_on(g: Graph, msgs, edge):
    e = g.edges[edge]
    if e.is_half:
        (n, i), = e.ends
        inside = msgs[(n, i)]
        outside = _vague_for(g, edge)
        return (inside, outside) if e.tail == 0 else (outside, inside)
    tail, head = e.ends[e.tail], e.ends[1 - e.tail]
    return msgs[tail], msgs[head]


def _bfs_nodes(g: Graph) -> list:
    """The nodes in breadth-first order from the first node added (each connected part in turn)."""
    order, seen = [], set()
    for start in g.nodes:
        if start in seen:
            continue
        queue = deque([start])
        seen.add(start)
        while queue:
            n = queue.popleft()
            order.append(n)
            for i in g.nodes[n].interfaces:
                other = g.other_end(n, i)
                if other is not None and other[0] not in seen:
                    seen.add(other[0])
                    queue.append(other[0])
    return order


def sweep(graph: Graph) -> list:
    """One iteration of the sweep schedule: every message in breadth-first node order, then in reverse.

    Exact on a graph without cycles after three iterations; a long sequence of dependent updates (as many
    levels as the breadth-first search is deep), so it vectorises less than :func:`colours`.
    """
    order = [(n, i) for n in _bfs_nodes(graph) for i in graph.nodes[n].interfaces]
    return order + order[::-1]


def colours(graph: Graph) -> list:
    """One iteration of the colour schedule: the messages out of each colour class of nodes in turn.

    The nodes are coloured greedily in breadth-first order (each gets the first colour none of its
    neighbours has); nodes of one colour share no edge, so the messages out of one class read none of
    each other and each class is one vectorised level. A graph whose nodes form two classes (every tree,
    every grid) takes two levels per iteration.
    """
    colour: dict = {}
    for n in _bfs_nodes(graph):
        ends = (graph.other_end(n, i) for i in graph.nodes[n].interfaces)
        used = {colour.get(o[0]) for o in ends if o is not None}
        c = 0
        while c in used:
            c += 1
        colour[n] = c
    classes: dict = {}
    for n, c in colour.items():
        classes.setdefault(c, []).extend((n, i) for i in graph.nodes[n].interfaces)
    return [m for c in sorted(classes) for m in classes[c]]


_SCHEDULES = {"colours": colours, "sweep": sweep}


def _canonical(forms: np.ndarray, a: np.ndarray, B: np.ndarray):
    """Stacked messages (forms ``(k,)``: indices into FORMS) in canonical parameters where they convert:
    ``(xi, W, ok)``."""
    xi, W = np.array(a, dtype=float), np.array(B, dtype=float)
    ok = np.ones(len(forms), dtype=bool)
    mom = np.flatnonzero(forms == FORMS.index("moments"))
    if mom.size:
        try:
            c = Gaussian("moments", a[mom], B[mom], None).to("canonical")
            xi[mom], W[mom] = c.xi, c.precision
        except FGraphError:  # some covariance is singular: each on its own
            for j in mom.tolist():
                try:
                    c = Gaussian("moments", a[j], B[j], None).to("canonical")
                    xi[j], W[j] = c.xi, c.precision
                except FGraphError:
                    ok[j] = False
    return xi, W, ok


def _damper(store, d: float):
    """``mix(slots, new)`` for :meth:`LevelPlan.run_level`: ``(1 - d) new + d old`` in canonical parameters
    where both convert, the new message elsewhere."""

    def mix(slots, new):
        k = len(slots)
        a, B = new.native()
        na, nB, nok = _canonical(np.full(k, FORMS.index(new.form)), a, B)
        oa, oB, ook = _canonical(*store.arrays(slots))
        both = nok & ook
        if both.all():
            return [(slots, Gaussian("canonical", (1 - d) * na + d * oa, (1 - d) * nB + d * oB, None))]
        parts = []
        if both.any():
            parts.append((slots[both], Gaussian("canonical", (1 - d) * na[both] + d * oa[both],
                                                (1 - d) * nB[both] + d * oB[both], None)))
        parts.append((slots[~both], Gaussian(new.form, a[~both], B[~both], None)))
        return parts

    return mix


@paused_collector
def loopy_bp(graph: Graph, *, schedule="colours", max_iter: int = 200, tol: float = 1e-10,
             damping: float = 0.0) -> LoopyResult:
    """Loopy Gaussian belief propagation.

    Parameters
    ----------
    graph : Graph
        Any graph (cycles allowed).
    schedule : {"colours", "sweep"} or callable
        The messages one iteration updates, in order: :func:`colours` (default; the messages out of each
        colour class of nodes in turn, which vectorises best), :func:`sweep` (every message in breadth-first
        order and back, exact on a graph without cycles after three iterations), or a callable
        ``schedule(graph) -> list of (node, interface)`` that names every message at least once.
    max_iter : int
        Iteration limit.
    tol : float
        Convergence threshold on the largest relative change of a message over one iteration.
    damping : float
        In ``[0, 1)``; the weight of the old message in canonical parameters.

    Returns
    -------
    LoopyResult

    Raises
    ------
    RuleNotFoundError
        When, at the end, some message is still computed by no rule from the messages available (as the exact
        scheduler would refuse it on a tree).
    """
    if not isinstance(graph, Graph):
        raise GraphError(f"loopy_bp() takes a Graph first, got {type(graph).__name__}")
    if not 0.0 <= damping < 1.0:
        raise FGraphError(f"damping must be in [0, 1), got {damping}")
    graph.check_complete()
    g = graph
    updates = _updates(g, schedule)
    order = list(dict.fromkeys(updates))
    plan = LevelPlan(g, order, updates)
    store = plan.store
    mix = _damper(store, damping) if damping else None
    residuals: list = []
    converged = False
    prev = store.copy()
    it = 0
    for it in range(1, max_iter + 1):
        for level in range(len(plan)):
            plan.run_level(level, mix=mix)
        res = store.largest_change(prev)
        residuals.append(res)
        prev = store.copy()
        if res < tol:
            # nothing changes any more: a message that failed now will fail again
            converged = not plan.failed
            break
    missing = tuple(order[s] for s in sorted(plan.failed))
    if missing:
        n, i = missing[0]
        slot = plan.slot_of[missing[0]]
        exc = plan.explain(slot) or plan.failed[slot]  # its own error (one computation may answer for many)
        where = (f"the message {n}.{i} onto edge {g.conn[n][i]!r} (and {len(missing) - 1} more)"
                 if len(missing) > 1 else f"the message {n}.{i} onto edge {g.conn[n][i]!r}")
        if isinstance(exc, RuleNotFoundError):
            raise RuleNotFoundError(f"loopy BP could not compute {where} after {it} iterations: "
                                    f"{exc}") from None
        reason = f"{where} could not be computed: {exc}"
    elif converged:
        reason = f"converged: largest change {residuals[-1]:.3g} < tol {tol:.3g}"
    else:
        reason = f"iteration limit {max_iter} reached with a change of {residuals[-1]:.3g} (tol {tol:.3g})"
    return LoopyResult(graph=g, messages=StoreView(store, plan.slot_of), order=tuple(order),
                       converged=converged,
                       iterations=it, residuals=tuple(residuals), reason=reason, missing=missing,
                       updates=tuple(updates), plan=plan.describe(), computed=plan.computed)


def _updates(g: Graph, schedule) -> list:
    """The checked update sequence of one iteration."""
    if isinstance(schedule, str):
        if schedule not in _SCHEDULES:
            raise ScheduleError(f"unknown loopy schedule {schedule!r}: expected one of {sorted(_SCHEDULES)} "
                                f"or a callable")
        schedule = _SCHEDULES[schedule]
    if not callable(schedule):
        raise ScheduleError(f"schedule must be a name or a callable, got {type(schedule).__name__}")
    updates = [tuple(m) for m in schedule(g)]
    every = {(n, i) for n, node in g.nodes.items() for i in node.interfaces}
    for m in updates:
        if len(m) != 2 or m not in every:
            raise ScheduleError(f"the loopy schedule names {m!r}, which is no message (node, interface) of "
                                f"graph {g.name!r}")
    left = every.difference(updates)
    if left:
        n, i = min(left)
        raise ScheduleError(f"the loopy schedule never updates {len(left)} message(s), e.g. {n}.{i}")
    return updates
