"""Step-through of a schedule: message values, SVG frames, GIF, and the HTML page in headless Chromium.

Message values are checked against references written here from the definitions of the forms (moments;
canonical: mean = W^-1 xi; dual: W = (I - W~ V)^-1 W~, xi = (I - W~ V)^-1 (W~ m - xi~) against the forward
message), marginals against the dense joint Gaussian of tests/dense.py.
"""

from __future__ import annotations

import html.parser
import io
import json
import re
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import fgraph as fg
from fgraph import view
from tests.dense import dense_posterior
from tests.fgraph.test_draw import SVG, kalman_chain, walk_chain

needs_dot = pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz dot is not installed")
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
RTOL = 1e-9


# --------------------------------------------------------------------------- an independent reading of a message
def reference_view(msg: fg.Gaussian):
    """``(kind, mean, cov)`` of a message from the definitions of its form (no fgraph conversions)."""
    if msg.batch_shape:
        msg = msg[(0,) * len(msg.batch_shape)]
    a, b = (np.asarray(v, float) for v in msg.native())
    n = a.shape[-1]
    if msg.form == "moments":
        return ("point" if not np.any(b) else "gaussian"), a, b
    if msg.form == "dual":
        if not np.any(a) and not np.any(b):
            return "vague", None, None
        ref = msg.ref
        V, m = np.asarray(ref.cov, float), np.asarray(ref.mean, float)
        S = np.eye(n) - b @ V
        xi, W = np.linalg.solve(S, b @ m - a), np.linalg.solve(S, b)
        W = 0.5 * (W + W.T)
    else:
        xi, W = a, b
    if not np.any(W):
        return ("vague" if not np.any(xi) else "partial"), None, None
    if np.linalg.matrix_rank(W) < n:
        return "partial", None, None
    cov = np.linalg.solve(W, np.eye(n))
    return "gaussian", np.linalg.solve(W, xi), cov


# --------------------------------------------------------------------------- summarize: a table of cases
CASES = [
    ("moments 1-D", fg.Gaussian.moments([1.0], [[0.25]]), "gaussian", "mean 1, 2\u03c3 interval [0, 2]"),
    ("moments 2-D diagonal", fg.Gaussian.moments([1.0, -2.0], np.diag([4.0, 1.0])), "gaussian",
     "mean (1, -2); 2\u03c3 ellipse: semi-axes 4, 2, major axis at 0\u00b0"),
    ("moments 2-D rotated", fg.Gaussian.moments([0.0, 0.0], [[2.0, 1.0], [1.0, 2.0]]), "gaussian",
     "mean (0, 0); 2\u03c3 ellipse: semi-axes 3.464, 2, major axis at 45\u00b0"),
    ("moments 3-D", fg.Gaussian.moments([1.0, 2.0, 3.0], np.diag([1.0, 4.0, 9.0])), "gaussian",
     "mean [1, 2, 3]; std [1, 2, 3]"),
    ("canonical definite", fg.Gaussian.canonical([2.0], [[4.0]]), "gaussian", "mean 0.5, 2\u03c3 interval [-0.5, 1.5]"),
    ("point mass", fg.Gaussian.point([3.0]), "point", "point mass at 3"),
    ("point mass 2-D", fg.Gaussian.point([1.0, 2.0]), "point", "point mass at (1, 2)"),
    ("vague", fg.Gaussian.vague(2), "vague", "vague (zero precision: no information)"),
    ("partly vague", fg.Gaussian.canonical([1.0, 0.0], np.diag([1.0, 0.0])), "partial", None),
    ("singular covariance", fg.Gaussian.moments([1.0, 1.0], [[1.0, 1.0], [1.0, 1.0]]), "gaussian", None),
]


@pytest.mark.parametrize("name, msg, kind, text", CASES, ids=[c[0] for c in CASES])
def test_summarize_table(name, msg, kind, text):
    v = view.summarize(msg)
    assert v.kind == kind
    rk, rm, rc = reference_view(msg)
    assert v.kind == rk
    if rm is not None:
        np.testing.assert_allclose(v.mean, rm, rtol=RTOL, atol=1e-12)
        np.testing.assert_allclose(v.cov, rc, rtol=RTOL, atol=1e-12)
    else:
        assert v.mean is None and v.cov is None
    if text is not None:
        assert v.text == text
    assert v.form == msg.form and v.dim == msg.dim and v.short


