"""Small charts of message values.

A chart shows a message, the message in the other direction on the same edge and the edge's marginal on
one axis: 2-sigma intervals (1-D), 2-sigma ellipses (2-D) or per-component intervals. The axis is fixed per
edge (:func:`value_range` over all the edge's messages), so that stepping from one message to the next
moves the picture. Charts are described by backend-neutral drawing primitives (rectangles, lines, polygons,
circles and text in a box of points) that :func:`chart_svg` and the SVG frames write as SVG, the GIF export
draws with Pillow and the HTML page draws in the browser.
"""

from __future__ import annotations

import html

import numpy as np

from fgraph.view.values import FORWARD_COLOR, MessageValue, _fmt

__all__ = ["chart_svg", "value_range"]

_CHART_W, _CHART_H = 250.0, 100.0  # pt


# --------------------------------------------------------------------------- axes fixed per edge
_AXIS_SIGMAS = 2.5  # an axis spans every value's mean +- 2.5 sigma ...
_AXIS_CAP = 4.0  # ... but a value at most 4 times as wide as the edge's marginal (broad messages are clipped)


def value_range(values, marginal: MessageValue | None = None):
    """A fixed axis for the values of one edge: ``(lo, hi)`` per component.

    Spans every value's mean +- 2.5 sigma (and point masses), so that the charts of all the messages of an
    edge share one scale and a change of a message is a change of the picture. When the marginal is known,
    a value's half-width counts at most four times the marginal's, so that one broad message does not
    shrink the others to dots (its interval is clipped at the axis).

    Parameters
    ----------
    values : iterable of MessageValue
        Messages of the edge (any kinds; those without a mean are skipped).
    marginal : MessageValue, optional
        The edge's marginal (also spanned).

    Returns
    -------
    tuple of ndarray
        ``(lo, hi)``, each of shape ``(dim,)``, with ``lo < hi``; ``None`` when no value has a mean.

    Examples
    --------
    >>> import fgraph as fg
    >>> from fgraph.view import summarize
    >>> lo, hi = value_range([summarize(fg.Gaussian.moments([0.0], [[1.0]])),
    ...                       summarize(fg.Gaussian.moments([10.0], [[4.0]]))])
    >>> float(lo[0]), float(hi[0])
    (-2.5, 15.0)
    """
    vals = [v for v in list(values) + [marginal] if v is not None and v.mean is not None]
    if not vals:
        return None
    cap = None
    if marginal is not None and marginal.cov is not None:
        cap = _AXIS_CAP * _AXIS_SIGMAS * np.sqrt(np.clip(np.diagonal(marginal.cov), 0.0, None))
    lo = np.full(vals[0].dim, np.inf)
    hi = np.full(vals[0].dim, -np.inf)
    for v in vals:
        half = _AXIS_SIGMAS * np.sqrt(np.clip(np.diagonal(v.cov), 0.0, None))
        if cap is not None and v is not marginal:
            half = np.minimum(half, np.where(cap > 0, cap, half))
        lo = np.minimum(lo, v.mean - half)
        hi = np.maximum(hi, v.mean + half)
    flat = hi - lo <= 1e-12 * np.maximum(1.0, np.abs(hi))
    lo, hi = np.where(flat, lo - 1.0, lo), np.where(flat, hi + 1.0, hi)
    return lo, hi


# --------------------------------------------------------------------------- charts (backend-neutral)
_MARGINAL_COLOR = "#222222"
_NO_MEAN = {"vague": "vague: no mean", "partial": "partly vague: no mean", "dual": "dual pair: no mean"}
_NO_MEAN_SHORT = {"vague": "vague", "partial": "partly vague", "dual": "dual pair"}  # beside a 2-D chart


def _rows(value, color, other, other_color, marginal):
    """The chart's three slots: ``(label, value or None, colour, line width)``."""
    return [("message", value, color, 5.0), ("opposite", other, other_color, 2.5),
            ("marginal", marginal, _MARGINAL_COLOR, 2.5)]


