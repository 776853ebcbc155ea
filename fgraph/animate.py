"""Step-through of a schedule: one frame per message.

Exported as SVG frames, an animated GIF or a self-contained HTML page.

Frame ``k`` shows the drawing of :func:`fgraph.draw.to_dot` with ``highlight=k``: message ``k`` (thick, its
node filled), the messages it reads (:meth:`~fgraph.schedule.Schedule.consumes`, in
:data:`~fgraph.draw.CONSUMED_COLOR`), the messages already computed, and those still pending (grey). Below
the drawing a panel states the message (node, interface, edge, direction, form, rule), the messages it
reads, and its value:

* a Gaussian message of a 1-D edge as its mean and 2-sigma interval, of a 2-D edge as its mean and 2-sigma
  ellipse, of a larger edge as its mean vector and the standard deviations on the diagonal, each with a
  small chart;
* a vague message (zero precision) as "vague": it has no mean; a partly vague message (singular precision)
  by its precision rank; a point mass by its value.

Messages in canonical or dual form are converted for display only where that is exact (a definite
precision; a dual pair whose canonical form exists), never by regularising. When both messages of an edge
are known, the panel also shows the edge's marginal.

Every frame has the same layout (the highlight changes colours only), so the frames line up in an
animation. Exports: :func:`frames_svg` (and :func:`save_frames`), :func:`save_gif` (PNG frames from ``dot``
assembled with Pillow) and :func:`save_html`, a single self-contained page (inline SVG and script, no
network access) with play, pause, step and back buttons and a slider.

Examples
--------
>>> import fgraph as fg
>>> from fgraph.animate import summarize
>>> summarize(fg.Gaussian.moments([1.0], [[0.25]])).text
'mean 1, 2σ interval [0, 2]'
>>> summarize(fg.Gaussian.vague(2)).kind
'vague'
"""

from __future__ import annotations

import functools
import html
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgraph.draw import BACKWARD_COLOR, CONSUMED_COLOR, FORWARD_COLOR, GraphvizError, render_many, to_dot
from fgraph.exceptions import FGraphError, ParameterError, ScheduleError
from fgraph.model.nodes import covariance_status

__all__ = [
    "MessageValue",
    "Frame",
    "summarize",
    "frames",
    "frames_svg",
    "save_frames",
    "save_gif",
    "save_html",
    "chart_svg",
]

_PANEL_H = 100.0  # pt
_PANEL_MIN_W = 660.0  # pt
_CHART_W, _CHART_H = 170.0, 84.0  # pt
_PX_PER_PT = 96.0 / 72.0  # Graphviz PNG output is 96 dpi


# --------------------------------------------------------------------------- message values
@dataclass(frozen=True, eq=False)
class MessageValue:
    """What a message says, ready to display.

    Attributes
    ----------
    kind : {"gaussian", "point", "vague", "partial", "dual"}
        A proper Gaussian (possibly with singular covariance), a point mass, the vague message, a partly
        vague message (singular precision: no mean), or a dual pair that has no canonical form.
    form : str
        The form the message was computed in.
    dim : int
    mean : ndarray of shape (dim,) or None
        Mean (``kind`` gaussian or point).
    cov : ndarray of shape (dim, dim) or None
        Covariance (``kind`` gaussian or point).
    text : str
        One line, e.g. ``"mean 1, 2σ interval [0, 2]"``.
    short : str
        A few characters for arrow labels, e.g. ``"1 ± 1"`` (mean ± 2 sigma).
    note : str
        Extra information (batch element shown, precision rank), or ``""``.
    """

    kind: str
    form: str
    dim: int
    mean: np.ndarray | None
    cov: np.ndarray | None
    text: str
    short: str
    note: str = ""

    def to_json(self) -> dict:
        """Plain data (lists, no arrays) for pages and files."""
        return {
            "kind": self.kind, "form": self.form, "dim": self.dim, "text": self.text, "short": self.short,
            "note": self.note,
            "mean": None if self.mean is None else [float(v) for v in self.mean],
            "cov": None if self.cov is None else [[float(v) for v in row] for row in self.cov],
        }


