"""Pictures of the estimation-control duality: the two graphs side by side with their numbered messages, and a
paired step-through of the two recursions.

Both pictures draw the LQR graph with its time running down the page (``x_0`` at the top) and the dual
Kalman graph beside it with its time running up (``xd_0`` at the bottom, ``xd_T`` at the top), so that the
dual state ``xd_{T-t}`` sits level with ``x_t``. :func:`draw_side_by_side` draws them with their schedules,
the matched pair of one step highlighted. :func:`save_paired_steps` writes an HTML page that steps through
the LQR backward pass, ``t = T-1`` down to ``0``: at each step the backward message on ``x_t`` (precision
``alpha P_t``) and the dual filter's forward message on ``xp[T-t]``, the predicted density of
``xd_{T-t}`` (covariance ``Pi_{T-t}``), are
highlighted in the two drawings, both matrices and both gains printed above them.
"""

from __future__ import annotations

import html
import io
import json
import re
from pathlib import Path

import numpy as np

import fgraph as fg

from i2c.duality import Duality

__all__ = ["draw_side_by_side", "plain_dot", "matched_messages", "save_paired_steps"]

#: Widest picture written (pixels).
MAX_WIDTH = 2000


def plain_dot(graph: fg.Graph, *, rankdir: str = "LR", name: str | None = None) -> str:
    """A minimal DOT text of a graph (factors as boxes, variables as labelled edges), without fgraph.view."""
    def q(s):
        return '"' + str(s).replace('"', '\\"') + '"'

    lines = [f"digraph {q(name or graph.name)} {{", f"  rankdir={rankdir};", "  node [shape=box, fontsize=10];"]
    for n, node in graph.nodes.items():
        shape = "box" if node.interfaces and len(node.interfaces) > 1 else "square"
        lines.append(f"  {q(n)} [label={q(node.label)}, shape={shape}];")
    for e in graph.edges.values():
        ends = [n for n, _ in e.ends]
        if len(ends) == 2:
            a, b = (ends[e.tail], ends[1 - e.tail]) if e.tail >= 0 else (ends[1], ends[0])
            lines.append(f"  {q(a)} -> {q(b)} [label={q(f'{e.name} ({e.dim})')}, fontsize=9];")
        else:
            term = q(f"open:{e.name}")
            lines.append(f"  {term} [shape=point, style=invis];")
            lines.append(f"  {q(ends[0])} -> {term} [label={q(e.name)}, fontsize=9];")
    lines.append("}")
    return "\n".join(lines) + "\n"


def _schedules(d: Duality):
    lqr_sched = d.lqr.posterior.schedule
    dual_sched = fg.schedule(d.dual.graph)
    return lqr_sched, dual_sched


def matched_messages(d: Duality, t: int, schedules=None) -> tuple:
    """``(k_lqr, k_dual)``: the numbers of the LQR graph's value message of step ``t`` (the backward message
    on ``x_t``, :attr:`i2c.lqr.LQRGraph.value`) and of the dual filter's forward message on the predicted
    edge ``xp[T-t]`` (the predicted density of ``xd_{T-t}``, covariance ``Pi_{T-t} = P_t``) in the two
    schedules. (The forward message on the state edge ``x[T-t]`` is the *filtered* density, after the
    measurement; its covariance is not ``P_t``.)"""
    lqr_sched, dual_sched = _schedules(d) if schedules is None else schedules
    T = d.problem.horizon
    value = tuple(d.lqr.graph.value[t])
    predicted = d.dual.kalman.predicted[T - t]
    k_lqr = next((e.index for e in lqr_sched.entries if (e.node, e.interface) == value), None)
    k_dual = next((e.index for e in dual_sched.entries
                   if e.edge == predicted and e.direction == "forward"), None)
    if k_lqr is None or k_dual is None:
        raise fg.ScheduleError(f"step {t}: the matched messages are not in the schedules")
    return k_lqr, k_dual


