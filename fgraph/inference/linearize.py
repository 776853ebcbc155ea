"""Linearising a graph's nonlinear nodes about a posterior, and iterated posterior linearisation.

:func:`linearize` turns every :class:`~fgraph.Nonlinear` node of a graph into the exact linear-Gaussian
factor its approximation gives about a belief of its inputs (by default the posterior's joint of them), so
the linearised graph is an ordinary linear-Gaussian graph. :func:`iterate` is the iterated posterior
linearisation of Garcia-Fernandez, Svensson & Sarkka (2017): a first run whose nonlinear nodes linearise
about their forward messages (the extended / unscented filter and smoother), then, until the beliefs stop
moving, relinearise every node about the current posterior of its inputs and run again. With
``Linearization()`` nodes this is the iterated extended smoother (Gauss-Newton on the MAP objective,
without a line search); with sigma points it is the iterated posterior linearisation smoother.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgraph import linalg as la
from fgraph.exceptions import FGraphError, GraphError, ParameterError
from fgraph.messages.gaussian import Gaussian
from fgraph.messages.products import marginal
from fgraph.model.graph import Graph
from fgraph.model.nonlinear import Nonlinear
from fgraph.rules.addition import sum_mixed
from fgraph.rules.nonlinear import input_belief
from fgraph.inference.engine import Posterior, infer as _infer

__all__ = ["nonlinear_nodes", "input_dims", "input_posterior", "linearize", "linearize_in_order", "iterate", "Convergence",
           "IteratedPosterior", "belief_change", "check_iteration"]


def nonlinear_nodes(graph: Graph) -> list:
    """Names of the graph's nonlinear nodes, in insertion order."""
    return [name for name, node in graph.nodes.items() if isinstance(node, Nonlinear)]


def _inbound(post: Posterior, name: str, iface: str) -> Gaussian:
    g = post.graph
    edge = g.conn[name][iface]
    fwd, bwd = post.messages_on(edge)
    return bwd if g.edges[edge].tail_end() == (name, iface) else fwd


def input_posterior(post: Posterior, name: str) -> Gaussian:
    """The posterior joint of a nonlinear node's inputs (stacked in interface order), from its messages.

    The inputs' inbound messages, independent under them, times the message that ``out`` sends back to
    them jointly through the node's linearisation (its own, or for an adaptive node the one about the
    forward messages that its rules used).

    Parameters
    ----------
    post : Posterior or IteratedPosterior
        A run of the graph holding node ``name``.
    name : str

    Returns
    -------
    Gaussian
        Moment form, shape ``(..., n)`` with ``n`` the total input dimension.
    """
    post = getattr(post, "posterior", post)  # an IteratedPosterior reads as its last posterior
    g = post.graph
    node = g.nodes.get(name)
    if not isinstance(node, Nonlinear):
        raise GraphError(f"node {name!r} of graph {g.name!r} is not a nonlinear node")
    fwd = [_inbound(post, name, i).to("moments") for i in node.inputs]
    mean, P, dims = input_belief(fwd)
    if node.is_linearized:
        A, b, Om = node.A, node.b, node.Omega
    else:
        A, b, Om = node.regression(mean, P, dims)
    back = _inbound(post, name, "out").to("canonical")
    on_Az = sum_mixed(Gaussian("moments", -b, Om, 0.0), back)
    joint_back = Gaussian("canonical", la.mv(la.T(A), on_Az._xi), la.sym(la.congruence(A, on_Az._prec)), 0.0)
    prior = Gaussian("moments", mean, P, 0.0)
    m = marginal(prior, joint_back, f"inputs of {name!r}")
    return Gaussian("moments", m.mean, m.cov, None)