def _fmt(x: float) -> str:
    s = f"{float(x):.4g}"
    return "0" if s in ("-0", "-0.0") else s


def _vec(v) -> str:
    return "(" + ", ".join(_fmt(x) for x in v) + ")"


def _ellipse_axes(cov: np.ndarray):
    """2-sigma semi-axes (major, minor) and the major axis' angle in degrees of a 2x2 covariance."""
    w, U = np.linalg.eigh(cov)
    w = np.clip(w, 0.0, None)
    major = U[:, 1]
    angle = math.degrees(math.atan2(major[1], major[0]))
    if angle <= -90:
        angle += 180
    elif angle > 90:
        angle -= 180
    return 2 * math.sqrt(w[1]), 2 * math.sqrt(w[0]), angle


def _gaussian_value(form, mean, cov, note) -> MessageValue:
    n = mean.shape[-1]
    if not np.any(cov):
        if n == 1:
            text, short = f"point mass at {_fmt(mean[0])}", f"= {_fmt(mean[0])}"
        else:
            text, short = f"point mass at {_vec(mean)}", f"= {_vec(mean)}"
        return MessageValue("point", form, n, mean, cov, text, short, note)
    std = np.sqrt(np.clip(np.diagonal(cov), 0.0, None))
    if n == 1:
        m, s = mean[0], std[0]
        text = f"mean {_fmt(m)}, 2\u03c3 interval [{_fmt(m - 2 * s)}, {_fmt(m + 2 * s)}]"
        short = f"{_fmt(m)} \u00b1 {2 * s:.2g}"
    elif n == 2:
        a, b, ang = _ellipse_axes(cov)
        text = (f"mean {_vec(mean)}; 2\u03c3 ellipse: semi-axes {_fmt(a)}, {_fmt(b)}, major axis at "
                f"{ang:.0f}\u00b0")
        short = _vec(mean)
    else:
        shown = 6
        tail = ", ..." if n > shown else ""
        text = (f"mean [{', '.join(_fmt(v) for v in mean[:shown])}{tail}]; std [" +
                ", ".join(_fmt(v) for v in std[:shown]) + f"{tail}]")
        short = "(" + ", ".join(_fmt(v) for v in mean[:3]) + (", ...)" if n > 3 else ")")
    return MessageValue("gaussian", form, n, mean, cov, text, short, note)


def _select(msg, idx):
    """Batch element ``idx`` of a message (its parameters only; the scale is not needed for display)."""
    from fgraph.messages.gaussian import Gaussian

    a, b = msg.native()
    a, b = np.asarray(a)[idx], np.asarray(b)[idx]
    if msg.form == "dual":
        return Gaussian.dual(a, b, _select(msg.ref, idx) if msg.ref.batch_shape else msg.ref)
    if msg.form == "moments":
        return Gaussian.moments(a, b, check=False)
    return Gaussian.canonical(a, b, check=False)


