"""Drawings of factor graphs and schedules (DOT and Graphviz).

:func:`to_dot` turns a :class:`~fgraph.graph.Graph` (and optionally a :class:`~fgraph.schedule.Schedule`)
into Graphviz DOT text without running any program; :func:`render` and :func:`to_svg` hand that text to the
real ``dot`` program for SVG, PNG or PDF. In a notebook a graph or a schedule displays itself through
:func:`to_svg`.

Forney-style conventions
    Variables are *edges*, labelled with their name and dimension; factors are boxes labelled ``=``, ``+``,
    ``−``, the matrix's label, or ``N`` for a Gaussian source; observations and clamps are small filled
    boxes; a half (open) edge ends at an invisible terminal. Composite nodes are drawn as one box
    (collapsed, with a double border) or as a cluster showing their inside (expanded), selectable per node.

Schedule overlay
    Every scheduled message is an arrow beside its edge, from the node that computes it to the other end,
    labelled with its number (1-based, as ``print(schedule)`` numbers it) and, on request, its
    parametrisation and rule. Forward messages are drawn in :data:`FORWARD_COLOR`, backward ones in
    :data:`BACKWARD_COLOR` (the blue and vermillion of the Okabe-Ito palette, distinguishable with the
    common colour-vision deficiencies). The arrows do not constrain the layout.

Layout
    Drawings read left to right (``rankdir="LR"``). Chains are detected by *sections*: nodes whose names end
    in the same integer (``plus3``, ``y3``, ``x3.=``, ``meas3`` and everything inside it) form a section,
    drawn as a faint box; edges between consecutive sections are weighted so that the time axis stays
    straight. Long chains can be drawn compactly, showing the first and last few sections and an ellipsis
    node in between (``compact=``). Any graph can be drawn: trees, loopy graphs, composites.

SVG hooks
    Every element carries a stable Graphviz ``id`` and ``class``, so that drawings can be parsed, styled and
    animated: factors ``id="factor:<name>"`` (class ``factor <kind>``), variables ``id="edge:<name>"`` (class
    ``variable``), expanded composites ``id="composite:<name>"``, section boxes ``id="section:<key>"``,
    messages ``id="msg:<number>"`` (class ``message forward`` or ``message backward``, plus ``done``,
    ``current``, ``consumed`` or ``pending`` when a step is highlighted) and the ellipsis ``id="ellipsis"``.

Examples
--------
>>> import numpy as np, fgraph as fg
>>> from fgraph.draw import to_dot
>>> g = fg.Graph("walk")
>>> g.source("x0", [0.0], [[1.0]], name="prior")
'prior'
>>> g.matmul([[1.0]], "x1", "x0", name="A", label="A")
'A'
>>> g.observe("x1", [1.0], [[0.5]], name="y")
'y'
>>> dot = to_dot(g, fg.schedule(g))
>>> dot.count('class="message forward'), dot.count('class="message backward')
(2, 2)
>>> 'id="factor:A"' in dot and 'id="edge:x1"' in dot
True
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from fgraph.exceptions import FGraphError, ParameterError, ScheduleError
from fgraph.model.graph import Graph
from fgraph.model.composites import Composite
from fgraph.model.graph import inside
from fgraph.model.nodes import Addition, Equality, MatMul, Observation, Source

__all__ = [
    "to_dot",
    "render",
    "render_many",
    "to_svg",
    "find_sections",
    "dot_available",
    "MessageOrder",
    "GraphvizError",
    "GraphvizNotFoundError",
    "FORWARD_COLOR",
    "BACKWARD_COLOR",
    "CONSUMED_COLOR",
    "CURRENT_FILL",
    "PENDING_COLOR",
    "FORMATS",
]

#: Colour of forward messages (Okabe-Ito blue).
FORWARD_COLOR = "#0072B2"
#: Colour of backward messages (Okabe-Ito vermillion).
BACKWARD_COLOR = "#D55E00"
#: Colour of the messages the highlighted message reads (Okabe-Ito bluish green).
CONSUMED_COLOR = "#009E73"
#: Fill of the node that computes the highlighted message (Okabe-Ito yellow).
CURRENT_FILL = "#F0E442"
#: Colour of messages not computed yet at the highlighted step.
PENDING_COLOR = "#C8C8C8"
#: Output formats of :func:`render`.
FORMATS = ("svg", "png", "pdf")

_FONT = "Helvetica,Arial,sans-serif"
_SECTION_COLOR = "#D9D9D9"
_AUTO_COMPACT_SECTIONS = 30  # compact=None elides sections of chains longer than this
_AUTO_COMPACT_KEEP = 3
_RANKDIRS = ("LR", "RL", "TB", "BT")
_TRAILING_INT = re.compile(r"(\d+)\D*$")


class GraphvizError(FGraphError):
    """The Graphviz program failed to render a drawing."""


class GraphvizNotFoundError(GraphvizError):
    """The Graphviz ``dot`` program is not installed.

    :func:`to_dot` works without it.
    """


# --------------------------------------------------------------------------- DOT text helpers
def _q(text) -> str:
    """A DOT double-quoted string."""
    return '"' + str(text).replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def _label(lines) -> str:
    """A multi-line DOT label (lines centred)."""
    return '"' + "\\n".join(str(s).replace("\\", "\\\\").replace('"', '\\"') for s in lines) + '"'


def _css(text: str) -> str:
    """``text`` made safe as one SVG class name."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", str(text)) or "_"


