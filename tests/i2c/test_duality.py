"""The estimation-control duality: LQR graph backward messages against the dual Kalman graph's forward messages.

References: the dynamic-programming Riccati recursion (``tests/i2c/test_lqr.py``) and a textbook Kalman filter
covariance recursion written here in numpy, both independent of the engine.
"""

from __future__ import annotations

import importlib.util
import io
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

import fgraph as fg
from i2c.duality import (
    Correspondence,
    correspondence_table,
    dual_kalman_graph,
    duality,
    format_table,
    format_values,
    table_markdown,
)
from i2c.duality_views import MAX_WIDTH, draw_side_by_side, matched_messages, plain_dot, save_paired_steps
from tests.i2c.test_lqr import assert_rel, random_problem, riccati

ROOT = Path(__file__).resolve().parents[2]


def kalman_predicted_covariances(A, C, W, V, P0):
    """Textbook Kalman filter: predicted covariances Pi_0 .. Pi_T for x[k+1] = A_k x + w, y = C_k x + v."""
    Pi = [P0]
    for k in range(len(A)):
        P = Pi[-1]
        S = C[k] @ P @ C[k].T + V[k]
        G = P @ C[k].T @ np.linalg.inv(S)
        Pf = P - G @ C[k] @ P
        Pi.append(A[k] @ Pf @ A[k].T + W[k])
    return np.stack(Pi)


@pytest.mark.parametrize("seed,n,m,T,tv", [(0, 2, 1, 30, False), (1, 4, 2, 60, True), (2, 6, 3, 25, True)])
def test_lqr_backward_recursion_is_the_dual_filter(seed, n, m, T, tv):
    p = random_problem(seed, n, m, T, tv)
    d = duality(p)
    K, _, P, *_ = riccati(p)
    assert_rel(d.P, P, rtol=1e-9, what="LQR graph P")
    assert_rel(d.P_dual, P, rtol=1e-9, what="dual graph covariances")
    assert_rel(d.K, K, rtol=1e-9, what="LQR gains")
    assert_rel(d.K_dual, K, rtol=1e-9, what="dual Kalman gains")
    assert_rel(d.S, d.S_dual, rtol=1e-9, what="innovation covariance")
    assert max(d.max_rel_diff_P, d.max_rel_diff_K, d.max_rel_diff_S) < 1e-10
    # the dual graph's forward messages are a textbook Kalman filter, time reversed
    idx = np.arange(T)[::-1]
    Pi = kalman_predicted_covariances(np.swapaxes(p.A[idx], 1, 2), np.swapaxes(p.B[idx], 1, 2), p.Q[idx],
                                      p.R[idx], p.Qf)
    assert_rel(d.P_dual, Pi[::-1], rtol=1e-9)


def test_dual_graph_is_a_kalman_filter_graph():
    p = random_problem(3, 3, 2, 5, True)
    dk = dual_kalman_graph(p)
    assert len(dk.x) == p.horizon + 1 and len(dk.filtered) == p.horizon
    kinds = {node.kind for node in dk.graph.nodes.values()}
    assert kinds == {"source", "measurement", "observation", "matmul", "addition"}
    # dual step k uses the LQR matrices of step t = T - 1 - k, transposed
    k = 1
    t = p.horizon - 1 - k
    assert dk.kalman.dynamics[k] == f"A[{k + 1}]"  # the transition from dual step k into step k + 1
    np.testing.assert_array_equal(dk.graph.nodes[dk.kalman.dynamics[k]].A, p.A[t].T)
    np.testing.assert_array_equal(dk.graph.nodes[f"meas[{k}]"].C, p.B[t].T)
    assert dk.x == tuple(f"x[{k}]" for k in range(p.horizon + 1))
    last = dk.graph.nodes[f"obs[{p.horizon}]"].message  # the last dual state is not measured
    assert last.form == "canonical" and not np.any(last.precision)
    assert dk.graph.nodes["meas[0]"].label == "=|C=B'" and dk.graph.nodes["A[1]"].label == "A'"
    with pytest.raises(fg.ParameterError, match="LQRProblem"):
        dual_kalman_graph(None)


