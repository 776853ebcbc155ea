"""Step-through of a schedule: one frame per message.

Exported as SVG frames, an animated GIF or a self-contained HTML page.

Frame ``k`` shows the drawing of :func:`fgraph.view.to_dot` with ``highlight=k``: message ``k`` (thick, its
node filled), the messages it reads (:meth:`~fgraph.schedule.Schedule.consumes`, in
:data:`~fgraph.view.CONSUMED_COLOR`), the messages already computed, and those still pending (grey). Below
the drawing a panel states the message (node, interface, edge, direction, form, rule), the messages it
reads, and its value:

* a Gaussian message of a 1-D edge as its mean and 2-sigma interval, of a 2-D edge as its mean and 2-sigma
  ellipse, of a larger edge as its mean vector and the standard deviations on the diagonal;
* a vague message (zero precision) as "vague": it has no mean; a partly vague message (singular precision)
  by its precision rank; a point mass by its value.

Beside the text, a value chart (:mod:`fgraph.view.charts`) draws the message, the latest message of the
other direction on the same edge and, once both are known, the edge's marginal, on one axis fixed per edge
for all frames (:func:`fgraph.view.charts.value_range`), so that a change of a message is a change of the
picture.

Messages in canonical or dual form are converted for display only where that is exact (a definite
precision; a dual pair whose canonical form exists), never by regularising. When both messages of an edge
are known, the panel also shows the edge's marginal.

Every frame has the same layout (the highlight changes colours only, and the panel has one height for
all frames), so the frames line up in an animation. Exports: :func:`frames_svg` (and :func:`save_frames`) here; in :mod:`fgraph.view.export`,
:func:`~fgraph.view.export.save_gif` (PNG frames from ``dot`` assembled with Pillow) and
:func:`~fgraph.view.export.save_html`, a single self-contained page (inline SVG and script, no network
access) that holds one drawing and per message only data, with play, pause, step and back buttons, a
slider, zoom and pan. Message values come from
:func:`fgraph.view.summarize`.
"""

from __future__ import annotations

import html
import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

from fgraph.inference.engine import run
from fgraph.exceptions import FGraphError, ParameterError, ScheduleError

from fgraph.view.charts import _CHART_H, _CHART_W, _chart_items, _items_svg, value_range
from fgraph.view.draw import GraphvizError, as_graph, render_many, to_dot
from fgraph.view.values import BACKWARD_COLOR, FORWARD_COLOR, MessageValue, summarize

__all__ = ["Frame", "frames", "frames_svg", "save_frames"]

_PANEL_MIN_W = 660.0  # pt


# --------------------------------------------------------------------------- frames
@dataclass(frozen=True, eq=False)
class Frame:
    """One step of a schedule.

    Attributes
    ----------
    index : int
        Message number (1-based).
    entry : ScheduleEntry
    consumes : tuple of int
        Numbers (1-based) of the messages it reads.
    value : MessageValue
        The computed message.
    marginal : MessageValue or None
        The marginal of the message's edge, once both of its messages are known.
    dot : str
        DOT text of the drawing with this message highlighted (empty for the frames of the HTML page,
        which draws one drawing for all of them).
    opposite : int or None
        Number of the latest message computed so far in the other direction on the same edge.
    opposite_value : MessageValue or None
        That message.
    axis : tuple of ndarray or None
        The chart's axis, ``(lo, hi)`` per component, the same for every frame of the edge
        (:func:`fgraph.view.charts.value_range` over the edge's messages and marginal).
    """

    index: int
    entry: object
    consumes: tuple
    value: MessageValue
    marginal: MessageValue | None
    dot: str
    opposite: int | None = None
    opposite_value: MessageValue | None = None
    axis: tuple | None = None

    @property
    def color(self) -> str:
        """Colour of the message's direction."""
        return FORWARD_COLOR if self.entry.direction == "forward" else BACKWARD_COLOR

    def reads(self) -> str:
        """The messages this one reads, as text."""
        if self.consumes:
            return ", ".join(str(j) for j in self.consumes)
        return "none (no inbound messages)" if not self.entry.inputs else "none (only open, vague sides)"

    def caption(self) -> list:
        """The panel's text lines: the message, what it reads, its value, the marginal (``""`` until known)."""
        e = self.entry
        arrow = "\u2192"
        conv = "".join(f"; converts {i} {a}{arrow}{b}" for i, a, b in e.conversions)
        reads = self.reads()
        return [
            (f"message {self.index}: {e.node}.{e.interface} {arrow} {e.edge}   "
             f"({e.direction}, {e.form}, rule {e.rule})"),
            f"reads messages: {reads}{conv}",
            f"value: {self.value.text}" + (f"  [{self.value.note}]" if self.value.note else ""),
            "" if self.marginal is None else f"marginal of {e.edge} now known: {self.marginal.text}",
        ]

    def chart_items(self, width: float = _CHART_W, height: float = _CHART_H) -> list:
        """Drawing primitives of the frame's value chart (see :mod:`fgraph.view.charts`)."""
        other_color = BACKWARD_COLOR if self.entry.direction == "forward" else FORWARD_COLOR
        return _chart_items(self.value, self.color, width, height, other=self.opposite_value,
                            other_color=other_color, marginal=self.marginal, axis=self.axis)

    def to_json(self) -> dict:
        """Plain data for the HTML page."""
        e = self.entry
        return {
            "index": self.index, "node": e.node, "interface": e.interface, "edge": e.edge,
            "direction": e.direction, "form": e.form, "rule": e.rule, "consumes": list(self.consumes),
            "reads": self.reads(),
            "value": self.value.to_json(),
            "marginal": None if self.marginal is None else self.marginal.to_json(),
            "opposite": self.opposite,
            "caption": self.caption(),
        }