def _attrs(d: dict) -> str:
    parts = []
    for k, v in d.items():
        if v is None:
            continue
        if isinstance(v, _Raw):
            parts.append(f"{k}={v.text}")
        elif isinstance(v, bool):
            parts.append(f"{k}={'true' if v else 'false'}")
        elif isinstance(v, (int, float)):
            parts.append(f"{k}={v}")
        else:
            parts.append(f"{k}={_q(v)}")
    return "[" + ", ".join(parts) + "]"


@dataclass(frozen=True)
class _Raw:
    text: str


# --------------------------------------------------------------------------- sections
def _top(name: str) -> str:
    return name.split("/", 1)[0]


def find_sections(graph: Graph) -> dict:
    """Section of each node of a chain, from its trailing integer.

    A node belongs to section ``t`` when its name (for nodes inside composites: the name of the top-level
    composite) ends in the integer ``t``, possibly followed by non-digits (``plus3``, ``x3.=``,
    ``meas3/eq``). Sections are used only when there are at least two of them and every edge joins a
    section to itself, to the next or previous one, or to a node without a section; otherwise the graph is
    not treated as a chain and the result is empty.

    Parameters
    ----------
    graph : Graph

    Returns
    -------
    dict of str to int
        ``{node name: section}`` for the nodes that have one; empty when the graph is not a chain.

    Examples
    --------
    >>> import fgraph as fg
    >>> from fgraph.__main__ import random_walk
    >>> g, _ = random_walk(3)
    >>> s = find_sections(g)
    >>> s["plus0"], s["x1.="], s["y2"], "prior" in s
    (0, 1, 2, False)
    """
    sec = {}
    for name in graph.nodes:
        m = _TRAILING_INT.search(_top(name))
        if m:
            sec[name] = int(m.group(1))
    keys = sorted(set(sec.values()))
    if len(keys) < 2:
        return {}
    rank = {k: r for r, k in enumerate(keys)}
    for e in graph.edges.values():
        ss = [sec.get(n) for n, _ in e.ends]
        ss = [rank[s] for s in ss if s is not None]
        if len(ss) == 2 and abs(ss[0] - ss[1]) > 1:
            return {}
    return sec


# --------------------------------------------------------------------------- the drawing model
@dataclass
class _Leaf:
    dot_id: str
    full: str
    node: object
    path: tuple  # cluster path: ("section", key), then composite prefixes


@dataclass
class _Link:
    name: str  # full edge name
    label: str
    dim: object
    tail: str
    head: str
    half: bool
    chain: bool = False


@dataclass
class _Model:
    leaves: dict = field(default_factory=dict)  # dot id -> _Leaf
    endpoint: dict = field(default_factory=dict)  # (full node, iface) -> dot id
    clusters: dict = field(default_factory=dict)  # composite prefix -> (label, kind, real composite?)
    links: list = field(default_factory=list)
    terminals: set = field(default_factory=set)
    link_of: dict = field(default_factory=dict)  # full edge name -> _Link


def _collapsed(collapse, full: str) -> bool:
    if collapse is True or collapse is False:
        return collapse
    return full in collapse


def _build(graph: Graph, collapse) -> _Model:
    model = _Model()
    _walk(graph, "", (), collapse, model, terminals=())
    return model


