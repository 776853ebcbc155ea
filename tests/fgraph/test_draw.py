"""Drawings: DOT text (pure) and real SVG from Graphviz, parsed back.

The SVG checks read what ``dot`` actually produced: every factor and every variable appears, there is one
numbered arrow per scheduled message, arrows carry the colour of their direction and start at the node that
computes the message.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import fgraph as fg
from fgraph import view
from fgraph.__main__ import random_walk

SVG = "{http://www.w3.org/2000/svg}"
needs_dot = pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz dot is not installed")


# --------------------------------------------------------------------------- graphs used here and in test_animate
def kalman_chain(T: int = 3, *, blocks: bool = True, seed: int = 0) -> fg.Graph:
    """A 2-D constant-velocity Kalman chain of ``T`` sections observed in position.

    With ``blocks`` each section uses the measurement block; otherwise an explicit equality node, a
    matrix ``C`` and the observation.
    """
    rng = np.random.default_rng(seed)
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    C = np.array([[1.0, 0.0]])
    g = fg.Graph("kalman")
    g.source("x0", [0.0, 1.0], np.eye(2), name="prior")
    for t in range(T):
        y = [float(t) + rng.normal(0.0, 0.5)]
        if blocks:
            g.measurement(C, out=f"xm{t}", in_=f"x{t}", branch=f"yb{t}", name=f"meas{t}")
        else:
            g.equality(f"x{t}", f"xm{t}", f"xc{t}", name=f"eq{t}")
            g.matmul(C, f"yb{t}", f"xc{t}", name=f"C{t}", label="C")
        g.observe(f"yb{t}", y, [[0.5]], name=f"y{t}")
        if t + 1 < T:
            g.matmul(A, f"xa{t}", f"xm{t}", name=f"A{t}", label="A")
            g.source(f"w{t}", [0.0, 0.0], 0.1 * np.eye(2), name=f"w{t}")
            g.addition(f"x{t + 1}", f"xa{t}", f"w{t}", name=f"plus{t}")
    return g


def fusion() -> fg.Graph:
    """One 2-D state seen by three sensors: automatic equality nodes, a subtraction and a clamp."""
    g = fg.Graph("fusion")
    g.source("x", [0.0, 0.0], 4.0 * np.eye(2), name="prior")
    g.observe("x", [1.0, 0.5], 0.2 * np.eye(2), name="gps")
    g.matmul([[1.0, 0.0]], "rx", "x", name="R", label="H")
    g.observe("rx", [0.9], [[0.1]], name="radar")
    g.subtraction("d", "x", "bias", name="minus")
    g.source("bias", [0.1, 0.1], 0.01 * np.eye(2), name="biasprior")
    g.clamp("d", [0.95, 0.45], name="camera")
    return g


class Noisy(fg.Composite):
    """out = in + w, w ~ N(0, Q) (a composite without shortcut rules)."""

    interfaces, outputs, kind, label = ("out", "in"), ("out",), "noisy", "+w"

    def __init__(self, Q):
        super().__init__()
        self.Q = np.atleast_2d(np.asarray(Q, dtype=float))

    def build(self, g):
        g.source("w", np.zeros(len(self.Q)), self.Q, name="noise")
        g.addition("out", "in", "w", name="plus")


def composites() -> fg.Graph:
    """Stack, input block, measurement block and a user composite in one tree."""
    g = fg.Graph("composites")
    g.source("x", [0.0], [[1.0]], name="px")
    g.source("u", [0.5], [[2.0]], name="pu")
    g.add(Noisy(0.3), "xn", "x", name="noisy")
    g.input_block([[2.0]], "x1", "xn", "u", name="inp")
    g.measurement([[1.0]], "x2", "x1", "yb", name="meas")
    g.observe("yb", [1.0], [[0.5]], name="y")
    g.source("v", [0.0], [[1.0]], name="pv")
    g.stack("s", "x2", "v", name="st")
    g.observe("s", [1.0, 0.0], np.eye(2), name="ys")
    return g


def loopy() -> fg.Graph:
    """A graph with a cycle (drawn without a schedule)."""
    g = fg.Graph("loop")
    g.source("a", [0.0], [[1.0]], name="pa")
    g.equality("a", "a1", "a2", name="eqa")
    g.matmul([[2.0]], "b1", "a1", name="M1", label="M")
    g.matmul([[3.0]], "b2", "a2", name="M2", label="N2")
    g.equality("b1", "b2", "b", name="eqb")
    g.observe("b", [1.0], [[1.0]], name="yb")
    return g


def _walk():
    return random_walk(5)[0]


GRAPHS = {"walk": _walk, "kalman": kalman_chain, "kalman_plain": lambda: kalman_chain(blocks=False),
          "fusion": fusion, "composites": composites}


# --------------------------------------------------------------------------- SVG parsing
def parse(svg: str):
    root = ET.fromstring(svg)
    groups = {}
    for el in root.iter(f"{SVG}g"):
        if el.get("id"):
            groups[el.get("id")] = el
    return root, groups


def classes(el) -> set:
    return set((el.get("class") or "").split())


def stroke(el) -> str:
    path = next(el.iter(f"{SVG}path"))  # Graphviz nests shapes with a tooltip in <g><a>
    return path.get("stroke").lower()


def text_of(el) -> list:
    return [t.text for t in el.iter(f"{SVG}text")]


def messages(groups) -> dict:
    return {k: v for k, v in groups.items() if k.startswith("msg:")}


# --------------------------------------------------------------------------- tests
def test_to_dot_is_pure(monkeypatch):
    def boom(*a, **k):  # pragma: no cover - must not be called
        raise AssertionError("to_dot ran a program")

    monkeypatch.setattr(subprocess, "run", boom)
    monkeypatch.setattr(subprocess, "Popen", boom)
    monkeypatch.setattr(shutil, "which", lambda *a, **k: None)
    g = kalman_chain()
    s = fg.schedule(g)
    text = view.to_dot(g, s, show_forms=True, show_rules=True)
    assert text.startswith('digraph "kalman" {') and text.rstrip().endswith("}")
    assert text.count('class="message ') == len(s)
    with pytest.raises(view.GraphvizNotFoundError, match="dot.*not found"):
        view.render(g, s)
    assert isinstance(view.GraphvizNotFoundError("x"), fg.FGraphError)


@needs_dot
@pytest.mark.parametrize("name", sorted(GRAPHS))
def test_svg_shows_every_factor_variable_and_message(name):
    g = GRAPHS[name]()
    s = fg.schedule(g)
    _, groups = parse(view.to_svg(g, s))
    factors = {k[len("factor:"):] for k in groups if k.startswith("factor:")}
    edges = {k[len("edge:"):] for k in groups if k.startswith("edge:")}
    assert factors == set(g.nodes)
    assert edges == set(g.edges)
    msgs = messages(groups)
    assert len(msgs) == len(s)
    assert sorted(int(k[4:]) for k in msgs) == list(range(1, len(s) + 1))
    for e in s.entries:
        el = msgs[f"msg:{e.index}"]
        assert e.direction in classes(el) and "message" in classes(el)
        want = view.FORWARD_COLOR if e.direction == "forward" else view.BACKWARD_COLOR
        assert stroke(el) == want.lower()
        assert text_of(el)[0] == str(e.index)
        # the arrowhead points at the node that receives the message: it is nearer to it than to the node
        # that computes it (the arrow is drawn along its edge, "tail->head" in the DOT title either way)
        other = g.other_end(e.node, e.interface)
        if other is not None:
            head = np.array([[float(v) for v in p.split(",")]
                             for p in next(el.iter(f"{SVG}polygon")).get("points").split()]).mean(axis=0)
            at = {n: np.array([[float(v) for v in p.split(",")] for p in
                               next(groups[f"factor:{n}"].iter(f"{SVG}polygon")).get("points").split()]).mean(axis=0)
                  for n in (e.node, other[0])}
            assert np.linalg.norm(head - at[other[0]]) < np.linalg.norm(head - at[e.node]), e


@needs_dot
def test_edge_labels_name_and_dimension_and_symbols():
    g = fusion()
    _, groups = parse(view.to_svg(g))
    assert text_of(groups["edge:rx"]) == ["rx (1)"]
    assert text_of(groups["edge:x"]) == ["x (2)"]
    assert text_of(groups["factor:R"]) == ["H"]
    assert text_of(groups["factor:minus"]) == ["\u2212"]
    assert text_of(groups["factor:prior"]) == ["N"]
    assert text_of(groups["factor:x.="]) == ["="]
    for obs, fill in (("gps", "white"), ("radar", "white"), ("camera", "black")):  # hollow: noise; filled: exact
        poly = next(groups[f"factor:{obs}"].iter(f"{SVG}polygon"))
        assert poly.get("fill") == fill
    assert "clamp" in classes(groups["factor:camera"]) and "observation" in classes(groups["factor:gps"])
    assert "equality" in classes(groups["factor:x.="])


def test_half_edges_end_at_invisible_terminals():
    g = kalman_chain()
    text = view.to_dot(g)
    assert re.search(r'"f:meas2" -> "t:xm2" \[id="edge:xm2"', text)
    assert re.search(r'"t:xm2" \[shape="point", style="invis"', text)
    assert sum(1 for e in g.edges.values() if e.is_half) == text.count('shape="point", style="invis"')


def test_collapsed_and_expanded_composites():
    g = kalman_chain()
    s = fg.schedule(g)
    collapsed = view.to_dot(g, s)
    assert 'id="factor:meas0"' in collapsed and "composite:meas0" not in collapsed
    assert "peripheries=2" in collapsed
    expanded = view.to_dot(g, s, collapse=False)
    for t in range(3):
        assert f'id="composite:meas{t}"' in expanded
        assert f'id="factor:meas{t}/eq"' in expanded and f'id="factor:meas{t}/C"' in expanded
        assert f'id="edge:meas{t}/c_in"' in expanded
        assert f'id="factor:meas{t}"' not in expanded
    # outer edges and messages attach to the inside nodes on the terminals
    assert re.search(r'"f:meas0/eq" -> "f:A0" \[id="edge:xm0"', expanded)
    k = s.index("meas0", "out") + 1
    assert re.search(rf'"f:meas0/eq" -> "f:A0" \[id="msg:{k}"', expanded)
    some = view.to_dot(g, s, collapse={"meas1"})
    assert 'id="factor:meas1"' in some and 'id="composite:meas0"' in some and 'id="composite:meas2"' in some
    assert 'id="composite:meas1"' not in some
    assert expanded.count('class="message ') == len(s)


@needs_dot
def test_expanded_composites_render_every_inside_factor():
    g = composites()
    s = fg.schedule(g)
    _, groups = parse(view.to_svg(g, s, collapse=False))
    flat = g.flatten()
    factors = {k[len("factor:"):] for k in groups if k.startswith("factor:")}
    assert factors == set(flat.nodes)
    clusters = {k[len("composite:"):] for k in groups if k.startswith("composite:")}
    assert clusters == {"noisy", "inp", "meas", "st"}
    assert len(messages(groups)) == len(s)


@needs_dot
def test_schedule_on_the_flattened_graph():
    g = kalman_chain()
    s = fg.schedule(g, expand=True)
    assert s.graph is not g
    _, groups = parse(view.to_svg(g, s))
    factors = {k[len("factor:"):] for k in groups if k.startswith("factor:")}
    assert factors == set(s.graph.nodes)
    assert {"composite:meas0", "composite:meas1", "composite:meas2"} <= set(groups)
    assert len(messages(groups)) == len(s)


def test_compact_view_of_a_long_chain():
    g, _ = random_walk(40)
    s = fg.schedule(g)
    sec = view.find_sections(g)
    assert sorted(set(sec.values())) == list(range(40))
    text = view.to_dot(g, s)  # 40 sections > 30: compact by default
    assert 'id="ellipsis"' in text and "sections 3\u201336" in text
    shown = set(re.findall(r'id="factor:([^"]+)"', text))
    kept = {n for n in g.nodes if sec.get(n) is None or sec[n] in (0, 1, 2, 37, 38, 39)}
    assert shown == kept
    # the chain enters and leaves the ellipsis
    assert re.search(r'"f:plus2" -> "ellipsis" \[id="edge:x3"', text)
    assert re.search(r'"ellipsis" -> "f:x37.=" \[id="edge:x37"', text)
    full = view.to_dot(g, s, compact=False)
    assert "ellipsis" not in full and full.count('class="message ') == len(s)
    two = view.to_dot(g, s, compact=2)
    assert "sections 2\u201337" in two
    assert view.to_dot(random_walk(20)[0], compact=None).count("ellipsis") == 0
    with pytest.raises(fg.ParameterError, match="compact"):
        view.to_dot(g, compact=0)


def test_sections_only_for_chains():
    assert view.find_sections(fusion()) == {}
    g = fg.Graph("skip")
    g.source("a0", [0.0], [[1.0]], name="s0")
    g.matmul([[1.0]], "a1", "a0", name="m1")
    g.matmul([[1.0]], "a2", "a1", name="m5")  # joins section 1 to section 5 over 2: not a chain
    g.matmul([[1.0]], "a3", "a2", name="m2")
    assert view.find_sections(g) == {}
    text = view.to_dot(kalman_chain(), sections=False)
    assert "section:" not in text and "group=" not in text
    text = view.to_dot(kalman_chain())
    assert all(f'id="section:{t}"' in text for t in range(3))


@needs_dot
def test_forms_rules_and_values_in_labels():
    g = kalman_chain()
    s = fg.schedule(g, backward="dual")
    post = fg.run(g, s)
    _, groups = parse(view.to_svg(g, s, show_forms=True, show_rules=True))
    for e in s.entries:
        lines = text_of(groups[f"msg:{e.index}"])
        assert lines[0] == str(e.index)
        assert lines[1].startswith(e.form)
        assert lines[2] == e.rule
    assert any(e.form == "dual" for e in s.entries)
    _, groups = parse(view.to_svg(g, s, values={1: "first", "x1": "edge note"}))
    assert text_of(groups["msg:1"]) == ["1", "first"]
    assert text_of(groups["edge:x1"]) == ["x1 (2)", "edge note"]
    text = view.to_dot(g, s, values=post)
    m = post.message("prior", "out").mean
    assert f"({m[0]:.4g}, {m[1]:.4g})" in text
    with pytest.raises(fg.ParameterError, match="values"):
        view.to_dot(g, s, values=[1, 2])


def test_highlight_states():
    g = kalman_chain()
    s = fg.schedule(g)
    for k in (1, 9, len(s)):
        text = view.to_dot(g, s, highlight=k)
        st = dict(re.findall(r'id="msg:(\d+)", class="message \w+ (\w+)"', text))
        assert len(st) == len(s)
        cons = {j + 1 for j in s.consumes(k - 1)}
        for i, state in st.items():
            i = int(i)
            want = "current" if i == k else "consumed" if i in cons else "done" if i < k else "pending"
            assert state == want, (k, i)
        node = s.entries[k - 1].node
        assert re.search(rf'"f:{re.escape(node)}" \[[^]]*class="[^"]*active', text)
    assert any(s.consumes(8))  # the middle step does read earlier messages
    text = view.to_dot(g, s, highlight=["A1", "x1"])
    assert re.search(r'id="factor:A1", class="factor matmul matrix highlight"', text)
    assert re.search(r'id="edge:x1", class="variable highlight"', text)
    with pytest.raises(fg.ParameterError, match="messages 1 to"):
        view.to_dot(g, s, highlight=len(s) + 1)
    with pytest.raises(fg.ParameterError, match="needs the schedule"):
        view.to_dot(g, highlight=1)


@needs_dot
def test_highlight_keeps_the_layout():
    g = kalman_chain()
    s = fg.schedule(g)
    first, last = view.render_many([view.to_dot(g, s, highlight=1), view.to_dot(g, s, highlight=len(s))])

    def geometry(svg):
        _, groups = parse(svg)
        return {k: [p.get("points") for p in v.iter(f"{SVG}polygon")] + [p.get("d") for p in v.iter(f"{SVG}path")]
                for k, v in groups.items() if k.startswith(("factor:", "edge:", "msg:"))}

    assert geometry(first) == geometry(last)


def test_bad_input_is_a_clear_error():
    g = kalman_chain()
    s = fg.schedule(g)
    other = kalman_chain(2)
    with pytest.raises(fg.ScheduleError, match="derived for graph"):
        view.to_dot(other, s)
    with pytest.raises(fg.ParameterError, match="rankdir"):
        view.to_dot(g, rankdir="sideways")
    with pytest.raises(fg.ParameterError, match="collapse"):
        view.to_dot(g, collapse="meas0")
    with pytest.raises(fg.ParameterError, match="format"):
        view.render(g, format="jpeg")
    g.observe("xm2", [1.0, 1.0], np.eye(2), name="late")
    with pytest.raises(fg.ScheduleError, match="changed"):
        view.to_dot(g, s)


@needs_dot
def test_render_formats_and_files(tmp_path):
    g = fusion()
    png = view.render(g, format="png")
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    pdf = view.render(g, format="pdf", path=tmp_path / "sub" / "g.pdf")
    assert pdf[:5] == b"%PDF-" and (tmp_path / "sub" / "g.pdf").read_bytes() == pdf
    svg = view.render(g, fg.schedule(g), path=tmp_path / "g.svg")
    assert isinstance(svg, str) and (tmp_path / "g.svg").read_text() == svg
    many = view.render_many([view.to_dot(g), view.to_dot(kalman_chain())], "png")
    assert len(many) == 2 and all(p[:4] == b"\x89PNG" for p in many)
    assert len(view.render_many([view.to_dot(g)] * 3, "svg")) == 3
    with pytest.raises(view.GraphvizError, match="exited"):
        view.draw._run_dot("digraph { a -> }", "svg", "dot")


@needs_dot
def test_loopy_and_rankdir():
    g = loopy()
    assert g.has_cycle
    _, groups = parse(view.to_svg(g, rankdir="TB"))
    assert {k[7:] for k in groups if k.startswith("factor:")} == set(g.nodes)
    assert {k[5:] for k in groups if k.startswith("edge:")} == set(g.edges)


@needs_dot
def test_notebook_display():
    g = kalman_chain(2)
    s = fg.schedule(g)
    svg = g._repr_svg_()
    assert "factor:meas0" in svg and "msg:" not in svg
    _, groups = parse(s._repr_svg_())
    assert len(messages(groups)) == len(s)


class Outer(fg.Composite):
    """A composite with a composite inside: out = m + w, m = in, y = in (through a measurement block)."""

    interfaces, outputs, kind, label = ("out", "in", "y"), ("out", "y"), "outer", "O"

    def build(self, g):
        g.measurement([[1.0]], "m", "in", "y", name="mb")
        g.source("w", [0.0], [[1.0]], name="noise")
        g.addition("out", "m", "w", name="plus")


def test_nested_composites_and_awkward_names():
    g = fg.Graph('nest "quoted" \\ name')
    g.source("x0", [0.0], [[1.0]], name='pr"ior')
    g.add(Outer(), "x1", "x0", "yb", name="o1")
    g.observe("yb", [1.0], [[1.0]], name="y")
    s = fg.schedule(g)
    cases = {True: {"o1"}, False: {"o1/mb/eq", "o1/mb/C", "o1/noise", "o1/plus"},
             frozenset({"o1/mb"}): {"o1/mb", "o1/noise", "o1/plus"}}
    for collapse, inside in cases.items():
        text = view.to_dot(g, s, collapse=collapse)
        factors = set(re.findall(r'id="factor:((?:[^"\\]|\\.)*)"', text))
        assert factors == inside | {'pr\\"ior', "y"}
        assert text.count('class="message ') == len(s)
    if shutil.which("dot"):
        _, groups = parse(view.to_svg(g, s, collapse=False))
        assert {'factor:pr"ior', "composite:o1", "composite:o1/mb"} <= set(groups)


def test_a_plain_message_order_is_drawn_like_a_schedule():
    g = loopy()
    # eqa joins a (x1), a1 (x2), a2 (x3); eqb joins b1 (x1), b2 (x2), b (x3)
    order = [("pa", "out"), ("eqa", "x2"), ("M1", "out"), ("eqb", "x3"), ("yb", "in"), ("eqb", "x1"),
             ("M1", "in"), ("eqa", "x1"), ("eqa", "x2")]
    text = view.to_dot(g, order, show_forms=True, show_rules=True)
    labels = re.findall(r'id="msg:(\d+)", class="message (\w+)", label="([^"]*)"', text)
    assert [int(k) for k, _, _ in labels] == list(range(1, len(order) + 1))
    assert [d for _, d, _ in labels] == ["forward" if g.is_forward(*m) else "backward" for m in order]
    assert all(lab == k for k, _, lab in labels)  # a plain order has no forms or rules to show
    mo = view.MessageOrder.of(g, order)
    assert mo.consumes(3) == [2]  # eqb.x3 reads M1.out; nothing has come from M2 yet
    assert mo.consumes(7) == [6]  # eqa.x1 reads M1.in
    assert mo.consumes(8) == [0]  # the repeated eqa.x2 reads pa.out again
    text = view.to_dot(g, order, highlight=8)
    assert re.search(r'id="msg:7", class="message backward consumed"', text)
    assert re.search(r'id="msg:8", class="message backward current"', text)
    with pytest.raises(fg.ScheduleError, match="no interface"):
        view.to_dot(g, [("pa", "in")])
    with pytest.raises(fg.ScheduleError, match="no node"):
        view.to_dot(g, [("nobody", "out")])


def test_loopy_bp_sweep_with_its_values():
    g = loopy()
    res = fg.loopy_bp(g, tol=1e-12)
    text = view.to_dot(g, res.order, values=res)
    assert text.count('class="message ') == len(res.order)
    m = res.messages[res.order[0]]
    assert f'label="1\\n{m.mean[0]:.4g} \u00b1' in text


def test_every_drawing_has_a_legend_naming_the_glyphs_it_shows():
    g = fusion()
    svg = view.to_svg(g, fg.schedule(g))
    _, groups = parse(svg)
    assert "legend" in groups
    legend = " ".join(text_of(groups["legend-table"]))
    assert "forward message" in legend and "clamp" in legend and "observation with noise" in legend
    assert 'id="legend"' not in view.to_svg(g, legend=False)


def test_a_vague_prior_and_a_proper_one_have_different_glyphs():
    g = fg.Graph("priors")
    g.source("a", [0.0], [[1.0]], name="proper")
    g.vague("b", 1, name="flat")
    g.addition("s", "a", "b", name="plus")
    g.observe("s", [1.0], [[0.1]], name="obs")
    _, groups = parse(view.to_svg(g))
    assert text_of(groups["factor:proper"]) == ["N"] and text_of(groups["factor:flat"]) == ["\u221d1"]
    assert "vague" in classes(groups["factor:flat"])
    poly = next(groups["factor:flat"].iter(f"{SVG}polygon"))
    assert poly.get("stroke-dasharray")


def walk_chain(y) -> fg.Chain:
    """A random walk observed with noise 0.5 at the values ``y`` (shape (T, 1)): a chain of ``T`` sections."""
    sec = fg.Graph("walk section")
    sec.measurement([[1.0]], "xf", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step(y), [[0.5]], name="y")
    sec.source("w", [0.0], [[0.1]], name="w")
    sec.addition("x_next", "xf", "w", name="plus")
    head = fg.Graph("prior")
    head.source("x", [0.0], [[1.0]], name="prior")
    return fg.Chain(sec, len(y), carry=("x", "x_next"), head=head)


def test_numbered_nodes_side_by_side_are_no_chain_but_a_chain_draws_with_its_sections():
    g = fg.Graph("fusion")
    g.source("x", [0.0, 0.0], np.eye(2), name="prior")
    g.observe("x", [1.0, 0.5], 0.1 * np.eye(2), name="sensor1")
    g.observe("x", [0.8, 0.7], 0.2 * np.eye(2), name="sensor2")
    assert view.find_sections(g) == {}
    assert "section:" not in view.to_dot(g)
    chain = walk_chain(np.zeros((4, 1)))
    text = view.to_dot(chain, fg.schedule(chain))
    assert all(f'id="section:{t}"' in text for t in range(4)) and 'id="msg:1"' in text


def controlled_chain(T: int) -> fg.Graph:
    """A chain whose input enters each section through two matrices, a longer path than the state's."""
    g = fg.Graph("controlled")
    g.source("x0", [0.0], [[1.0]], name="prior")
    for t in range(T):
        g.source(f"u{t}", [0.0], [[1.0]], name=f"u{t}")
        g.matmul([[0.5]], f"gu{t}", f"u{t}", name=f"G{t}", label="G")
        g.matmul([[0.5]], f"bu{t}", f"gu{t}", name=f"B{t}", label="B")
        g.matmul([[1.0]], f"xa{t}", f"x{t}", name=f"A{t}", label="A")
        g.addition(f"x{t + 1}", f"xa{t}", f"bu{t}", name=f"plus{t}")
        g.observe(f"x{t}", [float(t)], [[1.0]], name=f"y{t}")
    return g