def test_summarize_dual_messages():
    fwd = fg.Gaussian.moments([1.0, 0.0], [[2.0, 0.5], [0.5, 1.0]])
    definite = fg.Gaussian.canonical([0.3, -0.2], [[1.0, 0.2], [0.2, 0.5]]).to("dual", ref=fwd)
    v = view.summarize(definite)
    assert v.form == "dual" and v.kind == "gaussian"
    np.testing.assert_allclose(v.mean, np.linalg.solve([[1.0, 0.2], [0.2, 0.5]], [0.3, -0.2]), rtol=1e-9)
    rank1 = fg.Gaussian.canonical([0.5, 0.0], np.diag([2.0, 0.0])).to("dual", ref=fwd)
    assert view.summarize(rank1).kind == reference_view(rank1)[0] == "partial"
    vague = fg.Gaussian.dual(np.zeros(2), np.zeros((2, 2)), fwd)
    assert view.summarize(vague).kind == "vague"
    # a point-mass backward message has a dual pair but no canonical form
    point = fg.Gaussian.point([1.0, 2.0]).to("dual", ref=fwd)
    assert view.summarize(point).kind == "dual"


def test_summarize_batched_messages():
    msg = fg.Gaussian.moments(np.array([[1.0], [5.0]]), np.array([[[1.0]], [[4.0]]]))
    v = view.summarize(msg)
    assert v.mean.tolist() == [1.0] and "batch element (0,)" in v.note
    assert view.summarize(msg, batch_index=(1,)).mean.tolist() == [5.0]


def test_charts_draw_the_two_sigma_region():
    v = view.summarize(fg.Gaussian.moments([1.0, 2.0], np.diag([4.0, 1.0])))
    items = view.charts._chart_items(v, "#000000", 170.0, 84.0)
    (poly,) = [it for it in items if it[0] == "polygon"]
    pts = np.asarray(poly[1])
    width, height = np.ptp(pts[:, 0]), np.ptp(pts[:, 1])
    assert width / height == pytest.approx(2.0, rel=1e-3)  # semi-axes 2*2 and 2*1, same scale on both axes
    # 1-D on the axis [-4, 4]: the message's line spans mean -+ 2 sd = [-2, 2], a quarter of the axis in
    # from each end, and the ticks are round numbers
    axis = (np.array([-4.0]), np.array([4.0]))
    root = ET.fromstring(view.chart_svg(view.summarize(fg.Gaussian.moments([0.0], [[1.0]])), axis=axis))
    lines = [el for el in root.iter(f"{SVG}line")]
    (msg,) = [el for el in lines if el.get("stroke-width") == "5.0"]
    ticks = sorted({float(el.get("x1")) for el in lines if float(el.get("y2")) - float(el.get("y1")) == 6})
    left, right = ticks[0], ticks[-1]
    x1, x2 = float(msg.get("x1")), float(msg.get("x2"))
    assert [x1, x2] == pytest.approx([left + (right - left) / 4, right - (right - left) / 4], abs=0.01)
    labels = [t.text for t in root.iter(f"{SVG}text")]
    assert [t for t in labels if not t[-1].isdigit()] == ["message", "opposite", "marginal"]
    assert [float(t) for t in labels if t[-1].isdigit()] == [-4, -2, 0, 2, 4]
    assert "vague" in view.chart_svg(view.summarize(fg.Gaussian.vague(1)))


def test_value_range_is_fixed_per_edge_and_spans_the_values():
    a = view.summarize(fg.Gaussian.moments([0.0], [[1.0]]))
    b = view.summarize(fg.Gaussian.moments([10.0], [[4.0]]))
    lo, hi = view.charts.value_range([a, b])
    assert (lo[0], hi[0]) == pytest.approx((-2.5, 15.0))  # 0 - 2.5*1 and 10 + 2.5*2
    # a message 100 times broader than the marginal counts at most 4 times the marginal's width
    m = view.summarize(fg.Gaussian.moments([0.0], [[1.0]]))
    broad = view.summarize(fg.Gaussian.moments([0.0], [[1e4]]))
    lo, hi = view.charts.value_range([broad], m)
    assert (lo[0], hi[0]) == pytest.approx((-10.0, 10.0))
    assert view.charts.value_range([view.summarize(fg.Gaussian.vague(1))]) is None
    lo, hi = view.charts.value_range([view.summarize(fg.Gaussian.point([3.0]))])
    assert lo[0] < 3.0 < hi[0]