def _flat_path(name: str) -> tuple:
    """Cluster prefixes of a flattened name ``a/b/c``: ``("a", "a/b")``."""
    parts = name.split("/")[:-1]
    return tuple("/".join(parts[: i + 1]) for i in range(len(parts)))


def _walk(g: Graph, prefix: str, cpath: tuple, collapse, model: _Model, terminals) -> None:
    for name, node in g.nodes.items():
        full = prefix + name
        if isinstance(node, Composite) and not _collapsed(collapse, full):
            model.clusters[full] = (f"{full}  ({node.kind})", node.kind, True)
            inner = inside(node)
            _walk(inner, full + "/", cpath + (full,), collapse, model, terminals=node.interfaces)
            for iface in node.interfaces:
                (n_in, i_in), = inner.edges[iface].ends
                model.endpoint[(full, iface)] = model.endpoint[(full + "/" + n_in, i_in)]
            continue
        flat = tuple(prefix + p for p in _flat_path(name))
        for p in flat:
            model.clusters.setdefault(p, (p, "composite", False))
        dot_id = "f:" + full
        model.leaves[dot_id] = _Leaf(dot_id, full, node, cpath + flat)
        for iface in node.interfaces:
            model.endpoint[(full, iface)] = dot_id
    for e in g.edges.values():
        if e.name in terminals or not e.ends:
            continue
        full = prefix + e.name
        local = e.name.rsplit("/", 1)[-1] if prefix or "/" in e.name else e.name
        if e.is_half:
            (n, i), = e.ends
            term = "t:" + full
            model.terminals.add(term)
            end = model.endpoint[(prefix + n, i)]
            tail, head = (end, term) if e.tail >= 0 else (term, end)
        else:
            a, b = e.ends[e.tail], e.ends[1 - e.tail]
            tail, head = model.endpoint[(prefix + a[0], a[1])], model.endpoint[(prefix + b[0], b[1])]
        link = _Link(full, local, e.dim, tail, head, e.is_half)
        model.links.append(link)
        model.link_of[full] = link


def _factor_attrs(leaf: _Leaf, show_names: bool) -> dict:
    node = leaf.node
    kind = node.kind
    tip = f"{leaf.full}: {node.describe()}"
    attrs = {"id": f"factor:{leaf.full}", "class": f"factor {_css(kind)}", "tooltip": tip}
    name_line = [leaf.full.rsplit("/", 1)[-1]] if show_names else []
    if isinstance(node, Observation):
        attrs.update(shape="box", style="filled", fillcolor="black", color="black", label="",
                     width=0.16, height=0.16, fixedsize=True,
                     xlabel=leaf.full.rsplit("/", 1)[-1], fontsize=9)
        attrs["class"] += " clamp" if node.clamped else " observation"
        return attrs
    text = node.label
    if isinstance(node, (Equality, Addition)) and not show_names:
        attrs.update(shape="box", label=text, width=0.36, height=0.36, fixedsize=True, fontsize=14)
        return attrs
    if isinstance(node, Composite):
        attrs.update(shape="box", peripheries=2, label=_Raw(_label([text] + name_line)))
        attrs["class"] += " composite collapsed"
        return attrs
    if isinstance(node, Source):
        attrs["class"] += " source"
        if node.status == "zero" and node.message.form == "canonical":
            attrs["class"] += " vague"
    elif isinstance(node, MatMul):
        attrs["class"] += " matrix"
    attrs.update(shape="box", label=_Raw(_label([text] + name_line)), height=0.36, width=0.36)
    return attrs


@dataclass(frozen=True)
class _OrderEntry:
    """A message of a plain message order (no rule chosen): what the overlay needs of a schedule entry."""

    index: int
    node: str
    interface: str
    edge: str
    direction: str
    form: str = ""
    rule: str = ""
    conversions: tuple = ()
    inputs: tuple = ()


