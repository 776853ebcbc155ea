"""Table-driven tests of the matrix node's rules (fgraph.rules.matmul) against the dense joint Gaussian.

Each case builds the node ``out = A in`` with sources realising the inbound message, applies one rule
directly and checks the message with probes on the outgoing edge (see :mod:`tests.fgraph.rulecheck`).
Matrices: scalar, square, tall, wide, singular and zero; inbound messages: positive definite, singular
PSD and degenerate (point mass in moment form, vague in canonical form); batches on the messages and on
``A``. Where a rule's check refuses (``None``) the documented condition is asserted instead.
"""

from __future__ import annotations

import numpy as np
import pytest

import fgraph as fg
from fgraph.rules import matmul as mm
from tests.dense import DenseModel
from tests.fgraph.rulecheck import (
    DUAL_BACKWARD,
    Spec,
    assert_close,
    check_against_dense,
    check_rule,
    element,
    elements,
    matrix,
    predict,
    rule_named,
    source_kwargs,
    spd,
    tiny_graph,
)

RTOL = 1e-8

# (id, rows, cols, kind)
MATRICES = [
    ("scalar", 1, 1, "full"),
    ("square3", 3, 3, "full"),
    ("tall4x2", 4, 2, "full"),
    ("wide2x4", 2, 4, "full"),
    ("singular3", 3, 3, "singular"),
    ("zero2x3", 2, 3, "zero"),
    ("wide1x3", 1, 3, "full"),
]
STATUSES = ["definite", "singular", "zero"]


def _A(mid):
    k, (_, m, n, kind) = next((k, x) for k, x in enumerate(MATRICES) if x[0] == mid)
    rng = np.random.default_rng(100 + k)
    A = matrix(rng, m, n, kind)
    if mid == "scalar":
        A = np.array([[-1.7]])
    return A


def _ranks(A):
    m, n = A.shape[-2:]
    r = np.linalg.matrix_rank(A)
    return {"row": r == m, "col": r == n, "inv": m == n and r == n, "zero": not np.any(A)}


def _applies(rule, A, status):
    """Where each rule documents that it applies."""
    k = _ranks(A)
    return {
        "matmul_out_moments": True,
        "matmul_out_canonical": k["inv"],
        "matmul_out_canonical_wide": k["row"] and not k["inv"] and status != "zero",
        "matmul_out_vague": k["row"] and not k["inv"] and status == "zero",
        "matmul_in_canonical": True,
        "matmul_in_moments": k["inv"],
        "matmul_in_dual": True,
    }[rule]


RULES = [
    # (rule name, outgoing interface, inbound interface, form it reads)
    ("matmul_out_moments", "out", "in", "moments"),
    ("matmul_out_canonical", "out", "in", "canonical"),
    ("matmul_out_canonical_wide", "out", "in", "canonical"),
    ("matmul_in_canonical", "in", "out", "canonical"),
    ("matmul_in_moments", "in", "out", "moments"),
]

CASES = [
    pytest.param(r, mid, st, id=f"{r[0]}-{mid}-{st}")
    for r in RULES
    for mid, m, n, _ in MATRICES
    for st in STATUSES
    if not (st == "singular" and (n if r[1] == "out" else m) == 1)
]


@pytest.mark.parametrize("spec, mid, status", CASES)
def test_rule_against_dense(spec, mid, status):
    name, out, inb, form = spec
    A = _A(mid)
    rule = rule_named("matmul", out, name)
    got = check_rule(rule, lambda: fg.MatMul(A), out, {inb: Spec(form, status)}, seed=3, rtol=RTOL)
    assert (got.predicted is not None) == _applies(name, A, status), (
        f"{name} check returned {got.predicted!r} for A {mid} and a {status} message"
    )
    if got.raised is not None:
        assert name == "matmul_out_canonical_wide", f"{name} raised {got.raised}"