def test_frames_of_one_edge_share_the_axis_and_differ_in_the_chart():
    g = kalman_chain(3, blocks=False)
    s = fg.schedule(g)
    fr = view.frames(g, s)
    by_edge = {}
    for f in fr:
        by_edge.setdefault(f.entry.edge, []).append(f)
    pairs = [v for v in by_edge.values() if len(v) == 2 and all(f.axis is not None for f in v)]
    assert pairs
    for first, second in pairs:
        np.testing.assert_array_equal(first.axis[0], second.axis[0])
        np.testing.assert_array_equal(first.axis[1], second.axis[1])
        assert second.opposite == first.index and second.opposite_value is first.value
        assert first.opposite is None
        assert first.chart_items() != second.chart_items()
        assert second.marginal is not None and first.marginal is None


# --------------------------------------------------------------------------- frames
def test_frames_follow_the_schedule_and_the_posterior():
    g = kalman_chain(3)
    s = fg.schedule(g, backward="dual")
    post = fg.run(g, s)
    dense = dense_posterior(g)
    fr = view.frames(g, s, post)
    assert [f.index for f in fr] == list(range(1, len(s) + 1))
    seen_marginals = 0
    for f, e in zip(fr, s.entries):
        assert f.entry is e
        assert f.consumes == tuple(j + 1 for j in s.consumes(e.index - 1))
        kind, mean, _ = reference_view(post.message(e.node, e.interface))
        assert f.value.kind == kind
        if mean is not None:
            np.testing.assert_allclose(f.value.mean, mean, rtol=1e-8, atol=1e-10)
        if f.marginal is not None:
            m, V = dense.marginal(e.edge)
            np.testing.assert_allclose(f.marginal.mean, m, rtol=1e-7, atol=1e-9)
            np.testing.assert_allclose(f.marginal.cov, V, rtol=1e-7, atol=1e-9)
            seen_marginals += 1
        assert f"message {e.index}: {e.node}.{e.interface}" in f.caption()[0]
    assert seen_marginals >= len(g.edges) - sum(e.is_half for e in g.edges.values())
    assert {f.value.kind for f in fr} >= {"gaussian", "partial"}
    with pytest.raises(fg.ParameterError, match="highlight"):
        view.frames(g, s, post, highlight=3)


def test_a_posterior_of_another_schedule_is_refused():
    g = kalman_chain(3)
    partial = fg.schedule(g, targets=["x0"])
    full = fg.schedule(g)
    with pytest.raises(fg.ScheduleError, match="has no message"):
        view.frames(g, full, fg.run(g, partial))


@needs_dot
def test_svg_frames(tmp_path):
    g = kalman_chain(3, blocks=False)
    s = fg.schedule(g)
    svgs = view.frames_svg(g, s)
    assert len(svgs) == len(s)
    layout = None
    for k, svg in enumerate(svgs, 1):
        root = ET.fromstring(svg)
        assert root.get("data-index") == str(k)
        groups = {el.get("id"): el for el in root.iter(f"{SVG}g") if el.get("id")}
        cur = [i for i, el in groups.items() if "current" in (el.get("class") or "").split()]
        assert cur == [f"msg:{k}"]
        cons = {i for i, el in groups.items() if "consumed" in (el.get("class") or "").split()}
        assert cons == {f"msg:{j + 1}" for j in s.consumes(k - 1)}
        texts = {el.get("id"): el.text for el in root.iter(f"{SVG}text") if el.get("id")}
        assert texts["frame-message"].startswith(f"message {k}: ")
        geo = {i: [p.get("points") for p in el.iter(f"{SVG}polygon")]
               for i, el in groups.items() if i.startswith("factor:")}
        layout = layout or geo
        assert geo == layout  # frames line up
    paths = view.save_frames(g, s, tmp_path / "frames")
    assert [p.name for p in paths][:2] == ["frame_001.svg", "frame_002.svg"] and len(paths) == len(s)