@dataclass(frozen=True)
class MessageOrder:
    """A sequence of messages drawn like a schedule.

    The messages are ``(node, interface)`` pairs, for example the sweep of a loopy graph.
    Messages may repeat. Message ``k`` reads the latest earlier message arriving at its node on each of its
    other interfaces.
    """

    graph: Graph
    entries: tuple

    @classmethod
    def of(cls, graph: Graph, messages) -> MessageOrder:
        """Check ``messages`` against ``graph`` and number them from 1."""
        out = []
        for k, m in enumerate(messages, 1):
            try:
                node, iface = m
            except (TypeError, ValueError):
                raise ScheduleError(f"message {k}: expected (node, interface), got {m!r}") from None
            if node not in graph.nodes:
                raise ScheduleError(f"message {k}: graph {graph.name!r} has no node {node!r}")
            if iface not in graph.nodes[node].interfaces:
                raise ScheduleError(f"message {k}: node {node!r} has no interface {iface!r}; it has "
                                    f"{graph.nodes[node].interfaces}")
            direction = "forward" if graph.is_forward(node, iface) else "backward"
            out.append(_OrderEntry(k, node, iface, graph.conn[node][iface], direction))
        return cls(graph, tuple(out))

    def __len__(self) -> int:
        return len(self.entries)

    def consumes(self, k: int) -> list:
        """Positions of the messages that entry ``k`` reads (0-based).

        These are the latest earlier messages arriving at its node on its other interfaces.
        """
        e = self.entries[k]
        g = self.graph
        wanted = {g.other_end(e.node, i) for i in g.nodes[e.node].interfaces if i != e.interface} - {None}
        got = {}
        for j in range(k):
            m = self.entries[j]
            if (m.node, m.interface) in wanted:
                got[(m.node, m.interface)] = j
        return sorted(got.values())


def _check_schedule(graph: Graph, schedule):
    """The graph to draw: ``schedule.graph`` (which is the flattened graph for expanded schedules)."""
    if schedule is None:
        return graph
    if isinstance(schedule, MessageOrder):
        if schedule.graph is not graph:
            raise ScheduleError(f"the message order belongs to graph {schedule.graph.name!r}, "
                                f"not to graph {graph.name!r}")
        return graph
    g = schedule.graph
    if graph is not g and graph is not schedule.source:
        raise ScheduleError(f"the schedule was derived for graph {g.name!r}, not for graph {graph.name!r}")
    if g.version != schedule.version or (schedule.source is not None
                                         and schedule.source.version != schedule.source_version):
        raise ScheduleError(f"graph {g.name!r} changed after the schedule was derived; derive it again")
    return g


def _step_states(schedule, k: int) -> dict:
    """``{message number: state}`` at step ``k`` (1-based): done, current, consumed, pending."""
    n = len(schedule)
    if not 1 <= k <= n:
        raise ParameterError(f"highlight={k}: the schedule has messages 1 to {n}")
    consumed = {j + 1 for j in schedule.consumes(k - 1)}
    states = {}
    for e in schedule.entries:
        i = e.index
        states[i] = ("current" if i == k else "consumed" if i in consumed
                     else "done" if i < k else "pending")
    return states


def _message_label(entry, show_forms: bool, show_rules: bool, extra) -> list:
    lines = [str(entry.index)]
    if show_forms and entry.form:
        conv = "".join(f", {i}: {a}->{b}" for i, a, b in entry.conversions)
        lines.append(entry.form + conv)
    if show_rules and entry.rule:
        lines.append(entry.rule)
    if extra:
        lines.append(str(extra))
    return lines


def _resolve_values(values, schedule):
    """``(per message number, per edge)`` texts from a dict or a Posterior."""
    if values is None:
        return {}, {}
    if isinstance(values, dict):
        msg, edge = {}, {}
        for key, text in values.items():
            if isinstance(key, bool):
                raise ParameterError(f"values: keys are message numbers (int) or edge names (str), got {key!r}")
            if isinstance(key, int):
                msg[key] = text
            elif isinstance(key, str):
                edge[key] = text
            else:
                raise ParameterError(f"values: keys are message numbers (int) or edge names (str), got {key!r}")
        return msg, edge
    msgs = getattr(values, "messages", None)
    if msgs is not None and hasattr(msgs, "get"):
        if schedule is None:
            raise ParameterError("values=<Posterior> labels the schedule's messages: give the schedule too")
        from fgraph.animate import summarize

        return {e.index: summarize(msgs[(e.node, e.interface)]).short
                for e in schedule.entries if (e.node, e.interface) in msgs}, {}
    raise ParameterError(f"values must be a dict or a Posterior, got {type(values).__name__}")