def _posterior_for(graph, schedule, posterior):
    if posterior is None:
        posterior = run(graph, schedule)
    missing = [e for e in schedule.entries if (e.node, e.interface) not in posterior.messages]
    if missing:
        e = missing[0]
        raise ScheduleError(
            f"the posterior has no message {e.node}.{e.interface} (number {e.index} of the schedule); "
            f"pass the posterior of fgraph.run(graph, schedule) for this schedule"
        )
    return posterior


def _marginal_at(posterior, schedule, k: int):
    """The marginal of the edge of message ``k`` when both of the edge's messages are known by step ``k``."""
    e = schedule.entries[k - 1]
    g = schedule.graph
    other = g.other_end(e.node, e.interface)
    if other is not None:
        try:
            j = schedule.index(*other) + 1
        except KeyError:
            return None
        if j > k:
            return None
    try:
        return summarize(posterior.marginal(e.edge))
    except FGraphError:
        return None


def frames(graph, schedule, posterior=None, **options) -> list:
    """The frames of a step-through, one per message.

    Parameters
    ----------
    graph : Graph or Chain
    schedule : Schedule
    posterior : Posterior, optional
        From ``fgraph.run(graph, schedule)`` (run here when omitted).
    **options
        Drawing options of :func:`fgraph.view.to_dot` (not ``highlight``).

    Returns
    -------
    list of Frame
    """
    if "highlight" in options:
        raise ParameterError("frames() sets highlight itself; do not pass it")
    graph, schedule = as_graph(graph, schedule)
    return _frames(graph, schedule, posterior, lambda k: to_dot(graph, schedule, highlight=k, **options))


def _frames(graph, schedule, posterior, draw) -> list:
    """The frames of ``schedule``; ``draw(k)`` is the DOT text of frame ``k``."""
    if len(schedule) == 0:
        raise ScheduleError("the schedule has no messages to step through")
    posterior = _posterior_for(graph, schedule, posterior)
    values = [summarize(posterior.message(e.node, e.interface)) for e in schedule.entries]
    marginals = [_marginal_at(posterior, schedule, e.index) for e in schedule.entries]
    by_edge: dict = {}
    for e, v, m in zip(schedule.entries, values, marginals):
        vs, ms = by_edge.setdefault(e.edge, ([], []))
        vs.append(v)
        if m is not None:
            ms.append(m)
    axes = {edge: value_range(vs, ms[0] if ms else _edge_marginal(posterior, edge))
            for edge, (vs, ms) in by_edge.items()}
    latest: dict = {}  # (edge, direction) -> number of the latest message so far
    out = []
    for e, v, m in zip(schedule.entries, values, marginals):
        k = e.index
        other_dir = "backward" if e.direction == "forward" else "forward"
        opp = latest.get((e.edge, other_dir))
        cons = tuple(j + 1 for j in schedule.consumes(k - 1))
        out.append(Frame(k, e, cons, v, m, draw(k), opposite=opp,
                         opposite_value=None if opp is None else values[opp - 1], axis=axes[e.edge]))
        latest[(e.edge, e.direction)] = k
    return out


def _edge_marginal(posterior, edge):
    """The marginal of ``edge`` for its chart's axis (``None`` when it cannot be formed)."""
    try:
        return summarize(posterior.marginal(edge))
    except FGraphError:
        return None


_SVG_SIZE = re.compile(r'<svg\s+width="([\d.]+)pt"\s+height="([\d.]+)pt"')


def _strip_prolog(svg: str) -> str:
    return svg[svg.index("<svg"):].strip()


