"""Table-driven tests of the composite rules (fgraph.rules.composite) against the dense model.

The shortcut rules of the measurement block (``out = in``, ``branch = C in``), the input block
(``out = in1 + B in2``) and the stack (``out = [in1; in2]``) are applied directly for every combination of
inbound statuses (positive definite, singular PSD, point mass / vague) and matrices (scalar, square, tall,
wide, singular) and checked with probes on the outgoing edge (see :mod:`tests.fgraph.rulecheck`); each is
also compared with the generic rule that runs message passing on the composite's inside
(:func:`fgraph.rules.composite.composite_inside`) wherever that one succeeds, and whole graphs are
compared with their flattened versions (``schedule(..., expand=True)``). The generic rule is tested on
user composites.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import fgraph as fg
from fgraph.rules import candidates
from fgraph.inference.composites import composite_inside
from tests.dense import DenseModel
from tests.fgraph.rulecheck import (
    Spec,
    against_probe,
    assert_close,
    check_rule,
    element,
    elements,
    matrix,
    probe,
    rule_named,
    source_kwargs,
)

RTOL = 1e-8
STATUSES = ["definite", "singular", "zero"]
PROBES = 2

# (id, rows, cols, kind); for the measurement block C is (m, n), for the input block B is (n, m)
MATRICES = [
    ("scalar", 1, 1, "full"),
    ("square2", 2, 2, "full"),
    ("wide2x3", 2, 3, "full"),
    ("tall3x2", 3, 2, "full"),
    ("singular3", 3, 3, "singular"),
    ("zero2x3", 2, 3, "zero"),
]


def _M(mid):
    k, (_, m, n, kind) = next((k, x) for k, x in enumerate(MATRICES) if x[0] == mid)
    M = matrix(np.random.default_rng(200 + k), m, n, kind)
    return np.array([[0.8]]) if mid == "scalar" else M


NODES = {
    "measurement": lambda M: lambda: fg.MeasurementBlock(M),
    "input": lambda M: lambda: fg.InputBlock(M),
}
STACKS = [("stack1+1", 1, 1), ("stack2+1", 2, 1), ("stack2+3", 2, 3)]


def _rules(kind):
    ifaces = {
        "measurement": ("out", "in", "branch"),
        "input": ("out", "in1", "in2"),
        "stack": ("out", "in1", "in2"),
    }[kind]
    return [(iface, r.name) for iface in ifaces for r in candidates(kind, iface)]


def _plain(kind):
    return [(i, n) for i, n in _rules(kind) if rule_named(kind, i, n).out != "dual"]


def _dual(kind):
    return [(i, n) for i, n in _rules(kind) if rule_named(kind, i, n).out == "dual"]


def _status_combos(node, pairs):
    dims = fg.model.interface_dims(node)
    per = [STATUSES if dims[i] > 1 else ["definite", "zero"] for i, _ in pairs]
    return list(itertools.product(*per))


def _compare_with_inside(got, out, rule):
    """Where the generic inside rule computes the same message, it agrees with the shortcut."""
    node = got.graph.nodes["n"]
    others = [i for i in node.interfaces if i != out]
    msgs = [got.messages[i] for i in others]
    try:
        inside = composite_inside(node, *msgs, out=out)
    except fg.FGraphError:
        return False  # the inside cannot form this message without a singular intermediate one
    short = got.result
    for k in range(PROBES):
        p, P = probe(short.dim, k)
        for idx in elements(short.batch_shape):
            a = against_probe(element(short, idx), p, P)
            b = against_probe(element(inside, idx), p, P)
            for x, y, what in zip(a, b, ("mean", "cov", "log scale")):
                if x is not None and y is not None:
                    assert_close(x, y, f"{rule.name} vs inside: {what}", RTOL)
    return True


def _plain_cases():
    out = []
    for kind in ("measurement", "input"):
        for iface, name in _plain(kind):
            for mid, *_ in MATRICES:
                out.append(pytest.param(kind, iface, name, mid, id=f"{name}-{mid}"))
    for iface, name in _plain("stack"):
        for sid, *_ in STACKS:
            out.append(pytest.param("stack", iface, name, sid, id=f"{name}-{sid}"))
    return out


def _factory(kind, mid):
    if kind == "stack":
        _, n1, n2 = next(s for s in STACKS if s[0] == mid)
        return lambda: fg.Stack(n1, n2)
    return NODES[kind](_M(mid))


@pytest.mark.parametrize("kind, iface, name, mid", _plain_cases())
def test_shortcut_rule_against_dense(kind, iface, name, mid):
    """Every inbound status combination: refused by the check, or the dense message (or, for a risky
    prediction, a NumericalError where the dense model has no message of that form). Where the generic
    inside rule succeeds it gives the same message."""
    rule = rule_named(kind, iface, name)
    make = _factory(kind, mid)
    pairs = list(rule.inputs)
    applied = 0
    for seed, combo in enumerate(_status_combos(make(), pairs)):
        specs = {i: Spec(f, s) for (i, f), s in zip(pairs, combo)}
        got = check_rule(rule, make, iface, specs, seed=seed, rtol=RTOL, probes=PROBES)
        if got.result is None:
            continue
        applied += 1
        _compare_with_inside(got, iface, rule)
    if name == "measurement_branch_canonical" and not make().ranks["full_row_rank"]:
        assert not applied, "pushing forward through C needs C of full row rank"
    else:
        assert applied, f"{name} applied to none of the status combinations"


@pytest.mark.parametrize("name", ["input_out_canonical_canonical", "input_in1_canonical_canonical"])
@pytest.mark.parametrize("first", ["definite", "singular"])
def test_matrix_sum_status_with_partly_informative_in2(name, first):
    """Regression: for an invertible B and a singular (not vague) in2 the status was predicted 'zero',
    although the result has the rank of W_in2."""
    iface = "out" if "_out_" in name else "in1"
    rule = rule_named("input", iface, name)
    (a, _), (b, _) = rule.inputs
    check_rule(
        rule,
        _factory("input", "square2"),
        iface,
        {a: Spec("canonical", first), b: Spec("canonical", "singular")},
        seed=3,
        rtol=RTOL,
    )


@pytest.mark.parametrize("name", ["input_out_canonical_canonical", "input_in1_canonical_canonical"])
def test_matrix_sum_with_vague_in2_is_exactly_vague(name):
    """Regression: a vague in2 through an invertible B must give the exactly vague message (status
    'zero'), not W_x - W_x B (B' W_x B)^-1 B' W_x with round-off left in it."""
    iface = "out" if "_out_" in name else "in1"
    rule = rule_named("input", iface, name)
    (a, _), (b, _) = rule.inputs
    check_rule(
        rule,
        _factory("input", "square2"),
        iface,
        {a: Spec("canonical", "definite"), b: Spec("canonical", "zero")},
        seed=3,
        rtol=RTOL,
    )


def test_partly_vague_input_through_input_block_and_wide_matrix():
    """Regression: a wrong 'zero' status of the input block made the scheduler push the forward message
    through the wide matrix with matmul_out_vague, which dropped its information (a wrong marginal)."""
    g = fg.Graph("partly vague input")
    g.source("x", precision=np.eye(3), xi=[1.0, 0.0, 0.0], name="px")
    g.source("u", precision=np.diag([1.0, 1.0, 0.0]), xi=[0.5, 0.0, 0.0], name="pu")
    g.input_block(np.eye(3), out="z", in1="x", in2="u", name="inp")
    g.matmul(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]]), out="y", in_="z", name="A")
    g.observe("y", [0.3, -0.2], 0.5 * np.eye(2), name="obs")
    post = fg.run(g, fg.schedule(g, targets=["y"]))
    dm = DenseModel(g)
    dm.solve()
    m_ref, V_ref = dm.marginal("y")  # mean (0.54, -0.2); the engine gives the observation alone (0.3, -0.2)
    assert_close(post.marginal("y").mean, m_ref, "y mean", RTOL)
    assert_close(post.marginal("y").cov, V_ref, "y cov", RTOL)


def _dual_cases():
    out = []
    for kind in ("measurement", "input"):
        for iface, name in _dual(kind):
            for mid in ("wide2x3", "tall3x2", "singular3", "zero2x3"):
                out.append(pytest.param(kind, iface, name, mid, id=f"{name}-{mid}"))
    for iface, name in _dual("stack"):
        out.append(pytest.param("stack", iface, name, "stack2+3", id=f"{name}-stack2+3"))
    return out


DUAL_BWD = [("moments", "definite"), ("canonical", "singular"), ("canonical", "zero")]


@pytest.mark.parametrize("kind, iface, name, mid", _dual_cases())
def test_dual_shortcut_rule_against_dense(kind, iface, name, mid):
    """Dual backward rules (modified Bryson-Frazier): the dual message on ``iface``, together with the
    forward message on it, implies the dense marginal; every status of the forward message and the other
    inbound messages, backward messages in both forms."""
    rule = rule_named(kind, iface, name)
    make = _factory(kind, mid)
    node = make()
    others = [i for i in node.interfaces if i not in (iface, "out")]
    branch_form = dict(rule.inputs).get(others[0], "moments")
    dims = fg.model.interface_dims(node)
    for seed, (fwd, other, (bform, bstat)) in enumerate(itertools.product(STATUSES, STATUSES, DUAL_BWD)):
        if dims[iface] == 1 and fwd == "singular" or dims[others[0]] == 1 and other == "singular":
            continue
        specs = {
            iface: Spec("moments", fwd),
            others[0]: Spec(branch_form, other),
            "out": Spec("dual", bstat, bform),
        }
        got = check_rule(rule, make, iface, specs, seed=seed, rtol=RTOL)
        assert got.inconsistent or got.predicted == "dual", (fwd, other, bform, bstat)


# --------------------------------------------------------------------------- batches
@pytest.mark.parametrize(
    "kind, iface, name",
    [
        ("measurement", "out", "measurement_out_moments_canonical"),
        ("measurement", "in", "measurement_in_canonical"),
        ("measurement", "branch", "measurement_branch_moments"),
        ("input", "out", "input_out_moments"),
        ("input", "in1", "input_in1_canonical"),
        ("input", "in2", "input_in2_canonical_moments"),
    ],
)
def test_batched_matrix_and_messages(kind, iface, name):
    """A batch of matrices (3,) with batched messages (3,): element-wise the dense model and the rule
    on the unbatched node."""
    rng = np.random.default_rng(50)
    m, n = (2, 3) if kind == "measurement" else (3, 2)
    M = np.stack([matrix(rng, m, n) for _ in range(3)])
    rule = rule_named(kind, iface, name)
    specs = {i: Spec(f, "definite") for i, f in rule.inputs}
    got = check_rule(
        rule, NODES[kind](M), iface, specs, seed=1, batch=(3,), node_batch=(3,), rtol=RTOL, probes=PROBES
    )
    for (k,) in elements((3,)):
        node = NODES[kind](M[k])()
        node.name = "one"
        single = rule(node, *[element(got.messages[i], (k,)) for i, _ in rule.inputs])
        for a, b in zip(element(got.result, (k,)).native(), single.native()):
            assert_close(a, b, f"element {k}", RTOL)


def test_batched_stack():
    rule = rule_named("stack", "in1", "stack_in1_canonical_moments")
    got = check_rule(
        rule,
        lambda: fg.Stack(2, 1),
        "in1",
        {"out": Spec("canonical", "singular"), "in2": Spec("moments", "definite")},
        seed=2,
        batch=(2, 2),
        rtol=RTOL,
        probes=PROBES,
    )
    assert got.result.batch_shape == (2, 2)


# --------------------------------------------------------------------------- whole graphs, flattened
def _composite_graph(kind, M, kws):
    """Sources on the composite's inputs, observations on its outputs (so that edges point away from the
    composite as in a model)."""
    g = fg.Graph(kind)
    for edge, kw in kws.items():
        if edge in ("out", "branch"):
            g.add(fg.Observation(**kw), edge, name=f"obs_{edge}")
        else:
            g.add(fg.Source(**kw), edge, name=f"src_{edge}")
    if kind == "measurement":
        g.measurement(M, out="out", in_="in", branch="branch", name="n")
    elif kind == "input":
        g.input_block(M, out="out", in1="in1", in2="in2", name="n")
    else:
        g.stack("out", "in1", "in2", name="n")
    return g


def _terminal_kwargs(rng, edge, status, n):
    if edge == "out":  # an observation given by its (possibly singular or zero) precision
        kw = source_kwargs(rng, "canonical", status, n)
        return {"value": rng.standard_normal(n), "precision": kw["precision"]}
    kw = source_kwargs(rng, "moments", status, n)
    return kw if edge != "branch" else {"value": kw["mean"], "cov": kw["cov"]}


# statuses of the terminals in the order in, out, branch (measurement) or in1, in2, out; the point masses
# are placed so that the constraints stay consistent
FLAT_CASES = [
    ("all-definite", ("definite",) * 3),
    ("point-mass-input", ("zero", "definite", "definite")),
    ("singular-vague-point", ("singular", "zero", "zero")),
    ("definite-vague-singular", ("definite", "zero", "singular")),
]


# Where no schedule exists: an exact (or partly exact) observation through the wide C with nothing known
# downstream makes the message toward ``in`` the function delta(C x - y), which has no Gaussian form, so
# canonical backward messages cannot carry it; the dual form can, but only the measurement block's fused
# dual rule forms it (flattened, the planner does not convert the moment-form point mass on the branch to
# dual form, as it cannot know structurally that V_fwd + V_bwd is invertible there).
UNSCHEDULABLE = {
    (cid, "measurement", backward, expand)
    for cid in ("singular-vague-point", "definite-vague-singular")
    for backward, expand in (("canonical", False), ("canonical", True), ("dual", True))
}


@pytest.mark.parametrize("backward", ["canonical", "dual"])
@pytest.mark.parametrize("kind", ["measurement", "input", "stack"])
@pytest.mark.parametrize("cid, statuses", FLAT_CASES, ids=[c[0] for c in FLAT_CASES])
def test_shortcuts_agree_with_the_flattened_inside(kind, backward, cid, statuses):
    """Marginals and evidence of a graph around one composite: with the shortcut rules, with the expanded
    inside and from the dense model. Where a schedule cannot be derived (a message that has no Gaussian
    form, e.g. an exact observation through a wide C toward a state with nothing downstream in canonical
    form), the error must be RuleNotFoundError, and only in the cases listed in UNSCHEDULABLE."""
    rng = np.random.default_rng(60)
    if kind == "measurement":
        M, dims = matrix(rng, 2, 3), {"in": 3, "out": 3, "branch": 2}
    elif kind == "input":
        M, dims = matrix(rng, 3, 2), {"in1": 3, "in2": 2, "out": 3}
    else:
        M, dims = None, {"in1": 2, "in2": 1, "out": 3}
    kws = {}
    for (edge, d), st in zip(dims.items(), statuses):
        kws[edge] = _terminal_kwargs(rng, edge, st if d > 1 or st != "singular" else "definite", d)
    g = _composite_graph(kind, M, kws)
    dm = DenseModel(g)
    dm.solve()
    for expand in (False, True):
        try:
            sched = fg.schedule(g, expand=expand, backward=backward)
        except fg.RuleNotFoundError:
            assert (cid, kind, backward, expand) in UNSCHEDULABLE
            # the dense model agrees that the message toward in has no Gaussian form
            assert not DenseModel(g, nodes=set(g.nodes) - {"src_in"}).representable("in")
            continue
        assert (cid, kind, backward, expand) not in UNSCHEDULABLE, "now schedulable: update the table"
        post = fg.run(g, sched)
        for edge in dims:
            m_ref, V_ref = dm.marginal(edge)
            marg = post.marginal(edge)
            assert_close(marg.mean, m_ref, f"{edge} mean (expand={expand})", RTOL)
            assert_close(marg.cov, V_ref, f"{edge} cov (expand={expand})", RTOL)
        if backward == "canonical":
            assert_close(post.log_evidence, dm.logZ, f"log evidence (expand={expand})", RTOL)


# --------------------------------------------------------------------------- the generic rule
class NoisyMap(fg.Composite):
    """A user composite without shortcut rules: ``out = M in + w``, ``w ~ N(0, Q)``."""

    interfaces, outputs, kind, label = ("out", "in"), ("out",), "noisymap", "M+w"

    def __init__(self, M, Q):
        super().__init__()
        self.M, self.Q = np.asarray(M, float), np.asarray(Q, float)

    def build(self, g):
        g.matmul(self.M, "mx", "in", name="M", label="M")
        g.source("w", np.zeros(len(self.Q)), self.Q, name="w")
        g.addition("out", "mx", "w", name="plus")


class Mix(fg.Composite):
    """A user composite with three terminals: ``out = in1 + M in2`` observed through a noisy copy."""

    interfaces, outputs, kind, label = ("out", "in1", "in2"), ("out",), "mix", "mix"

    def __init__(self, M):
        super().__init__()
        self.M = np.asarray(M, float)

    def build(self, g):
        g.matmul(self.M, "m2", "in2", name="M")
        g.addition("out", "in1", "m2", name="plus")


USER = [
    ("noisymap-square", lambda: NoisyMap(np.array([[1.0, 0.5], [0.0, 1.0]]), np.diag([0.5, 0.2])), None),
    ("noisymap-tall", lambda: NoisyMap(np.array([[1.0], [0.5], [-1.0]]), np.eye(3)), None),
    (
        "noisymap-singular-noise",
        lambda: NoisyMap(np.array([[1.0, 2.0], [0.0, 1.0]]), np.diag([1.0, 0.0])),
        None,
    ),
    ("mix", lambda: Mix(np.array([[1.0], [2.0]])), None),
]


@pytest.mark.parametrize("uid, make, _", USER, ids=[u[0] for u in USER])
def test_composite_inside_on_user_composites(uid, make, _):
    """The generic rule: every message of a user composite, from inbound messages of every form and
    status, against the dense model of the composite's inside."""
    rule = rule_named("composite", "*", "composite_inside")
    node = make()
    dims = fg.model.interface_dims(node)
    applied = 0
    for out in node.interfaces:
        others = [i for i in node.interfaces if i != out]
        choices = [(f, s) for f in ("moments", "canonical") for s in STATUSES]
        for seed, combo in enumerate(itertools.product(choices, repeat=len(others))):
            if any(dims[i] == 1 and s == "singular" for i, (_, s) in zip(others, combo)):
                continue
            if len(others) > 1 and seed % 3:
                continue  # a third of the combinations for three terminals keeps this quick
            specs = {i: Spec(f, s) for i, (f, s) in zip(others, combo)}
            got = check_rule(rule, make, out, specs, seed=seed, rtol=RTOL, probes=PROBES)
            applied += got.result is not None
    assert applied > 5


