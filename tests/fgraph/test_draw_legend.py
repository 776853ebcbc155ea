"""Drawings that explain themselves: the legend of every drawing, distinct glyphs, tooltips, no false chains.

Each claim is read from the SVG that Graphviz produced (parsed back), not from the DOT text alone.
"""

from __future__ import annotations

import numpy as np
import pytest

import fgraph as fg
from fgraph import view
from tests.fgraph.test_draw import GRAPHS, SVG, classes, fusion, loopy, needs_dot, parse, text_of, walk_chain


def _legend(svg: str) -> str:
    _, groups = parse(svg)
    assert "legend" in groups and "legend-table" in groups, "no legend group in the SVG"
    return " ".join(t for t in text_of(groups["legend-table"]) if t)


def _grid() -> tuple:
    g = fg.Graph("grid")
    pos = {}
    for i in range(2):
        for j in range(2):
            g.source(f"v{i}{j}", [0.0], [[1.0]], name=f"p{i}{j}")
            pos[f"p{i}{j}"] = (2.0 * j, -2.0 * i)
    g.subtraction("d0", "v00", "v01", name="m0")
    g.observe("d0", [0.0], [[1.0]], name="o0")
    return g, pos


@needs_dot
@pytest.mark.parametrize("name", sorted(GRAPHS) + ["loopy", "grid", "highlight", "forms", "chain"])
def test_every_drawing_has_a_legend_group_with_its_glyphs(name):
    if name in GRAPHS:
        g = GRAPHS[name]()
        svg = view.to_svg(g, fg.schedule(g))
    elif name == "loopy":
        svg = view.to_svg(loopy())
    elif name == "grid":
        g, pos = _grid()
        svg = view.to_svg(g, positions=pos)
    elif name == "highlight":
        g = fusion()
        svg = view.to_svg(g, fg.schedule(g), highlight=3)
    elif name == "forms":
        g = fusion()
        svg = view.to_svg(g, fg.schedule(g), show_forms=True)
    else:
        chain = walk_chain(np.zeros((3, 1)))
        svg = view.to_svg(chain, fg.schedule(chain))
    legend = _legend(svg)
    assert "legend" in legend and "variable x of dimension n" in legend
    if name == "highlight":
        assert "the current message" in legend and "computed from" in legend and "not computed yet" in legend
    if name == "forms":
        assert "mean and covariance" in legend and "converted" in legend
    if name in ("fusion", "forms", "highlight"):
        assert "copy 2 of x" in legend  # the split edges x#2, x#3 of the automatic = node
    if name != "loopy" and name != "grid":
        assert "forward message" in legend


@needs_dot
def test_a_clamp_and_a_noisy_observation_have_different_glyphs():
    _, groups = parse(view.to_svg(fusion()))
    clamp, noisy = groups["factor:camera"], groups["factor:gps"]
    assert "clamp" in classes(clamp) and "observation" in classes(noisy)

    def fill(el):
        return next(el.iter(f"{SVG}polygon")).get("fill").lower()

    assert fill(clamp) in ("black", "#000000") and fill(noisy) in ("white", "#ffffff")
    legend = _legend(view.to_svg(fusion()))
    assert "\u25a0 clamp: the variable fixed exactly" in legend
    assert "\u25a1 observation with noise" in legend


@needs_dot
def test_tooltips_say_what_a_node_means():
    g = fg.Graph("blocks")
    g.source("x", [0.0, 0.0], np.eye(2), name="prior")
    g.measurement([[1.0, 0.0]], out="xm", in_="x", branch="yb", name="meas", label="C=B'")
    g.observe("yb", [1.0], [[0.5]], name="y")
    g.vague("u", 1, name="flat")
    g.stack("s", "xm", "u", name="st")
    g.matmul([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1]], "x1", "s", name="AB", label="[A B]")
    g.observe("x1", [1.0, 0.0], 0.1 * np.eye(2), name="goal")
    g.clamp("u", [0.5], name="pin")
    _, groups = parse(view.to_svg(g, fg.schedule(g)))

    def tip(name):
        return next(a for a in groups[f"factor:{name}"].iter(f"{SVG}a")).get(
            "{http://www.w3.org/1999/xlink}title")

    assert "out = in and branch = C=B' in" in tip("meas")
    assert "out = [A B] in ([A B] is 2x3)" in tip("AB")
    assert "out = [in1; in2]" in tip("st")
    assert "vague prior" in tip("flat") and "clamp" in tip("pin") and "Gaussian noise" in tip("y")
    legend = _legend(view.to_svg(g, fg.schedule(g)))
    assert "=|C measurement block" in legend and "[;] stack" in legend
    assert "[A B] matrix M: out = M in; [A B] is A and B side by side" in legend
    assert "tooltip" in legend


def test_numbered_nodes_of_a_regression_get_no_section_box():
    g = fg.Graph("regression")
    g.source("w", [0.0, 0.0], np.eye(2), name="prior")
    for i in range(4):
        g.matmul([[1.0, float(i)]], f"z{i}", "w", name=f"x{i}", label=f"x{i}")
        g.observe(f"z{i}", [float(i)], [[0.1]], name=f"y{i}")
    assert view.find_sections(g) == {}
    text = view.to_dot(g, fg.schedule(g))
    assert "section:" not in text and "cluster_section" not in text


@needs_dot
def test_a_split_edge_says_which_copy_it_is():
    _, groups = parse(view.to_svg(fusion()))
    tips = {a.get("{http://www.w3.org/1999/xlink}title") for a in groups["edge:x#2"].iter(f"{SVG}a")}
    assert "edge x#2: copy 2 of variable x at its automatic = node, dimension 2" in tips


@needs_dot
@pytest.mark.parametrize("name,fill", [("gps", view.CURRENT_FILL), ("camera", "black")])
def test_an_active_observation_keeps_the_glyph_of_its_kind(name, fill):
    # the node that computes the highlighted message is filled; a noisy observation must not turn black
    g = fusion()
    s = fg.schedule(g)
    k = next(e.index for e in s.entries if e.node == name)
    _, groups = parse(view.to_svg(g, s, highlight=k))
    el = groups[f"factor:{name}"]
    assert "active" in classes(el)
    got = next(el.iter(f"{SVG}polygon")).get("fill").lower()
    assert got == fill.lower() or (fill == "black" and got == "#000000")


@pytest.mark.browser
@needs_dot
def test_the_step_through_page_keeps_a_clamp_black_and_fills_a_noisy_observation(browser, tmp_path):
    from tests.fgraph.test_animate import _ready

    g = fusion()
    s = fg.schedule(g)
    _ready(browser, view.save_html(g, s, tmp_path / "fusion.html"))
    fills = {}
    for name in ("camera", "gps"):
        k = next(e.index for e in s.entries if e.node == name)
        fills[name] = browser.execute_script("""
            var s = document.getElementById("slider"); s.value = String(arguments[0]);
            s.dispatchEvent(new Event("input"));
            var f = document.getElementById("factor:" + arguments[1]);
            return [f.classList.contains("active"), getComputedStyle(f.querySelector("polygon")).fill];""",
                                             k, name)
    assert fills["camera"] == [True, "rgb(0, 0, 0)"]
    assert fills["gps"][0] and fills["gps"][1] not in ("rgb(0, 0, 0)", "rgb(255, 255, 255)")