def observed_chain(T: int) -> fg.Graph:
    """A chain whose sections end with an observed state (the shape of the dual Kalman graph)."""
    g = fg.Graph("observed")
    g.source("x0", [0.0, 0.0], np.eye(2), name="prior")
    for t in range(T):
        g.measurement([[1.0, 0.0]], out=f"xm{t}", in_=f"x{t}", branch=f"yb{t}", name=f"meas{t}")
        g.observe(f"yb{t}", [float(t)], [[0.5]], name=f"y{t}")
        if t + 1 < T:
            g.matmul([[1.0, 1.0], [0.0, 1.0]], f"xa{t + 1}", f"xm{t}", name=f"A{t + 1}", label="A")
            g.source(f"w{t + 1}", [0.0, 0.0], 0.1 * np.eye(2), name=f"w{t + 1}")
            g.addition(f"x{t + 1}", f"xa{t + 1}", f"w{t + 1}", name=f"plus{t + 1}")
    return g


def _section_boxes(svg: str) -> dict:
    """``{section: (left, right, top, bottom)}`` of the section boxes of a rendered drawing."""
    out = {}
    for m in re.finditer(r'<g id="section:(\d+)" class="cluster section">.*?points="([^"]+)"', svg, re.S):
        pts = np.array([[float(v) for v in p.split(",")] for p in m.group(2).split()])
        out[int(m.group(1))] = (pts[:, 0].min(), pts[:, 0].max(), pts[:, 1].min(), pts[:, 1].max())
    return out


