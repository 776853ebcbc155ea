"""Table-driven tests of the equality rules and product identities (fgraph.rules.equality) against the
dense model.

The equality node of degree 2, 3 and 4 sends the product of its other inbound messages. Each rule
(all canonical; one in moments and the rest canonical; all in moments; one in moments and one dual; the
dual backward rule) is applied directly with inbound messages of every status (positive definite, singular
PSD, degenerate: point mass in moments, vague in canonical form) and checked with probes on the outgoing
edge (see :mod:`tests.fgraph.rulecheck`). The product identities that give edge marginals and the evidence
(``product``, ``marginal``, ``log_integral``, ``dual_marginal``) are checked on a single edge with two
sources.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import fgraph as fg
from fgraph.messages import products
from fgraph.rules import equality as eq
from tests.dense import DenseModel
from tests.fgraph.rulecheck import (
    DUAL_BACKWARD,
    Spec,
    assert_close,
    check_rule,
    element,
    elements,
    rule_named,
    source_kwargs,
)

RTOL = 1e-8
STATUSES = ["definite", "singular", "zero"]


def _combos(k, n):
    sts = STATUSES if n > 1 else ["definite", "zero"]
    return list(itertools.product(sts, repeat=k))


def _cases(degree_inputs):
    out = []
    for degree, n in degree_inputs:
        for combo in _combos(degree - 1, n):
            out.append(pytest.param(degree, n, combo, id=f"deg{degree}-n{n}-{'-'.join(combo)}"))
    return out


def _node(degree):
    return lambda: fg.Equality(degree)


def _others(degree, out):
    return [f"x{i}" for i in range(1, degree + 1) if f"x{i}" != out]


CASES = _cases([(2, 1), (2, 3), (3, 1), (3, 3), (4, 2)])


@pytest.mark.parametrize("out_index", [0, -1], ids=["out_first", "out_last"])
@pytest.mark.parametrize("degree, n, statuses", CASES)
def test_equality_canonical(degree, n, statuses, out_index):
    out = f"x{(1, degree)[out_index]}"
    specs = {i: Spec("canonical", s) for i, s in zip(_others(degree, out), statuses)}
    got = check_rule(
        rule_named("equality", out, "equality_canonical"), _node(degree), out, specs, seed=1, n=n, rtol=RTOL
    )
    assert got.predicted is not None and got.raised is None


@pytest.mark.parametrize("degree, n, statuses", CASES)
def test_equality_mixed(degree, n, statuses):
    """One message in moments (the first of the others), the rest canonical; inversion-free for every
    status, so a point mass meets a vague message exactly."""
    out = "x2" if degree > 2 else "x1"
    others = _others(degree, out)
    specs = {
        i: Spec("moments" if k == 0 else "canonical", s) for k, (i, s) in enumerate(zip(others, statuses))
    }
    got = check_rule(
        rule_named("equality", out, "equality_mixed"), _node(degree), out, specs, seed=2, n=n, rtol=RTOL
    )
    assert got.predicted == statuses[0] and got.raised is None


@pytest.mark.parametrize("degree, n, statuses", CASES)
def test_equality_moments(degree, n, statuses):
    """All in moments: pairwise products; risky (may raise) when more than one message is not definite."""
    out = "x1"
    specs = {i: Spec("moments", s) for i, s in zip(_others(degree, out), statuses)}
    got = check_rule(
        rule_named("equality", out, "equality_moments"), _node(degree), out, specs, seed=3, n=n, rtol=RTOL
    )
    assert got.predicted is not None
    if sum(s != "definite" for s in statuses) <= 1:
        assert not got.predicted.startswith("?") and got.raised is None


def _dual_cases():
    out = []
    for degree, n in ((3, 1), (3, 3), (4, 2)):
        for combo in _combos(degree - 2, n):
            for dform, dstat in DUAL_BACKWARD:
                if n == 1 and dstat == "singular":
                    continue
                out.append(
                    pytest.param(
                        degree,
                        n,
                        combo,
                        dstat,
                        dform,
                        id=f"deg{degree}-n{n}-{'-'.join(combo)}-dual_{dform}_{dstat}",
                    )
                )
    return out


@pytest.mark.parametrize("degree, n, statuses, dual_status, dual_form", _dual_cases())
def test_equality_mixed_dual(degree, n, statuses, dual_status, dual_form):
    """One message in moments, one dual, the rest canonical: the product in moments (no scale)."""
    out = "x1"
    others = _others(degree, out)
    specs = {others[0]: Spec("moments", statuses[0]), others[1]: Spec("dual", dual_status, dual_form)}
    for i, s in zip(others[2:], statuses[1:]):
        specs[i] = Spec("canonical", s)
    got = check_rule(
        rule_named("equality", out, "equality_mixed_dual"), _node(degree), out, specs, seed=4, n=n, rtol=RTOL
    )
    assert got.predicted is not None and got.raised is None
    assert got.result.log_scale is None


def _dual_rule_cases():
    out = []
    for degree, n in ((2, 1), (2, 3), (3, 1), (3, 3), (4, 2)):
        for fwd in ["definite", "zero"] if n == 1 else STATUSES:
            for rest in _combos(degree - 2, n):
                for dform, dstat in DUAL_BACKWARD:
                    if n == 1 and dstat == "singular":
                        continue
                    out.append(
                        pytest.param(
                            degree,
                            n,
                            fwd,
                            rest,
                            dstat,
                            dform,
                            id=f"deg{degree}-n{n}-fwd_{fwd}-{'-'.join(rest) or 'none'}-dual_{dform}_{dstat}",
                        )
                    )
    return out


@pytest.mark.parametrize("degree, n, fwd, rest, dual_status, dual_form", _dual_rule_cases())
def test_equality_dual(degree, n, fwd, rest, dual_status, dual_form):
    """Backward dual message (Loeliger et al. 2007, Table 6 with an identity branch): implies the dense
    marginal of the outgoing edge together with the forward message on it."""
    out = "x1"
    others = _others(degree, out)
    specs = {out: Spec("moments", fwd), others[0]: Spec("dual", dual_status, dual_form)}
    for i, s in zip(others[1:], rest):
        specs[i] = Spec("canonical", s)
    got = check_rule(
        rule_named("equality", out, "equality_dual"), _node(degree), out, specs, seed=5, n=n, rtol=RTOL
    )
    assert got.predicted == "dual" and got.raised is None


@pytest.mark.parametrize("rule", ["equality_canonical", "equality_mixed", "equality_moments"])
def test_batches(rule):
    """Batch shape (2, 3) with one input unbatched: element-wise equal to the unbatched rule and dense."""
    r = rule_named("equality", "x3", rule)
    forms = {
        "equality_canonical": ("canonical",) * 3,
        "equality_mixed": ("moments", "canonical", "canonical"),
        "equality_moments": ("moments",) * 3,
    }[rule]
    specs = {
        "x1": Spec(forms[0], "singular"),
        "x2": Spec(forms[1], "definite"),
        "x4": Spec(forms[2], "definite"),
    }
    got = check_rule(r, _node(4), "x3", specs, seed=6, n=2, batch=(2, 3), rtol=RTOL)
    for idx in elements((2, 3)):
        msgs = {i: element(m, idx) for i, m in got.messages.items()}
        args = [msgs[i] for i in ("x1", "x2", "x4")]
        single = r(got.graph.nodes["n"], *args, out="x3")
        one = element(got.result, idx)
        for a, b in zip(one.native(), single.native()):
            assert_close(a, b, f"element {idx}", RTOL)
        assert_close(one.log_scale, single.log_scale, f"scale of element {idx}", RTOL)


def test_degree_two_mixed_passes_the_message_through():
    """A degree-2 equality node forwards its single inbound message unchanged."""
    node = fg.Equality(2)
    node.name = "eq"
    m = fg.Gaussian.moments([1.0, 2.0], np.diag([1.0, 0.0]))
    assert eq.equality_mixed(node, m, out="x2") is m


# --------------------------------------------------------------------------- the product identities
def _edge_graph(ka, kb):
    g = fg.Graph("edge")
    g.add(fg.Source(**ka), "x", name="a")
    g.add(fg.Source(**kb), "x", name="b")
    return g


def _dual_ok(fwd_status, bwd_status, bwd_form):
    """A moment-form backward message has a dual pair where V_fwd + V_bwd is invertible (for n = 3 and
    these random matrices: unless one is zero and the other not definite)."""
    if bwd_form == "canonical":
        return True
    return "definite" in (fwd_status, bwd_status) or (fwd_status, bwd_status) == ("singular", "singular")


PRODUCT_CASES = [
    pytest.param(fa, sa, fb, sb, n, id=f"{fa}_{sa}-{fb}_{sb}-n{n}")
    for n in (1, 3)
    for fa in ("moments", "canonical")
    for fb in ("moments", "canonical")
    for sa in (STATUSES if n > 1 else ["definite", "zero"])
    for sb in (STATUSES if n > 1 else ["definite", "zero"])
]


@pytest.mark.parametrize("fa, sa, fb, sb, n", PRODUCT_CASES)
def test_product_marginal_log_integral(fa, sa, fb, sb, n):
    """``product``, ``marginal`` and ``log_integral`` of the two messages on an edge against the dense
    marginal and log evidence; where the dense product is improper or contradictory, a NumericalError."""
    rng = np.random.default_rng(12 + n)
    ka, kb = source_kwargs(rng, fa, sa, n), source_kwargs(rng, fb, sb, n)
    if sa == sb == "zero" and fa == fb == "moments":
        kb["mean"] = ka["mean"]  # two point masses: identical (redundant) ones
    g = _edge_graph(ka, kb)
    a, b = g.nodes["a"].message, g.nodes["b"].message
    dm = DenseModel(g)
    try:
        dm.solve()
        proper = True
    except ValueError:
        proper = False
    if not proper:
        with pytest.raises(fg.NumericalError):
            products.marginal(a, b, edge="x")
        with pytest.raises(fg.NumericalError):
            products.log_integral(a, b, edge="x")
        return
    m_ref, V_ref = dm.marginal("x")
    for x, y in ((a, b), (b, a)):
        p = products.marginal(x, y, edge="x")
        assert p.form == "moments"
        assert_close(p.mean, m_ref, "marginal mean", RTOL)
        assert_close(p.cov, V_ref, "marginal cov", RTOL)
        assert_close(products.log_integral(x, y), dm.logZ, "log integral", RTOL)
        prod = products.product(x, y)
        if prod.form == "moments":
            assert_close(prod.mean, m_ref, "product mean", RTOL)
            assert_close(prod.log_scale, dm.logZ, "product scale", RTOL)


def test_marginal_of_two_vague_messages_names_the_edge():
    with pytest.raises(fg.NumericalError, match="edge 'x7'.*improper"):
        products.marginal(fg.Gaussian.vague(2), fg.Gaussian.vague(2), edge="x7")
    with pytest.raises(fg.NumericalError, match="edge 'x7'"):
        products.log_integral(fg.Gaussian.vague(2), fg.Gaussian.vague(2), edge="x7")


def test_log_integral_of_dual_messages_refuses():
    f = fg.Gaussian.moments([0.0], [[1.0]])
    d = fg.Gaussian.moments([1.0], [[2.0]]).to("dual", ref=f)
    with pytest.raises(fg.NumericalError, match="no scale"):
        products.log_integral(f, d, edge="x")


@pytest.mark.parametrize(
    "fwd_status, bwd_status, bwd_form",
    [
        pytest.param(f, b, bf, id=f"{f}-{bf}_{b}")
        for f in STATUSES
        for b in STATUSES
        for bf in ("moments", "canonical")
        if _dual_ok(f, b, bf)
    ],
)
def test_dual_marginal(fwd_status, bwd_status, bwd_form):
    """``dual_marginal(fwd, bwd.to('dual', ref=fwd))`` is the dense marginal (also through ``product``)."""
    rng = np.random.default_rng(21)
    n = 3
    kf, kb = source_kwargs(rng, "moments", fwd_status, n), source_kwargs(rng, bwd_form, bwd_status, n)
    g = _edge_graph(kf, kb)
    f, b = g.nodes["a"].message, g.nodes["b"].message
    d = b.to("dual", ref=f)
    dm = DenseModel(g)
    dm.solve()
    m_ref, V_ref = dm.marginal("x")
    for p in (products.dual_marginal(f, d), products.product(f, d), products.product(d, f)):
        assert_close(p.mean, m_ref, "mean", RTOL)
        assert_close(p.cov, V_ref, "cov", RTOL)


@pytest.mark.parametrize("rule", ["equality_dual", "equality_mixed_dual"])
def test_batched_dual_rules(rule):
    """Dual inputs and outputs with batch shape (3,): element-wise the dense marginals."""
    specs = {
        "x1": Spec("moments", "singular"),
        "x2": Spec("dual", "singular", "canonical"),
        "x3": Spec("canonical", "definite"),
    }
    if rule == "equality_mixed_dual":
        specs = {"x2": Spec("moments", "definite"), "x3": Spec("dual", "definite", "moments")}
    got = check_rule(
        rule_named("equality", "x1", rule), _node(3), "x1", specs, seed=8, n=3, batch=(3,), rtol=RTOL
    )
    assert got.result.batch_shape == (3,)
