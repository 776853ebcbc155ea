"""Pictures of the estimation-control duality: the two graphs side by side with their numbered messages, and a
paired step-through of the two recursions.

:func:`draw_side_by_side` draws the LQR graph and its dual Kalman graph (time reversed, so that the dual
state ``xd_k`` sits under ``x_{T-k}``) with their schedules, the matched pair of one step highlighted.
:func:`save_paired_steps` writes an HTML page that steps through the LQR backward pass, ``t = T-1`` down to
``0``: at each step the backward message on ``x_t`` (precision ``alpha P_t``) beside the dual filter's
forward message on ``xd_{T-t}`` (covariance ``Pi_{T-t}``), both drawings highlighting their message and the
two matrices printed under them.
"""

from __future__ import annotations

import html
import io
import json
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
    on ``x_t``, :attr:`i2c.lqr.LQRGraph.value`) and of the dual filter's forward message on ``xd_{T-t}`` in
    the two schedules."""
    lqr_sched, dual_sched = _schedules(d) if schedules is None else schedules
    T = d.problem.horizon
    value = tuple(d.lqr.graph.value[t])
    k_lqr = next((e.index for e in lqr_sched.entries if (e.node, e.interface) == value), None)
    k_dual = next((e.index for e in dual_sched.entries
                   if e.edge == d.dual.x[T - t] and e.direction == "forward"), None)
    if k_lqr is None or k_dual is None:
        raise fg.ScheduleError(f"step {t}: the matched messages are not in the schedules")
    return k_lqr, k_dual


def _dots(d: Duality, t: int | None, compact, schedules):
    lqr_sched, dual_sched = schedules
    hl = matched_messages(d, t, schedules) if t is not None else (None, None)
    T = d.problem.horizon
    what = "" if t is None else f" (highlighted: step t = {t})"
    lqr = fg.view.to_dot(d.lqr.graph.graph, lqr_sched, compact=compact, highlight=hl[0],
                         title=f"LQR: the backward messages are the Riccati recursion{what}")
    dual = fg.view.to_dot(d.dual.graph, dual_sched, compact=compact, rankdir="RL", highlight=hl[1],
                          title="dual Kalman filter, time reversed: its forward messages" +
                                ("" if t is None else f" (highlighted: dual step {T - t})"))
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
<html><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: Helvetica, Arial, sans-serif; margin: 12px; }}
.row {{ display: flex; gap: 16px; align-items: flex-start; }}
.pane {{ flex: 1; min-width: 0; border: 1px solid #ddd; padding: 6px; }}
.pane svg {{ width: 100%; height: auto; }}
.frame {{ display: none; }} .frame.on {{ display: block; }}
.m {{ display: inline-block; margin-right: 24px; }} pre {{ margin: 2px 0; }}
#bar {{ position: sticky; top: 0; background: white; padding: 6px 0; z-index: 2; }}
</style></head><body>
<h2>{title}</h2>
<p>{intro}</p>
<div id="bar"><button id="prev">&larr; previous</button> <button id="next">next &rarr;</button>
<input id="slider" type="range" min="0" max="{last}" value="0"> <span id="label"></span></div>
{frames}
<script>
const frames = document.querySelectorAll('.frame'); const labels = {labels};
let k = 0;
function show(i) {{ k = Math.max(0, Math.min(frames.length - 1, i));
  frames.forEach((f, j) => f.classList.toggle('on', j === k));
  document.getElementById('slider').value = k; document.getElementById('label').textContent = labels[k]; }}
document.getElementById('prev').onclick = () => show(k - 1);
document.getElementById('next').onclick = () => show(k + 1);
document.getElementById('slider').oninput = (e) => show(+e.target.value);
document.addEventListener('keydown', (e) => {{ if (e.key === 'ArrowRight') show(k + 1); if (e.key === 'ArrowLeft') show(k - 1); }});
show(0);
</script></body></html>
"""


def save_paired_steps(d: Duality, path, *, compact: int | bool | None = False) -> Path:
    """An HTML page stepping through the two recursions side by side (see the module docstring).

    Parameters
    ----------
    d : Duality
        Best with a short horizon (every step is two drawings).
    path : str or Path
    compact : int, bool or None
        Passed to :func:`fgraph.view.to_dot`.

    Returns
    -------
    Path
    """
    T = d.problem.horizon
    schedules = _schedules(d)
    dots, labels = [], []
    steps = list(range(T - 1, -1, -1))
    for t in steps:
        dots += list(_dots(d, t, compact, schedules))
        labels.append(f"LQR step t = {t}  |  dual step k = {T - t}")
    svgs = fg.view.render_many(dots, "svg")
    frames = []
    for i, t in enumerate(steps):
        k_lqr, k_dual = matched_messages(d, t, schedules)
        prec = d.P[t]  # the backward message's precision on x_t over alpha (read by solve_lqr)
        vals = (_matrix_html(f"LQR message {k_lqr}: precision / alpha = P_{t}", prec)
                + _matrix_html(f"dual message {k_dual}: covariance Pi_{T - t}", d.P_dual[t])
                + f"<div class='m'><b>max |difference|</b><pre>{np.abs(prec - d.P_dual[t]).max():.2e}</pre></div>")
        frames.append(f"<div class='frame'><div class='row'><div class='pane'>{svgs[2 * i]}</div>"
                      f"<div class='pane'>{svgs[2 * i + 1]}</div></div><div>{vals}</div></div>")
    intro = ("Left: the LQR graph; its backward message on x_t (highlighted) carries the value function, "
             "precision alpha P_t. Right: the dual Kalman filter, time reversed; its forward message on xd_{T-t} "
             "(highlighted) has the predicted covariance Pi_{T-t}. The Riccati recursion and the filter's "
             "covariance recursion are the same; the two matrices under the drawings agree at every step.")
    page = _PAGE.format(title="LQR backward pass beside the dual Kalman filter", intro=html.escape(intro),
                        last=len(steps) - 1, frames="\n".join(frames), labels=json.dumps(labels))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page, encoding="utf-8")
    return path

