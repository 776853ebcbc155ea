"""Small charts of message values.

An interval (1-D), an ellipse (2-D) or per-component intervals, described by backend-neutral drawing
primitives (rectangles, lines, polygons, circles and text in a box of points) that :func:`chart_svg` and the
frames write as SVG and the GIF export draws with Pillow.
"""

from __future__ import annotations

import html

import numpy as np

from fgraph.view.values import FORWARD_COLOR, MessageValue, _fmt

__all__ = ["chart_svg"]

_CHART_W, _CHART_H = 170.0, 84.0  # pt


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
