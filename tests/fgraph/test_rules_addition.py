"""Table-driven tests of the addition and subtraction rules (fgraph.rules.addition) against the dense model.

For ``out = in1 + in2`` and ``out = in1 - in2``, every outgoing interface and every combination of inbound
forms (moments / canonical) and statuses (positive definite, singular PSD, degenerate: a point mass in
moments, the vague message in canonical form) is applied directly and checked with probes on the outgoing
edge (see :mod:`tests.fgraph.rulecheck`). Rules whose check calls the result "risky" may raise
NumericalError, but only where the dense model has no message of that form. Dual rules are checked
through the marginal they imply with the forward message they refer to.
"""

from __future__ import annotations

import numpy as np
import pytest

import fgraph as fg
from fgraph.rules import addition as add
from tests.fgraph.rulecheck import (
    DUAL_BACKWARD,
    Spec,
    assert_close,
    check_rule,
    element,
    elements,
    rule_named,
    source_kwargs,
    tiny_graph,
)

RTOL = 1e-8

KINDS = {"addition": fg.Addition, "subtraction": fg.Subtraction}
FORMS = ["moments", "canonical"]
STATUSES = ["definite", "singular", "zero"]
OTHERS = {"out": ("in1", "in2"), "in1": ("out", "in2"), "in2": ("out", "in1")}


def _rule(kind, iface, fa, fb):
    return rule_named(kind, iface, f"{kind}_{iface}_{fa}_{fb}")


CASES = [
    pytest.param(kind, iface, fa, fb, sa, sb, n, id=f"{kind}_{iface}_{fa}_{fb}-{sa}-{sb}-n{n}")
    for kind in KINDS
    for iface in ("out", "in1", "in2")
    for fa in FORMS
    for fb in FORMS
    for n in (1, 3)
    for sa in STATUSES
    for sb in STATUSES
    if n > 1 or "singular" not in (sa, sb)
]


@pytest.mark.parametrize("kind, iface, fa, fb, sa, sb, n", CASES)
def test_rule_against_dense(kind, iface, fa, fb, sa, sb, n):
    rule = _rule(kind, iface, fa, fb)
    (ia, _), (ib, _) = rule.inputs
    assert {ia, ib} == set(OTHERS[iface])
    got = check_rule(rule, KINDS[kind], iface, {ia: Spec(fa, sa), ib: Spec(fb, sb)}, seed=n, n=n, rtol=RTOL)
    assert got.predicted is not None, "the addition rules apply to every input status"
    if got.raised is not None:
        # only the canonical-canonical identity needs W_a + W_b definite
        assert (fa, fb) == ("canonical", "canonical") and "definite" not in (sa, sb), got.raised


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("iface", ["in1", "in2"])
@pytest.mark.parametrize("fwd_status", STATUSES)
@pytest.mark.parametrize("bwd_form, bwd_status", DUAL_BACKWARD)
def test_dual_rule(kind, iface, fwd_status, bwd_form, bwd_status):
    """The dual pair passes through a sum unchanged (negated toward the subtrahend)."""
    other = "in2" if iface == "in1" else "in1"
    specs = {
        iface: Spec("moments", fwd_status),
        other: Spec("moments", "definite"),
        "out": Spec("dual", bwd_status, bwd_form),
    }
    got = check_rule(
        rule_named(kind, iface, f"{kind}_{iface}_dual"), KINDS[kind], iface, specs, seed=7, n=3, rtol=RTOL
    )
    assert got.predicted == "dual"
    sign = -1.0 if (kind, iface) == ("subtraction", "in2") else 1.0
    assert np.array_equal(got.result.xi_tilde, sign * got.messages["out"].xi_tilde)
    assert np.array_equal(got.result.W_tilde, got.messages["out"].W_tilde)


def test_no_dual_rule_forward():
    """``out`` is the forward side of a sum: no dual rule is registered for it."""
    for kind in KINDS:
        assert not [r for r in fg.rules.candidates(kind, "out") if r.out == "dual"]


