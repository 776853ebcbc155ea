"""The drawing model behind :func:`fgraph.view.to_dot`, and the DOT text it is written in.

A graph is walked into a :class:`_Model`: factors (leaves, each with its cluster path), variables (links
between them, half edges ending at invisible terminals) and clusters (expanded composites). Chains are
detected by :func:`find_sections`; :func:`_spine` finds their time axis. The helpers at the end turn the
model's pieces into DOT statements. Nothing here reads a schedule or runs a program.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from fgraph.exceptions import ParameterError
from fgraph.model.graph import Graph
from fgraph.model.composites import Composite, InputBlock, MeasurementBlock, Stack
from fgraph.model.graph import inside
from fgraph.model.nodes import Addition, Equality, MatMul, Observation, Source

from fgraph.view.values import CURRENT_FILL, summarize

__all__ = ["find_sections"]

_SECTION_COLOR = "#D9D9D9"
_AUTO_COMPACT_SECTIONS = 30  # compact=None elides sections of chains longer than this
_AUTO_COMPACT_KEEP = 3
_TRAILING_INT = re.compile(r"(\d+)\D*$")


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
    ``meas3/eq``). Sections are used only when there are at least two of them, every edge joins a
    section to itself, to the next or previous one, or to a node without a section, and every section is
    joined to the next by an edge (a time axis); otherwise the graph is not treated as a chain (numbered
    sensors ``sensor1``, ``sensor2`` on one variable are no chain) and the result is empty.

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
    steps = set()
    for e in graph.edges.values():
        ss = [sec.get(n) for n, _ in e.ends]
        ss = [rank[s] for s in ss if s is not None]
        if len(ss) == 2 and abs(ss[0] - ss[1]) > 1:
            return {}
        if len(ss) == 2 and ss[0] != ss[1]:
            steps.add(min(ss))
    if len(steps) < len(keys) - 1:  # not a time axis: numbered nodes side by side (sensor1, sensor2)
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
        # an exact clamp is a filled square, an observation with noise a hollow one
        attrs.update(shape="box", style="filled", fillcolor="black" if node.clamped else "white", color="black",
                     label="", width=0.16, height=0.16, fixedsize=True, penwidth=1.0 if node.clamped else 2.0,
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
            # a vague (improper, flat) prior: "1" in a dashed box, against the proper source's "N"
            attrs["class"] += " vague"
            attrs.update(shape="box", style="dashed", label=_Raw(_label(["\u221d1"] + name_line)), height=0.36,
                         width=0.36)
            return attrs
    elif isinstance(node, MatMul):
        attrs["class"] += " matrix"
    attrs.update(shape="box", label=_Raw(_label([text] + name_line)), height=0.36, width=0.36)
    return attrs


# --------------------------------------------------------------------------- DOT statements of the model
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
        return {e.index: summarize(msgs[(e.node, e.interface)]).short
                for e in schedule.entries if (e.node, e.interface) in msgs}, {}
    raise ParameterError(f"values must be a dict or a Posterior, got {type(values).__name__}")


def _pins(positions, graph: Graph) -> tuple:
    """``({node name: pos}, legend pos)`` in Graphviz's ``"x,y!"`` (inches, pinned) from ``positions``."""
    if not isinstance(positions, dict):
        raise ParameterError(f"positions must be a dict {{node name: (x, y)}}, got {type(positions).__name__}")
    unknown = sorted(str(n) for n in positions if n not in graph.nodes)
    if unknown:
        raise ParameterError(f"positions: no node named {', '.join(map(repr, unknown[:5]))} in "
                             f"{graph.name!r}; its nodes are {', '.join(sorted(graph.nodes)[:8])}, ...")
    pins = {}
    for name, xy in positions.items():
        try:
            x, y = (float(v) for v in xy)
        except (TypeError, ValueError):
            raise ParameterError(f"positions[{name!r}] must be a pair of numbers (x, y), got {xy!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ParameterError(f"positions[{name!r}] must be finite, got {xy!r}")
        pins[name] = (x, y)
    if not pins:
        return {}, None
    right = max(x for x, _ in pins.values()) + 2.2
    top = max(y for _, y in pins.values())
    return {n: f"{x:g},{y:g}!" for n, (x, y) in pins.items()}, f"{right:g},{top:g}!"


def _tails_with_leaves(model: _Model, section_of) -> set:
    """Dot ids with an out-edge inside their own section: an edge from one of them into the next section
    spans two ranks, so that what hangs off it keeps a rank of its own (see :func:`_section_order_lines`)."""
    out = set()
    for link in model.links:
        if link.tail in model.leaves and link.head in model.leaves:
            ts = section_of(model.leaves[link.tail].full)
            if ts is not None and ts == section_of(model.leaves[link.head].full):
                out.add(link.tail)
    return out


def _section_order_lines(model: _Model, section_of, drawn) -> list:
    """Invisible edges that rank each section's nodes no earlier than the edge that enters it.

    Two section boxes that share a rank are stacked by dot, and a chain comes out as a staircase. A node
    without inbound edges (a prior, a flat input prior) is ranked as early as its out-edges allow, so a
    section's input chain can start in the ranks of the section before; an invisible edge from the head of
    each edge entering a section to each of the section's sources (``minlen=0``) keeps it out of them. (An
    entering edge whose tail also feeds its own section, such as an observation of the section's last
    state, spans two ranks: :func:`_tails_with_leaves`.) ``drawn`` is the set of dot ids drawn.
    """
    has_in = {link.head for link in model.links}
    sources: dict = {}
    for dot_id, leaf in model.leaves.items():
        if dot_id in drawn and dot_id not in has_in:
            sources.setdefault(section_of(leaf.full), []).append(dot_id)
    lines, seen = [], set()
    for link in model.links:
        if link.tail not in drawn or link.head not in drawn or link.head not in model.leaves \
                or link.tail not in model.leaves:
            continue
        ts, hs = section_of(model.leaves[link.tail].full), section_of(model.leaves[link.head].full)
        if ts is None or hs is None or not ts < hs:
            continue
        for src in sources.get(hs, ()):
            if (link.head, src) not in seen and src != link.head:
                seen.add((link.head, src))
                lines.append(f"  {_q(link.head)} -> {_q(src)} "
                             + _attrs({"style": "invis", "weight": 0, "minlen": 0}) + ";")
    return lines


def _factor_line(leaf: _Leaf, show_names: bool, emph: bool, active: bool, spine: bool = False,
                 pos: str | None = None) -> str:
    attrs = _factor_attrs(leaf, show_names)
    if pos is not None:
        attrs["pos"] = pos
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


# --------------------------------------------------------------------------- the legend
def _html(text: str) -> str:
    return str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _legend_rows(model: _Model, messages: bool, forward: str, backward: str) -> list:
    """``(glyph, meaning)`` rows for what the drawing shows (glyphs as HTML-like label text)."""
    rows = []
    if messages:
        rows.append((f'<FONT COLOR="{forward}">&#8594; k</FONT>', "forward message number k"))
        rows.append((f'<FONT COLOR="{backward}">&#8594; k</FONT>', "backward message number k"))
    rows.append(("x (n)", "variable x of dimension n (an edge)"))
    seen = []
    for leaf in model.leaves.values():
        node = leaf.node
        if isinstance(node, Observation):
            key = ("&#9632;", "clamp: the variable fixed exactly") if node.clamped else \
                  ("&#9633;", "observation with noise")
        elif isinstance(node, Source):
            vague = node.status == "zero" and node.message.form == "canonical"
            key = ("&#8733;1 (dashed)", "vague prior (flat, improper)") if vague else ("N", "Gaussian source (prior)")
        elif isinstance(node, Equality):
            key = ("=", "equality: copies of one variable")
        elif isinstance(node, Addition):
            key = (_html(node.label), "sum" if node.label == "+" else "difference")
        elif isinstance(node, MeasurementBlock):
            key = ("=|C", "measurement block: = with a matrix branch C")
        elif isinstance(node, InputBlock):
            key = ("+|B", "input block: + with a matrix branch B")
        elif isinstance(node, Stack):
            key = ("[;]", "stack: out = [in1; in2]")
        elif isinstance(node, MatMul):
            key = ("A", "matrix: out = A in (its label)")
        elif isinstance(node, Composite):
            key = ("double box", "composite node: a sub-graph drawn as one box")
        else:
            key = (_html(node.label), _html(node.describe()))
        if key not in seen:
            seen.append(key)
    return rows + seen


def legend_lines(model: _Model, messages: bool, forward: str, backward: str, font: str,
                 pos: str | None = None) -> list:
    """DOT statements of the legend: a cluster with one table node, ``id="legend"`` (pinned at ``pos``)."""
    rows = "".join(f'<TR><TD ALIGN="RIGHT">{g}</TD><TD ALIGN="LEFT">{m}</TD></TR>'
                   for g, m in _legend_rows(model, messages, forward, backward))
    table = f'<<TABLE BORDER="0" CELLBORDER="0" CELLSPACING="1">{rows}</TABLE>>'
    node = {"shape": "plaintext", "label": _Raw(table), "fontsize": 9, "fontname": font, "id": "legend-table"}
    if pos is not None:
        node["pos"] = pos
    return ["  subgraph \"cluster_legend\" " + "{",
            "    " + _attrs({"id": "legend", "class": "legend", "label": "legend", "fontsize": 9,
                             "color": "#BBBBBB", "style": "rounded"}).replace("[", "graph [", 1) + ";",
            "    " + _q("legend") + " " + _attrs(node) + ";",
            "  }"]