def linearize(graph: Graph, about) -> Graph:
    """A copy of ``graph`` whose nonlinear nodes hold their linearisation about the given beliefs.

    Parameters
    ----------
    graph : Graph
    about : Posterior, IteratedPosterior or dict of str to Gaussian
        A posterior of ``graph`` (each node is linearised about the posterior of its inputs,
        :func:`input_posterior`), or the belief of each nonlinear node's stacked inputs by node name
        (nodes left out keep their state).

    Returns
    -------
    Graph
        The same nodes and edges; nonlinear nodes linearised (exact linear-Gaussian composites).
    """
    names = nonlinear_nodes(graph)
    about = about.posterior if isinstance(about, IteratedPosterior) else about
    if isinstance(about, Posterior):
        beliefs = {n: input_posterior(about, n) for n in names}
    elif isinstance(about, dict):
        unknown = sorted(set(about) - set(names))
        if unknown:
            raise GraphError(f"linearize: {unknown} are not nonlinear nodes of graph {graph.name!r} "
                             f"(it has {names})")
        beliefs = dict(about)
    else:
        raise ParameterError(f"linearize: about must be a Posterior or a dict of beliefs, got "
                             f"{type(about).__name__}")
    return _replaced(graph, {n: _linearized_about(graph, n, belief) for n, belief in beliefs.items()})


def _replaced(graph: Graph, nodes: dict) -> Graph:
    for n, node in nodes.items():
        node.name = n
    return graph.copy(nodes=nodes)


def input_dims(graph: Graph, name: str) -> tuple:
    """The dimensions of nonlinear node ``name``'s input edges, in interface order."""
    return tuple(graph.edges[graph.conn[name][i]].dim for i in graph.nodes[name].inputs)


def _cut(graph: Graph, name: str) -> Nonlinear:
    """Node ``name`` with no influence on its inputs: ``out = 0 in + e``, ``e ~ N(0, I)``; in a graph without
    cycles nothing beyond its output reaches its inputs but through it, so the inputs' beliefs are those of
    the graph without the node."""
    node = graph.nodes[name]
    dims = input_dims(graph, name)
    m = node.out_dim
    return node.linearized(np.zeros((m, sum(dims))), np.zeros(m), np.eye(m), in_dims=dims)


def _belief(post: Posterior, graph: Graph, name: str) -> Gaussian:
    edges = [graph.conn[name][i] for i in graph.nodes[name].inputs]
    return post.marginal(edges[0]) if len(edges) == 1 else post.joint(edges=edges)


def linearize_in_order(graph: Graph, order=None, **options) -> Graph:
    """Linearise the graph's adaptive nonlinear nodes one by one, each about the belief of its inputs given
    the nodes linearised before it (the later ones left out).

    In a time series built step by step, the order of insertion (the default) is the filter's: each
    transition is linearised about the filtered density of its input, each observation function about the
    predicted one, so the linearised graph's posterior is the extended (``Linearization``) or unscented /
    cubature / Gauss-Hermite Rauch-Tung-Striebel smoother of the model.

    Parameters
    ----------
    graph : Graph
        Cycle-free.
    order : sequence of str, optional
        Names of the adaptive nonlinear nodes in the order to linearise them (default: as added).
    **options
        Schedule options for the runs.

    Returns
    -------
    Graph
        With every nonlinear node linearised. One run of the graph per node: for long chains use a
        ``fgraph.Chain`` (its sections are linearised per step at once).
    """
    adaptive = [n for n in nonlinear_nodes(graph) if not graph.nodes[n].is_linearized]
    order = adaptive if order is None else list(order)
    if sorted(order) != sorted(adaptive):
        raise GraphError(f"linearize_in_order: order must name each adaptive nonlinear node of graph "
                         f"{graph.name!r} once: {adaptive}")
    done = {}
    for k, name in enumerate(order):
        cut = {n: _cut(graph, n) for n in order[k:]}
        g = _replaced(graph, {**done, **cut})
        edges = [graph.conn[name][i] for i in graph.nodes[name].inputs]
        try:
            belief = _belief(_infer(g, edges, **options), g, name)
        except FGraphError as exc:
            raise type(exc)(f"nonlinear node {name!r} has no proper belief of its inputs {edges} to linearise "
                            f"about (from the graph without it and the nonlinear nodes after it): {exc}; give its "
                            f"inputs a prior, or the node a linearisation (fgraph.linearize)") from None
        done[name] = _linearized_about(graph, name, belief)
    return _replaced(graph, done)