@pytest.mark.parametrize("mid", [m[0] for m in MATRICES])
def test_vague_through_matrix(mid):
    """A vague message through A: stays vague (zero precision); for invertible A the scale is 1/|det A|
    (checked against the dense model); through a wide A the mass is infinite, so no scale is carried."""
    A = _A(mid)
    k = _ranks(A)
    make = lambda: fg.MatMul(A)
    kw = {"in": {"precision": np.zeros((A.shape[1],) * 2)}}
    g = tiny_graph(make, kw)
    x = g.nodes["src_in"].message
    node = g.nodes["n"]
    applied = []
    for name in ("matmul_out_canonical", "matmul_out_canonical_wide", "matmul_out_vague"):
        rule = rule_named("matmul", "out", name)
        _args, pred = predict(rule, node, "out", {"in": x})
        if pred is None:
            continue
        applied.append(name)
        res = rule(node, x)
        assert pred == "zero" and not np.any(res.precision) and not np.any(res.xi)
        if name == "matmul_out_vague":
            assert res.log_scale is None
            # the dense model agrees that the message is not a finite measure
            with pytest.raises(ValueError):
                DenseModel(tiny_graph(make, kw, "out", (np.zeros(A.shape[0]), np.eye(A.shape[0])))).solve()
        else:
            assert_close(res.log_scale, -np.log(abs(np.linalg.det(A))), "log scale", RTOL)
    expected = ["matmul_out_canonical"] if k["inv"] else ["matmul_out_vague"] if k["row"] else []
    assert applied == expected


def test_canonical_with_no_information_on_null_space_is_refused_numerically():
    """Pushing forward through a wide A a message that is flat along the null space of A: the integral
    is infinite; the wide rule's check says "risky" and the rule raises NumericalError, as the dense model
    says the message is not representable."""
    rng = np.random.default_rng(5)
    A = matrix(rng, 2, 4)
    W = A.T @ spd(rng, 2) @ A  # information only along the row space of A
    W = 0.5 * (W + W.T)
    make = lambda: fg.MatMul(A)
    kw = {"in": {"precision": W, "xi": W @ rng.standard_normal(4)}}
    g = tiny_graph(make, kw)
    rule = rule_named("matmul", "out", "matmul_out_canonical_wide")
    _, pred = predict(rule, g.nodes["n"], "out", {"in": g.nodes["src_in"].message})
    assert pred == "?singular"
    assert not DenseModel(g).representable("out")
    with pytest.raises(fg.NumericalError, match=r"^the information along the null space of the matrix \(pushing a "
                                                 r"canonical message forward\) is not positive definite"):
        rule(g.nodes["n"], g.nodes["src_in"].message)


@pytest.mark.parametrize("mid", ["scalar", "square3", "tall4x2", "wide2x4", "singular3"])
def test_dual_rule(mid):
    """matmul_in_dual: xi_t = A' xi_t_out, W_t = A' W_t_out A, against the forward message on in; the
    implied marginal on ``in`` is the dense one (backward message from a source in either form)."""
    A = _A(mid)
    for fwd_status in ("definite", "singular", "zero"):
        for bwd_form, bwd_status in DUAL_BACKWARD:
            got = check_rule(
                rule_named("matmul", "in", "matmul_in_dual"),
                lambda: fg.MatMul(A),
                "in",
                {"in": Spec("moments", fwd_status), "out": Spec("dual", bwd_status, bwd_form)},
                seed=11,
                rtol=RTOL,
            )
            assert got.predicted == "dual"


# --------------------------------------------------------------------------- batches
BATCHES = [
    # (id, message batch, matrix batch)
    ("messages", (3,), ()),
    ("matrix", (), (3,)),
    ("both", (2, 3), (2, 3)),
    ("broadcast", (3,), (2, 1)),
]


def _batched_A(rng, shape, m, n):
    return np.stack([matrix(rng, m, n) for _ in range(int(np.prod(shape)))]).reshape(shape + (m, n))


