"""Exports of the step-through: an animated GIF and a self-contained HTML page.

Both are built from the frames of :func:`fgraph.view.animate.frames`: :func:`save_gif` draws the PNG
drawings from ``dot`` and the value panels with Pillow, one image per message. :func:`save_html` writes
one page (no network access) holding ONE drawing of the graph and its schedule, and per message only what
changes: the message's number, the messages it reads, its caption and its value chart as data; a small
script colours the drawing for the current step, draws the chart and keeps the current message in view,
so the page grows with the number of messages, not with its square.
"""

from __future__ import annotations

import functools
import html
import json
import re
from pathlib import Path

from fgraph.exceptions import FGraphError, ParameterError

from fgraph.view.animate import _LINE_H, _PANEL_MIN_W, Frame, _caption_rows, _frames, _panel_height, frames
from fgraph.view.charts import _CHART_H, _CHART_W
from fgraph.view.draw import GraphvizError, as_graph, render_many, to_dot
from fgraph.view.values import BACKWARD_COLOR, CONSUMED_COLOR, CURRENT_FILL, FORWARD_COLOR, PENDING_COLOR

__all__ = ["save_gif", "save_html"]

_PX_PER_PT = 96.0 / 72.0  # Graphviz PNG output is 96 dpi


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


def _tint(color: str, alpha: float) -> str:
    """``#RRGGBB`` ``color`` at opacity ``alpha`` over white."""
    rgb = [int(color[i:i + 2], 16) for i in (1, 3, 5)]
    return "#" + "".join(f"{round(255 - alpha * (255 - c)):02X}" for c in rgb)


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
            _, pts, color, width, filled = it
            xy = [(ox + x * scale, oy + y * scale) for x, y in pts]
            if filled:  # the SVG's fill-opacity 0.15 over the white chart, as a solid tint
                draw.polygon(xy, fill=_tint(color, 0.15))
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