@needs_dot
@pytest.mark.parametrize("chain", [controlled_chain, observed_chain])
def test_sections_are_drawn_in_a_row_not_a_staircase(chain):
    # unconstrained, the section boxes share ranks with the section before (the input's source ranks
    # earlier than the section's state) or after (the observation of the last state), and dot stacks them
    # diagonally
    g = chain(4)
    assert sorted(set(view.find_sections(g).values())) == [0, 1, 2, 3]
    boxes = _section_boxes(view.to_svg(g, fg.schedule(g)))
    assert sorted(boxes) == [0, 1, 2, 3]
    for k in range(3):
        assert boxes[k][1] < boxes[k + 1][0]  # one after the other along the time axis
        assert boxes[k][2] < boxes[k + 1][3] and boxes[k + 1][2] < boxes[k][3]  # and side by side


def grid(n: int) -> tuple:
    """An ``n x n`` grid of scalar cells tied to their right and lower neighbours, and places for its nodes
    (each cell's ``=`` node at its cell, the tie between two cells midway)."""
    g = fg.Graph(f"grid{n}")
    pos = {}
    for i in range(n):
        for j in range(n):
            g.observe(f"x{i}_{j}", [0.0], [[1.0]], name=f"y{i}_{j}")
            pos[f"x{i}_{j}.="], pos[f"y{i}_{j}"] = (3.0 * j, -3.0 * i), (3.0 * j + 0.8, -3.0 * i + 0.8)
    for i in range(n):
        for j in range(n):
            for k, l in ((i, j + 1), (i + 1, j)):
                if k < n and l < n:
                    name = f"sub{i}_{j}-{k}_{l}"
                    g.subtraction(f"d{i}_{j}-{k}_{l}", f"x{i}_{j}", f"x{k}_{l}", name=name)
                    g.observe(f"d{i}_{j}-{k}_{l}", [0.0], [[0.1]], name=f"tie{i}_{j}-{k}_{l}")
                    pos[name] = (1.5 * (j + l), -1.5 * (i + k))
                    pos[f"tie{i}_{j}-{k}_{l}"] = (1.5 * (j + l) + 0.5, -1.5 * (i + k) + 0.5)
    return g, pos