def _chart_items(value: MessageValue, color: str, w: float, h: float, *, other: MessageValue | None = None,
                 other_color: str = "#777777", marginal: MessageValue | None = None, axis=None) -> list:
    """Drawing primitives of a value chart in a ``w`` x ``h`` box: rectangles, lines, polygons, circles, text.

    The chart shows ``value`` (thick, in ``color``), ``other`` (the latest message of the other direction on
    the same edge, in ``other_color``) and the edge's ``marginal`` (dark grey) on the axis ``axis``
    (``(lo, hi)`` per component, see :func:`value_range`; default: the range of the values shown). The
    three slots are always laid out, empty ones labelled, so the chart keeps its layout from frame to
    frame. A 1-D edge shows 2-sigma intervals in three rows, a 2-D edge 2-sigma ellipses on one plane
    (same scale on both axes), a larger edge the intervals of up to six components.
    """
    items = [("rect", 0, 0, w, h, "#FAFAFA", "#DDDDDD")]
    dim = value.dim
    if axis is None:
        axis = value_range([v for v in (value, other) if v is not None], marginal)
    rows = _rows(value, color, other, other_color, marginal)
    if axis is None or dim < 1:
        label = _NO_MEAN.get(value.kind, value.kind)
        items.append(("text", w / 2, h / 2 + 4, label, 11, "middle", "#666666"))
        return items
    lo, hi = (np.asarray(a, float) for a in axis)
    if dim == 2:
        return items + _ellipse_items(rows, lo, hi, w, h)
    if dim == 1:
        return items + _interval_items(rows, lo[0], hi[0], w, h)
    return items + _component_items(rows, lo, hi, w, h)


def _nice_ticks(lo: float, hi: float) -> list:
    """Three to six round tick values (1, 2 or 5 times a power of ten apart) inside ``[lo, hi]``."""
    mag = 10.0 ** np.floor(np.log10((hi - lo) / 5.0))
    for step in (10 * mag, 5 * mag, 2 * mag, mag):
        first, last = int(np.ceil(lo / step - 1e-9)), int(np.floor(hi / step + 1e-9))
        if last - first + 1 >= 3:
            return [t * step for t in range(first, last + 1)]
    return [lo, (lo + hi) / 2, hi]


def _axis_items(lo, hi, left, right, y) -> list:
    items = [("line", left, y, right, y, "#999999", 0.8)]
    for t in _nice_ticks(lo, hi):
        x = left + (t - lo) / (hi - lo) * (right - left)
        items.append(("line", x, y - 3, x, y + 3, "#999999", 0.8))
        items.append(("text", x, y + 12, _fmt(0.0 if abs(t) < 1e-12 * (hi - lo) else t), 9, "middle",
                      "#444444"))
    return items


def _clip(x, left, right):
    return min(max(x, left), right)


def _interval_items(rows, lo, hi, w, h) -> list:
    left, right = 62.0, w - 10.0
    axis_y = h - 18.0
    step = (axis_y - 8.0) / len(rows)

    def X(v):
        return _clip(left + (v - lo) / (hi - lo) * (right - left), left, right)

    items = _axis_items(lo, hi, left, right, axis_y)
    for r, (label, v, color, width) in enumerate(rows):
        y = 6.0 + step * (r + 0.5)
        items.append(("text", left - 6, y + 3.5, label, 10, "end", color if v is not None else "#AAAAAA"))
        items += _one_interval(v, 0, X, y, color, width, left, right)
    return items


def _one_interval(v, c, X, y, color, width, left, right) -> list:
    if v is None:
        return [("line", left, y, right, y, "#EEEEEE", 1.0)]
    if v.mean is None:
        return [("text", (left + right) / 2, y + 3.5, _NO_MEAN.get(v.kind, v.kind), 9, "middle", "#888888")]
    m = float(v.mean[c])
    sd = float(np.sqrt(max(v.cov[c, c], 0.0)))
    out = []
    if sd > 0:
        out.append(("line", X(m - 2 * sd), y, X(m + 2 * sd), y, color, width))
    out.append(("circle", X(m), y, 2.5 if width < 4 else 3.0, "black"))
    return out


def _component_items(rows, lo, hi, w, h) -> list:
    """Per-component intervals of a larger edge, on one axis: the message, the opposite one just above it
    and the marginal just below it."""
    lo_, hi_ = float(np.min(lo)), float(np.max(hi))
    left, right = 28.0, w - 10.0
    axis_y = h - 18.0
    n = min(rows[0][1].dim, 6)
    step = (axis_y - 6.0) / n

    def X(v):
        return _clip(left + (v - lo_) / (hi_ - lo_) * (right - left), left, right)

    items = _axis_items(lo_, hi_, left, right, axis_y)
    for c in range(n):
        y = 4.0 + step * (c + 0.5)
        items.append(("text", left - 4, y + 3.5, f"x{c + 1}", 9, "end", "#444444"))
        for (_, v, color, width), dy in zip(rows, (0.0, -4.0, 4.0)):
            if v is not None and v.mean is not None:
                items += _one_interval(v, c, X, y + dy, color, min(width, 3.0), left, right)
    return items