@pytest.mark.parametrize("uid, make, _", USER, ids=[u[0] for u in USER])
def test_composite_inside_batched(uid, make, _):
    """The generic rule with batched inbound messages (3,), every message of the composite."""
    rule = rule_named("composite", "*", "composite_inside")
    node = make()
    for out in node.interfaces:
        for form in ("moments", "canonical"):
            specs = {i: Spec(form, "definite") for i in node.interfaces if i != out}
            got = check_rule(rule, make, out, specs, seed=1, batch=(3,), rtol=RTOL, probes=1)
            assert got.result.batch_shape == (3,)


def test_composite_inside_in_a_schedule():
    """A user composite in a chain, scheduled with its generic rule, and flattened: both equal dense."""
    g = fg.Graph("user")
    g.source("x0", [0.5, -1.0], np.eye(2), name="prior")
    g.add(NoisyMap(np.array([[1.0, 0.3], [0.0, 0.9]]), 0.1 * np.eye(2)), "x1", "x0", name="f")
    g.observe("x1", [1.0, 0.0], 0.2 * np.eye(2), name="obs")
    dm = DenseModel(g)
    dm.solve()
    sched = fg.schedule(g)
    assert "composite_inside" in {e.rule for e in sched.entries}
    for s in (sched, fg.schedule(g, expand=True)):
        post = fg.run(g, s)
        for edge in ("x0", "x1"):
            m_ref, V_ref = dm.marginal(edge)
            assert_close(post.marginal(edge).mean, m_ref, f"{edge} mean", RTOL)
            assert_close(post.marginal(edge).cov, V_ref, f"{edge} cov", RTOL)
        assert_close(post.log_evidence, dm.logZ, "log evidence", RTOL)


@pytest.mark.parametrize(
    "kind, iface, name",
    [
        ("measurement", "in", "measurement_in_dual_canonical"),
        ("measurement", "in", "measurement_in_dual_moments"),
        ("input", "in1", "input_in1_dual"),
        ("input", "in2", "input_in2_dual"),
    ],
)
def test_batched_dual_shortcuts(kind, iface, name):
    """Dual shortcut rules with a batch of matrices and batched messages."""
    rng = np.random.default_rng(52)
    m, n = (2, 3) if kind == "measurement" else (3, 2)
    M = np.stack([matrix(rng, m, n) for _ in range(3)])
    rule = rule_named(kind, iface, name)
    other = {"in": "branch", "in1": "in2", "in2": "in1"}[iface]
    specs = {
        iface: Spec("moments", "definite"),
        other: Spec(dict(rule.inputs).get(other, "moments"), "definite"),
        "out": Spec("dual", "singular", "canonical"),
    }
    got = check_rule(rule, NODES[kind](M), iface, specs, seed=4, batch=(3,), node_batch=(3,), rtol=RTOL)
    assert got.result.batch_shape == (3,)
