"""Notebook displays (fgraph.messages.html): messages, posteriors, chains and models show what they hold."""

import shutil

import numpy as np
import pytest

import fgraph as fg


def test_a_gaussian_shows_its_form_and_parameters_and_a_batch_its_shape():
    shown = fg.Gaussian.moments([1.5, -2.0], np.diag([4.0, 0.25]))._repr_html_()
    assert "moments" in shown and "1.5" in shown and "0.25" in shown and "log scale" in shown
    batch = fg.Gaussian.canonical(np.zeros((3, 8)), np.broadcast_to(np.eye(8), (3, 8, 8)))._repr_html_()
    assert "batch shape" in batch and "(3,)" in batch and "8 x 8 matrix" in batch and "precision" in batch


def test_a_posterior_shows_its_marginals_and_evidence():
    g = fg.Graph("shown")
    g.source("x", [0.0], 4.0)
    g.observe("x", 2.0, 4.0)
    shown = fg.infer(g)._repr_html_()
    assert "posterior of graph" in shown and "[1.]" in shown and "log evidence" in shown and "-2.20866" in shown


def _chain():
    sec = fg.Graph("walk section")
    sec.measurement([[1.0]], "xf", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step([[0.1], [0.4], [0.2]]), 1.0, name="y")
    sec.source("w", [0.0], 0.5, name="w")
    sec.addition("x_next", "xf", "w", name="plus")
    head = fg.Graph("prior")
    head.source("x", [0.0], 1.0, name="prior")
    return fg.Chain(sec, 3, carry=("x", "x_next"), head=head)


def test_a_chain_and_its_posterior_show_the_sections_the_plan_and_the_ends():
    chain = _chain()
    shown = chain._repr_html_()
    assert "sections" in shown and "x -&gt; x_next" in shown and "prior" in shown
    if shutil.which("dot"):
        assert "<svg" in shown
    post = fg.run(chain)._repr_html_()
    assert "plan" in post and "x[0]" in post and "x[3]" in post and "log evidence" in post


def test_a_model_and_its_posterior_show_the_graph_and_the_named_variables():
    m = fg.Model("shown")
    w = m.normal([0.0, 0.0], 1.0, name="w")
    m.observe(w, [1.0, 0.0], cov=1.0)
    post = m.infer()._repr_html_()
    assert "posterior of model" in post and "w" in post and "messages" in post
    if not shutil.which("dot"):
        pytest.skip("Graphviz dot is not installed")
    assert "<svg" in m._repr_svg_()
