"""Exports of the step-through: an animated GIF and a self-contained HTML page.

Both are built from the frames of :func:`fgraph.view.animate.frames`: :func:`save_gif` draws the PNG
drawings from ``dot`` and the value panels with Pillow, :func:`save_html` embeds the SVG frames of
:func:`fgraph.view.animate.frames_svg` in one page with a small script (no network access).
"""

from __future__ import annotations

import functools
import html
import json
import re
from pathlib import Path

from fgraph.exceptions import FGraphError

from fgraph.view.animate import _PANEL_H, _PANEL_MIN_W, Frame, _compose_svg, frames
from fgraph.view.charts import _CHART_H, _CHART_W, _chart_items
from fgraph.view.draw import as_graph, render_many
from fgraph.view.values import BACKWARD_COLOR, CONSUMED_COLOR, FORWARD_COLOR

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
        Drawing options of :func:`fgraph.view.to_dot`.

    Returns
    -------
    Path
    """
    graph, schedule = as_graph(graph, schedule)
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
