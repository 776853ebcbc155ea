"""Running a schedule, and reading answers off the messages.

:func:`run` executes a :class:`~fgraph.schedule.Schedule` entry by entry: it fetches the inbound messages,
converts those the schedule says to convert, calls the rule, and checks the result (shape, finiteness).
:func:`infer` is schedule-then-run. The result is a :class:`Posterior`, an immutable record from which

* :meth:`Posterior.marginal` gives the marginal of an edge (the product of its two messages, Watson et al. 2019, eq. 5);
* :meth:`Posterior.joint` the joint marginal of the edges around a node, or of any set of edges;
* :meth:`Posterior.conditional` a linear-Gaussian conditional such as ``p(u | x)`` around a node, which
  LQR and I2C read their controllers from;
* :attr:`Posterior.log_evidence` the log evidence of the observations.

Examples
--------
>>> import numpy as np, fgraph as fg
>>> g = fg.Graph()
>>> g.source("x", [0.0], [[4.0]], name="prior")
'prior'
>>> g.observe("x", [2.0], [[4.0]], name="y")
'y'
>>> post = fg.infer(g)
>>> post.marginal("x").mean, post.marginal("x").cov
(array([1.]), array([[2.]]))
>>> round(float(post.log_evidence), 6)  # log N(2; 0, 8)
-2.208659
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from fgraph import linalg as la
from fgraph.exceptions import DimensionError, FGraphError, GraphError, NumericalError, ScheduleError
from fgraph.inference import plan as _plan
from fgraph.inference.compute import compute_entry, vague_for as _vague_for
from fgraph.inference.schedule import Schedule, schedule as _schedule
from fgraph.messages.gaussian import Gaussian
from fgraph.messages.html import posterior_html
from fgraph.messages.products import log_integral, marginal as _edge_marginal
from fgraph.model.composites import Stack
from fgraph.model.graph import Graph
from fgraph.rules.elimination import LocalSystem

__all__ = ["run", "infer", "Posterior", "LinearGaussian"]


@dataclass(frozen=True)
class LinearGaussian:
    """A linear-Gaussian conditional ``p(y | x) = N(y; K x + k, cov)``.

    Attributes
    ----------
    K : ndarray, shape (..., n_y, n_x)
    k : ndarray, shape (..., n_y)
    cov : ndarray, shape (..., n_y, n_y)
    """

    K: np.ndarray
    k: np.ndarray
    cov: np.ndarray

    def __call__(self, x):
        """Conditional mean ``K x + k``."""
        return la.mv(self.K, np.asarray(x, float)) + self.k


def conditional_interfaces(graph: Graph, node: str, target, given) -> tuple[list, list]:
    """The interfaces of a conditional ``p(target | given)`` around ``node`` as two lists, each a name or a
    sequence of names; GraphError for a node or an interface the graph does not have."""
    if node not in graph.nodes:
        raise GraphError(f"no node {node!r} in graph {graph.name!r}")
    ifaces = graph.nodes[node].interfaces
    target = [target] if isinstance(target, str) else list(target)
    given = [given] if isinstance(given, str) else list(given)
    for i in target + given:
        if i not in ifaces:
            raise GraphError(f"node {node!r} has no interface {i!r}; it has {ifaces}")
    return target, given


def run(graph: Graph, schedule: Schedule | None = None, *, boundary=None, plan: str = "auto",
        **schedule_options) -> "Posterior":
    """Execute a schedule on a graph and return the :class:`Posterior`.

    Parameters
    ----------
    graph : Graph
    schedule : Schedule, optional
        Derived with :func:`fgraph.schedule` (with ``schedule_options``) when omitted.
    boundary : dict of str to Gaussian, optional
        Messages entering on the open side of half edges; their forms must match the schedule's.
        A schedule derived with ``boundary=`` needs a message on each of its boundary edges.
    plan : {"auto", "batched", "sequential"}
        ``"sequential"`` computes the entries one by one; ``"batched"`` compiles the schedule into levels of
        groups of like messages, each one vectorised rule call (:mod:`fgraph.inference.plan`: the same
        rules on the same inputs, falling back message by message per group where a rule cannot be
        stacked); ``"auto"`` takes the batched plan for schedules of at least
        :data:`fgraph.inference.plan.AUTO_MIN` messages where it saves at least half the rule calls
        (:func:`fgraph.inference.plan.choose`). :attr:`Posterior.plan` says which ran and why.

    Raises
    ------
    ScheduleError
        When the schedule is for another graph or an older version of it, or a boundary message is missing,
        unknown to the schedule, or not in the form the schedule expects.
    DimensionError
        When a boundary message has the wrong dimension.
    NumericalError
        When a message comes out non-finite or a matrix that must be definite is not, naming the node,
        the edge and the rule.
    """
    if schedule is None:
        schedule = _schedule(graph, boundary=boundary, **schedule_options)
    elif schedule_options:
        raise ScheduleError(f"options {sorted(schedule_options)} only apply when the schedule is derived here")
    g = schedule.graph
    if graph is not g and graph is not schedule.source:
        raise ScheduleError("the schedule was derived for another graph")
    if g.version != schedule.version or (schedule.source is not None
                                         and schedule.source.version != schedule.source_version):
        raise ScheduleError(f"graph {g.name!r} changed after the schedule was derived; derive it again")
    boundary = _check_boundary(g, schedule, boundary)
    strategy, why = _plan.choose(plan, schedule)
    if strategy == "batched":
        msgs, how = _plan.run_plan(schedule, boundary, why)
        return Posterior(graph=g, schedule=schedule, messages=msgs, boundary=MappingProxyType(boundary), plan=how)
    msgs: dict = {}
    for entry, rule in zip(schedule.entries, schedule.rules):
        msgs[(entry.node, entry.interface)] = compute_entry(g, entry, rule, msgs, boundary)
    return Posterior(graph=g, schedule=schedule, messages=MappingProxyType(msgs),
                     boundary=MappingProxyType(boundary),
                     plan=_plan.SchedulePlan("sequential", why, messages=len(schedule.entries)))


def _check_boundary(g: Graph, schedule: Schedule, boundary) -> dict:
    """The boundary messages of a run, checked against the schedule: one Gaussian for every half edge the
    schedule was derived with a boundary message on (a missing one would silently be vague), none for other
    edges, each of the edge's dimension and of the form the schedule chose its rules for."""
    boundary = dict(boundary or {})
    known = sorted(schedule.boundary)
    missing = [e for e in known if e not in boundary]
    if missing:
        raise ScheduleError(
            f"the schedule was derived with boundary messages on {known}, but run() got none for {missing}; "
            f"pass the same boundary= to run() (without it the open side would be taken as vague)"
        )
    for edge, msg in boundary.items():
        if not isinstance(msg, Gaussian):
            raise ScheduleError(f"boundary message on edge {edge!r}: expected a Gaussian, got {type(msg).__name__}")
        want = schedule.boundary.get(edge)
        if want is None:
            where = (f"graph {g.name!r} has no edge {edge!r}" if edge not in g.edges
                     else f"edge {edge!r} has no boundary message in the schedule")
            raise ScheduleError(
                f"boundary message for edge {edge!r}, which the schedule does not know: {where}; the schedule "
                f"has boundary messages on {known} (derive the schedule with this boundary=)"
            )
        dim = g.edges[edge].dim
        if msg.dim != dim:
            raise DimensionError(f"boundary message on edge {edge!r} has dimension {msg.dim}, but the edge has "
                                 f"dimension {dim}")
        if want.form != msg.form:
            raise ScheduleError(f"boundary message on edge {edge!r} is in {msg.form} form, but the schedule was "
                                f"derived for a {want.form} message there; derive it with this boundary=")
    return boundary


