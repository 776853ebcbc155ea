"""Wiring a :class:`~fgraph.Model`'s recorded nodes into a graph or a chain, and the model warnings.

Every recorded node is copied into the graph with the builder's :meth:`~fgraph.Graph.add`, its interfaces
on the edges named after its variables; the builder inserts the equality node of a variable in three or
more factors. A chain's carry edges must be half edges of the section (and of the head and tail), so a
carry variable in ``k >= 2`` factors there gets an equality node ``x.=`` of degree ``k + 1`` on the carry
edge ``x`` at once, its factors on the branches ``x#2 .. x#(k+1)``, the builder's own naming.

A model with a chain is split by connectivity: the head is the part of the model's own factors connected
to ``x[0]``, the tail the part connected to ``x[T]``; a factor connected to neither, or to both (which
would close a loop around the chain), is refused.
"""

from __future__ import annotations

import copy
import sys
import warnings
from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from fgraph.chain import Chain
from fgraph.exceptions import DisconnectedModelWarning, GraphError, SingleFactorWarning
from fgraph.model.graph import Graph
from fgraph.model.nodes import Equality

if TYPE_CHECKING:  # (the model imports this module)
    from fgraph.frontend.model import Model

__all__ = ["Built", "build_model"]


@dataclass
class Built:
    """A model wired into a graph or a chain, with where each variable is.

    Attributes
    ----------
    model : Graph or Chain
        What the engine runs.
    parts : dict of str to Graph
        ``{"graph": g}`` for a model without a chain, else ``{"head": .., "section": .., "tail": ..}``
        (no tail when nothing follows the chain).
    where : dict of Variable to (str, str)
        The part a variable is in and its edge there.
    aliases : dict of (str, str) to Variable
        Every edge of a part (branches of equality nodes included) to its variable.
    """

    model: object
    parts: dict
    where: dict = field(default_factory=dict)
    aliases: dict = field(default_factory=dict)


def build_model(model: "Model") -> Built:
    """Wire ``model`` into a :class:`~fgraph.Graph` (or a :class:`~fgraph.Chain`) and warn about a model of
    several components or a variable in a single factor."""
    spec = model._chain
    if spec is None:
        g = Graph(model.name)
        built = Built(g, {"graph": g})
        _emit(built, "graph", g, model._main.ops, {})
        _warn(model.name, g, set())
        return built
    cin, cout = spec.init.name, spec.last.name
    head_ops, tail_ops = _split(model, spec)
    head = Graph(f"{model.name} head")
    section = Graph(f"{spec.name} step")
    parts = {"head": head, "section": section}
    built = Built(None, parts)
    _emit(built, "head", head, head_ops, {spec.init: cin})
    _emit(built, "section", section, spec.scope.ops, {spec.x_in: cin, spec.x_out: cout})
    tail = None
    if tail_ops:
        tail = parts["tail"] = Graph(f"{model.name} tail")
        _emit(built, "tail", tail, tail_ops, {spec.last: cout})
    for part, g in parts.items():
        _warn(f"{model.name} ({part})", g, {cin, cout})
    built.model = Chain(section, spec.length, carry=(cin, cout), head=head, tail=tail, name=spec.name)
    return built


def _emit(built: Built, part: str, g: Graph, ops: list, carries: dict) -> None:
    """Add ``ops`` to ``g``; each variable of ``carries`` on a half edge of the given name."""
    uses = Counter(v for op in ops for _, v in op.wiring)
    branches = {}
    for var, edge in carries.items():
        k = uses[var]
        if k <= 1:
            branches[var] = [edge]
        else:
            edges = [edge] + [f"{edge}#{i}" for i in range(2, k + 2)]
            g.add(Equality(k + 1), *edges, name=f"{edge}.=")
            branches[var] = edges[1:]
        built.where[var] = (part, edge)
        for e in [edge] + branches[var]:
            built.aliases[(part, e)] = var
    for op in ops:
        wiring = {}
        for iface, var in op.wiring:
            if var in branches:
                wiring[iface] = branches[var].pop(0)
            else:
                wiring[iface] = var.name
                built.where.setdefault(var, (part, var.name))
        node = _fresh(op.node)
        g.add(node, name=op.name, **wiring)
    by_edge = {edge: var for var, (p, edge) in built.where.items() if p == part}
    for e in g.edges:
        var = by_edge.get(_base(e))
        if var is not None:
            built.aliases.setdefault((part, e), var)


def _fresh(node):
    """A copy of a recorded node, free to be added to a graph (the record is kept for the next build)."""
    new = copy.copy(node)
    new.name = None
    return new


def _split(model, spec) -> tuple:
    """The model's own factors connected to ``x[0]`` (the head) and to ``x[T]`` (the tail)."""
    ops = model._main.ops
    parent = {}

    def find(v):
        while parent.setdefault(v, v) is not v:
            parent[v] = parent[parent[v]]
            v = parent[v]
        return v

    for op in ops:
        vs = [v for _, v in op.wiring]
        for v in vs[1:]:
            a, b = find(vs[0]), find(v)
            if a is not b:
                parent[a] = b
    start, end = find(spec.init), find(spec.last)
    if start is end:
        raise GraphError(f"model {model.name!r}: factors outside the chain connect x[0] ({spec.init.name!r}) and "
                         f"x[T] ({spec.last.name!r}), which would close a loop around the chain")
    head, tail, other = [], [], []
    for op in ops:
        root = find(op.wiring[0][1])
        (head if root is start else tail if root is end else other).append(op)
    if other:
        names = sorted({v.name for op in other for _, v in op.wiring})
        raise GraphError(f"model {model.name!r}: the variables {names} are connected neither to x[0] "
                         f"({spec.init.name!r}) nor to x[T] ({spec.last.name!r}) of the chain, which holds only "
                         f"its head, steps and tail")
    return head, tail


def _warn(what: str, g: Graph, carries: set) -> None:
    """The model warnings of one built graph (the chain's carry edges are meant to be open)."""
    comps = g.components()
    loose = [c for c in comps if not c & carries] if carries else comps[1:] and comps
    if loose:
        listed = "; ".join(", ".join(sorted({_base(e) for e in c})[:4]) for c in comps)
        warnings.warn(f"model {what!r} falls into {len(comps)} unconnected parts ({listed}): no factor joins "
                      f"them, so they are inferred independently; is a factor given the wrong handle?",
                      DisconnectedModelWarning, stacklevel=_user_level())
    single = [e.name for e in g.edges.values() if e.is_half and e.name not in carries]
    if single:
        ends = ", ".join(f"{e!r} (only in {g.edges[e].ends[0][0]!r})" for e in single)
        warnings.warn(f"model {what!r}: the variable(s) {ends} are in a single factor, so nothing else informs "
                      f"them and the posterior is that factor alone; was a handle made and not used?",
                      SingleFactorWarning, stacklevel=_user_level())


def _user_level() -> int:
    """The ``stacklevel`` that points a warning at the first caller outside fgraph (the user's line)."""
    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_globals.get("__name__", "").split(".")[0] == "fgraph":
        frame, level = frame.f_back, level + 1
    return level


def _base(edge: str) -> str:
    """The variable an edge belongs to (``x#3`` belongs to ``x``)."""
    base, sep, k = edge.rpartition("#")
    return base if sep and k.isdigit() else edge