def _centres(svg: str, prefix: str) -> dict:
    """``{node: (x, y)}``: centres of the drawn factor boxes whose names start with ``prefix``."""
    out = {}
    for m in re.finditer(r'<g id="factor:([^"]+)" class="node[^"]*">.*?points="([^"]+)"', svg, re.S):
        if m.group(1).startswith(prefix):
            pts = np.array([[float(v) for v in p.split(",")] for p in m.group(2).split()])
            out[m.group(1)] = pts.mean(axis=0)
    return out


@needs_dot
def test_a_grid_with_positions_is_drawn_as_a_grid():
    g, pos = grid(3)
    svg = view.to_svg(g, positions=pos)
    assert "section:" not in svg
    cells = _centres(svg, "x")
    assert len(cells) == 9
    xy = np.array([cells[f"x{i}_{j}.="] for i in range(3) for j in range(3)]).reshape(3, 3, 2)
    # rows share a y, columns an x, equally spaced (3 inches = 216 pt), at the same scale both ways
    np.testing.assert_allclose(xy[:, :, 1] - xy[:, :1, 1], 0.0, atol=0.5)
    np.testing.assert_allclose(xy[:, :, 0] - xy[:1, :, 0], 0.0, atol=0.5)
    np.testing.assert_allclose(np.diff(xy[0, :, 0]), 216.0, atol=0.5)
    np.testing.assert_allclose(np.diff(xy[:, 0, 1]), 216.0, atol=0.5)  # SVG y grows downwards
    w, h = (float(v) for v in re.search(r'<svg width="([\d.]+)pt" height="([\d.]+)pt"', svg).groups())
    assert 0.5 < w / h < 2.0
    assert "neato" not in view.to_dot(g)  # without places: dot, as before
    with pytest.raises(fg.ParameterError, match="no node named 'nowhere'"):
        view.to_dot(g, positions={"nowhere": (0, 0)})
    with pytest.raises(fg.ParameterError, match="pair of numbers"):
        view.to_dot(g, positions={"y0_0": (0,)})
    with pytest.raises(fg.ParameterError, match="dict"):
        view.to_dot(g, positions=[(0, 0)])