def to_dot(graph: Graph, schedule=None, *, show_forms: bool = False, show_rules: bool = False,
           collapse=True, compact=None, rankdir: str = "LR", highlight=None, values=None,
           sections=None, section_boxes=None, show_names: bool = False,
           title: str | None = None) -> str:
    """The DOT text of a factor graph and a schedule overlay.

    A pure function: it runs no program. Render the text with :func:`render`.

    Parameters
    ----------
    graph : Graph
    schedule : Schedule, MessageOrder or sequence of (node, interface), optional
        Drawn as numbered arrows beside the edges. For a schedule derived with ``expand=True`` the
        flattened graph it runs on is drawn, its composites' insides grouped in clusters. A plain sequence
        of messages (such as the sweep order of :func:`fgraph.loopy_bp`) is drawn the same way, without
        forms and rules.
    show_forms : bool
        Label each message with its parametrisation (and the conversions of its inputs).
    show_rules : bool
        Label each message with the name of its rule.
    collapse : bool or set of str
        ``True`` draws every composite node as one box, ``False`` expands every composite into a cluster of
        its inside nodes; a set of composite names (``"outer/inner"`` for nested ones) collapses those and
        expands the others.
    compact : None, bool or int
        For chains (see :func:`find_sections`): ``k`` shows only the first and last ``k`` sections with an
        ellipsis node in between, ``True`` means ``k = 3``, ``False`` draws everything, and ``None`` (the
        default) compacts chains of more than 30 sections. Messages on elided edges are not drawn.
    rankdir : {"LR", "TB", "RL", "BT"}
        Direction of the time axis.
    highlight : int or iterable of str, optional
        A message number ``k`` (1-based): the drawing of step ``k`` of the schedule, where message ``k`` is
        the *current* one (thick, its node filled with :data:`CURRENT_FILL`), the messages it reads are
        *consumed* (:data:`CONSUMED_COLOR`), earlier ones *done* and later ones *pending* (grey, dotted).
        The layout does not depend on ``highlight``, so the frames of a step-through line up. Or names of
        factors and edges to emphasise.
    values : dict, Posterior or LoopyResult, optional
        Extra label lines: ``{message number: text}`` and ``{edge name: text}``, or a result with
        ``messages`` (a :class:`~fgraph.engine.Posterior`, a :class:`~fgraph.loopy.LoopyResult`) whose
        message values label the arrows.
    sections : None, False, or dict of str to int
        Section of each node (default :func:`find_sections`); ``False`` treats the graph as no chain.
    section_boxes : bool, optional
        Draw each section as a faint box (default: when no composite is drawn expanded).
    show_names : bool
        Print node names inside the factor boxes.
    title : str, optional
        Title shown above the drawing (default: none).

    Returns
    -------
    str
        A DOT ``digraph``.

    Raises
    ------
    ScheduleError
        When the schedule belongs to another graph or the graph changed since it was derived.
    ParameterError
        For an unknown ``rankdir``, a bad ``highlight`` or ``compact``.
    """
    if rankdir not in _RANKDIRS:
        raise ParameterError(f"rankdir must be one of {_RANKDIRS}, got {rankdir!r}")
    if not isinstance(collapse, (bool, set, frozenset, list, tuple)):
        raise ParameterError(f"collapse must be True, False or a set of composite names, got {collapse!r}")
    if not isinstance(collapse, bool):
        collapse = frozenset(collapse)
    if schedule is not None and not hasattr(schedule, "entries"):
        schedule = MessageOrder.of(graph, schedule)
    g = _check_schedule(graph, schedule)
    model = _build(g, collapse)

    # sections and compaction ------------------------------------------------------
    if sections is None:
        sec = find_sections(g)
    elif sections is False:
        sec = {}
    elif isinstance(sections, dict):
        sec = {n: s for n, s in sections.items() if n in g.nodes}
    else:
        raise ParameterError(f"sections must be None, False or a dict {{node: section}}, got {sections!r}")
    keys = sorted(set(sec.values()))
    keep = _compact_keep(compact, len(keys))
    elided = set(keys[keep:len(keys) - keep]) if keep is not None else set()

    def section_of(full):
        got = sec.get(full)
        return sec.get(_top(full)) if got is None else got

    def hidden(dot_id):
        leaf = model.leaves.get(dot_id)
        return leaf is not None and section_of(leaf.full) in elided

    # state of the highlight ---------------------------------------------------------
    states, emph = {}, set()
    active_node = None
    if highlight is not None:
        if isinstance(highlight, bool):
            raise ParameterError("highlight must be a message number or names, not a bool")
        if isinstance(highlight, int):
            if schedule is None:
                raise ParameterError("highlight=<message number> needs the schedule")
            states = _step_states(schedule, highlight)
            active_node = schedule.entries[highlight - 1].node
        elif isinstance(highlight, str):
            emph = {highlight}
        else:
            emph = set(highlight)
    msg_text, edge_text = _resolve_values(values, schedule)

    out = [f"digraph {_q(g.name)} {{"]
    gattrs = {"rankdir": rankdir, "class": "fgraph", "fontname": _FONT, "nodesep": 0.3, "ranksep": 0.35,
              "newrank": True, "tooltip": g.name}
    if title:
        gattrs.update(label=title, labelloc="t", fontsize=14)
    out.append("  graph " + _attrs(gattrs) + ";")
    out.append("  node " + _attrs({"fontname": _FONT, "fontsize": 12, "margin": "0.06,0.03"}) + ";")
    out.append("  edge " + _attrs({"fontname": _FONT, "fontsize": 10, "arrowsize": 0.5}) + ";")

    # nodes, nested in section and composite clusters -----------------------------------
    if section_boxes is None:  # boxes and composite clusters together tangle the layout
        section_boxes = not model.clusters
    spine = _spine(g, model, sec) if sec else set()
    tree: dict = {}
    for leaf in model.leaves.values():
        key = section_of(leaf.full)
        if key in elided:
            continue
        path = leaf.path
        if key is not None and section_boxes:
            path = (("section", key),) + path
        node_line = "  " + _q(leaf.dot_id) + " " + _factor_line(leaf, show_names, leaf.full in emph,
                                                               leaf.full == active_node,
                                                               leaf.dot_id in spine)
        _insert(tree, path, node_line)
    _emit_tree(tree, model, out, depth=1)
    if elided:
        lo, hi = min(elided), max(elided)
        n_el = sum(1 for n in g.nodes if section_of(n) in elided)
        out.append("  " + _q("ellipsis") + " " + _attrs({
            "id": "ellipsis", "class": "ellipsis", "shape": "plaintext", "fontsize": 12,
            "label": _Raw(_label(["\u22ef", f"sections {lo}\u2013{hi}", f"({n_el} nodes elided)"])),
        }) + ";")
    for term in sorted(model.terminals):
        out.append("  " + _q(term) + " " + _attrs({"shape": "point", "style": "invis", "width": 0.05,
                                                   "id": "terminal:" + term[2:]}) + ";")

    # variables -------------------------------------------------------------------------
    seen_pairs = set()
    drawn_edges = {}
    for link in model.links:
        tail = "ellipsis" if hidden(link.tail) else link.tail
        head = "ellipsis" if hidden(link.head) else link.head
        if tail == "ellipsis" and head == "ellipsis":
            continue
        if "ellipsis" in (tail, head):
            pair = frozenset((tail, head))
            if pair in seen_pairs:
                continue
            seen_pairs.add(pair)
        drawn_edges[link.name] = (tail, head)
        lines = [f"{link.label} ({'?' if link.dim is None else link.dim})"]
        if link.name in edge_text:
            lines.append(str(edge_text[link.name]))
        ts = section_of(model.leaves[link.tail].full) if link.tail in model.leaves else None
        hs = section_of(model.leaves[link.head].full) if link.head in model.leaves else None
        weight = 8 if (link.tail in spine and link.head in spine) else 2
        if ts is not None and hs is not None and ts != hs:
            weight = max(weight, 4)
        attrs = {"id": f"edge:{link.name}", "class": "variable" + (" half" if link.half else ""),
                 "label": _Raw(_label(lines)), "arrowhead": "vee", "color": "#333333",
                 "tooltip": f"edge {link.name}, dimension {link.dim}", "weight": weight}
        if link.name in emph:
            attrs.update(penwidth=2.5, color="black", fontcolor="black")
            attrs["class"] += " highlight"
        out.append(f"  {_q(tail)} -> {_q(head)} {_attrs(attrs)};")

    # schedule -------------------------------------------------------------------------
    if schedule is not None:
        for entry in schedule.entries:
            link = model.link_of.get(entry.edge)
            if link is None or entry.edge not in drawn_edges:
                continue
            tail, head = drawn_edges[entry.edge]
            src = model.endpoint[(entry.node, entry.interface)]
            src = "ellipsis" if hidden(src) else src
            if src == tail:
                a, b = tail, head
            else:
                a, b = head, tail
            state = states.get(entry.index)
            color = FORWARD_COLOR if entry.direction == "forward" else BACKWARD_COLOR
            attrs = {"id": f"msg:{entry.index}",
                     "class": f"message {entry.direction}" + (f" {state}" if state else ""),
                     "label": _Raw(_label(_message_label(entry, show_forms, show_rules,
                                                         msg_text.get(entry.index)))),
                     "color": color, "fontcolor": color, "constraint": False, "arrowhead": "normal",
                     "arrowsize": 0.6, "penwidth": 1.2,
                     "tooltip": f"{entry.index}: {entry.node}.{entry.interface} \u2192 {entry.edge} ("
                                + ", ".join(x for x in (entry.direction, entry.form, entry.rule) if x) + ")"}
            if state == "current":
                attrs.update(penwidth=3.5)
            elif state == "consumed":
                attrs.update(color=CONSUMED_COLOR, fontcolor=CONSUMED_COLOR, penwidth=2.5)
            elif state == "pending":
                attrs.update(color=PENDING_COLOR, fontcolor=PENDING_COLOR, style="dotted")
            out.append(f"  {_q(a)} -> {_q(b)} {_attrs(attrs)};")
    out.append("}")
    return "\n".join(out) + "\n"