@pytest.mark.parametrize(
    "name, out, inb, form",
    [r[:4] for r in RULES if r[0] != "matmul_out_canonical_wide"]
    + [("matmul_out_canonical_wide", "out", "in", "canonical")],
)
@pytest.mark.parametrize("bid, mbatch, abatch", BATCHES, ids=[b[0] for b in BATCHES])
def test_batches(name, out, inb, form, bid, mbatch, abatch):
    """Batched messages and matrices: each element matches the dense model and the unbatched rule."""
    rng = np.random.default_rng(17)
    m, n = (2, 4) if name == "matmul_out_canonical_wide" else (3, 3)
    A = _batched_A(rng, abatch, m, n) if abatch else matrix(rng, m, n)
    rule = rule_named("matmul", out, name)
    dim = n if inb == "in" else m
    full = np.broadcast_shapes(mbatch, abatch)
    got = check_rule(
        rule,
        lambda: fg.MatMul(A),
        out,
        {inb: Spec(form, "definite")},
        seed=4,
        batch=mbatch,
        node_batch=abatch,
        rtol=RTOL,
        dense_node=lambda: fg.MatMul(np.broadcast_to(A, full + A.shape[-2:])),
    )
    res = got.result
    assert res is not None
    x = got.messages[inb]
    for idx in elements(full):
        Ai = np.broadcast_to(A, full + A.shape[-2:])[idx]
        xi = element(x, idx)
        g = fg.Graph("one")
        node = fg.MatMul(Ai)
        g.add(node, "out", "in", name="n")
        single = rule(node, xi)
        one = element(res, idx)
        for a, b, what in zip(one.native(), single.native(), ("first parameter", "second parameter")):
            assert_close(a, b, f"{what} of element {idx}", RTOL)
        assert_close(one.log_scale, single.log_scale, f"scale of element {idx}", RTOL)
    assert dim == x.dim


def test_batched_matrix_with_mixed_ranks_is_refused_where_any_element_is_singular():
    """The rank facts of a batch of matrices are the worst case over the batch: an invertible-only rule
    is refused if one element is singular."""
    rng = np.random.default_rng(2)
    A = np.stack([matrix(rng, 3, 3), matrix(rng, 3, 3, "singular")])
    node = fg.MatMul(A)
    assert not node.ranks["invertible"]
    kw = source_kwargs(rng, "canonical", "definite", 3)
    x = fg.Gaussian.canonical(kw["xi"], kw["precision"])
    assert predict(rule_named("matmul", "out", "matmul_out_canonical"), node, "out", {"in": x})[1] is None
    y = fg.Gaussian.moments(rng.standard_normal(3), np.eye(3))
    assert predict(rule_named("matmul", "in", "matmul_in_moments"), node, "in", {"out": y})[1] is None


def test_pushforward_canonical_matches_dense_for_random_wide_matrices():
    """pushforward_canonical (used by the wide rule and by the measurement block) for several shapes."""
    rng = np.random.default_rng(8)
    for m, n in ((1, 2), (2, 3), (2, 5), (3, 4)):
        A = matrix(rng, m, n)
        kw = {"in": source_kwargs(rng, "canonical", "definite", n)}

        def make(A=A):
            return fg.MatMul(A)

        g = tiny_graph(make, kw)
        res = mm.pushforward_canonical(A, g.nodes["src_in"].message)
        check_against_dense(
            lambda pp, kw=kw, make=make: tiny_graph(make, kw, "out", pp), "out", res, rtol=RTOL
        )


@pytest.mark.parametrize("bid, mbatch, abatch", BATCHES, ids=[b[0] for b in BATCHES])
def test_batched_dual_rule(bid, mbatch, abatch):
    """matmul_in_dual with batched forward and backward messages and a batch of matrices."""
    rng = np.random.default_rng(23)
    A = _batched_A(rng, abatch, 2, 3) if abatch else matrix(rng, 2, 3)
    full = np.broadcast_shapes(mbatch, abatch)
    got = check_rule(
        rule_named("matmul", "in", "matmul_in_dual"),
        lambda: fg.MatMul(A),
        "in",
        {"in": Spec("moments", "definite"), "out": Spec("dual", "singular", "canonical")},
        seed=6,
        batch=mbatch,
        node_batch=abatch,
        rtol=RTOL,
        dense_node=lambda: fg.MatMul(np.broadcast_to(A, full + A.shape[-2:])),
    )
    assert got.result.batch_shape == full