#: Time axes of the two drawings: LQR time down the page, dual time up it (``xd_{T-t}`` level with ``x_t``).
RANKDIRS = ("TB", "BT")


def _titles(d: Duality, t: int | None, hl) -> tuple:
    """Titles of the two drawings, in short lines (a long title widens a drawing)."""
    T = d.problem.horizon
    lqr = "LQR graph (t = 0 at the top)\nbackward messages: the Riccati recursion"
    dual = f"dual Kalman filter, time reversed\n(k = T - t, xd_{T} at the top)\nforward messages: the covariance recursion"
    if t is not None:
        lqr += f"\nhighlighted: message {hl[0]}, the value\nmessage on x_{t} (precision alpha P_{t})"
        dual += (f"\nhighlighted: message {hl[1]} on xp[{T - t}],\nthe predicted density of xd_{T - t} "
                 f"(Pi_{T - t} = P_{t})")
    return lqr, dual


def _dots(d: Duality, t: int | None, compact, schedules, *, highlight: bool = True):
    """The DOT texts of the two drawings, the matched messages of step ``t`` highlighted (named in the
    titles either way; ``highlight=False`` leaves the colouring to the page's script)."""
    lqr_sched, dual_sched = schedules
    hl = matched_messages(d, t, schedules) if t is not None else (None, None)
    titles = _titles(d, t, hl)
    lqr = fg.view.to_dot(d.lqr.graph.graph, lqr_sched, compact=compact, rankdir=RANKDIRS[0],
                         highlight=hl[0] if highlight else None, title=titles[0])
    dual = fg.view.to_dot(d.dual.graph, dual_sched, compact=compact, rankdir=RANKDIRS[1],
                          highlight=hl[1] if highlight else None, title=titles[1])
    return lqr, dual