def summarize(msg, batch_index=None) -> MessageValue:
    """Describe a message (any form) for display.

    Forms are converted only where that is exact: no regularisation.

    Parameters
    ----------
    msg : Gaussian
    batch_index : tuple of int, optional
        Batch element to show for batched messages (default: the first).

    Returns
    -------
    MessageValue

    Examples
    --------
    >>> import numpy as np, fgraph as fg
    >>> summarize(fg.Gaussian.canonical([2.0], [[4.0]])).mean
    array([0.5])
    >>> summarize(fg.Gaussian.point([1.0, 2.0])).text
    'point mass at (1, 2)'
    >>> summarize(fg.Gaussian.canonical([1.0, 0.0], np.diag([1.0, 0.0]))).kind
    'partial'
    """
    note = ""
    if msg.batch_shape:
        shape = tuple(int(s) for s in msg.batch_shape)
        idx = tuple(batch_index) if batch_index is not None else (0,) * len(shape)
        msg = _select(msg, idx)
        note = f"batch element {idx} of batch shape {shape}"
    n = msg.dim
    form = msg.form
    if form == "moments":
        mean, cov = msg.native()
        return _gaussian_value(form, np.array(mean, float), np.array(cov, float), note)
    if form == "dual":
        xt, Wt = msg.native()
        if not np.any(Wt) and not np.any(xt):
            return MessageValue("vague", form, n, None, None, "vague (zero precision: no information)",
                                "vague", note)
        try:
            msg = msg.to("canonical")
        except FGraphError:
            text = (f"dual pair \u03be\u0303 {_vec(xt)}, W\u0303 diagonal {_vec(np.diagonal(Wt))} "
                    f"(no canonical form: a point mass in some direction)")
            return MessageValue("dual", form, n, None, None, text, "dual", note)
    xi, W = msg.xi, msg.precision
    status = covariance_status(W)
    if status == "zero":
        if np.any(xi):
            text = f"improper: zero precision with \u03be {_vec(xi)} (no mean)"
            return MessageValue("partial", form, n, None, None, text, "improper", note)
        return MessageValue("vague", form, n, None, None, "vague (zero precision: no information)",
                            "vague", note)
    if status == "singular":
        rank = int(np.linalg.matrix_rank(W))
        text = (f"partly vague: precision of rank {rank} of {n} (no mean); \u03be {_vec(xi)}, "
                f"precision diagonal {_vec(np.diagonal(W))}")
        return MessageValue("partial", form, n, None, None, text, f"rank {rank}/{n}",
                            (note + "; " if note else "") + f"precision rank {rank} of {n}")
    moments = msg.to("moments")
    return _gaussian_value(form, np.array(moments.mean, float), np.array(moments.cov, float), note)


# --------------------------------------------------------------------------- charts (backend-neutral)
def _chart_items(value: MessageValue, color: str, w: float, h: float) -> list:
    """Drawing primitives of a value chart in a ``w`` x ``h`` box: lines, polygons, circles and text."""
    items = [("rect", 0, 0, w, h, "#FAFAFA", "#DDDDDD")]
    if value.kind not in ("gaussian", "point") or value.dim < 1:
        label = {"vague": "vague: no mean", "partial": "partly vague: no mean", "dual": "dual pair"}.get(
            value.kind, value.kind)
        items.append(("text", w / 2, h / 2 + 4, label, 11, "middle", "#666666"))
        return items
    mean, cov = value.mean, value.cov
    if value.dim == 2:
        return items + _ellipse_items(mean, cov, color, w, h)
    rows = min(value.dim, 6)
    std = np.sqrt(np.clip(np.diagonal(cov), 0.0, None))[:rows]
    m = mean[:rows]
    lo, hi = float(np.min(m - 3 * std)), float(np.max(m + 3 * std))
    if hi - lo <= 0:
        lo, hi = lo - 1.0, hi + 1.0
    left, right = 10.0, w - 10.0

    def X(v):
        return left + (v - lo) / (hi - lo) * (right - left)

    top, bottom = 10.0, h - 22.0
    axis_y = h - 18.0
    items.append(("line", left, axis_y, right, axis_y, "#999999", 0.8))
    step = (bottom - top) / rows
    for r in range(rows):
        y = top + step * (r + 0.5)
        if std[r] > 0:
            items.append(("line", X(m[r] - 2 * std[r]), y, X(m[r] + 2 * std[r]), y, color, 4.0))
        items.append(("circle", X(m[r]), y, 3.0, "black"))
    if rows == 1:
        for v in (m[0] - 2 * std[0], m[0] + 2 * std[0]):
            items.append(("line", X(v), axis_y - 3, X(v), axis_y + 3, "#999999", 0.8))
        items.append(("text", X(m[0] - 2 * std[0]), h - 5, _fmt(m[0] - 2 * std[0]), 9, "middle", "#444444"))
        items.append(("text", X(m[0] + 2 * std[0]), h - 5, _fmt(m[0] + 2 * std[0]), 9, "middle", "#444444"))
    else:
        items.append(("text", left, h - 5, _fmt(lo), 9, "start", "#444444"))
        items.append(("text", right, h - 5, _fmt(hi), 9, "end", "#444444"))
    return items


