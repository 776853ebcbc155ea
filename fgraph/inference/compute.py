"""One scheduled message, computed: the step that running a schedule repeats.

Shared by the scheduler (which evaluates a prefix of its schedule when only the numbers decide a rule), the
engine and the chain runs.
"""

from __future__ import annotations

import numpy as np

from fgraph.exceptions import DimensionError, FGraphError, NumericalError, ScheduleError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.graph import Graph

__all__ = ["compute_entry", "vague_for"]


def vague_for(graph: Graph, edge: str) -> Gaussian:
    """The vague message on ``edge`` (what enters an open half edge with no boundary message)."""
    return Gaussian.vague(graph.edges[edge].dim)


def compute_entry(g: Graph, entry, rule, msgs: dict, boundary: dict, node=None) -> Gaussian:
    """Compute one scheduled message from the messages computed so far (``msgs``), checking the result.

    ``node`` replaces the graph's node (a chain passes the node's view at one section).
    """
    n, i = entry.node, entry.interface
    node = g.nodes[n] if node is None else node
    conn = g.conn[n]
    args = []
    for iface, form in entry.inputs:
        src = g.other_end(n, iface)
        if src is None:
            edge = conn[iface]
            m = boundary.get(edge) or vague_for(g, edge)
        else:
            m = msgs[src]
        if m.form != form:
            try:
                m = m.to(form, ref=msgs.get((n, iface)) if form == "dual" else None)
            except FGraphError as exc:
                raise NumericalError(
                    f"entry {entry.index}: converting the message on edge {conn[iface]!r} into node "
                    f"{n!r} to {form} form failed: {exc}"
                ) from None
        args.append(m)
    try:
        out = rule(node, *args, out=i)
    except (NumericalError, np.linalg.LinAlgError) as exc:
        raise NumericalError(f"{_where(entry)}: {exc}") from None
    except ValueError as exc:
        if isinstance(exc, FGraphError):
            raise
        clash = _batch_clash(node, entry, conn, args)
        if clash is None:  # not a shape problem of the input: a genuine bug, keep its traceback
            raise
        raise DimensionError(f"{_where(entry)}: {clash}") from None
    dim = g.edges[entry.edge].dim
    if out.dim != dim:
        raise DimensionError(f"{_where(entry)} returned a message of dimension {out.dim} for an edge of "
                             f"dimension {dim}")
    if out.form != entry.form:
        raise ScheduleError(f"{_where(entry)} returned a {out.form} message where the schedule expects "
                            f"{entry.form}")
    if not out.is_finite():
        raise NumericalError(f"{_where(entry)} produced non-finite values; check the parameters around this node")
    return out


def _batch_clash(node, entry, conn, args) -> str | None:
    """Why the batch shapes at a node do not broadcast (its parameters' and its inbound messages'), or
    None when they do. Only called after a rule failed, so that the common path pays nothing."""
    shapes = {}
    for attr, v in vars(node).items():
        if isinstance(v, Gaussian):
            shapes[f"its parameter {attr!r}"] = v.batch_shape
        elif isinstance(v, np.ndarray) and v.ndim > 2:
            shapes[f"its parameter {attr!r}"] = v.shape[:-2]
    for (iface, _), m in zip(entry.inputs, args):
        shapes[f"the message on edge {conn[iface]!r}"] = m.batch_shape
    try:
        np.broadcast_shapes(*shapes.values())
        return None
    except ValueError:
        listed = ", ".join(f"{k} {v}" for k, v in shapes.items())
        return f"batch shapes that do not broadcast: {listed}"


def _where(entry) -> str:
    return f"entry {entry.index} ({entry.rule}) at node {entry.node!r}, edge {entry.edge!r}"