def _gif_frame(frame: Frame, png: bytes, size, panel_h: float):
    import io

    from PIL import Image, ImageDraw

    graph_img = Image.open(io.BytesIO(png)).convert("RGB")
    s = _PX_PER_PT
    width, gh = size
    img = Image.new("RGB", (width, gh + round(panel_h * s)), "white")
    img.paste(graph_img, ((width - graph_img.width) // 2, 0))
    draw = ImageDraw.Draw(img)
    y = gh + 18 * s
    font = _font(round(11 * s))
    for i, line in _caption_rows(frame, width / s):
        draw.text((8 * s, y), line, fill=frame.color if i == 0 else "#222222", font=font, anchor="ls")
        y += _LINE_H * s
    cx = width - (_CHART_W + 8) * s
    _draw_items(draw, frame.chart_items(), cx, gh + 8 * s, s)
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
        Drawing options of :func:`fgraph.view.to_dot`.

    Returns
    -------
    Path
    """
    try:
        import PIL  # noqa: F401
    except ImportError:  # pragma: no cover - pillow is in the plot extra
        raise FGraphError("save_gif needs Pillow: pip install 'fgraph[plot]'") from None
    graph, schedule = as_graph(graph, schedule)
    fr = frames(graph, schedule, posterior, **options)
    pngs = render_many([f.dot for f in fr], "png")
    import io

    from PIL import Image

    sizes = [Image.open(io.BytesIO(p)).size for p in pngs]
    w = max(max(s[0] for s in sizes), round(_PANEL_MIN_W * _PX_PER_PT))
    h = max(s[1] for s in sizes)
    panel_h = _panel_height(fr, w / _PX_PER_PT)
    images = [_gif_frame(f, p, (w, h), panel_h) for f, p in zip(fr, pngs)]
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    pal = [im.quantize(colors=255, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE) for im in images]
    pal[0].save(p, save_all=True, append_images=pal[1:], duration=duration, loop=loop, optimize=False,
                disposal=1)
    return p


# --------------------------------------------------------------------------- HTML
_SVG_OPEN = re.compile(r'<svg\s+width="[\d.]+pt"\s+height="[\d.]+pt"')

# The page: a header with the controls, the drawing (zoom with the wheel or the buttons, pan by dragging)
# beside a side panel of fixed width with the value chart on top and the caption below it, so neither the
# drawing nor the chart moves when a caption grows. Placeholders are __NAME__.
_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>__TITLE__</title>
<style>
  html, body { height: 100%; margin: 0; }
  body { font-family: Helvetica, Arial, sans-serif; color: #222; display: flex; flex-direction: column; }
  header { flex: none; padding: .5em 1em .4em 1em; }
  h1 { font-size: 1.15em; margin: 0 0 .4em 0; }
  #controls { display: flex; gap: .45em; align-items: center; flex-wrap: wrap; }
  #controls button { font-size: .95em; padding: .15em .6em; }
  #slider { width: 22em; }
  #stage { flex: 1; min-height: 0; display: flex; gap: .8em; padding: 0 1em 1em 1em; }
  #drawing { flex: 1; min-width: 0; position: relative; overflow: hidden; border: 1px solid #DDD;
             cursor: grab; touch-action: none; background: white; }
  #drawing.dragging { cursor: grabbing; }
  #drawing svg { display: block; width: 100%; height: 100%; }
  #side { flex: none; width: 390px; overflow-y: auto; line-height: 1.45; font-size: .95em; }
  #value-chart { display: block; width: 375px; height: 150px; margin-bottom: .5em; }
  #side div { margin-bottom: .35em; overflow-wrap: anywhere; }
  #current-message { font-weight: bold; }
  .forward { color: __FWD__; }
  .backward { color: __BWD__; }
  .legend span { display: inline-block; margin-right: 1em; }
  #graph g.message.current path { stroke-width: 4px; }
  #graph g.message.current text { font-weight: bold; }
  #graph g.message.consumed path { stroke: __CONS__; stroke-width: 2.5px; }
  #graph g.message.consumed polygon { stroke: __CONS__; fill: __CONS__; }
  #graph g.message.consumed text { fill: __CONS__; }
  #graph g.message.pending path { stroke: __PEND__; stroke-dasharray: 1 3; }
  #graph g.message.pending polygon { stroke: __PEND__; fill: __PEND__; }
  #graph g.message.pending text { fill: __PEND__; }
  #graph g.factor.active polygon, #graph g.factor.active ellipse { fill: __FILL__; stroke-width: 2px; }
</style>
</head>
<body>
<header>
<h1>__TITLE__</h1>
<div id="controls">
  <button id="prev" type="button" title="previous message (left arrow)">&#9664; back</button>
  <button id="play" type="button" title="play (space)">&#9654; play</button>
  <button id="pause" type="button" title="pause (space)">&#10074;&#10074; pause</button>
  <button id="step" type="button" title="next message (right arrow)">step &#9654;</button>
  <input id="slider" type="range" min="1" max="__TOTAL__" value="1" step="1" aria-label="message">
  <span>message <span id="current-index">1</span> of <span id="total">__TOTAL__</span></span>
  <span style="margin-left:1.5em">zoom</span>
  <button id="zoom-in" type="button" title="zoom in (+; or the mouse wheel)">+</button>
  <button id="zoom-out" type="button" title="zoom out (-)">&minus;</button>
  <button id="zoom-fit" type="button" title="the whole drawing (0)">fit</button>
  <span style="color:#777">drag the drawing to pan</span>
</div>
</header>
<div id="stage">
<div id="drawing">
__SVG__
</div>
<div id="side">
  <svg id="value-chart" viewBox="0 0 __CW__ __CH__" xmlns="http://www.w3.org/2000/svg"
       aria-label="value chart"></svg>
  <div id="current-message"></div>
  <div>reads messages: <span id="current-consumes"></span></div>
  <div>value: <span id="current-value"></span></div>
  <div id="current-marginal"></div>
  <div id="current-note" style="color:#777"></div>
  <div class="legend"><span class="forward">&#9632; forward</span><span class="backward">&#9632; backward</span>
    <span style="color:__CONS__">&#9632; read by the current message</span>
    <span style="color:#999">&#9632; not computed yet</span></div>
  <div style="color:#555">The chart shows the current message (thick), the latest message the other way
    on the same edge and the edge's marginal once both are known: 2&sigma; intervals (ellipses in 2-D),
    on one axis per edge for all its messages.</div>
</div>
</div>
<script id="schedule-data" type="application/json">__DATA__</script>
<script>
(function () {
  "use strict";
  var DATA = JSON.parse(document.getElementById("schedule-data").textContent);
  var N = DATA.length, k = 1, timer = null, INTERVAL = __INTERVAL__;
  var el = function (id) { return document.getElementById(id); };
  var NS = "http://www.w3.org/2000/svg";
  var box = el("drawing"), svg = el("graph"), chart = el("value-chart");
  var msgs = [], active = null;
  for (var j = 1; j <= N; j++) { msgs.push(document.getElementById("msg:" + j)); }
  var STATES = ["done", "current", "consumed", "pending"];

  // ---- zoom and pan: the view is the user point at the box's top-left corner and pixels per unit
  var vb = svg.viewBox.baseVal, FULL = { x: vb.x, y: vb.y, w: vb.width, h: vb.height };
  var view = { x: FULL.x, y: FULL.y, s: 1 };
  svg.setAttribute("preserveAspectRatio", "xMinYMin meet");
  function size() { var r = box.getBoundingClientRect(); return { w: Math.max(r.width, 1), h: Math.max(r.height, 1) }; }
  function apply() {
    var z = size();
    svg.setAttribute("viewBox", [view.x, view.y, z.w / view.s, z.h / view.s].join(" "));
    box.dataset.zoom = view.s.toFixed(4);
    box.dataset.viewbox = svg.getAttribute("viewBox");
  }
  function fitScale() { var z = size(); return Math.min(z.w / FULL.w, z.h / FULL.h); }
  function fit() {
    var z = size();
    view.s = fitScale();
    view.x = FULL.x - (z.w / view.s - FULL.w) / 2;
    view.y = FULL.y - (z.h / view.s - FULL.h) / 2;
    apply();
  }
  function zoomAt(f, px, py) {
    var s = Math.max(0.05, Math.min(8, view.s * f));
    view.x += px / view.s - px / s; view.y += py / view.s - py / s; view.s = s;
    apply();
  }
  function zoomCentre(f) { var z = size(); zoomAt(f, z.w / 2, z.h / 2); }
  box.addEventListener("wheel", function (ev) {
    ev.preventDefault();
    var r = box.getBoundingClientRect();
    zoomAt(Math.exp(-ev.deltaY * 0.0015), ev.clientX - r.left, ev.clientY - r.top);
  }, { passive: false });
  var drag = null;
  box.addEventListener("pointerdown", function (ev) {
    drag = { x: ev.clientX, y: ev.clientY }; box.classList.add("dragging");
    if (box.setPointerCapture) { try { box.setPointerCapture(ev.pointerId); } catch (e) { /* synthetic */ } }
  });
  box.addEventListener("pointermove", function (ev) {
    if (drag === null) return;
    view.x -= (ev.clientX - drag.x) / view.s; view.y -= (ev.clientY - drag.y) / view.s;
    drag = { x: ev.clientX, y: ev.clientY }; apply();
  });
  function endDrag() { drag = null; box.classList.remove("dragging"); }
  box.addEventListener("pointerup", endDrag);
  box.addEventListener("pointercancel", endDrag);
  el("zoom-in").addEventListener("click", function () { zoomCentre(1.25); });
  el("zoom-out").addEventListener("click", function () { zoomCentre(0.8); });
  el("zoom-fit").addEventListener("click", fit);
  window.addEventListener("resize", function () { apply(); reveal([msgs[k - 1], active]); });

  // the current message and its factor panned into view: the least shift that brings them inside the
  // box with a margin, or centred when they were out of sight or do not fit
  function reveal(nodes) {
    var r = null;
    nodes.forEach(function (n) {
      if (!n) return;
      var b = n.getBoundingClientRect();
      r = r === null ? { left: b.left, right: b.right, top: b.top, bottom: b.bottom }
        : { left: Math.min(r.left, b.left), right: Math.max(r.right, b.right),
            top: Math.min(r.top, b.top), bottom: Math.max(r.bottom, b.bottom) };
    });
    if (r === null) return;
    var c = box.getBoundingClientRect(), m = 40;
    var out = r.right < c.left || r.left > c.right || r.bottom < c.top || r.top > c.bottom;
    function shift(lo, hi, clo, chi) {
      if (out || hi - lo > chi - clo - 2 * m) return (lo + hi - clo - chi) / 2;
      if (lo < clo + m) return lo - clo - m;
      if (hi > chi - m) return hi - chi + m;
      return 0;
    }
    var dx = shift(r.left, r.right, c.left, c.right), dy = shift(r.top, r.bottom, c.top, c.bottom);
    if (dx !== 0 || dy !== 0) { view.x += dx / view.s; view.y += dy / view.s; apply(); }
  }
  // the first view: the whole drawing, or when its text would be too small, its left end at a readable scale
  function start() {
    fit();
    if (view.s >= __MIN_SCALE__) return;
    var z = size();
    view.s = __MIN_SCALE__;
    view.x = FULL.x;
    view.y = FULL.y + FULL.h / 2 - z.h / 2 / view.s;
    apply();
  }

  // ---- the value chart, from the primitives of fgraph.view.charts
  function drawChart(items) {
    while (chart.firstChild) chart.removeChild(chart.firstChild);
    items.forEach(function (it) {
      var e, t = it[0];
      if (t === "rect") {
        e = document.createElementNS(NS, "rect");
        e.setAttribute("x", it[1]); e.setAttribute("y", it[2]); e.setAttribute("width", it[3]);
        e.setAttribute("height", it[4]); e.setAttribute("fill", it[5]); e.setAttribute("stroke", it[6]);
      } else if (t === "line") {
        e = document.createElementNS(NS, "line");
        e.setAttribute("x1", it[1]); e.setAttribute("y1", it[2]); e.setAttribute("x2", it[3]);
        e.setAttribute("y2", it[4]); e.setAttribute("stroke", it[5]); e.setAttribute("stroke-width", it[6]);
        e.setAttribute("stroke-linecap", "round");
      } else if (t === "polygon") {
        e = document.createElementNS(NS, "polygon");
        e.setAttribute("points", it[1].map(function (p) { return p[0] + "," + p[1]; }).join(" "));
        e.setAttribute("stroke", it[2]); e.setAttribute("stroke-width", it[3]);
        e.setAttribute("fill", it[4] ? it[2] : "none"); e.setAttribute("fill-opacity", "0.15");
      } else if (t === "circle") {
        e = document.createElementNS(NS, "circle");
        e.setAttribute("cx", it[1]); e.setAttribute("cy", it[2]); e.setAttribute("r", it[3]);
        e.setAttribute("fill", it[4]);
      } else if (t === "text") {
        e = document.createElementNS(NS, "text");
        e.setAttribute("x", it[1]); e.setAttribute("y", it[2]); e.textContent = it[3];
        e.setAttribute("font-size", it[4]); e.setAttribute("text-anchor", it[5]); e.setAttribute("fill", it[6]);
        e.setAttribute("font-family", "Helvetica,Arial,sans-serif");
      } else { return; }
      chart.appendChild(e);
    });
  }

  function show(i) {
    k = Math.max(1, Math.min(N, i));
    var d = DATA[k - 1], v = d.value, cons = {};
    d.consumes.forEach(function (c) { cons[c] = true; });
    for (var j = 0; j < N; j++) {
      var m = msgs[j];
      if (!m) continue;
      var st = (j + 1 === k) ? "current" : cons[j + 1] ? "consumed" : (j + 1 < k) ? "done" : "pending";
      for (var q = 0; q < STATES.length; q++) { if (STATES[q] !== st) m.classList.remove(STATES[q]); }
      m.classList.add(st);
    }
    if (active) active.classList.remove("active");
    active = document.getElementById("factor:" + d.node);
    if (active) active.classList.add("active");
    el("current-index").textContent = String(d.index);
    var msg = el("current-message");
    msg.textContent = d.caption[0];
    msg.className = d.direction;
    el("current-consumes").textContent = d.reads;
    var cv = el("current-value");
    cv.textContent = v.text + (v.note ? "  [" + v.note + "]" : "");
    cv.dataset.kind = v.kind;
    cv.dataset.form = v.form;
    cv.dataset.mean = JSON.stringify(v.mean);
    cv.dataset.cov = JSON.stringify(v.cov);
    cv.dataset.index = String(d.index);
    el("current-marginal").textContent = d.caption[3];
    el("current-note").textContent = msgs[k - 1] ? "" : "(this message's edge is in the elided sections)";
    drawChart(d.chart);
    el("slider").value = String(k);
    document.body.dataset.index = String(k);
    reveal([msgs[k - 1], active]);
  }
  function stop() { if (timer !== null) { clearInterval(timer); timer = null; } document.body.dataset.playing = "false"; }
  function play() {
    if (timer !== null) return;
    if (k >= N) show(1);
    document.body.dataset.playing = "true";
    timer = setInterval(function () { if (k >= N) { stop(); } else { show(k + 1); } }, INTERVAL);
  }
  el("step").addEventListener("click", function () { stop(); show(k + 1); });
  el("prev").addEventListener("click", function () { stop(); show(k - 1); });
  el("play").addEventListener("click", play);
  el("pause").addEventListener("click", stop);
  el("slider").addEventListener("input", function (ev) { stop(); show(Number(ev.target.value)); });
  document.addEventListener("keydown", function (ev) {
    if (ev.target && ev.target.id === "slider") return;
    if (ev.key === "ArrowRight") { stop(); show(k + 1); }
    else if (ev.key === "ArrowLeft") { stop(); show(k - 1); }
    else if (ev.key === " ") { ev.preventDefault(); if (timer === null) play(); else stop(); }
    else if (ev.key === "+" || ev.key === "=") { zoomCentre(1.25); }
    else if (ev.key === "-") { zoomCentre(0.8); }
    else if (ev.key === "0") { fit(); }
  });
  start();
  show(1);
  document.body.dataset.ready = "true";
})();
</script>
</body>
</html>
"""
_MIN_SCALE = 1.15  # pixels per point at the start at least: the drawing's 8-10 pt labels stay readable


def _compact_items(items) -> list:
    """Chart primitives as plain lists with coordinates rounded to 0.1 pt (the page's data)."""
    def num(v):
        return round(float(v), 1)

    out = []
    for it in items:
        if it[0] == "polygon":
            out.append(["polygon", [[num(x), num(y)] for x, y in it[1]], it[2], num(it[3]), bool(it[4])])
        else:
            out.append([it[0]] + [num(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v
                                  for v in it[1:]])
    return out


def save_html(graph, schedule, path, posterior=None, *, title: str | None = None, interval: int = 900,
              **options) -> Path:
    """Write the step-through as one self-contained HTML page.

    The page holds one drawing of the graph and its schedule (``id="graph"``; zoom with the wheel, the
    buttons ``zoom-in``, ``zoom-out``, ``zoom-fit`` or ``+``/``-``/``0``, pan by dragging) and, per
    message, data only: a script colours the drawing for the current step (classes ``current``,
    ``consumed``, ``done`` and ``pending`` on the messages' ``g`` elements ``id="msg:<k>"``, ``active`` on
    the computing factor), pans the current message into view and draws its value chart
    (``id="value-chart"``: the message, the message the other way on its edge and the edge's marginal on
    one axis per edge). Controls: ``prev``, ``play``, ``pause``, ``step`` and a ``slider``; the current
    message is described in ``current-index``, ``current-message``, ``current-consumes``,
    ``current-marginal`` and ``current-value`` (its text, with ``data-mean``, ``data-cov``,
    ``data-kind`` and ``data-form`` in JSON). Left/right arrow keys step, space plays and pauses. No
    network access is needed.

    Parameters
    ----------
    graph : Graph or Chain
    schedule : Schedule
    path : str or Path
    posterior : Posterior, optional
    title : str, optional
        Page title (default: the graph's name).
    interval : int
        Milliseconds per message when playing.
    **options
        Drawing options of :func:`fgraph.view.to_dot` (not ``highlight``).

    Returns
    -------
    Path
    """
    if "highlight" in options:
        raise ParameterError("save_html() highlights each message itself; do not pass highlight")
    graph, schedule = as_graph(graph, schedule)
    fr = _frames(graph, schedule, posterior, lambda k: "")
    svg = render_many([to_dot(graph, schedule, **options)], "svg")[0]
    svg = svg[svg.index("<svg"):].strip()
    if _SVG_OPEN.match(svg) is None:
        raise GraphvizError("unexpected SVG from Graphviz: no size in points")
    svg = _SVG_OPEN.sub('<svg id="graph" width="100%" height="100%"', svg, count=1)
    data = [dict(f.to_json(), chart=_compact_items(f.chart_items())) for f in fr]
    title = title or f"Schedule of {schedule.graph.name!s}: {len(fr)} messages"
    fill = {"__TITLE__": html.escape(title), "__TOTAL__": str(len(fr)), "__SVG__": svg,
            "__DATA__": json.dumps(data, separators=(",", ":")).replace("</", "<\\/"),
            "__INTERVAL__": str(int(interval)), "__FWD__": FORWARD_COLOR, "__BWD__": BACKWARD_COLOR,
            "__CONS__": CONSUMED_COLOR, "__PEND__": PENDING_COLOR, "__FILL__": CURRENT_FILL,
            "__CW__": f"{_CHART_W:g}", "__CH__": f"{_CHART_H:g}", "__MIN_SCALE__": f"{_MIN_SCALE:g}"}
    page = re.sub("__[A-Z_]+__", lambda m: fill.get(m.group(0), m.group(0)), _PAGE)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(page, encoding="utf-8")
    return p
