"""The chain model: :class:`Chain`, a section graph repeated along a carry edge, and the helpers that give
its per-step parameters aligned batch axes and copy its nodes when it is unrolled."""

from __future__ import annotations

import copy

import numpy as np

from fgraph.bulk import paused_collector
from fgraph.exceptions import DimensionError, GraphError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.graph import Graph
from fgraph.model.copies import shallow_copy
from fgraph.model.nodes import Equality


class Chain:
    """A section graph repeated ``length`` times along a carry edge.

    Parameters
    ----------
    section : Graph
        One section. Its carry-in and carry-out edges are half edges (their open sides face the previous and
        the next section). Node parameters given as :func:`fgraph.per_step` arrays vary along the chain.
    length : int
        Number of sections ``T`` (at least 1).
    carry : (str, str)
        Names of the carry-in and carry-out edges of the section.
    head : Graph, optional
        Factors on the first carry edge ``x[0]`` (e.g. the prior); it contains the carry-in edge name as a
        half edge. Without a head the chain starts from a vague message.
    tail : Graph, optional
        Factors on the last carry edge ``x[T]`` (e.g. a terminal cost); it contains the carry-out edge name as
        a half edge.
    name : str, optional

    Attributes
    ----------
    section : Graph
        The section as given or, where per-step parameters need more batch axes to line up with the rest
        (:attr:`batch_ndim`), a copy of it holding aligned copies of those nodes. The graphs and nodes the
        caller passed in are never changed.
    batch_ndim : int
        Number of batch axes of the chain's parameters (beside the step axis of per-step ones).

    Examples
    --------
    >>> import numpy as np, fgraph as fg
    >>> sec = fg.Graph("walk section")
    >>> _ = sec.measurement([[1.0]], "xf", "x", "yb", name="meas")
    >>> _ = sec.observe("yb", fg.per_step([[0.1], [0.4], [0.2]]), [[1.0]], name="y")
    >>> _ = sec.source("w", [0.0], [[0.5]], name="w")
    >>> _ = sec.addition("x_next", "xf", "w", name="plus")
    >>> head = fg.Graph("prior")
    >>> _ = head.source("x", [0.0], [[1.0]], name="prior")
    >>> chain = fg.Chain(sec, 3, carry=("x", "x_next"), head=head)
    >>> post = fg.run(chain)
    >>> post.marginal("x").mean.shape
    (4, 1)
    """

    def __init__(self, section: Graph, length: int, carry=("x", "x_next"), *, head: Graph | None = None,
                 tail: Graph | None = None, name: str | None = None):
        if not isinstance(section, Graph):
            raise GraphError(f"a Chain needs a section Graph, got {type(section).__name__}")
        if int(length) != length or length < 1:
            raise GraphError(f"a chain needs at least one section, got length {length!r}")
        self.section, self.length = section, int(length)
        self.carry = tuple(carry)
        self.head, self.tail = head, tail
        self.name = name or f"chain of {self.length} x {section.name!r}"
        self.version = 0
        self._check()
        self._align_batches()

    def _check(self):
        cin, cout = self.carry
        sec = self.section
        for e in (cin, cout):
            if e not in sec.edges:
                raise GraphError(f"chain: the section has no carry edge {e!r}")
            if not sec.edges[e].is_half:
                raise GraphError(
                    f"chain: the carry edge {e!r} must be a half edge of the section (its other side is the "
                    f"neighbouring section); it is connected to {len(sec.edges[e].ends)} interfaces here. Join "
                    f"the factors on it with an equality node: g.equality({e!r}, '{e}_a', '{e}_b'), or use a "
                    f"measurement block"
                )
        if sec.edges[cin].dim != sec.edges[cout].dim:
            raise DimensionError(f"chain: carry-in {cin!r} has dimension {sec.edges[cin].dim}, carry-out "
                                 f"{cout!r} has {sec.edges[cout].dim}")
        sec.check_complete()
        sec.check_acyclic()
        for name, node in sec.nodes.items():
            undeclared = sorted(set(node.per_step) - {a for a, _ in node.params})
            if undeclared:
                raise GraphError(
                    f"chain: node {name!r} ({node.kind}, class {type(node).__name__}) has per-step parameters "
                    f"{undeclared} that its class does not declare in params (attribute, core rank), so the "
                    f"chain cannot tell their batch axes: add them to {type(node).__name__}.params")
            steps = node.steps()
            if steps is not None and steps != self.length:
                raise DimensionError(f"chain: node {name!r} has per-step parameters for {steps} sections, "
                                     f"the chain has {self.length}")
        for g, e in ((self.head, cin), (self.tail, cout)):
            if g is not None:
                if e not in g.edges or not g.edges[e].is_half:
                    raise GraphError(f"chain: {g.name!r} must hold the carry edge {e!r} as a half edge")
                if g.edges[e].dim != sec.edges[e].dim:
                    raise DimensionError(f"chain: edge {e!r} has dimension {g.edges[e].dim} in {g.name!r} "
                                         f"but {sec.edges[e].dim} in the section")
                g.check_complete()
                g.check_acyclic()

    def _align_batches(self):
        """Give every per-step parameter the chain's number of batch axes (singleton axes after the step
        axis), so that broadcasting lines the step axis up with the step axis. The nodes that need it are
        replaced by aligned copies in a copy of the section graph: the caller's nodes are left as they are."""
        nodes = self.section.nodes
        extra = [g.nodes.values() for g in (self.head, self.tail) if g is not None]
        depth = 0
        for node in list(nodes.values()) + [n for part in extra for n in part]:
            for attr, core in _param_cores(node):
                shape = _shape_of(getattr(node, attr))
                depth = max(depth, len(shape) - core - (1 if attr in node.per_step else 0))
        self.batch_ndim = depth
        aligned = {}
        for name, node in nodes.items():
            cores = dict(_param_cores(node))
            grow = {a: depth - (len(_shape_of(getattr(node, a))) - cores[a] - 1) for a in node.per_step}
            if any(k > 0 for k in grow.values()):
                new = copy.copy(node)
                for attr, k in grow.items():
                    if k > 0:
                        setattr(new, attr, _insert_axes(getattr(node, attr), k))
                aligned[name] = new
        if aligned:
            self.section = self.section.copy(nodes=aligned)

    def carry_ties(self) -> dict:
        """The section edges an equality node (or a run of them) ties to a carry edge: ``{edge: 0}`` for
        the carry-in's, ``{edge: 1}`` for the carry-out's, the carry edges included. A tied edge holds the
        same variable as its carry edge, so its marginal is the carry's."""
        sec = self.section
        ties = {}
        for side, edge in enumerate(self.carry):
            todo = [edge]
            while todo:
                e = todo.pop()
                if e in ties:
                    continue
                ties[e] = side
                for node, _ in sec.edges[e].ends:
                    if isinstance(sec.nodes[node], Equality):
                        todo.extend(sec.conn[node].values())
        return ties

    @property
    def dim(self) -> int:
        """Dimension of the carry edge."""
        return self.section.edges[self.carry[0]].dim

    @paused_collector
    def unroll(self, first: int = 0) -> Graph:
        """The equivalent ordinary graph (nodes ``node[t]``, edges ``edge[t]``, carry edges ``x[0..T]``).

        Parameters
        ----------
        first : int
            Number the sections' nodes and edges from ``first`` instead of 0 (a section that ends in step
            ``t + 1``'s evidence, say, can carry the number of that step); the carry edges stay ``x[0..T]``.

        Returns
        -------
        Graph
        """
        cin, cout = self.carry
        g = Graph(self.name)

        def clones(src, t=None):
            out = []
            for node in src.nodes.values():
                clone = node.at(t) if t is not None else node
                clone = _clone(node) if clone is node else clone
                clone.name = None
                out.append(clone)
            return out

        if self.head is not None:
            g.add_copies(self.head, [({cin: f"{cin}[0]"}, "", clones(self.head))])
        g.add_copies(self.section, [({cin: f"{cin}[{t}]", cout: f"{cin}[{t + 1}]"}, f"[{t + first}]",
                                     clones(self.section, t)) for t in range(self.length)])
        if self.tail is not None:
            g.add_copies(self.tail, [({cout: f"{cin}[{self.length}]"}, "", clones(self.tail))])
        return g

    def __repr__(self) -> str:
        return f"<Chain {self.name!r}: {self.length} sections of {len(self.section.nodes)} nodes>"

    def _repr_html_(self) -> str:
        """Notebook display: the chain's facts and its section drawn (where Graphviz is there to draw it)."""
        from fgraph.exceptions import FGraphError
        from fgraph.messages.html import facts_table
        from fgraph.model import display

        facts = facts_table(f"chain {self.name!r}", [
            ("sections", self.length), ("carry", f"{self.carry[0]} -> {self.carry[1]} (dimension {self.dim})"),
            ("head", self.head.name if self.head is not None else "none (a vague start)"),
            ("tail", self.tail.name if self.tail is not None else "none"),
            ("section", f"{len(self.section.nodes)} nodes, {len(self.section.edges)} edges")])
        try:
            drawing = display.svg(self.section)
        except (FGraphError, OSError, RuntimeError):  # no renderer, or no Graphviz
            drawing = ""
        return facts + drawing


