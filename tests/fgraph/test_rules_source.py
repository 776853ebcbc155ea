"""Table-driven tests of the source and observation rules (fgraph.rules.source) against the dense model.

A source ``N(out; m, V)`` sends its own density, an observation ``N(value; in, V)`` the likelihood of its
edge; a clamp is the point mass. Each is sent in the form it was given in, with the scale that normalises it
(for a singular precision the constant over its range, the convention of an improper flat prior). The
message is checked with probes on its edge, and its scale also against closed forms and numerical
integration where it is a proper density.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate as si
import scipy.stats as ss

import fgraph as fg
from tests.fgraph.rulecheck import (
    LOG2PI,
    assert_close,
    assert_status,
    check_against_dense,
    element,
    elements,
    predict,
    rule_named,
    source_kwargs,
)

RTOL = 1e-8
STATUSES = ["definite", "singular", "zero"]


def _source_graph(kw, pp=None):
    g = fg.Graph("source")
    g.add(fg.Source(**kw), "x", name="n")
    if pp is not None:
        g.add(fg.Source(*pp), "x", name="probe")
    return g


def _observation_graph(kw, pp=None):
    g = fg.Graph("observation")
    g.add(fg.Observation(**kw), "x", name="n")
    if pp is not None:
        g.add(fg.Source(*pp), "x", name="probe")
    return g


def _obs_kwargs(rng, form, status, n, batch=()):
    kw = source_kwargs(rng, form, status, n, batch)
    if form == "moments":
        return {"value": kw["mean"], "cov": kw["cov"]}
    value = rng.standard_normal(tuple(batch) + (n,))
    return {"value": value, "precision": kw["precision"]}


CASES = [
    pytest.param(form, status, n, batch, id=f"{form}-{status}-n{n}{'-batch' if batch else ''}")
    for form in ("moments", "canonical")
    for status in STATUSES
    for n in (1, 3)
    for batch in ((), (2, 3))
    if n > 1 or status != "singular"
]


@pytest.mark.parametrize("form, status, n, batch", CASES)
def test_source(form, status, n, batch):
    rng = np.random.default_rng(3 + n)
    kw = source_kwargs(rng, form, status, n, batch)
    g = _source_graph(kw)
    node = g.nodes["n"]
    for rname in ("source_out_moments", "source_out_canonical"):
        rule = rule_named("source", "out", rname)
        _, pred = predict(rule, node, "out", {})
        if rule.out != form:
            assert pred is None, f"{rname} applies to a source given in {form} form"
            continue
        assert pred == status
        msg = rule(node)
        assert msg.form == form and msg.batch_shape == tuple(batch)
        assert_status(msg, pred)
        check_against_dense(lambda pp: _source_graph(kw, pp), "x", msg, rtol=RTOL)


@pytest.mark.parametrize("form, status, n, batch", CASES)
def test_observation(form, status, n, batch):
    """The likelihood ``N(value; in, V)`` (or with a possibly singular noise precision); zero noise
    covariance is a clamp, zero noise precision observes nothing."""
    rng = np.random.default_rng(30 + n)
    kw = _obs_kwargs(rng, form, status, n, batch)
    g = _observation_graph(kw)
    node = g.nodes["n"]
    assert node.clamped == (form == "moments" and status == "zero")
    for rname in ("observation_in_moments", "observation_in_canonical"):
        rule = rule_named("observation", "in", rname)
        _, pred = predict(rule, node, "in", {})
        if rule.out != form:
            assert pred is None
            continue
        assert pred == status
        msg = rule(node)
        assert msg.form == form and msg.batch_shape == tuple(batch)
        assert_status(msg, pred)
        check_against_dense(lambda pp: _observation_graph(kw, pp), "x", msg, rtol=RTOL)


def test_clamp_is_a_point_mass():
    g = fg.Graph("clamp")
    g.clamp("x", [1.0, -2.0], name="c")
    msg = rule_named("observation", "in", "observation_in_moments")(g.nodes["c"])
    assert msg.is_point_mass()
    assert_close(msg.mean, [1.0, -2.0], "value", RTOL)
    assert_close(msg.log_scale, 0.0, "scale", RTOL)


@pytest.mark.parametrize("n", [1, 2, 4])
def test_canonical_source_is_normalised(n):
    """A canonical source with a definite precision is a normalised density: its scale is
    ``(log|W| - n log 2 pi - xi' W^-1 xi) / 2``, and it agrees pointwise with scipy's density."""
    rng = np.random.default_rng(n)
    kw = source_kwargs(rng, "canonical", "definite", n)
    W, xi = kw["precision"], kw["xi"]
    msg = fg.Source(precision=W, xi=xi).message
    mean = np.linalg.solve(W, xi)
    expected = 0.5 * (np.linalg.slogdet(W)[1] - n * LOG2PI - xi @ mean)
    assert_close(msg.log_scale, expected, "log scale", RTOL)
    cov = np.linalg.solve(W, np.eye(n))
    for x in rng.standard_normal((5, n)):
        val = msg.log_scale - 0.5 * x @ W @ x + xi @ x
        assert_close(val, ss.multivariate_normal(mean, cov).logpdf(x), "log density", RTOL)


@pytest.mark.parametrize("case", ["wide", "batch", "ill-conditioned"])
def test_canonical_scale_is_the_normaliser_on_the_range(case):
    """The scale of a canonical source, whether its validation settles it from a Cholesky factor (clearly
    definite) or from eigenvalues (ill-conditioned): ``(log pdet W - rank log 2 pi - xi' W^+ xi) / 2`` over
    the eigenvalues above ``1e-12`` of the largest, computed here from ``eigh``; the same for a source given
    its mean and for an observation (``xi = W value``)."""
    rng = np.random.default_rng(7)
    if case == "ill-conditioned":
        U = np.linalg.qr(rng.standard_normal((3, 3)))[0]
        W = (U * np.array([1.0, 0.5, 1e-14])) @ U.T
    else:
        M = rng.standard_normal((3, 20, 20) if case == "batch" else (20, 20))
        W = M @ np.swapaxes(M, -1, -2) + 0.5 * np.eye(20)
    W = 0.5 * (W + np.swapaxes(W, -1, -2))
    xi = rng.standard_normal(W.shape[:-1])
    if case != "ill-conditioned":
        value = np.linalg.solve(W, xi[..., None])[..., 0]
        for other in (fg.Source(value, precision=W), fg.Observation(value, precision=W)):
            assert_close(other.message.log_scale, fg.Source(precision=W, xi=xi).message.log_scale,
                         "log scale from the mean", 1e-9)
    msg = fg.Source(precision=W, xi=xi).message
    w, V = np.linalg.eigh(W)
    keep = w > 1e-12 * np.abs(w).max(axis=-1, keepdims=True)
    proj = np.einsum("...ji,...j->...i", V, xi)
    expected = 0.5 * (np.where(keep, np.log(np.where(keep, w, 1.0)), 0.0).sum(-1) - keep.sum(-1) * LOG2PI
                      - np.where(keep, proj ** 2 / np.where(keep, w, 1.0), 0.0).sum(-1))
    assert_close(msg.log_scale, expected, "log scale", 1e-9)


def test_scalar_canonical_source_integrates_to_one():
    msg = fg.Source(precision=[[2.5]], xi=[1.5]).message
    W, xi, c = msg.precision[0, 0], msg.xi[0], float(msg.log_scale)
    mass, _ = si.quad(lambda x: np.exp(c - 0.5 * W * x * x + xi * x), -np.inf, np.inf, epsabs=1e-13)
    assert abs(mass - 1.0) < 1e-9


def test_partially_vague_source_scale_is_over_the_range():
    """A singular precision: the constant is the normaliser of the density on the range of W (flat on the
    rest), i.e. the pseudo-determinant convention; integrating out the flat direction numerically over a
    unit interval of it gives one."""
    U = np.linalg.qr(np.random.default_rng(1).standard_normal((2, 2)))[0]
    W = 3.0 * np.outer(U[:, 0], U[:, 0])
    xi = W @ np.array([0.4, -0.2])
    msg = fg.Source(precision=W, xi=xi).message
    c = float(msg.log_scale)

    def f(s, t):  # coordinates along the range (s) and the null space (t) of W
        x = s * U[:, 0] + t * U[:, 1]
        return np.exp(c - 0.5 * x @ W @ x + xi @ x)

    mass, _ = si.dblquad(f, 0.0, 1.0, -np.inf, np.inf, epsabs=1e-12)
    assert abs(mass - 1.0) < 1e-8


@pytest.mark.parametrize("form", ["moments", "canonical"])
def test_batched_source_elements(form):
    """Each element of a batched source's message is the unbatched source's message."""
    rng = np.random.default_rng(44)
    kw = source_kwargs(rng, form, "definite", 2, (4,))
    msg = fg.Source(**kw).message
    for (k,) in elements((4,)):
        one = fg.Source(**{key: v[k] for key, v in kw.items()}).message
        got = element(msg, (k,))
        for a, b in zip(got.native(), one.native()):
            assert_close(a, b, f"element {k}", RTOL)
        assert_close(got.log_scale, one.log_scale, f"scale of element {k}", RTOL)


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        pytest.param(
            {"mean": [0.0], "cov": [[1.0]], "precision": [[1.0]]},
            fg.ParameterError,
            "exactly one",
            id="cov_and_precision",
        ),
        pytest.param({"mean": [0.0]}, fg.ParameterError, "exactly one", id="neither"),
        pytest.param({"cov": [[1.0]]}, fg.ParameterError, "needs mean", id="cov_without_mean"),
        pytest.param(
            {"mean": [0.0], "cov": [[1.0]], "xi": [0.0]}, fg.ParameterError, "not xi", id="cov_with_xi"
        ),
        pytest.param(
            {"mean": [0.0], "precision": [[1.0]], "xi": [0.0]},
            fg.ParameterError,
            "not both",
            id="mean_and_xi",
        ),
        pytest.param({"mean": [0.0, 1.0], "cov": np.eye(3)}, fg.DimensionError, "cov of source", id="shape"),
        pytest.param(
            {"mean": [0.0, 1.0], "cov": [[1.0, 2.0], [2.0, 1.0]]},
            fg.ParameterError,
            "indefinite",
            id="indefinite",
        ),
    ],
)
def test_source_validation(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        fg.Source(**kwargs)


def _psd_cases():
    rng = np.random.default_rng(7)
    M = rng.standard_normal((3, 3))
    low = rng.standard_normal((3, 1))
    return {
        "identity": np.eye(3),
        "random definite": M @ M.T + 0.1 * np.eye(3),
        "rank one": low @ low.T,
        "tiny pivot": np.diag([1.0, 1e-13]),
        "zero": np.zeros((2, 2)),
        "batch, one singular": np.stack([np.eye(2), np.diag([1.0, 0.0])]),
    }


@pytest.mark.parametrize("case", sorted(_psd_cases()))
@pytest.mark.parametrize("param", ["cov", "precision"])
def test_node_status_from_its_validation_equals_covariance_status(case, param):
    """Nodes classify their covariance or precision from the eigenvalues their validation computes; that
    shortcut gives the status of the general classification (Cholesky first, then eigenvalues)."""
    from fgraph.model.nodes import Observation, Source, covariance_status

    mat = _psd_cases()[case]
    n = mat.shape[-1]
    mean = np.zeros(mat.shape[:-1])
    src = Source(mean, mat) if param == "cov" else Source(precision=mat)
    obs = Observation(mean, mat) if param == "cov" else Observation(mean, precision=mat)
    assert src.status == obs.status == covariance_status(mat)
    assert n == src.message.dim