def test_correspondence_table_has_the_numbers():
    p = random_problem(4, 2, 1, 12, True)
    d = duality(p)
    rows = correspondence_table(d, 3)
    assert all(isinstance(r, Correspondence) for r in rows)
    names = [r.name for r in rows]
    for want in ("dynamics", "input matrix", "state weight", "input weight", "terminal weight", "value matrix",
                 "control precision", "feedback gain", "linear term"):
        assert want in names
    by = {r.name: r for r in rows}
    np.testing.assert_array_equal(by["state weight"].lqr_value, p.Q[3])
    np.testing.assert_allclose(by["input weight"].dual_value, p.R[3], rtol=1e-12)
    np.testing.assert_allclose(by["value matrix"].lqr_value, riccati(p)[2][3], rtol=1e-9)
    for r in rows:
        if r.max_abs_diff is not None:
            assert r.max_abs_diff <= 1e-9 * max(1.0, np.max(np.abs(r.lqr_value)))
    text = format_table(rows)
    assert len(text.splitlines()) == len(rows) + 2 and "value matrix" in text and "max |diff|" in text
    assert "LQR value" not in format_table(rows, values=False)
    with pytest.raises(fg.ParameterError, match="step"):
        correspondence_table(d, 12)


def test_side_by_side_drawing(tmp_path):
    p = random_problem(5, 2, 1, 8, False)
    d = duality(p)
    files = draw_side_by_side(d, tmp_path)
    for kind in ("lqr_dot", "dual_dot"):
        text = files[kind].read_text()
        assert text.lstrip().startswith("digraph") and text.rstrip().endswith("}")
    if shutil.which("dot"):
        assert files["png"].stat().st_size > 1000
        from PIL import Image

        parts = [Image.open(io.BytesIO(b)).size for b in
                 fg.view.render_many([files["lqr_dot"].read_text(), files["dual_dot"].read_text()], "png")]
        across = (sum(w for w, _ in parts) + 30, max(h for _, h in parts))
        stacked = (max(w for w, _ in parts), sum(h for _, h in parts) + 30)
        with Image.open(files["png"]) as im:
            assert 100 < im.width <= MAX_WIDTH and im.height > 100
            # side by side when that fits, else one above the other; never shrunk (the text stays legible)
            assert im.size == (across if across[0] <= MAX_WIDTH else stacked)
        svg = files["lqr_svg"].read_text()
        assert "<svg" in svg and 'id="msg:1"' in svg and "current" in svg  # numbered, the matched one marked
    plain = plain_dot(d.dual.graph, rankdir="RL")
    assert plain.startswith("digraph") and "rankdir=RL" in plain and '"meas[0]"' in plain