def _ellipse_items(rows, lo, hi, w, h) -> list:
    size = h - 22.0
    left, top = 8.0, 6.0
    span = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    cx, cy = (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2

    def P(x, y):
        return (left + size / 2 + (x - cx) / span * size, top + size / 2 - (y - cy) / span * size)

    items = [("rect", left, top, size, size, "white", "#DDDDDD")]
    t = np.linspace(0.0, 2 * np.pi, 49)
    circle = np.vstack([np.cos(t), np.sin(t)])
    lx = left + size + 10.0
    for r, (label, v, color, width) in enumerate(rows):
        ly = top + 10.0 + 14.0 * r
        items.append(("line", lx, ly - 3.5, lx + 14, ly - 3.5, color if v is not None else "#DDDDDD",
                      min(width, 3.0)))
        text = label if v is None or v.mean is not None else f"{label}: {_NO_MEAN_SHORT.get(v.kind, v.kind)}"
        items.append(("text", lx + 18, ly, text, 10, "start", color if v is not None else "#AAAAAA"))
        if v is None or v.mean is None:
            continue
        ev, U = np.linalg.eigh(v.cov)
        root = U * np.sqrt(np.clip(ev, 0.0, None))  # x = m + 2 * root @ [cos, sin]
        pts = v.mean[:, None] + 2.0 * root @ circle
        if ev.max() > 0:
            clipped = [(_clip(a, left, left + size), _clip(b, top, top + size)) for a, b in
                       (P(x, y) for x, y in pts.T)]
            items.append(("polygon", clipped, color, min(width, 2.5) if r else 2.0, r == 0))
        px, py = P(*v.mean)
        if left <= px <= left + size and top <= py <= top + size:
            items.append(("circle", px, py, 2.5, "black"))
    ry = top + 10.0 + 14.0 * len(rows) + 6.0
    items.append(("text", lx, ry, f"x1 in [{_fmt(cx - span / 2)}, {_fmt(cx + span / 2)}]", 9, "start",
                  "#666666"))
    items.append(("text", lx, ry + 12, f"x2 in [{_fmt(cy - span / 2)}, {_fmt(cy + span / 2)}]", 9, "start",
                  "#666666"))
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
            _, pts, color, width, filled = it
            p = " ".join(f"{x:.2f},{y:.2f}" for x, y in pts)
            fill = f'fill="{color}" fill-opacity="0.15"' if filled else 'fill="none"'
            out.append(f'<polygon points="{p}" {fill} stroke="{color}" stroke-width="{width}"/>')
        elif kind == "circle":
            _, x, y, r, color = it
            out.append(f'<circle cx="{x:.2f}" cy="{y:.2f}" r="{r}" fill="{color}"/>')
        elif kind == "text":
            _, x, y, s, size, anchor, color = it
            out.append(f'<text x="{x:.2f}" y="{y:.2f}" font-size="{size}" text-anchor="{anchor}" '
                       f'fill="{color}" font-family="Helvetica,Arial,sans-serif">{html.escape(s)}</text>')
    return "".join(out)


def chart_svg(value: MessageValue, color: str = FORWARD_COLOR, width: float = _CHART_W,
              height: float = _CHART_H, *, other: MessageValue | None = None, other_color: str = "#777777",
              marginal: MessageValue | None = None, axis=None) -> str:
    """A small standalone SVG chart of a message value.

    Intervals (1-D), ellipses (2-D) or per-component intervals of the message, of the message in the
    other direction on its edge and of the edge's marginal.

    Parameters
    ----------
    value : MessageValue
    color : str
    width, height : float
        Size in points.
    other : MessageValue, optional
        The message of the other direction on the same edge.
    other_color : str
    marginal : MessageValue, optional
        The edge's marginal.
    axis : tuple of ndarray, optional
        ``(lo, hi)`` per component (:func:`value_range`); default: the range of the values shown.

    Returns
    -------
    str
    """
    body = _items_svg(_chart_items(value, color, width, height, other=other, other_color=other_color,
                                   marginal=marginal, axis=axis))
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}pt" height="{height}pt" '
            f'viewBox="0 0 {width} {height}" class="value-chart">{body}</svg>')