@needs_dot
def test_gif_has_one_frame_per_message(tmp_path):
    from PIL import Image, ImageChops

    g = kalman_chain(3)
    s = fg.schedule(g)
    path = view.save_gif(g, s, tmp_path / "out" / "steps.gif", duration=100)
    with Image.open(path) as im:
        assert im.format == "GIF"
        assert im.n_frames == len(s)
        im.seek(0)
        first = im.convert("RGB")
        im.seek(1)
        second = im.convert("RGB")
        assert first.size == second.size
        assert ImageChops.difference(first, second).getbbox() is not None


class _Ids(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.ids, self.external = [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.append(a["id"])
        if tag in ("link", "img", "iframe") or (tag == "script" and "src" in a):
            self.external.append((tag, a))


@needs_dot
def test_html_page_is_self_contained(tmp_path):
    g = kalman_chain(3)
    s = fg.schedule(g)
    page = view.save_html(g, s, tmp_path / "page.html").read_text()
    p = _Ids()
    p.feed(page)
    assert not p.external
    assert len(p.ids) == len(set(p.ids)), "ids must be unique in the page"
    for i in ("current-index", "current-value", "current-message", "step", "play", "pause", "prev", "slider"):
        assert i in p.ids
    assert p.ids.count("graph") == 1  # one drawing for all the messages
    assert {i for i in p.ids if i.startswith("msg:")} == {f"msg:{k}" for k in range(1, len(s) + 1)}
    assert not re.search(r"https?://(?!www\.w3\.org/)", page)
    data = json.loads(re.search(r'<script id="schedule-data" type="application/json">(.*?)</script>', page,
                                re.DOTALL).group(1))
    assert [d["index"] for d in data] == list(range(1, len(s) + 1))
    assert all(d["chart"] for d in data)
    with pytest.raises(fg.ParameterError, match="highlight"):
        view.save_html(g, s, tmp_path / "bad.html", highlight=2)


@needs_dot
def test_html_page_of_a_chain(tmp_path):
    chain = walk_chain(np.array([[0.5], [1.0], [0.2]]))
    n = len(fg.schedule(chain.unroll()))  # the page steps through the unrolled graph's schedule
    page = view.save_html(chain, fg.schedule(chain), tmp_path / "chain.html").read_text()
    data = json.loads(re.search(r'<script id="schedule-data" type="application/json">(.*?)</script>', page,
                                re.DOTALL).group(1))
    assert len(data) == n and 'id="msg:1"' in page and 'id="section:2"' in page


# --------------------------------------------------------------------------- the page in a browser
def _numbers(text: str) -> list:
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?", text)]


def _ready(browser, page):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    browser.get(page.resolve().as_uri())
    WebDriverWait(browser, 30).until(lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready"))


def _png(data: bytes):
    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        return im.convert("RGB")


@pytest.mark.browser
@needs_dot
def test_step_through_page_in_chromium(browser, tmp_path):
    from PIL import ImageChops
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    g = kalman_chain(3, blocks=False)  # prior, = with C and an observation, A, + with a noise source
    s = fg.schedule(g)
    post = fg.run(g, s)
    _ready(browser, view.save_html(g, s, tmp_path / "steps.html", post, interval=150))
    el = browser.find_element
    assert el(By.ID, "total").text == str(len(s))
    mid = (len(s) + 1) // 2
    first_two = {}  # edge -> its first two messages, whose charts are compared as pixels
    for e in s.entries:
        first_two.setdefault(e.edge, []).append(e.index)
    shots = {k for ks in [ks for ks in first_two.values() if len(ks) >= 2][:3] for k in ks[:2]}
    kinds, charts = set(), {}
    state = """
        var ids = function (c) { return Array.from(document.querySelectorAll("#graph g.message." + c),
                                                  function (m) { return m.id; }); };
        var v = document.getElementById("current-value");
        return {index: document.getElementById("current-index").textContent,
                message: document.getElementById("current-message").textContent, text: v.textContent,
                kind: v.dataset.kind, mean: v.dataset.mean, current: ids("current"), consumed: ids("consumed"),
                pending: ids("pending")};"""
    for k in range(1, len(s) + 1):
        if k > 1:
            el(By.ID, "step").click()
        e = s.entries[k - 1]
        st = browser.execute_script(state)
        assert st["index"] == str(k)
        assert st["message"].startswith(f"message {k}: {e.node}.{e.interface} \u2192 {e.edge}")
        kind, mean, cov = reference_view(post.message(e.node, e.interface))
        assert st["kind"] == kind
        kinds.add(kind)
        shown = json.loads(st["mean"])
        if mean is None:
            assert shown is None
        else:
            np.testing.assert_allclose(shown, mean, rtol=1e-9, atol=1e-12)
            nums = _numbers(st["text"])
            np.testing.assert_allclose(nums[: len(mean)], mean, rtol=1e-3, atol=1e-4)  # the text rounds
            if len(mean) == 1 and kind == "gaussian":  # then the 2-sigma interval
                sd = np.sqrt(cov[0, 0])
                lo, hi = _numbers(st["text"].split("interval", 1)[1])
                np.testing.assert_allclose([lo, hi], [mean[0] - 2 * sd, mean[0] + 2 * sd], rtol=1e-3, atol=1e-4)
        # the one drawing highlights message k and the messages it reads; later ones are pending
        assert st["current"] == [f"msg:{k}"]
        assert set(st["consumed"]) == {f"msg:{j + 1}" for j in s.consumes(k - 1)}
        assert set(st["pending"]) == {f"msg:{j}" for j in range(k + 1, len(s) + 1)}
        if k in shots:
            charts.setdefault(e.edge, []).append((k, _png(el(By.ID, "value-chart").screenshot_as_png)))
        if k == mid:
            ARTIFACTS.mkdir(parents=True, exist_ok=True)
            assert browser.save_screenshot(str(ARTIFACTS / "step_through_mid.png"))
    assert kinds >= {"gaussian", "partial"}
    # the value chart's pixels change between a message and a later one on the same edge
    pairs = [v for v in charts.values() if len(v) >= 2]
    assert pairs
    for (k1, first), (k2, second) in (v[:2] for v in pairs):
        assert first.size == second.size
        assert ImageChops.difference(first, second).getbbox() is not None, f"messages {k1} and {k2}"
    el(By.ID, "step").click()  # stays on the last message
    assert el(By.ID, "current-index").text == str(len(s))
    el(By.ID, "prev").click()
    assert el(By.ID, "current-index").text == str(len(s) - 1)
    browser.execute_script("var s = document.getElementById('slider'); s.value = '3';"
                           "s.dispatchEvent(new Event('input'));")
    assert el(By.ID, "current-index").text == "3"
    assert [c.get_attribute("id") for c in browser.find_elements(By.CSS_SELECTOR, "#graph g.message.current")] \
        == ["msg:3"]
    el(By.ID, "play").click()
    WebDriverWait(browser, 30).until(lambda d: int(d.find_element(By.ID, "current-index").text) > 4)
    el(By.ID, "pause").click()
    assert el(By.TAG_NAME, "body").get_attribute("data-playing") == "false"
    stopped = el(By.ID, "current-index").text
    browser.execute_script("return new Promise(function (r) { setTimeout(r, 400); });")
    assert el(By.ID, "current-index").text == stopped  # paused: no more steps
    shot = _png((ARTIFACTS / "step_through_mid.png").read_bytes())
    assert shot.size[0] > 100 and shot.size[1] > 100


def _view(browser):
    """The drawing's view box ``(x, y, w, h)`` in points and its zoom in pixels per point."""
    box = browser.find_element("id", "drawing")
    return [float(v) for v in box.get_attribute("data-viewbox").split()], float(box.get_attribute("data-zoom"))


@pytest.mark.browser
@needs_dot
def test_zoom_pan_and_the_current_message_in_view(browser, tmp_path):
    from fgraph.__main__ import random_walk
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.actions.wheel_input import ScrollOrigin
    from selenium.webdriver.common.by import By

    g, _ = random_walk(20)
    s = fg.schedule(g)
    _ready(browser, view.save_html(g, s, tmp_path / "walk.html"))
    # every message of the schedule is drawn, and at every frame the current one is inside the drawing's box
    outside = browser.execute_script("""
        var box = document.getElementById("drawing").getBoundingClientRect(), out = [], missing = [];
        var n = Number(document.getElementById("total").textContent), places = {};
        var place = function (id, sized) { var r = document.getElementById(id).getBoundingClientRect();
                                           return [r.left, r.top].concat(sized ? [r.width, r.height] : []).join(); };
        for (var k = 1; k <= n; k++) {
          if (k > 1) document.getElementById("step").click();
          places[place("drawing", 1) + " " + place("value-chart", 1) + " " + place("current-message")] = true;
          var m = document.getElementById("msg:" + k);
          if (!m) { missing.push(k); continue; }
          var r = m.getBoundingClientRect();
          if (r.left < box.left || r.right > box.right || r.top < box.top || r.bottom > box.bottom) out.push(k);
        }
        return [out, missing, Number(document.body.dataset.index), Object.keys(places).length];""")
    # every message drawn, each inside the box when current; the drawing, the chart and the caption's first
    # line never move
    assert outside == [[], [], len(s), 1]
    (x, y, w, h), zoom = _view(browser)
    el = browser.find_element
    el(By.ID, "zoom-in").click()
    (x2, y2, w2, h2), zoom2 = _view(browser)
    assert zoom2 == pytest.approx(1.25 * zoom, rel=1e-3)
    assert (x2 + w2 / 2, y2 + h2 / 2) == pytest.approx((x + w / 2, y + h / 2), abs=0.5)  # about the centre
    el(By.ID, "zoom-out").click()
    assert _view(browser)[1] == pytest.approx(zoom, rel=1e-3)
    # the wheel zooms (scrolling up: in), dragging pans by the dragged pixels over the zoom
    box = el(By.ID, "drawing")
    ActionChains(browser).scroll_from_origin(ScrollOrigin.from_element(box), 0, -200).perform()
    (x3, y3, _, _), zoom3 = _view(browser)
    assert zoom3 > zoom
    ActionChains(browser).move_to_element(box).click_and_hold().move_by_offset(-120, 60).release().perform()
    (x4, y4, _, _), zoom4 = _view(browser)
    assert zoom4 == zoom3
    assert (x4 - x3, y4 - y3) == pytest.approx((120 / zoom3, -60 / zoom3), rel=0.05)
    # fit shows the whole drawing
    el(By.ID, "zoom-fit").click()
    inside = browser.execute_script("""
        var b = document.getElementById("drawing").getBoundingClientRect();
        var r = document.querySelector("#graph > g").getBoundingClientRect();
        return r.left >= b.left - 1 && r.right <= b.right + 1 && r.top >= b.top - 1 && r.bottom <= b.bottom + 1;""")
    assert inside
    # a step after panning away brings the current message back into view
    ActionChains(browser).move_to_element(box).click_and_hold().move_by_offset(-400, 0).release().perform()
    el(By.ID, "zoom-in").click()
    el(By.ID, "zoom-in").click()
    el(By.ID, "prev").click()
    k = int(el(By.ID, "current-index").text)
    inside = browser.execute_script("""
        var b = document.getElementById("drawing").getBoundingClientRect();
        var r = document.getElementById("msg:" + arguments[0]).getBoundingClientRect();
        return r.left >= b.left && r.right <= b.right && r.top >= b.top && r.bottom <= b.bottom;""", k)
    assert k == len(s) - 1 and inside


@needs_dot
def test_page_size_grows_with_the_number_of_messages(tmp_path):
    from fgraph.__main__ import random_walk

    g, _ = random_walk(20)
    s = fg.schedule(g)
    assert len(s) == 154
    size = view.save_html(g, s, tmp_path / "walk20.html").stat().st_size
    assert size <= 2_000_000
    g, _ = random_walk(130)
    s = fg.schedule(g)
    assert len(s) >= 1000
    big = view.save_html(g, s, tmp_path / "walk130.html").stat().st_size
    assert big <= 10_000_000
    assert big / size < 2 * len(s) / 154  # linear in the messages, not quadratic
    g = kalman_chain(90, blocks=False)  # 2-D edges: ellipse charts
    s = fg.schedule(g)
    assert len(s) >= 1000
    assert view.save_html(g, s, tmp_path / "kalman90.html").stat().st_size <= 10_000_000


def test_engine_batched_message_indexing():
    msg = fg.Gaussian.moments(np.array([[1.0], [5.0]]), np.array([[[1.0]], [[4.0]]]))
    assert msg[1].mean.tolist() == [5.0]