def _compact_keep(compact, n_sections: int):
    """How many sections to keep at each end, or None for no compaction."""
    if compact is None:
        keep = _AUTO_COMPACT_KEEP if n_sections > _AUTO_COMPACT_SECTIONS else None
    elif compact is False:
        keep = None
    elif compact is True:
        keep = _AUTO_COMPACT_KEEP
    elif isinstance(compact, int) and compact >= 1:
        keep = compact
    else:
        raise ParameterError(f"compact must be None, True, False or a positive int, got {compact!r}")
    if keep is None or n_sections <= 2 * keep + 1:
        return None
    return keep


def _spine(g: Graph, model: _Model, sec: dict) -> set:
    """Dot ids of the nodes on the time axis of a chain: a longest shortest path (double sweep) from the
    first section, preferring to start where edges leave and to end where they enter."""
    import networkx as nx

    keys = sorted(set(sec.values()))
    G = nx.Graph()
    tails, heads = set(), set()
    for link in model.links:
        if not link.half:
            G.add_edge(link.tail, link.head)
            tails.add(link.tail)
            heads.add(link.head)
    first = [model.endpoint[(n, g.nodes[n].interfaces[0])] for n, s in sec.items() if s == keys[0]]
    first = [f for f in first if f in G]
    if not first:
        return set()
    order = {v: k for k, v in enumerate(G)}
    d0 = nx.single_source_shortest_path_length(G, first[0])
    u = max(d0, key=lambda v: (d0[v], v in tails and v not in heads, -order[v]))
    d1 = nx.single_source_shortest_path_length(G, u)
    v = max(d1, key=lambda w: (d1[w], w in heads and w not in tails, -order[w]))
    return set(nx.shortest_path(G, u, v))