def test_duality_example_runs(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("duality_example", ROOT / "examples" / "duality.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.main(["--out", str(tmp_path), "--horizon", "15"])
    out = capsys.readouterr().out
    assert "correspondence" in out and "value matrix" in out
    assert all(len(line) <= 100 for line in out.splitlines() if " | " in line)  # the tables (paths may be long)
    assert res["max_rel_diff_P"] < 1e-10 and res["max_rel_diff_K"] < 1e-10
    assert Path(res["figure"]).stat().st_size > 1000
    assert "## LQR step t = 7" in Path(res["files"]["table"]).read_text()
    if shutil.which("dot"):
        assert 'id="step-data"' in Path(res["files"]["steps"]).read_text()
        from PIL import Image

        with Image.open(res["files"]["png"]) as im:  # the two graphs side by side, not one above the other
            assert im.width <= MAX_WIDTH and im.width > 1.3 * im.height
        # the matched messages of t = 0 are the current ones of their drawings, numbered and named in the titles
        d = duality(mod.cart_problem(15))
        k_lqr, k_dual = matched_messages(d, 0)
        for kind, k in (("lqr_svg", k_lqr), ("dual_svg", k_dual)):
            svg = Path(res["files"][kind]).read_text()
            assert re.search(rf'<g id="msg:{k}" class="edge message \w+ current"', svg), kind
            assert f"highlighted: message {k}" in svg


def test_matched_messages_carry_the_same_matrix():
    """The backward message on x_t of the LQR graph and the dual filter's forward message on xd_(T-t)."""
    p = random_problem(3, 2, 1, 6, False)
    d = duality(p)
    T = p.horizon
    for t in (0, 3, T - 1):
        k_lqr, k_dual = matched_messages(d, t)
        entry = d.lqr.posterior.schedule.entries[k_lqr - 1]  # the value message (see LQRGraph.value)
        dual_entry = fg.schedule(d.dual.graph).entries[k_dual - 1]
        assert dual_entry.edge == d.dual.kalman.predicted[T - t] and dual_entry.direction == "forward"
        prec = d.lqr.posterior.message(entry.node, entry.interface).to("canonical").precision / d.lqr.graph.alpha
        assert_rel(prec, riccati(p)[2][t], 1e-9)
        # the dual message itself, run on the dual graph, has the covariance P_t (the predicted, not the
        # filtered density: the forward message on x[T-t] comes after the measurement)
        dual_post = fg.run(d.dual.graph, fg.schedule(d.dual.graph))
        cov = dual_post.message(dual_entry.node, dual_entry.interface).to("moments").cov
        assert_rel(cov, riccati(p)[2][t], 1e-9)


def test_the_paired_step_through_and_the_markdown_table(tmp_path):
    p = random_problem(2, 2, 1, 4, False)
    d = duality(p)
    md = table_markdown(d)
    assert md.count("## LQR step t =") == 3 and "| value matrix |" in md
    rows = [line for line in md.splitlines() if line.startswith("| ")]
    assert len(rows) == 3 * (len(correspondence_table(d, 1)) + 2)  # with the header and its rule
    for line in rows:  # seven cells each: the | of p(u_t | x_t) is escaped, not a cell border
        assert len(re.split(r"(?<!\\)\|", line)) == 9, line
    text = format_values(correspondence_table(d, 1))
    assert all(len(line) <= 100 for line in text.splitlines()) and "\u2026" not in text  # nothing cut off
    P1 = np.array2string(d.P[1], precision=4, separator=", ").splitlines()
    assert all(row.strip() in text for row in P1)  # the value matrix, row by row
    if shutil.which("dot"):
        page = save_paired_steps(d, tmp_path / "paired.html").read_text()
        # one drawing per graph, the steps as data: the page grows with the horizon, not with its square
        assert page.count("<svg") == 2
        steps = json.loads(re.search(r'<script id="step-data" type="application/json">(.*?)</script>', page,
                                     re.S).group(1))
        assert [s["t"] for s in steps] == list(range(p.horizon - 1, -1, -1))
        for s in steps:
            assert (s["lqr"]["index"], s["dual"]["index"]) == matched_messages(d, s["t"])
            assert f"P_{s['t']}" in s["values"] and f"Pi_{p.horizon - s['t']}" in s["values"]
            assert f"LQR gain K_{s['t']}" in s["values"]


@pytest.mark.browser
@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz dot is not installed")
def test_the_paired_page_highlights_both_matched_messages_in_view_at_every_step(browser, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    p = random_problem(3, 2, 1, 5, False)
    d = duality(p)
    page = save_paired_steps(d, tmp_path / "paired.html")
    browser.get(page.resolve().as_uri())
    WebDriverWait(browser, 30).until(lambda b: b.find_element(By.TAG_NAME, "body").get_attribute("data-ready"))
    state = """
      var out = [];
      ["lqr-pane", "dual-pane"].forEach(function (id) {
        var pane = document.getElementById(id), cur = pane.querySelectorAll("g.message.current");
        var b = cur.length ? cur[0].getBoundingClientRect() : null, c = pane.getBoundingClientRect();
        out.push({n: cur.length, id: cur.length ? cur[0].id : null,
                  inside: b !== null && b.left >= c.left && b.right <= c.right && b.top >= c.top
                          && b.bottom <= c.bottom,
                  active: pane.querySelectorAll("g.factor.active").length});
      });
      return {panes: out, step: document.body.dataset.step, values: document.getElementById("values").textContent};
    """
    T = p.horizon
    for i, t in enumerate(range(T - 1, -1, -1)):
        if i:
            browser.find_element(By.ID, "next").click()
        st = browser.execute_script(state)
        k_lqr, k_dual = matched_messages(d, t)
        assert st["step"] == str(t)
        assert [q["id"] for q in st["panes"]] == [f"msg:{k_lqr}", f"msg:{k_dual}"]
        assert all(q["n"] == 1 and q["inside"] and q["active"] == 1 for q in st["panes"]), st
        assert f"P_{t}" in st["values"] and f"Pi_{T - t}" in st["values"]
    browser.find_element(By.ID, "zoom-in").click()
    st = browser.execute_script(state)
    assert all(q["inside"] for q in st["panes"]), st  # zooming keeps the highlighted messages in view