def infer(graph: Graph, targets=None, *, plan: str = "auto", **options) -> "Posterior":
    """Schedule and run in one step: ``run(graph, schedule(graph, targets, **options), plan=plan)``."""
    boundary = options.get("boundary")
    sched = _schedule(graph, targets, **options)
    return run(graph, sched, boundary=boundary, plan=plan)


@dataclass(frozen=True)
class Posterior:
    """The messages of a run, and the answers read from them.

    Attributes
    ----------
    graph : Graph
    schedule : Schedule
    messages : mapping of (node, interface) to Gaussian
        Every computed message, keyed by where it leaves.
    plan : SchedulePlan
        How the schedule ran: sequentially or by its batched plan, and why
        (:class:`fgraph.inference.plan.SchedulePlan`).
    """

    graph: Graph
    schedule: Schedule
    messages: object
    boundary: object = field(default_factory=dict)
    plan: object = None
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def _repr_html_(self) -> str:
        """Notebook display: the targets' marginals (the first twelve) and the log evidence."""
        return posterior_html(f"posterior of graph {self.graph.name!r}", self.schedule.targets, self.marginal,
                              lambda: self.log_evidence)

    # ------------------------------------------------------------------ messages
    def message(self, node: str, interface: str) -> Gaussian:
        """The message out of ``node`` through ``interface``."""
        try:
            return self.messages[(node, interface)]
        except KeyError:
            raise ScheduleError(f"the message {node}.{interface} was not scheduled") from None

    def _inbound(self, node: str, iface: str) -> Gaussian:
        """The message arriving at ``node`` through ``iface`` (vague or boundary from an open side)."""
        src = self.graph.other_end(node, iface)
        if src is None:
            edge = self.graph.conn[node][iface]
            return self.boundary.get(edge) or _vague_for(self.graph, edge)
        return self.message(*src)

    def messages_on(self, edge: str) -> tuple[Gaussian, Gaussian]:
        """``(forward, backward)`` messages on ``edge``; the open side of a half edge is vague."""
        g = self.graph
        if edge not in g.edges:
            raise GraphError(f"no edge {edge!r} in graph {g.name!r}")
        e = g.edges[edge]
        ends = e.ends
        if e.is_half:
            (n, i), = ends
            inside = self.message(n, i)
            outside = self.boundary.get(edge) or _vague_for(g, edge)
            return (inside, outside) if e.tail == 0 else (outside, inside)
        tail, head = ends[e.tail], ends[1 - e.tail]
        return self.message(*tail), self.message(*head)

    def _matching_messages(self, edge: str) -> tuple[Gaussian, Gaussian]:
        """:meth:`messages_on`, refusing messages whose batch shapes do not broadcast (the nodes on the two
        sides of the edge were given batches of different sizes)."""
        fwd, bwd = self.messages_on(edge)
        if fwd.batch_shape != bwd.batch_shape:
            try:
                np.broadcast_shapes(fwd.batch_shape, bwd.batch_shape)
            except ValueError:
                e = self.graph.edges[edge]
                ends = [e.tail_end(), e.head_end()]
                side = ["the open side" if end is None else f"node {end[0]!r}" for end in ends]
                raise DimensionError(
                    f"edge {edge!r}: the forward message (from {side[0]}) has batch shape {fwd.batch_shape} and "
                    f"the backward message (from {side[1]}) has batch shape {bwd.batch_shape}; they do not "
                    f"broadcast: give the nodes on the two sides batches of matching shapes"
                ) from None
        return fwd, bwd

    # ------------------------------------------------------------------ answers
    def marginal(self, edge: str) -> Gaussian:
        """Marginal of ``edge`` in moment form (Watson et al. 2019 eq. 5).

        Raises
        ------
        NumericalError
            If the marginal is improper (no information about some direction).
        """
        got = self._cache.get(("marginal", edge))
        if got is None:
            fwd, bwd = self._matching_messages(edge)
            got = _edge_marginal(fwd, bwd, edge)
            self._cache[("marginal", edge)] = got
        return got

    def marginals(self, edges=None) -> dict:
        """``{edge: marginal}`` for the given edges (default: the schedule's targets)."""
        edges = self.schedule.targets if edges is None else edges
        return {e: self.marginal(e) for e in edges}

    @property
    def log_evidence(self):
        """Log evidence ``log integral prod_factors`` of the whole graph, shape ``batch_shape``.

        Computed on one edge per connected component as ``log integral fwd(x) bwd(x) dx``.
        """
        got = self._cache.get("log_evidence")
        if got is not None:
            return got
        total = 0.0
        for comp in self.graph.components():
            val = None
            for edge in sorted(comp, key=lambda e: (not self.graph.edges[e].is_half, e)):
                try:
                    fwd, bwd = self._matching_messages(edge)
                except ScheduleError:
                    continue
                if fwd.log_scale is None or bwd.log_scale is None:
                    continue
                val = log_integral(fwd, bwd, edge)
                break
            if val is None:
                raise ScheduleError(
                    f"no edge of the component containing {sorted(comp)[0]!r} has both messages with a scale; "
                    f"schedule it with targets there and backward='canonical' for the evidence"
                )
            total = total + val
        self._cache["log_evidence"] = total
        return total

    def _region(self, nodes):
        """Local system for a set of nodes: their edges, inside constraints and inbound messages."""
        g = self.graph
        sysm = LocalSystem()
        nodes = list(nodes)
        inside = set(nodes)
        for n in nodes:
            for iface, edge in g.conn[n].items():
                sysm.var(edge, g.edges[edge].dim)
        for n in nodes:
            sysm.add_node(g.nodes[n], dict(g.conn[n]), prefix=n + "/")
            for iface, edge in g.conn[n].items():
                src = g.other_end(n, iface)
                if src is not None and src[0] in inside:
                    continue
                sysm.add_soft(edge, self._inbound(n, iface))
        return sysm

    def _region_for_edges(self, edges):
        g = self.graph
        for e in edges:
            if e not in g.edges:
                raise GraphError(f"no edge {e!r} in graph {g.name!r}")
        if len(edges) == 1:
            return None
        G = g.to_networkx() if "nx" not in self._cache else self._cache["nx"]
        self._cache["nx"] = G
        import networkx as nx

        region = set()
        first = ("edge", edges[0])
        for e in edges[1:]:
            try:
                path = nx.shortest_path(G, first, ("edge", e))
            except nx.NetworkXNoPath:
                raise GraphError(f"edges {edges[0]!r} and {e!r} are not connected") from None
            region.update(v[1] for v in path if v[0] == "node")
        return sorted(region)

    def joint(self, node: str | None = None, *, edges=None) -> Gaussian:
        """Joint marginal of the edges around ``node`` (in interface order), or of ``edges``.

        Parameters
        ----------
        node : str, optional
            The node whose interfaces' joint is wanted.
        edges : sequence of str, optional
            Any edges of one connected component; the joint is computed on the region of nodes between them.

        Returns
        -------
        Gaussian
            Moment form over the concatenated edges, shape ``(..., sum of dims)``.
        """
        if (node is None) == (edges is None):
            raise GraphError("joint() takes a node or edges=, not both")
        g = self.graph
        if node is not None:
            if node not in g.nodes:
                raise GraphError(f"no node {node!r} in graph {g.name!r}")
            region = [node]
            edges = [g.conn[node][i] for i in g.nodes[node].interfaces]
        else:
            edges = list(edges)
            region = self._region_for_edges(edges)
            if region is None:
                return self.marginal(edges[0])
        sysm = self._region(region)
        mean, _, cov = sysm.solve(edges)
        return Gaussian("moments", mean, cov, None)

    def conditional(self, node: str, target, given) -> LinearGaussian:
        """The conditional ``p(target | given)`` of the posterior, from the messages around ``node``.

        Parameters
        ----------
        node : str
        target, given : str or sequence of str
            Interfaces of ``node``.

        Returns
        -------
        LinearGaussian
            ``target | given ~ N(K given + k, cov)``.
        """
        g = self.graph
        target, given = conditional_interfaces(g, node, target, given)
        fast = self._stack_conditional(node, target, given)
        if fast is not None:
            return fast
        sysm = self._region([node])
        tedges = [g.conn[node][i] for i in target]
        gedges = [g.conn[node][i] for i in given]
        mean, K, cov = sysm.solve(tedges, gedges)
        return LinearGaussian(K, mean, cov)

    def _stack_conditional(self, node, target, given):
        """``p(in2 | in1)`` (or ``p(in1 | in2)``) at a stack node from its two messages, batched.

        With the message into ``out`` canonical ``(xi_s, W_s)`` and the target's inbound ``(xi_t, W_t)``,
        ``W = W_s[t, t] + W_t``, ``K = -W^-1 W_s[t, g]``, ``k = W^-1 (xi_s[t] + xi_t)``, ``cov = W^-1`` (the
        given edge's own message cancels). None when the messages do not allow it (the general path runs).
        """
        st = self.graph.nodes[node]
        if not isinstance(st, Stack) or sorted(target + given) != ["in1", "in2"] or len(target) != 1:
            return None
        try:
            back = self._inbound(node, "out").to("canonical")
            own = self._inbound(node, target[0]).to("canonical")
        except FGraphError:
            return None
        n1 = st.n1
        t, gsl = (slice(n1, None), slice(0, n1)) if target[0] == "in2" else (slice(0, n1), slice(n1, None))
        W = back.precision[..., t, t] + own.precision
        try:
            la.chol(W, "precision of the conditional")
        except NumericalError:
            return None
        K = -la.solve(W, back.precision[..., t, gsl], "precision of the conditional")
        k = la.solve_vec(W, back.xi[..., t] + own.xi, "precision of the conditional")
        cov = la.sym(la.solve(W, np.broadcast_to(np.eye(W.shape[-1]), W.shape), "precision of the conditional"))
        return LinearGaussian(K, k, cov)
