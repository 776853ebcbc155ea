"""The tail of a chain as a graph of its own: its nodes, with the message the sections send into it.

A chain's tail (terminal costs, a last observation) is a small graph hanging off the last carry edge
``x[T]``. Given the forward message on ``x[T]``, the tail's posterior is that of an ordinary graph: the tail
with a source carrying the message on its open edge. :func:`tail_posterior` reads it from a chain run
(marginals of the tail's edges, e.g. a terminal cost's feature); the chain linearisation uses the same
graph to linearise the tail's nonlinear nodes.
"""

from __future__ import annotations

from fgraph.exceptions import GraphError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.graph import Graph
from fgraph.inference.engine import Posterior, infer

from .model import Chain

__all__ = ["tail_graph", "tail_posterior"]

#: Name of the source that carries the sections' message into the tail.
CARRY_SOURCE = "carry in"


def tail_graph(chain: Chain, message: Gaussian, nodes: dict | None = None) -> Graph:
    """The chain's tail with a source on its carry edge holding ``message``.

    Parameters
    ----------
    chain : Chain
        A chain with a tail.
    message : Gaussian, shape (n,)
        The forward message on the last carry edge ``x[T]``.
    nodes : dict of str to Node, optional
        Tail nodes to hold in place of the chain's own (e.g. linearised copies).

    Returns
    -------
    Graph
    """
    if chain.tail is None:
        raise GraphError(f"chain {chain.name!r} has no tail")
    g = chain.tail.copy(nodes=nodes)
    edge = chain.carry[1]
    if message.form == "moments":
        g.source(edge, message.mean, message.cov, name=CARRY_SOURCE)
    else:
        msg = message.to("canonical")
        g.source(edge, precision=msg.precision, xi=msg.xi, name=CARRY_SOURCE)
    return g


def tail_posterior(post) -> Posterior:
    """The posterior of a chain run's tail: every tail edge's marginal given the whole chain.

    Parameters
    ----------
    post : ChainPosterior
        A run of a chain with a tail.

    Returns
    -------
    Posterior
        Of :func:`tail_graph` with the run's forward message on ``x[T]``.
    """
    chain = post.chain
    g = tail_graph(chain, post.forward(chain.length))
    return infer(g, [e for e in g.edges])