# --------------------------------------------------------------------------- batches
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("iface", ["out", "in1", "in2"])
@pytest.mark.parametrize("fa, fb", [(a, b) for a in FORMS for b in FORMS])
def test_batches(kind, iface, fa, fb):
    """Batch shape (2, 3) on both inputs, and one input unbatched (broadcast): element-wise equal to the
    unbatched rule and to the dense model."""
    rule = _rule(kind, iface, fa, fb)
    (ia, _), (ib, _) = rule.inputs
    got = check_rule(
        rule,
        KINDS[kind],
        iface,
        {ia: Spec(fa, "definite"), ib: Spec(fb, "singular")},
        seed=5,
        n=2,
        batch=(2, 3),
        rtol=RTOL,
    )
    res, msgs = got.result, got.messages
    for idx in elements((2, 3)):
        single = rule(None, element(msgs[ia], idx), element(msgs[ib], idx))
        one = element(res, idx)
        for a, b in zip(one.native(), single.native()):
            assert_close(a, b, f"element {idx}", RTOL)
        assert_close(one.log_scale, single.log_scale, f"scale of element {idx}", RTOL)
    # broadcasting: one batched, one unbatched input
    rng = np.random.default_rng(9)
    kw = {ia: source_kwargs(rng, fa, "definite", 2, (4,)), ib: source_kwargs(rng, fb, "definite", 2)}
    g = tiny_graph(KINDS[kind], kw)
    a, b = g.nodes[f"src_{ia}"].message, g.nodes[f"src_{ib}"].message
    res = rule(g.nodes["n"], a, b)
    assert res.batch_shape == (4,)
    for k in range(4):
        single = rule(g.nodes["n"], element(a, (k,)), b)
        for x, y in zip(element(res, (k,)).native(), single.native()):
            assert_close(x, y, f"broadcast element {k}", RTOL)


# --------------------------------------------------------------------------- the identities themselves
def test_point_mass_plus_vague_is_vague():
    """The mixed sum of a point mass and the vague message is exactly vague (inversion-free)."""
    a = fg.Gaussian.point([1.0, -2.0])
    b = fg.Gaussian.vague(2)
    s = add.sum_mixed(a, b)
    assert s.form == "canonical" and not np.any(s.precision) and not np.any(s.xi)
    assert_close(s.log_scale, 0.0, "scale", RTOL)


def test_sum_of_point_masses_is_a_point_mass():
    a = fg.Gaussian.point([1.0, -2.0])
    b = fg.Gaussian.point([0.5, 0.25])
    s = add.sum_messages(a, b)
    assert s.form == "moments" and not np.any(s.cov)
    assert_close(s.mean, [1.5, -1.75], "mean", RTOL)


def test_sum_canonical_of_two_vague_messages_raises():
    """Both inputs vague: the sum has infinite mass; the canonical identity refuses it clearly."""
    with pytest.raises(fg.NumericalError, match="sum of the two precisions"):
        add.sum_canonical(fg.Gaussian.vague(2), fg.Gaussian.vague(2))


def test_a_sum_of_two_vague_canonical_messages_is_refused_naming_the_sum_of_their_precisions():
    vague = fg.Gaussian("canonical", np.zeros(2), np.zeros((2, 2)), np.array(0.0))
    with pytest.raises(fg.NumericalError,
                       match=r"^the sum of the two precisions \(sum of canonical messages\) is not positive"):
        add.sum_canonical(vague, vague)


@pytest.mark.parametrize("n, match", [
    (2, r"^cannot solve with the matrix I \+ W V \(sum of a moment-form and a canonical message\): it is singular"),
    (1, r"^the matrix I \+ W V \(sum of a moment-form and a canonical message\) has a non-positive determinant")])
def test_a_mixed_sum_of_messages_that_are_no_density_names_the_matrix(n, match):
    # (no valid messages: a precision -V^-1 makes I + W V = 0, and -2 V^-1 makes its determinant -1 in 1-D)
    a = fg.Gaussian.moments(np.zeros(n), np.eye(n))
    b = fg.Gaussian("canonical", np.zeros(n), -np.eye(n) * (1.0 if n == 2 else 2.0), np.array(0.0))
    with pytest.raises(fg.NumericalError, match=match):
        add.sum_mixed(a, b)