def _side_by_side(pngs, path: Path) -> float:
    """Two drawings next to each other, or one above the other when side by side is wider than
    :data:`MAX_WIDTH`; shrunk to :data:`MAX_WIDTH` only when even that is too wide. Returns the scale."""
    from PIL import Image

    ims = [Image.open(io.BytesIO(b)).convert("RGB") for b in pngs]
    gap = 30
    across = sum(im.width for im in ims) + gap <= MAX_WIDTH
    if across:
        size = (sum(im.width for im in ims) + gap, max(im.height for im in ims))
    else:
        size = (max(im.width for im in ims), sum(im.height for im in ims) + gap)
    canvas = Image.new("RGB", size, "white")
    at = 0
    for im in ims:
        if across:
            canvas.paste(im, (at, (canvas.height - im.height) // 2))
            at += im.width + gap
        else:
            canvas.paste(im, ((canvas.width - im.width) // 2, at))
            at += im.height + gap
    scale = min(1.0, MAX_WIDTH / canvas.width)
    if scale < 1.0:
        canvas = canvas.resize((MAX_WIDTH, max(1, round(canvas.height * scale))), Image.LANCZOS)
    canvas.save(path)
    return scale


def draw_side_by_side(d: Duality, out_dir, *, compact: int | bool | None = 1, stem: str = "duality_graphs",
                      step: int | None = None) -> dict:
    """Draw the LQR graph and its dual Kalman graph next to each other, with their numbered messages.

    Parameters
    ----------
    d : Duality
    out_dir : str or Path
    compact : int, bool or None
        Passed to :func:`fgraph.view.to_dot` (long chains show their first and last ``compact`` sections;
        with one each the drawings stay under :data:`MAX_WIDTH` pixels at full size).
    stem : str
        File name stem.
    step : int, optional
        LQR step ``t`` whose matched messages are highlighted (default 0: the last backward step, the one
        that gives the first gain; its section and its dual's stay in view in the compact drawing).

    Returns
    -------
    dict of str to Path
        The files written, by kind: ``"lqr_dot"``, ``"dual_dot"``, and where Graphviz runs ``"lqr_svg"``,
        ``"dual_svg"`` and ``"png"`` (the two drawings side by side, or the LQR graph above its dual when
        that is too wide; at most :data:`MAX_WIDTH` pixels wide).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lqr_dot, dual_dot = _dots(d, 0 if step is None else step, compact, _schedules(d))
    files = {"lqr_dot": out / f"{stem}_lqr.dot", "dual_dot": out / f"{stem}_dual.dot"}
    files["lqr_dot"].write_text(lqr_dot)
    files["dual_dot"].write_text(dual_dot)
    if not fg.view.dot_available():
        return files
    svgs = fg.view.render_many([lqr_dot, dual_dot], "svg")
    files["lqr_svg"] = out / f"{stem}_lqr.svg"
    files["dual_svg"] = out / f"{stem}_dual.svg"
    files["lqr_svg"].write_text(svgs[0])
    files["dual_svg"].write_text(svgs[1])
    files["png"] = out / f"{stem}.png"
    _side_by_side(fg.view.render_many([lqr_dot, dual_dot], "png"), files["png"])
    return files


def _matrix_html(name: str, a) -> str:
    text = np.array2string(np.asarray(a), precision=4, suppress_small=True)
    return f"<div class='m'><b>{html.escape(name)}</b><pre>{html.escape(text)}</pre></div>"


_PAGE = """<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>__TITLE__</title>
<style>
html, body { height: 100%; margin: 0; }
body { font-family: Helvetica, Arial, sans-serif; color: #222; display: flex; flex-direction: column; }
header { flex: none; padding: .4em 1em .3em 1em; }
h1 { font-size: 1.15em; margin: 0 0 .3em 0; } p { margin: 0 0 .4em 0; max-width: 75em; }
#bar { display: flex; gap: .45em; align-items: center; flex-wrap: wrap; }
#values { display: flex; gap: 1.5em; flex-wrap: wrap; margin-top: .3em; font-size: .92em; }
.m b { display: block; } pre { margin: 2px 0; }
#stage { flex: 1; min-height: 0; display: flex; gap: .8em; padding: 0 1em 1em 1em; }
.pane { min-width: 0; overflow: auto; border: 1px solid #DDD; background: white; }
.pane svg { display: block; height: auto; }
.legend span { display: inline-block; margin-right: 1em; }
g.message.current path { stroke-width: 4px; } g.message.current text { font-weight: bold; }
g.message.consumed path { stroke: __CONS__; stroke-width: 2.5px; }
g.message.consumed polygon { stroke: __CONS__; fill: __CONS__; } g.message.consumed text { fill: __CONS__; }
g.message.pending path { stroke: __PEND__; stroke-dasharray: 1 3; }
g.message.pending polygon { stroke: __PEND__; fill: __PEND__; } g.message.pending text { fill: __PEND__; }
g.factor.active polygon { fill: __FILL__; stroke-width: 2px; }
g.factor.clamp.active polygon { fill: black; stroke: __FILL__; stroke-width: 3px; }
</style></head><body>
<header>
<h1>__TITLE__</h1>
<p>__INTRO__</p>
<div id="bar"><button id="prev" type="button">&#9664; previous</button>
<button id="next" type="button">next &#9654;</button>
<input id="slider" type="range" min="0" max="__LAST__" value="0" aria-label="step">
<b id="label"></b>
<span style="margin-left:1.5em">zoom</span> <button id="zoom-in" type="button">+</button>
<button id="zoom-out" type="button">&minus;</button> <button id="zoom-fit" type="button">fit</button>
<span class="legend"><span style="color:__FWD__">&#9632; forward</span><span style="color:__BWD__">&#9632;
backward</span><span style="color:__CONS__">&#9632; read by the highlighted message</span><span
style="color:#999">&#9632; not computed yet</span></span></div>
<div id="values"></div>
</header>
<div id="stage">
<div class="pane" id="lqr-pane" style="flex: __WL__ 1 0">__LQR__</div>
<div class="pane" id="dual-pane" style="flex: __WD__ 1 0">__DUAL__</div>
</div>
<script id="step-data" type="application/json">__DATA__</script>
<script>
(function () {
  "use strict";
  var DATA = JSON.parse(document.getElementById("step-data").textContent), k = 0, zoom = 1;
  var el = function (id) { return document.getElementById(id); };
  var panes = [el("lqr-pane"), el("dual-pane")], STATES = ["done", "current", "consumed", "pending"];
  var svgs = panes.map(function (p) { return p.querySelector("svg"); });
  var natural = svgs.map(function (s) { return s.viewBox.baseVal.width; });
  function fitWidth() {  // each drawing as wide as its pane at zoom 1
    svgs.forEach(function (s, i) { s.style.width = (zoom * panes[i].clientWidth - 2) + "px"; });
  }
  // the two drawings' messages, looked up inside their own pane (both number their messages from 1)
  function find(i, id) { return panes[i].querySelector('[id="' + id + '"]'); }
  function colour(i, side) {
    var cons = {};
    side.consumes.forEach(function (c) { cons[c] = true; });
    panes[i].querySelectorAll("g.message").forEach(function (m) {
      var j = Number(m.id.slice(4));
      var st = j === side.index ? "current" : cons[j] ? "consumed" : j < side.index ? "done" : "pending";
      STATES.forEach(function (s) { if (s !== st) m.classList.remove(s); });
      m.classList.add(st);
    });
    panes[i].querySelectorAll("g.factor.active").forEach(function (f) { f.classList.remove("active"); });
    var f = find(i, "factor:" + side.node);
    if (f) f.classList.add("active");
    var cur = find(i, "msg:" + side.index);
    if (cur) {  // the highlighted message to the middle of its pane
      var b = cur.getBoundingClientRect(), c = panes[i].getBoundingClientRect();
      panes[i].scrollTop += (b.top + b.bottom) / 2 - (c.top + c.bottom) / 2;
      panes[i].scrollLeft += (b.left + b.right) / 2 - (c.left + c.right) / 2;
    }
  }
  function show(i) {
    k = Math.max(0, Math.min(DATA.length - 1, i));
    var d = DATA[k];
    colour(0, d.lqr); colour(1, d.dual);
    el("values").innerHTML = d.values;
    el("label").textContent = d.label;
    el("slider").value = String(k);
    document.body.dataset.step = String(d.t);
  }
  function rezoom(f) { zoom = f === 0 ? 1 : Math.max(0.5, Math.min(4, zoom * f)); fitWidth(); show(k); }
  el("prev").onclick = function () { show(k - 1); };
  el("next").onclick = function () { show(k + 1); };
  el("slider").oninput = function (e) { show(Number(e.target.value)); };
  el("zoom-in").onclick = function () { rezoom(1.25); };
  el("zoom-out").onclick = function () { rezoom(0.8); };
  el("zoom-fit").onclick = function () { rezoom(0); };
  document.addEventListener("keydown", function (e) {
    if (e.key === "ArrowRight") show(k + 1); else if (e.key === "ArrowLeft") show(k - 1);
    else if (e.key === "+") rezoom(1.25); else if (e.key === "-") rezoom(0.8); else if (e.key === "0") rezoom(0);
  });
  window.addEventListener("resize", function () { fitWidth(); show(k); });
  fitWidth();
  show(0);
  document.body.dataset.ready = "true";
})();
</script></body></html>
"""

_SVG_SIZE = re.compile(r'<svg width="([\d.]+)pt" height="([\d.]+)pt"')


def _inline(svg: str) -> tuple:
    """The ``<svg>`` element of a Graphviz SVG without its prolog, and its width in points."""
    svg = svg[svg.index("<svg"):].strip()
    m = _SVG_SIZE.match(svg)
    return svg, float(m.group(1)) if m else 1.0


def save_paired_steps(d: Duality, path, *, compact: int | bool | None = False) -> Path:
    """An HTML page stepping through the two recursions side by side (see the module docstring).

    The page holds one drawing of each graph with its numbered messages; a script colours, at each step,
    the LQR graph's value message on ``x_t`` and the dual filter's forward message on ``xp[T-t]`` as
    the current messages (``class="current"`` on their ``g id="msg:<k>"`` elements, the messages they
    read ``consumed``, later ones ``pending``), scrolls each into the middle of its pane and prints both
    matrices, both gains and their differences (``id="values"``). Buttons ``prev``, ``next``, a
    ``slider``, ``zoom-in``, ``zoom-out`` and ``zoom-fit``; the arrow keys step.

    Parameters
    ----------
    d : Duality
        Best with a short horizon (every step of both graphs is drawn unless ``compact``).
    path : str or Path
    compact : int, bool or None
        Passed to :func:`fgraph.view.to_dot` (steps whose messages are elided are still listed).

    Returns
    -------
    Path
    """
    T = d.problem.horizon
    schedules = _schedules(d)
    lqr_dot, dual_dot = _dots(d, None, compact, schedules, highlight=False)
    (lqr_svg, wl), (dual_svg, wd) = (_inline(x) for x in fg.view.render_many([lqr_dot, dual_dot], "svg"))
    data = []
    for t in range(T - 1, -1, -1):
        k_lqr, k_dual = matched_messages(d, t, schedules)
        sides = []
        for sched, k in zip(schedules, (k_lqr, k_dual)):
            sides.append({"index": k, "node": sched.entries[k - 1].node,
                          "consumes": [j + 1 for j in sched.consumes(k - 1)]})
        vals = (_matrix_html(f"LQR message {k_lqr}: precision / alpha = P_{t}", d.P[t])
                + _matrix_html(f"dual message {k_dual}: covariance Pi_{T - t}", d.P_dual[t])
                + _matrix_html("max |difference|", np.abs(d.P[t] - d.P_dual[t]).max())
                + _matrix_html(f"LQR gain K_{t}", d.K[t])
                + _matrix_html(f"-L_{T - 1 - t}' A_{t} (dual Kalman gain)", d.K_dual[t]))
        data.append({"t": t, "label": f"LQR step t = {t}  |  dual step k = {T - t}", "values": vals,
                     "lqr": sides[0], "dual": sides[1]})
    intro = ("Left: the LQR graph, time running down; the highlighted backward message on x_t carries the value "
             "function, precision alpha P_t. Right: the dual Kalman filter, time reversed (running up), so that "
             "xd_{T-t} is level with x_t; its highlighted forward message on xp[T-t], the predicted density "
             "of xd_{T-t}, has the covariance Pi_{T-t}. The Riccati recursion and the filter's covariance "
             "recursion are the same: the two "
             "matrices above the drawings agree at every step, and so do the LQR gain and minus the transposed "
             "Kalman gain times A. Step with the buttons, the slider or the arrow keys.")
    fill = {"__TITLE__": "LQR backward pass beside the dual Kalman filter", "__INTRO__": html.escape(intro),
            "__LAST__": str(T - 1), "__LQR__": lqr_svg, "__DUAL__": dual_svg, "__WL__": f"{wl:g}",
            "__WD__": f"{wd:g}", "__DATA__": json.dumps(data).replace("</", "<\\/"),
            "__CONS__": fg.view.CONSUMED_COLOR, "__PEND__": fg.view.PENDING_COLOR,
            "__FILL__": fg.view.CURRENT_FILL, "__FWD__": fg.view.FORWARD_COLOR, "__BWD__": fg.view.BACKWARD_COLOR}
    page = re.sub("__[A-Z]+__", lambda m: fill.get(m.group(0), m.group(0)), _PAGE)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page, encoding="utf-8")
    return path