_LINE_H = 15.0  # pt between caption lines
_CHAR_W = 5.9  # pt: the average width of a character of the 11 pt caption (Helvetica), for wrapping


def _caption_rows(frame: Frame, width: float) -> list:
    """``(line number, text)`` of the caption wrapped to the panel's text column (left of the chart)."""
    chars = max(30, int((width - _CHART_W - 32) / _CHAR_W))
    rows = []
    for i, line in enumerate(frame.caption()):
        for part in textwrap.wrap(line, chars, subsequent_indent="    ") or ([""] if i < 3 else []):
            rows.append((i, part))
    return rows


def _panel_height(frames_, width: float) -> float:
    """One panel height for all frames (the frames line up): the longest caption or the chart."""
    rows = max(len(_caption_rows(f, width)) for f in frames_)
    return max(_CHART_H + 16.0, 12.0 + _LINE_H * rows)


def _panel_svg(frame: Frame, width: float, height: float) -> str:
    parts = [f'<rect x="0" y="0" width="{width:.1f}" height="{height:.1f}" fill="white" stroke="#DDDDDD"/>']
    tids = ("frame-message", "frame-reads", "frame-value", "frame-marginal")
    y = 18.0
    seen = set()
    for i, line in _caption_rows(frame, width):
        weight = ' font-weight="bold"' if i == 0 else ""
        fill = frame.color if i == 0 else "#222222"
        tid = "" if i in seen else f'id="{tids[i]}" '
        seen.add(i)
        parts.append(f'<text {tid}x="8" y="{y:.1f}" font-size="11" fill="{fill}"{weight} '
                     f'font-family="Helvetica,Arial,sans-serif" xml:space="preserve">{html.escape(line)}</text>')
        y += _LINE_H
    cx = width - _CHART_W - 8
    parts.append(f'<g id="frame-chart" transform="translate({cx:.1f},8)">'
                 f'{_items_svg(frame.chart_items())}</g>')
    return "".join(parts)


def _compose_svg(frame: Frame, graph_svg: str, total: int, panel_h: float) -> str:
    g = _strip_prolog(graph_svg)
    m = _SVG_SIZE.match(g)
    if m is None:
        raise GraphvizError("unexpected SVG from Graphviz: no size in points")
    gw, gh = float(m.group(1)), float(m.group(2))
    width = max(gw, _PANEL_MIN_W)
    height = gh + panel_h
    x = (width - gw) / 2
    inner = _SVG_SIZE.sub(f'<svg x="{x:.2f}" y="0" width="{gw}" height="{gh}"', g, count=1)
    e = frame.entry
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink" '
        f'width="{width:.2f}pt" height="{height:.2f}pt" viewBox="0 0 {width:.2f} {height:.2f}" '
        f'class="fgraph-frame" data-index="{frame.index}" data-total="{total}" '
        f'data-message="{html.escape(e.node)}.{html.escape(e.interface)}">'
        f'<rect width="100%" height="100%" fill="white"/>{inner}'
        f'<g id="frame-panel" transform="translate(0,{gh:.2f})">{_panel_svg(frame, width, panel_h)}</g></svg>'
    )


def frames_svg(graph, schedule, posterior=None, **options) -> list:
    """The step-through as SVG documents, one per message.

    Each frame is the drawing with message ``k`` highlighted and a panel below it with the message's
    description, value and chart. Options are those of :func:`fgraph.view.to_dot`.

    Parameters
    ----------
    graph : Graph
    schedule : Schedule
    posterior : Posterior, optional
        From ``fgraph.run(graph, schedule)`` (run here when omitted).

    Returns
    -------
    list of str
        ``len(schedule)`` SVG documents.
    """
    fr = frames(graph, schedule, posterior, **options)
    svgs = render_many([f.dot for f in fr], "svg")
    sizes = [_SVG_SIZE.search(s) for s in svgs]
    width = max([_PANEL_MIN_W] + [float(m.group(1)) for m in sizes if m])
    panel_h = _panel_height(fr, width)
    return [_compose_svg(f, s, len(fr), panel_h) for f, s in zip(fr, svgs)]


def save_frames(graph, schedule, directory, posterior=None, **options) -> list:
    """Write the SVG frames into a folder.

    The files are ``frame_001.svg``, ...; returns their paths. Arguments as for :func:`frames_svg`.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    svgs = frames_svg(graph, schedule, posterior, **options)
    width = max(3, len(str(len(svgs))))
    for k, svg in enumerate(svgs, 1):
        p = d / f"frame_{k:0{width}d}.svg"
        p.write_text(svg, encoding="utf-8")
        paths.append(p)
    return paths
