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
>>> from fgraph.view import to_dot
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
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from fgraph.exceptions import FGraphError, ParameterError, ScheduleError
from fgraph.model.graph import Graph

from fgraph.view.dot import (
    _attrs,
    _pins,
    _message_label,
    _resolve_values,
    _step_states,
    _section_order_lines,
    _tails_with_leaves,
    _build,
    _compact_keep,
    _emit_tree,
    _factor_line,
    _insert,
    _label,
    _q,
    _Raw,
    _spine,
    _top,
    find_sections,
    legend_lines,
)
from fgraph.view.values import BACKWARD_COLOR, CONSUMED_COLOR, FORWARD_COLOR, PENDING_COLOR

__all__ = [
    "as_graph",
    "to_dot",
    "render",
    "render_many",
    "to_svg",
    "dot_available",
    "MessageOrder",
    "GraphvizError",
    "GraphvizNotFoundError",
    "FORMATS",
]

#: Output formats of :func:`render`.
FORMATS = ("svg", "png", "pdf")

_FONT = "Helvetica,Arial,sans-serif"
_RANKDIRS = ("LR", "RL", "TB", "BT")


class GraphvizError(FGraphError):
    """The Graphviz program failed to render a drawing."""


class GraphvizNotFoundError(GraphvizError):
    """The Graphviz ``dot`` program is not installed.

    :func:`to_dot` works without it.
    """


# --------------------------------------------------------------------------- message orders and schedules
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


def as_graph(model, schedule=None, *, derive: bool = True):
    """``(graph, schedule)`` to draw: a :class:`~fgraph.Chain` becomes its unrolled graph (drawn compactly
    when long), with that graph's schedule in place of a chain schedule (derived with ``derive``)."""
    from fgraph.chain import Chain, ChainSchedule
    from fgraph.inference.schedule import schedule as derive_schedule

    if not isinstance(model, Chain):
        return model, schedule
    g = model.unroll()
    if schedule is None and not derive:
        return g, None
    if schedule is None or isinstance(schedule, ChainSchedule):
        schedule = derive_schedule(g)
    return g, schedule


def to_dot(graph: Graph, schedule=None, *, show_forms: bool = False, show_rules: bool = False,
           collapse=True, compact=None, rankdir: str = "LR", highlight=None, values=None,
           sections=None, section_boxes=None, show_names: bool = False,
           title: str | None = None, legend: bool = True, positions=None) -> str:
    """The DOT text of a factor graph and a schedule overlay.

    A pure function: it runs no program. Render the text with :func:`render`.

    Parameters
    ----------
    graph : Graph or Chain
        A chain is drawn unrolled (:meth:`fgraph.Chain.unroll`; compactly when long).
    schedule : Schedule, MessageOrder or sequence of (node, interface), optional
        Drawn as numbered arrows beside the edges (for a chain: its unrolled graph's schedule, derived here
        in place of a chain schedule). For a schedule derived with ``expand=True`` the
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
        ``messages`` (a :class:`~fgraph.inference.engine.Posterior`, a :class:`~fgraph.inference.loopy.LoopyResult`) whose
        message values label the arrows.
    sections : None, False, or dict of str to int
        Section of each node (default :func:`find_sections`); ``False`` treats the graph as no chain.
    section_boxes : bool, optional
        Draw each section as a faint box (default: when no composite is drawn expanded).
    show_names : bool
        Print node names inside the factor boxes.
    title : str, optional
        Title shown above the drawing (default: none).
    legend : bool
        Add the legend (``id="legend"``): the message colours, what ``x (n)`` means, and the glyph of every
        node type drawn.
    positions : dict of str to (float, float), optional
        Places for nodes, ``{name: (x, y)}`` in inches, ``y`` up: the drawing is then laid out by
        Graphviz's ``neato`` with these nodes pinned (the others placed around them), edges as splines and
        no section boxes, so that a grid can be drawn as a grid. The legend goes to the right.

    Returns
    -------
    str
        A DOT ``digraph``.

    Raises
    ------
    ScheduleError
        When the schedule belongs to another graph or the graph changed since it was derived.
    ParameterError
        For an unknown ``rankdir``, a bad ``highlight``, ``compact`` or ``positions``.
    """
    graph, schedule = as_graph(graph, schedule, derive=False)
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

    pins, legend_pin = _pins(positions, g) if positions is not None else ({}, None)

    # sections and compaction ------------------------------------------------------
    if pins:  # neato draws no clusters in place
        sec = {}
    elif sections is None:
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
    if pins:
        gattrs.update(layout="neato", splines="true")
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
                                                               leaf.dot_id in spine, pins.get(leaf.full))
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
    stretched = _tails_with_leaves(model, section_of) if sec and section_boxes else set()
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
        attrs = {"id": f"edge:{link.name}", "class": "variable" + (" half" if link.half else ""),
                 "label": _Raw(_label(lines)), "arrowhead": "vee", "color": "#333333",
                 "tooltip": f"edge {link.name}, dimension {link.dim}", "weight": weight}
        if ts is not None and hs is not None and ts != hs:
            attrs["weight"] = max(weight, 4)
            if section_boxes and ts < hs and link.tail in stretched:  # a rank between two section boxes
                attrs["minlen"] = 2
        if link.name in emph:
            attrs.update(penwidth=2.5, color="black", fontcolor="black")
            attrs["class"] += " highlight"
        out.append(f"  {_q(tail)} -> {_q(head)} {_attrs(attrs)};")

    if sec and section_boxes:
        out += _section_order_lines(model, section_of, {i for i in model.leaves if not hidden(i)})

    # schedule -------------------------------------------------------------------------
    if schedule is not None:
        for entry in schedule.entries:
            link = model.link_of.get(entry.edge)
            if link is None or entry.edge not in drawn_edges:
                continue
            tail, head = drawn_edges[entry.edge]
            src = model.endpoint[(entry.node, entry.interface)]
            src = "ellipsis" if hidden(src) else src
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
            if src != tail:  # drawn along its edge, pointing back: dot lays it beside the edge, not in a loop
                attrs["dir"] = "back"
                attrs["arrowtail"] = attrs.pop("arrowhead")
            out.append(f"  {_q(tail)} -> {_q(head)} {_attrs(attrs)};")
    if legend:
        out += legend_lines(model, schedule is not None, FORWARD_COLOR, BACKWARD_COLOR, _FONT, legend_pin)
    out.append("}")
    return "\n".join(out) + "\n"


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
            f"'apt-get install graphviz') to render drawings. fgraph.view.to_dot works without it."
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