def _ellipse_items(mean, cov, color, w, h) -> list:
    w_, U = np.linalg.eigh(cov)
    w_ = np.clip(w_, 0.0, None)
    root = U * np.sqrt(w_)  # columns scaled: x = m + 2 * root @ [cos, sin]
    t = np.linspace(0.0, 2 * np.pi, 73)
    pts = mean[:, None] + 2.0 * root @ np.vstack([np.cos(t), np.sin(t)])
    r = 3.0 * float(np.sqrt(max(w_.max(), 0.0))) or 1.0
    size = min(w, h) - 16.0
    cx, cy = w / 2, h / 2

    def P(x, y):
        return (cx + (x - mean[0]) / r * size / 2, cy - (y - mean[1]) / r * size / 2)

    items = [
        ("line", cx - size / 2, cy, cx + size / 2, cy, "#DDDDDD", 0.6),
        ("line", cx, cy - size / 2, cx, cy + size / 2, "#DDDDDD", 0.6),
    ]
    if w_.max() > 0:
        items.append(("polygon", [P(x, y) for x, y in pts.T], color, 1.8))
    items.append(("circle", cx, cy, 3.0, "black"))
    items.append(("text", 4, h - 4, f"x1 in [{_fmt(mean[0] - r)}, {_fmt(mean[0] + r)}]", 8, "start",
                  "#777777"))
    items.append(("text", 4, 10, f"x2 in [{_fmt(mean[1] - r)}, {_fmt(mean[1] + r)}]", 8, "start",
                  "#777777"))
    return items


def _items_svg(items) -> str:
    out = []
    for it in items:
        kind = it[0]
        if kind == "rect":
            _, x, y, w, h, fill, stroke = it
            out.append(f'<rect x="{x:.1f}" y="{y:.1f}" width="{w:.1f}" height="{h:.1f}" fill="{fill}" '
                       f'stroke="{stroke}"/>')
        elif kind == "line":
            _, x1, y1, x2, y2, color, width = it
            out.append(f'<line x1="{x1:.2f}" y1="{y1:.2f}" x2="{x2:.2f}" y2="{y2:.2f}" stroke="{color}" '
                       f'stroke-width="{width}" stroke-linecap="round"/>')
        elif kind == "polygon":
            _, pts, color, width = it
            p = " ".join(f"{x:.2f},{y:.2f}" for x, y in pts)
            out.append(f'<polygon points="{p}" fill="{color}" fill-opacity="0.15" stroke="{color}" '
                       f'stroke-width="{width}"/>')
        elif kind == "circle":
            _, x, y, r, color = it
            out.append(f'<circle cx="{x:.2f}" cy="{y:.2f}" r="{r}" fill="{color}"/>')
        elif kind == "text":
            _, x, y, s, size, anchor, color = it
            out.append(f'<text x="{x:.2f}" y="{y:.2f}" font-size="{size}" text-anchor="{anchor}" '
                       f'fill="{color}" font-family="Helvetica,Arial,sans-serif">{html.escape(s)}</text>')
    return "".join(out)