def _factor_line(leaf: _Leaf, show_names: bool, emph: bool, active: bool, spine: bool = False) -> str:
    attrs = _factor_attrs(leaf, show_names)
    if spine:
        attrs["group"] = "spine"
    if active:
        attrs.update(style="filled", fillcolor=CURRENT_FILL, penwidth=2.0)
        if isinstance(leaf.node, Observation):
            attrs.update(fillcolor="black", color=CURRENT_FILL, penwidth=3.0)
        attrs["class"] += " active"
    if emph:
        attrs.update(penwidth=2.5)
        attrs["class"] += " highlight"
    return _attrs(attrs) + ";"


def _insert(tree: dict, path: tuple, line: str) -> None:
    node = tree
    for p in path:
        node = node.setdefault(("c", p), {})
    node.setdefault(("lines",), []).append(line)


def _emit_tree(tree: dict, model: _Model, out: list, depth: int) -> None:
    pad = "  " * depth
    for line in tree.get(("lines",), []):
        out.append(pad[2:] + line)
    for key, sub in tree.items():
        if key == ("lines",):
            continue
        p = key[1]
        if isinstance(p, tuple) and p[0] == "section":
            attrs = {"id": f"section:{p[1]}", "class": "section", "label": str(p[1]), "style": "dashed",
                     "color": _SECTION_COLOR, "fontcolor": "#999999", "fontsize": 9, "labeljust": "l"}
            name = f"cluster_section_{p[1]}"
        else:
            label, kind, _ = model.clusters.get(p, (p, "composite", False))
            attrs = {"id": f"composite:{p}", "class": f"composite {_css(kind)} expanded", "label": label,
                     "style": "rounded", "color": "#777777", "fontsize": 10, "labeljust": "l"}
            name = f"cluster_composite_{p}"
        out.append(f"{pad}subgraph {_q(name)} {{")
        for k, v in attrs.items():
            out.append(f"{pad}  {k}={_q(v) if not isinstance(v, (int, float)) else v};")
        _emit_tree(sub, model, out, depth + 1)
        out.append(f"{pad}}}")


