"""The three calls a user makes on a model, whether it is a graph or a chain: schedule, run, infer.

A :class:`~fgraph.Graph` goes to the engine (:mod:`fgraph.inference`), a :class:`~fgraph.Chain` to its
compiled plan (:mod:`fgraph.chain`); both return a posterior with the same reads (marginals, joints,
conditionals, evidence).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

from fgraph.chain import Chain, run_chain, schedule_chain
from fgraph.chain.linearize import chain_nonlinear_nodes, iterate_chain, needs_linearization, tail_nonlinear_nodes
from fgraph.exceptions import FGraphError, GraphError, NumericalError, RuleNotFoundError, ScheduleError
from fgraph.inference import engine
from fgraph.inference.exact import infer_exact
from fgraph.inference.linearize import iterate, nonlinear_nodes
from fgraph.inference.schedule import schedule as schedule_graph
from fgraph.model.graph import Graph

__all__ = ["schedule", "run", "infer"]


def _check_model(model, call: str) -> None:
    if not isinstance(model, (Graph, Chain)):
        hint = f"; a Model infers itself: model.{call}()" if type(model).__name__ == "Model" and call == "infer" else ""
        raise GraphError(f"{call}() takes a Graph or a Chain first, got {type(model).__name__}{hint}")


def schedule(model: Graph | Chain, targets: Sequence[str] | None = None, **options):
    """Derive the message schedule of a graph (:func:`fgraph.inference.schedule.schedule`, which documents
    the options) or the plan of a chain (:func:`fgraph.chain.schedule_chain`: ``backward=``, ``prefer=``,
    ``method=`` (the strategy) and ``block=`` apply there).

    Parameters
    ----------
    model : Graph or Chain
    targets : sequence of str, optional
        Edges whose marginals are wanted (a graph only; default every edge).
    **options
        Schedule options (see above).

    Returns
    -------
    Schedule or ChainSchedule
    """
    _check_model(model, "schedule")
    if isinstance(model, Chain):
        keys = ("backward", "prefer", "method", "block")
        other = {k: v for k, v in options.items() if k not in keys and v}
        if targets is not None or other:
            raise ScheduleError("a chain is scheduled whole: only backward=, prefer=, method= and block= apply")
        if needs_linearization(model):
            raise ScheduleError(f"chain {model.name!r} has nonlinear nodes without a linearisation, so it has no "
                                f"plan of its own: fgraph.run or fgraph.infer linearise it per step first, or "
                                f"schedule fgraph.chain.linearize_chain(chain)")
        return schedule_chain(model, backward=options.get("backward", "canonical"), prefer=options.get("prefer"),
                              method=options.get("method") or "auto", block=options.get("block"))
    try:
        return schedule_graph(model, targets, **options)
    except RuleNotFoundError as exc:
        if not any(not model.nodes[n].is_linearized for n in nonlinear_nodes(model)):
            raise
        raise RuleNotFoundError(
            f"{exc}\nthe graph has nonlinear nodes without a linearisation: their backward rules linearise about "
            f"the forward message on their input, which here depends on their own backward message through the "
            f"rest of the graph; linearise them first, fgraph.linearize_in_order(graph) (what fgraph.infer does) "
            f"or fgraph.linearize(graph, about)") from None


def run(model: Graph | Chain, schedule=None, **options):
    """Run a schedule on a graph (:func:`fgraph.inference.engine.run`) or a chain
    (:func:`fgraph.chain.run_chain`, which documents ``method=``, ``smooth=``, ``forward=``, ``scales=``,
    ``keep=``).

    Parameters
    ----------
    model : Graph or Chain
    schedule : Schedule or ChainSchedule, optional
        Derived here when omitted.
    **options
        Run options (see above).

    Returns
    -------
    Posterior or ChainPosterior
    """
    _check_model(model, "run")
    if isinstance(model, Chain):
        if schedule is None and needs_linearization(model):
            return iterate_chain(model, run=run_chain, **options)
        return run_chain(model, schedule, **options)
    return engine.run(model, schedule, **options)


def infer(model: Graph | Chain, targets: Sequence[str] | None = None, **options):
    """Schedule and run in one step: ``run(model, schedule(model, targets, **options))``.

    ``method="exact"`` on a graph solves the joint of all its edges instead (:func:`fgraph.inference.exact.
    infer_exact`): exact on graphs with cycles, point masses through wide matrices and vague messages through
    tall ones, and refusing an improper posterior or contradicting constraints by name.

    A linear graph one of whose messages has no Gaussian form (a point mass pulled back through a wide
    matrix is flat along the matrix's null space and a delta across it; a vague message pushed through a
    tall matrix the reverse), so that no rule computes it or its integral diverges, is solved by the exact
    method instead; the result's ``reason`` says so. Where that posterior is improper or its constraints
    contradict each other, the :class:`~fgraph.NumericalError` names the edges.

    A graph with nonlinear nodes is linearised node by node in the order they were added
    (:func:`fgraph.inference.linearize.linearize_in_order`: the extended / unscented filter's linearisation
    points, so the posterior is the corresponding smoother), and with ``iterations=k`` (and ``tol=``)
    relinearised up to ``k`` times about the posterior (iterated posterior linearisation,
    :func:`fgraph.inference.linearize.iterate`); the result carries the convergence record. A chain with
    nonlinear nodes in its section is linearised per step the same way (:mod:`fgraph.chain.linearize`), every
    relinearised pass running by the chain's plan (time-parallel where it pays).

    Parameters
    ----------
    model : Graph or Chain
    targets : sequence of str, optional
        Edges whose marginals are wanted (a graph only).
    **options
        Schedule and run options, or ``method=``.

    Returns
    -------
    Posterior, ExactPosterior or ChainPosterior
    """
    _check_model(model, "infer")
    if isinstance(model, Chain):
        if targets is not None:
            raise ScheduleError("a chain is inferred whole: no targets")
        if "iterations" in options or "tol" in options or chain_nonlinear_nodes(model) or tail_nonlinear_nodes(model):
            return iterate_chain(model, run=run_chain, **options)
        return run_chain(model, None, **options)
    if options.get("method") == "exact":
        rest = sorted(set(options) - {"method"})
        if rest:
            raise ScheduleError(f"method='exact' solves the whole graph and takes no schedule options, got {rest}")
        return infer_exact(model, targets)
    if "method" in options:
        raise ScheduleError(f"method must be 'exact' for a graph (or left out for message passing), got "
                            f"{options['method']!r}")
    if "iterations" in options or "tol" in options or nonlinear_nodes(model):
        return iterate(model, targets, **{"iterations": 0, **options})
    try:
        return engine.infer(model, targets, **options)
    except (RuleNotFoundError, NumericalError) as exc:
        if options.get("boundary"):  # messages from outside the graph: there is no whole joint to solve
            raise
        return _exact_instead(model, targets, exc)


def _exact_instead(graph: Graph, targets, exc: FGraphError):
    """The exact posterior of a graph one of whose messages has no Gaussian form (``exc``: no rule computes
    it, or its integral diverges), with the reason recorded; ``exc`` itself where the exact method does not
    take the graph's nodes."""
    first = str(exc).splitlines()[0]
    try:
        post = infer_exact(graph, targets)
    except NumericalError as bad:  # the posterior itself is improper or contradictory: that is the reason
        raise NumericalError(f"{bad}\n(message passing had refused the graph first: {first})") from None
    except FGraphError:
        raise exc from None
    why = "no Gaussian form for one message" if isinstance(exc, RuleNotFoundError) else "a message it cannot form"
    return dataclasses.replace(post, reason=f"solved exactly by sparse elimination, because message passing has "
                                            f"{why}: {first}")