def _stray(svg: str, schedule) -> dict:
    """``{message number: pt}``: how far each message arrow's path (its Bezier control points) strays from
    its edge's path, the largest distance from a control point to the edge."""
    paths = {}
    for m in re.finditer(r'<g id="((?:msg|edge):[^"]+)" class="edge[^"]*">.*?<path[^>]* d="([^"]+)"', svg, re.S):
        paths[m.group(1)] = np.array([float(v) for v in re.findall(r"-?\d+(?:\.\d+)?", m.group(2))]).reshape(-1, 2)
    out = {}
    t = np.linspace(0.0, 1.0, 20)[:, None]
    for e in schedule.entries:
        msg, edge = paths.get(f"msg:{e.index}"), paths.get(f"edge:{e.edge}")
        if msg is not None and edge is not None:
            dense = np.vstack([a + t * (b - a) for a, b in zip(edge[:-1], edge[1:])])
            out[e.index] = np.sqrt(((msg[:, None, :] - dense[None, :, :]) ** 2).sum(-1)).min(axis=1).max()
    return out


@needs_dot
@pytest.mark.parametrize("make", [fusion, kalman_chain])
def test_message_arrows_follow_their_edge(make):
    # a backward message drawn from its head to its tail is a back edge to dot, routed in a loop around
    # the nodes (157 pt away from its edge in the Kalman chain); drawn along the edge with its arrowhead at
    # the tail, it runs beside the edge
    g = make()
    s = fg.schedule(g)
    stray = _stray(view.to_svg(g, s), s)
    assert len(stray) == len(s)
    assert max(stray.values()) < 80.0, sorted(stray.items(), key=lambda kv: -kv[1])[:3]