# --------------------------------------------------------------------------- rendering
def dot_available(program: str = "dot") -> bool:
    """True when the Graphviz program is installed (on ``PATH``)."""
    return shutil.which(program) is not None


def _run_dot(source: str, fmt: str, program: str) -> bytes:
    if fmt not in FORMATS:
        raise ParameterError(f"format must be one of {FORMATS}, got {fmt!r}")
    exe = shutil.which(program)
    if exe is None:
        raise GraphvizNotFoundError(
            f"the Graphviz program {program!r} was not found on PATH; install Graphviz (for example "
            f"'apt-get install graphviz') to render drawings. fgraph.draw.to_dot works without it."
        )
    try:
        proc = subprocess.run([exe, f"-T{fmt}"], input=source.encode("utf-8"), capture_output=True,
                              check=False)
    except OSError as exc:  # pragma: no cover - exotic failures of the executable
        raise GraphvizError(f"running {exe!r} failed: {exc}") from None
    if proc.returncode != 0:
        err = proc.stderr.decode("utf-8", "replace").strip()
        raise GraphvizError(f"{program} exited with status {proc.returncode}: {err}")
    return proc.stdout


def render(graph: Graph, schedule=None, path=None, format: str = "svg", *, program: str = "dot",
           **options):
    """Draw a graph (and schedule) with Graphviz.

    Parameters
    ----------
    graph : Graph
    schedule : Schedule, optional
    path : str or Path, optional
        File to write (parent folders are created).
    format : {"svg", "png", "pdf"}
    program : str
        The Graphviz layout program (default ``dot``).
    **options
        Passed to :func:`to_dot`.

    Returns
    -------
    str or bytes
        The SVG text, or the PNG/PDF bytes.

    Raises
    ------
    GraphvizNotFoundError
        When ``dot`` is not installed.
    GraphvizError
        When Graphviz fails.
    """
    data = _run_dot(to_dot(graph, schedule, **options), format, program)
    if path is not None:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    return data.decode("utf-8") if format == "svg" else data


def to_svg(graph: Graph, schedule=None, **options) -> str:
    """The SVG drawing of a graph (and schedule) as text.

    Options as for :func:`to_dot`; needs Graphviz ``dot``.
    """
    return render(graph, schedule, None, "svg", **options)


def render_many(sources, format: str = "svg", *, program: str = "dot", workers: int | None = None) -> list:
    """Render several DOT texts, in parallel Graphviz processes.

    Each text gets a process of its own: ``dot`` lays out the second and later graphs of one input
    differently from the same graphs alone, and the frames of a step-through must line up.

    Parameters
    ----------
    sources : sequence of str
        DOT graphs (as returned by :func:`to_dot`).
    format : {"svg", "png", "pdf"}
    program : str
    workers : int, optional
        Parallel processes (default: the number of CPUs, at most 8).

    Returns
    -------
    list of str (SVG) or bytes (PNG, PDF)
        One rendering per source, in order.
    """
    from concurrent.futures import ThreadPoolExecutor

    sources = list(sources)
    if format not in FORMATS:
        raise ParameterError(f"format must be one of {FORMATS}, got {format!r}")
    if not sources:
        return []
    workers = workers or min(8, os.cpu_count() or 1)
    with ThreadPoolExecutor(max_workers=max(1, min(workers, len(sources)))) as pool:
        out = list(pool.map(lambda src: _run_dot(src, format, program), sources))
    return [d.decode("utf-8") for d in out] if format == "svg" else out