def chart_svg(value: MessageValue, color: str = FORWARD_COLOR, width: float = _CHART_W,
              height: float = _CHART_H) -> str:
    """A small standalone SVG chart of a message value.

    An interval (1-D), an ellipse (2-D) or per-component intervals.

    Parameters
    ----------
    value : MessageValue
    color : str
    width, height : float
        Size in points.

    Returns
    -------
    str
    """
    body = _items_svg(_chart_items(value, color, width, height))
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}pt" height="{height}pt" '
            f'viewBox="0 0 {width} {height}" class="value-chart">{body}</svg>')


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
        DOT text of the drawing with this message highlighted.
    """

    index: int
    entry: object
    consumes: tuple
    value: MessageValue
    marginal: MessageValue | None
    dot: str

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
        """The panel's text lines."""
        e = self.entry
        arrow = "\u2192"
        conv = "".join(f"; converts {i} {a}{arrow}{b}" for i, a, b in e.conversions)
        reads = self.reads()
        lines = [
            (f"message {self.index}: {e.node}.{e.interface} {arrow} {e.edge}   "
             f"({e.direction}, {e.form}, rule {e.rule})"),
            f"reads messages: {reads}{conv}",
            f"value: {self.value.text}" + (f"  [{self.value.note}]" if self.value.note else ""),
        ]
        if self.marginal is not None:
            lines.append(f"marginal of {e.edge} now known: {self.marginal.text}")
        return lines

    def to_json(self) -> dict:
        """Plain data for the HTML page."""
        e = self.entry
        return {
            "index": self.index, "node": e.node, "interface": e.interface, "edge": e.edge,
            "direction": e.direction, "form": e.form, "rule": e.rule, "consumes": list(self.consumes),
            "reads": self.reads(),
            "value": self.value.to_json(),
            "marginal": None if self.marginal is None else self.marginal.to_json(),
            "caption": self.caption(),
        }


def _posterior_for(graph, schedule, posterior):
    if posterior is None:
        from fgraph.inference.engine import run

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
    graph : Graph
    schedule : Schedule
    posterior : Posterior, optional
        From ``fgraph.run(graph, schedule)`` (run here when omitted).
    **options
        Drawing options of :func:`fgraph.draw.to_dot` (not ``highlight``).

    Returns
    -------
    list of Frame
    """
    if "highlight" in options:
        raise ParameterError("frames() sets highlight itself; do not pass it")
    if len(schedule) == 0:
        raise ScheduleError("the schedule has no messages to step through")
    posterior = _posterior_for(graph, schedule, posterior)
    out = []
    for e in schedule.entries:
        k = e.index
        value = summarize(posterior.message(e.node, e.interface))
        cons = tuple(j + 1 for j in schedule.consumes(k - 1))
        out.append(Frame(k, e, cons, value, _marginal_at(posterior, schedule, k),
                         to_dot(graph, schedule, highlight=k, **options)))
    return out


_SVG_SIZE = re.compile(r'<svg\s+width="([\d.]+)pt"\s+height="([\d.]+)pt"')


def _strip_prolog(svg: str) -> str:
    return svg[svg.index("<svg"):].strip()


def _panel_svg(frame: Frame, width: float) -> str:
    lines = frame.caption()
    parts = [f'<rect x="0" y="0" width="{width:.1f}" height="{_PANEL_H}" fill="white" stroke="#DDDDDD"/>']
    y = 18.0
    for i, line in enumerate(lines):
        weight = ' font-weight="bold"' if i == 0 else ""
        fill = frame.color if i == 0 else "#222222"
        tid = ("frame-message", "frame-reads", "frame-value", "frame-marginal")[i]
        parts.append(f'<text id="{tid}" x="8" y="{y:.1f}" font-size="11" fill="{fill}"{weight} '
                     f'font-family="Helvetica,Arial,sans-serif">{html.escape(line)}</text>')
        y += 19.0
    cx = width - _CHART_W - 8
    parts.append(f'<g id="frame-chart" transform="translate({cx:.1f},8)">'
                 f'{_items_svg(_chart_items(frame.value, frame.color, _CHART_W, _CHART_H))}</g>')
    return "".join(parts)


def _compose_svg(frame: Frame, graph_svg: str, total: int) -> str:
    g = _strip_prolog(graph_svg)
    m = _SVG_SIZE.match(g)
    if m is None:
        raise GraphvizError("unexpected SVG from Graphviz: no size in points")
    gw, gh = float(m.group(1)), float(m.group(2))
    width = max(gw, _PANEL_MIN_W)
    height = gh + _PANEL_H
    x = (width - gw) / 2
    inner = _SVG_SIZE.sub(f'<svg x="{x:.2f}" y="0" width="{gw}" height="{gh}"', g, count=1)
    e = frame.entry
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink" '
        f'width="{width:.2f}pt" height="{height:.2f}pt" viewBox="0 0 {width:.2f} {height:.2f}" '
        f'class="fgraph-frame" data-index="{frame.index}" data-total="{total}" '
        f'data-message="{html.escape(e.node)}.{html.escape(e.interface)}">'
        f'<rect width="100%" height="100%" fill="white"/>{inner}'
        f'<g id="frame-panel" transform="translate(0,{gh:.2f})">{_panel_svg(frame, width)}</g></svg>'
    )


def frames_svg(graph, schedule, posterior=None, **options) -> list:
    """The step-through as SVG documents, one per message.

    Each frame is the drawing with message ``k`` highlighted and a panel below it with the message's
    description, value and chart. Options are those of :func:`fgraph.draw.to_dot`.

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
    return [_compose_svg(f, s, len(fr)) for f, s in zip(fr, svgs)]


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