def _rank_cases():
    rng = np.random.default_rng(11)
    tall = rng.standard_normal((6, 3))
    return {
        "square": rng.standard_normal((4, 4)),
        "wide": rng.standard_normal((20, 25)),
        "tall": tall,
        "rank one": np.outer(rng.standard_normal(3), rng.standard_normal(4)),
        "scaled rows": np.diag([1.0, 1e-9, 1.0]) @ rng.standard_normal((3, 5)),
        "row of 1e-17": np.vstack([rng.standard_normal((1, 3)), 1e-17 * rng.standard_normal((1, 3))]),
        "dependent columns": np.column_stack([tall, tall[:, :1] + 1e-15 * tall[:, 1:2]]),
        "batch, one singular": np.stack([np.eye(2), np.diag([1.0, 0.0])]),
        "zero": np.zeros((2, 3)),
        "empty": np.zeros((0, 3)),
    }


@pytest.mark.parametrize("case", sorted(_rank_cases()))
def test_matrix_status_agrees_with_matrix_rank(case):
    """The node's rank facts (a Cholesky of the Gram matrix where it settles full rank, else the SVD) are
    those of ``numpy.linalg.matrix_rank``, the smallest rank over a batch."""
    from fgraph.model.nodes import matrix_status

    A = _rank_cases()[case]
    m, n = A.shape[-2:]
    low = int(np.min(np.linalg.matrix_rank(A))) if A.size else 0
    assert matrix_status(A) == {"full_row_rank": low == m, "full_col_rank": low == n,
                                "invertible": m == n and low == n, "zero": not A.any()}


@pytest.mark.parametrize("rows, cols", [(3, 3), (2, 4), (1, 3)])
@pytest.mark.parametrize("scaled", [True, False])
def test_pushing_a_canonical_message_through_a_full_row_rank_matrix_gives_the_density_of_A_x(rows, cols, scaled):
    """``pushforward_canonical`` (the wide rule's and the measurement block's algebra) against the density
    of ``y = A x`` for ``x`` distributed as the message: with ``mu(x) = exp(ls - x'Wx/2 + xi'x) = Z N(x; m,
    S)``, ``S = W^-1``, ``m = S xi``, the pushed message is ``Z N(y; A m, A S A')`` (scipy's density)."""
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(rows * 10 + cols)
    A = rng.standard_normal((rows, cols))
    W = spd(rng, cols)
    xi = rng.standard_normal(cols)
    ls = 0.7 if scaled else None
    msg = fg.Gaussian("canonical", xi, W, None if ls is None else np.array(ls))
    out = mm.pushforward_canonical(A, msg)
    S = np.linalg.inv(W)
    m = S @ xi
    ref = multivariate_normal(A @ m, A @ S @ A.T)
    Wy, xiy = out.native()[1], out.native()[0]
    assert out.form == "canonical" and Wy.shape == (rows, rows)
    np.testing.assert_allclose(Wy, np.linalg.inv(A @ S @ A.T), rtol=1e-10)
    np.testing.assert_allclose(np.linalg.solve(Wy, xiy), A @ m, rtol=1e-10, atol=1e-12)
    if not scaled:
        assert out.log_scale is None
        return
    logZ = ls + 0.5 * xi @ m + 0.5 * cols * np.log(2 * np.pi) + 0.5 * np.linalg.slogdet(S)[1]
    for y in rng.standard_normal((3, rows)):
        got = out.log_scale - 0.5 * y @ Wy @ y + xiy @ y
        assert got == pytest.approx(logZ + ref.logpdf(y), rel=1e-10, abs=1e-10)