def matrices_change(chain) -> bool:
    """Whether a section's matrices can change along the chain: a node has a per-section matrix (a
    transition, or a covariance or precision of its message), not only per-section data."""
    for node in chain.section.nodes.values():
        for attr in node.per_step:
            value = getattr(node, attr)
            mat = value.native()[1] if isinstance(value, Gaussian) else np.asarray(value)
            if mat.ndim > 2 and mat.shape[0] > 1:  # (a message's one covariance beside its data: 2-D)
                return True
    return False


def batch_shapes(chain) -> tuple[tuple, tuple]:
    """The batch shapes of the chain's vectors (data, means) and of its matrices, from its nodes'
    parameters (the step axis of per-step parameters left out)."""
    vec, mat = (), ()
    parts = [(chain.section, True)] + [(g, False) for g in (chain.head, chain.tail) if g is not None]
    for g, sectioned in parts:
        for node in g.nodes.values():
            for attr, core in _param_cores(node):
                value = getattr(node, attr)
                step = 1 if sectioned and attr in node.per_step else 0
                if isinstance(value, Gaussian):
                    a, b = value.native()
                    vs, ms = np.shape(a)[step:-1], np.shape(b)[step:-2]
                else:
                    shape = np.shape(value)[step:len(np.shape(value)) - core]
                    vs, ms = shape, (shape if core == 2 else ())
                vec, mat = np.broadcast_shapes(vec, vs, ms), np.broadcast_shapes(mat, ms)
    return vec, mat


def _param_cores(node):
    """``(attribute, number of core axes)`` of a node's array parameters (the rest are batch axes): its
    declared :attr:`~fgraph.model.nodes.Node.params` that are set."""
    return [(attr, core) for attr, core in node.params if getattr(node, attr, None) is not None]


def _shape_of(value):
    return value.batch_shape + (value.dim,) if isinstance(value, Gaussian) else np.shape(value)


def _insert_axes(value, k):
    if isinstance(value, Gaussian):
        a, b = value.native()
        T = value.batch_shape[0]
        grow = (T,) + (1,) * k
        ls = None if value.log_scale is None else np.asarray(value.log_scale).reshape(
            grow + np.shape(value.log_scale)[1:])
        return Gaussian(value.form, a.reshape(grow + a.shape[1:]), b.reshape(grow + b.shape[1:]), ls)
    value = np.asarray(value)
    return value.reshape((value.shape[0],) + (1,) * k + value.shape[1:])


def _clone(node):
    new = shallow_copy(node)
    new.name = None
    return new


def _open_end(g: Graph, edge: str):
    (end,) = g.edges[edge].ends
    return end