def _linearized_about(graph: Graph, name: str, belief: Gaussian) -> Nonlinear:
    node = graph.nodes[name]
    if not isinstance(belief, Gaussian):
        raise ParameterError(f"linearize: the belief of node {name!r} must be a Gaussian, got "
                             f"{type(belief).__name__}")
    belief = belief.to("moments")
    dims = input_dims(graph, name)
    if belief.dim != sum(dims):
        raise ParameterError(f"linearize: the belief of node {name!r} has dimension {belief.dim}, its inputs "
                             f"{sum(dims)}")
    return node.linearized(*node.regression(belief.mean, belief.cov, dims), in_dims=dims)


@dataclass(frozen=True)
class Convergence:
    """The record of an iterated linearisation.

    Attributes
    ----------
    iterations : int
        Relinearisations run (0: the first pass only).
    changes : ndarray, shape (iterations,)
        After each relinearisation, the largest change of an input belief's mean, relative to
        ``1 + |mean|``, or of its covariance, relative to its scale.
    converged : bool
        Whether the last change is within the tolerance.
    tol : float
    """

    iterations: int
    changes: np.ndarray
    converged: bool
    tol: float


@dataclass(frozen=True)
class IteratedPosterior:
    """The posterior of the last linearised graph and the convergence record; reads as a
    :class:`~fgraph.Posterior` (``marginal``, ``joint``, ``log_evidence``, ...).

    Attributes
    ----------
    posterior : Posterior
        Of :attr:`graph`, the graph linearised about the previous posterior.
    graph : Graph
    convergence : Convergence
    """

    posterior: Posterior
    graph: Graph
    convergence: Convergence

    def __getattr__(self, attr):
        if attr.startswith("__"):
            raise AttributeError(attr)
        return getattr(self.posterior, attr)


def belief_change(old: Gaussian, new: Gaussian) -> float:
    """How far a belief moved: the largest change of its mean relative to ``1 + |mean|``, or of its
    covariance relative to the covariance's scale (the measure of :class:`Convergence`)."""
    dm = np.max(np.abs(new.mean - old.mean) / (1.0 + np.abs(old.mean)))
    dc = np.max(np.abs(new.cov - old.cov)) / max(float(np.max(np.abs(old.cov))), 1e-300)
    return float(max(dm, dc))


def check_iteration(iterations, tol) -> None:
    """Refuse an iteration limit that is not a non-negative integer or a tolerance that is not a
    non-negative number."""
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 0:
        raise ParameterError(f"iterations must be a non-negative integer, got {iterations!r}")
    if not (np.isfinite(tol) and tol >= 0):
        raise ParameterError(f"tol must be a non-negative number, got {tol!r}")


def iterate(graph: Graph, targets=None, *, iterations: int = 20, tol: float = 1e-9, **options) -> IteratedPosterior:
    """Iterated posterior linearisation of a graph with nonlinear nodes.

    Parameters
    ----------
    graph : Graph
    targets : iterable of str, optional
        As for :func:`fgraph.schedule`.
    iterations : int
        Most relinearisations after the first pass.
    tol : float
        Stop when no input belief moves by more than ``tol`` (see :class:`Convergence`).
    **options
        Schedule options (``backward=``, ``prefer=``).

    Returns
    -------
    IteratedPosterior
    """
    check_iteration(iterations, tol)
    names = nonlinear_nodes(graph)
    g = linearize_in_order(graph, **options) if names else graph
    if targets is not None:  # the relinearisation reads the messages around every nonlinear node too
        around = [graph.conn[n][i] for n in names for i in graph.nodes[n].interfaces]
        targets = list(dict.fromkeys([*targets, *around]))
    post = _infer(g, targets, **options)
    if not names:
        return IteratedPosterior(post, g, Convergence(0, np.zeros(0), True, tol))
    beliefs = {n: input_posterior(post, n) for n in names}
    changes = []
    for _ in range(iterations):
        g = linearize(graph, beliefs)
        try:
            post = _infer(g, targets, **options)
        except FGraphError as exc:
            raise type(exc)(f"iterated linearisation, relinearisation {len(changes) + 1}: {exc}") from None
        new = {n: input_posterior(post, n) for n in names}
        changes.append(max(belief_change(beliefs[n], new[n]) for n in names))
        beliefs = new
        if changes[-1] <= tol:
            break
    conv = Convergence(len(changes), np.asarray(changes), bool(changes) and changes[-1] <= tol, float(tol))
    return IteratedPosterior(post, g, conv)