# --------------------------------------------------------------------------- GIF
@functools.lru_cache(maxsize=16)
def _font(size: int):
    from PIL import ImageFont

    for name in ("DejaVuSans.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf", "Arial.ttf"):
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            continue
    try:
        return ImageFont.load_default(size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def _draw_items(draw, items, ox: float, oy: float, scale: float) -> None:
    for it in items:
        kind = it[0]
        if kind == "rect":
            _, x, y, w, h, fill, stroke = it
            draw.rectangle([ox + x * scale, oy + y * scale, ox + (x + w) * scale, oy + (y + h) * scale],
                           fill=fill, outline=stroke)
        elif kind == "line":
            _, x1, y1, x2, y2, color, width = it
            draw.line([ox + x1 * scale, oy + y1 * scale, ox + x2 * scale, oy + y2 * scale], fill=color,
                      width=max(1, round(width * scale)))
        elif kind == "polygon":
            _, pts, color, width = it
            xy = [(ox + x * scale, oy + y * scale) for x, y in pts]
            draw.line(xy + [xy[0]], fill=color, width=max(1, round(width * scale)))
        elif kind == "circle":
            _, x, y, r, color = it
            cx, cy, rr = ox + x * scale, oy + y * scale, r * scale
            draw.ellipse([cx - rr, cy - rr, cx + rr, cy + rr], fill=color)
        elif kind == "text":
            _, x, y, s, size, anchor, color = it
            a = {"start": "ls", "middle": "ms", "end": "rs"}[anchor]
            draw.text((ox + x * scale, oy + y * scale), s, fill=color, font=_font(round(size * scale)),
                      anchor=a)


def _gif_frame(frame: Frame, png: bytes, size):
    import io

    from PIL import Image, ImageDraw

    graph_img = Image.open(io.BytesIO(png)).convert("RGB")
    s = _PX_PER_PT
    width, gh = size
    img = Image.new("RGB", (width, gh + round(_PANEL_H * s)), "white")
    img.paste(graph_img, ((width - graph_img.width) // 2, 0))
    draw = ImageDraw.Draw(img)
    y = gh + 18 * s
    font = _font(round(11 * s))
    for i, line in enumerate(frame.caption()):
        draw.text((8 * s, y), line, fill=frame.color if i == 0 else "#222222", font=font, anchor="ls")
        y += 19 * s
    cx = width - (_CHART_W + 8) * s
    _draw_items(draw, _chart_items(frame.value, frame.color, _CHART_W, _CHART_H), cx, gh + 8 * s, s)
    return img


def save_gif(graph, schedule, path, posterior=None, *, duration: int = 900, loop: int = 0,
             **options) -> Path:
    """Write the step-through as an animated GIF.

    One frame per message.

    The frames are PNG drawings from ``dot`` with the value panel drawn by Pillow.

    Parameters
    ----------
    graph : Graph
    schedule : Schedule
    path : str or Path
    posterior : Posterior, optional
    duration : int
        Milliseconds per frame.
    loop : int
        GIF loop count (0: forever).
    **options
        Drawing options of :func:`fgraph.draw.to_dot`.

    Returns
    -------
    Path
    """
    try:
        import PIL  # noqa: F401
    except ImportError:  # pragma: no cover - pillow is in the plot extra
        raise FGraphError("save_gif needs Pillow: pip install 'fgraph[plot]'") from None
    fr = frames(graph, schedule, posterior, **options)
    pngs = render_many([f.dot for f in fr], "png")
    import io

    from PIL import Image

    sizes = [Image.open(io.BytesIO(p)).size for p in pngs]
    w = max(max(s[0] for s in sizes), round(_PANEL_MIN_W * _PX_PER_PT))
    h = max(s[1] for s in sizes)
    images = [_gif_frame(f, p, (w, h)) for f, p in zip(fr, pngs)]
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    pal = [im.quantize(colors=255, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE) for im in images]
    pal[0].save(p, save_all=True, append_images=pal[1:], duration=duration, loop=loop, optimize=False,
                disposal=1)
    return p


# --------------------------------------------------------------------------- HTML
_ID_ATTR = re.compile(r'\bid="([^"]*)"')
_URL_REF = re.compile(r'url\(#([^)]*)\)')


def _prefix_ids(svg: str, prefix: str) -> str:
    """Make the ids of one frame unique in a page: ``id="x"`` becomes ``id="<prefix>x" data-id="x"``."""
    svg = _ID_ATTR.sub(lambda m: f'id="{prefix}{m.group(1)}" data-id="{m.group(1)}"', svg)
    return _URL_REF.sub(lambda m: f"url(#{prefix}{m.group(1)})", svg)


_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
  body {{ font-family: Helvetica, Arial, sans-serif; margin: 1em; color: #222; }}
  h1 {{ font-size: 1.2em; margin: 0 0 .5em 0; }}
  #controls {{ display: flex; gap: .5em; align-items: center; flex-wrap: wrap; margin-bottom: .5em; }}
  #controls button {{ font-size: 1em; padding: .2em .7em; }}
  #slider {{ width: 24em; }}
  #info {{ margin: .3em 0 .6em 0; line-height: 1.5; }}
  #current-message {{ font-weight: bold; }}
  .forward {{ color: {fwd}; }}
  .backward {{ color: {bwd}; }}
  .frame {{ display: none; }}
  .frame.active {{ display: block; }}
  .frame svg {{ max-width: 100%; height: auto; }}
  .legend span {{ margin-right: 1.2em; }}
</style>
</head>
<body>
<h1>{title}</h1>
<div id="controls">
  <button id="prev" type="button" title="previous message (left arrow)">&#9664; back</button>
  <button id="play" type="button" title="play (space)">&#9654; play</button>
  <button id="pause" type="button" title="pause (space)">&#10074;&#10074; pause</button>
  <button id="step" type="button" title="next message (right arrow)">step &#9654;</button>
  <input id="slider" type="range" min="1" max="{total}" value="1" step="1" aria-label="message">
  <span>message <span id="current-index">1</span> of <span id="total">{total}</span></span>
</div>
<div id="info">
  <div id="current-message"></div>
  <div>reads messages: <span id="current-consumes"></span></div>
  <div>value: <span id="current-value"></span></div>
  <div id="current-marginal"></div>
  <div class="legend"><span class="forward">&#9632; forward</span><span class="backward">&#9632; backward</span>
    <span style="color:{cons}">&#9632; read by the current message</span>
    <span style="color:#999">&#9632; not computed yet</span></div>
</div>
<div id="frames">
{frames}
</div>
<script id="schedule-data" type="application/json">{data}</script>
<script>
(function () {{
  "use strict";
  var DATA = JSON.parse(document.getElementById("schedule-data").textContent);
  var N = DATA.length, k = 1, timer = null, INTERVAL = {interval};
  var el = function (id) {{ return document.getElementById(id); }};
  function show(i) {{
    k = Math.max(1, Math.min(N, i));
    var frames = document.querySelectorAll(".frame");
    for (var j = 0; j < frames.length; j++) {{
      frames[j].classList.toggle("active", Number(frames[j].dataset.index) === k);
    }}
    var d = DATA[k - 1], v = d.value;
    el("current-index").textContent = String(d.index);
    var msg = el("current-message");
    msg.textContent = d.caption[0];
    msg.className = d.direction;
    el("current-consumes").textContent = d.reads;
    var cv = el("current-value");
    cv.textContent = v.text;
    cv.dataset.kind = v.kind;
    cv.dataset.form = v.form;
    cv.dataset.mean = JSON.stringify(v.mean);
    cv.dataset.cov = JSON.stringify(v.cov);
    cv.dataset.index = String(d.index);
    el("current-marginal").textContent = d.marginal ? ("marginal of " + d.edge + " now known: " + d.marginal.text) : "";
    el("slider").value = String(k);
    document.body.dataset.index = String(k);
  }}
  function stop() {{ if (timer !== null) {{ clearInterval(timer); timer = null; }} document.body.dataset.playing = "false"; }}
  function play() {{
    if (timer !== null) return;
    if (k >= N) show(1);
    document.body.dataset.playing = "true";
    timer = setInterval(function () {{ if (k >= N) {{ stop(); }} else {{ show(k + 1); }} }}, INTERVAL);
  }}
  el("step").addEventListener("click", function () {{ stop(); show(k + 1); }});
  el("prev").addEventListener("click", function () {{ stop(); show(k - 1); }});
  el("play").addEventListener("click", play);
  el("pause").addEventListener("click", stop);
  el("slider").addEventListener("input", function (ev) {{ stop(); show(Number(ev.target.value)); }});
  document.addEventListener("keydown", function (ev) {{
    if (ev.target && ev.target.id === "slider") return;
    if (ev.key === "ArrowRight") {{ stop(); show(k + 1); }}
    else if (ev.key === "ArrowLeft") {{ stop(); show(k - 1); }}
    else if (ev.key === " ") {{ ev.preventDefault(); if (timer === null) play(); else stop(); }}
  }});
  show(1);
  document.body.dataset.ready = "true";
}})();
</script>
</body>
</html>
"""


def save_html(graph, schedule, path, posterior=None, *, title: str | None = None, interval: int = 900,
              **options) -> Path:
    """Write the step-through as one self-contained HTML page.

    The page embeds every frame as inline SVG and a small script (no network access needed) with the
    buttons ``prev``, ``play``, ``pause`` and ``step``, a slider, and the current message in elements with
    stable ids: ``current-index`` (its number), ``current-message``, ``current-consumes`` and
    ``current-value`` (its value as text, with ``data-mean``, ``data-cov``, ``data-kind`` and ``data-form``
    attributes in JSON). Frame ``k`` is the element ``id="frame-k"``; the ids of the drawing inside it are
    prefixed with ``f<k>-`` (the original id is kept as ``data-id``). Left/right arrow keys step, space
    plays and pauses.

    Parameters
    ----------
    graph : Graph
    schedule : Schedule
    path : str or Path
    posterior : Posterior, optional
    title : str, optional
        Page title (default: the graph's name).
    interval : int
        Milliseconds per message when playing.
    **options
        Drawing options of :func:`fgraph.draw.to_dot`.

    Returns
    -------
    Path
    """
    fr = frames(graph, schedule, posterior, **options)
    svgs = render_many([f.dot for f in fr], "svg")
    blocks = []
    for f, s in zip(fr, svgs):
        svg = _prefix_ids(_compose_svg(f, s, len(fr)), f"f{f.index}-")
        blocks.append(f'<div class="frame" id="frame-{f.index}" data-index="{f.index}">{svg}</div>')
    data = json.dumps([f.to_json() for f in fr]).replace("</", "<\\/")
    title = title or f"Schedule of {schedule.graph.name!s}: {len(fr)} messages"
    page = _PAGE.format(title=html.escape(title), total=len(fr), frames="\n".join(blocks), data=data,
                        interval=int(interval), fwd=FORWARD_COLOR, bwd=BACKWARD_COLOR, cons=CONSUMED_COLOR)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(page, encoding="utf-8")
    return p
