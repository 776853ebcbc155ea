"""Every registered rule against dense conditioning of the function its node declares.

The walk takes :func:`fgraph.rules.all_rules` (the closed-form rules of every node type, the generic
composite rule, the numeric ``local`` fallbacks, and rules registered by user node types such as the one in
:mod:`tests.fgraph.test_user_node`). For each rule it builds nodes of the rule's kind from the factory table
below (square, tall, wide and singular matrices; sources and observations of every form and status), inbound
messages in the forms the rule reads, of every status, with random non-zero log scales, and lets the rule's
own check decide which cases it takes. Each result is compared with the dense joint of a tiny graph: the node,
one source per inbound message and probes on the outgoing edge (:func:`tests.fgraph.rulecheck.check_rule`),
where the node enters through its declared :meth:`fgraph.Node.factor` (:mod:`tests.dense`, which does not
use the engine's elimination). A rule with no factory fails the walk, so none slips past it.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

import fgraph as fg
from fgraph import linalg as la
from fgraph.inference.schedule import Inbound
from fgraph.rules import DualOf, all_rules, equality
from tests.fgraph import test_plan, test_user_node
from tests.fgraph.rulecheck import DUAL_BACKWARD, Spec, check_rule, matrix, source_kwargs

RTOL = 1e-8
N_FREE = 2  # dimension of the interfaces a node leaves free (equality, addition, the user scale)
PER_CASE = 36  # at most this many inbound combinations per node and outgoing interface (evenly spread)

_R = np.random.default_rng(2024)
MATRICES = {
    "square": matrix(_R, 2, 2),
    "tall": matrix(_R, 3, 2),
    "wide": matrix(_R, 2, 3),
    "singular": matrix(_R, 3, 3, "singular"),
}


class NoisyMap(fg.Composite):
    """A generic composite (no shortcut rules, no declared relations): ``out = M in + w``, ``w ~ N(0, Q)``."""

    interfaces, outputs, kind, label = ("out", "in"), ("out",), "walk_noisymap", "M+w"

    def __init__(self, M, Q):
        super().__init__()
        self.M, self.Q = np.asarray(M, float), np.asarray(Q, float)

    def build(self, g):
        g.matmul(self.M, "mx", "in", name="M")
        g.source("w", np.zeros(len(self.Q)), self.Q, name="w")
        g.addition("out", "mx", "w", name="plus")


class LinearMap(fg.Nonlinear):
    """A nonlinear node whose function is linear, ``out = M1 in1 + ... + Mk ink``: every approximation is
    exact for it, so its adaptive rules must equal dense conditioning of the linear relation it declares."""

    def __init__(self, Ms, approximation, backward="linearized"):
        Ms = [np.asarray(M, float) for M in Ms]
        cuts = np.cumsum([0] + [M.shape[1] for M in Ms])

        def f(*xs):
            return sum(np.einsum("ij,...j->...i", M, x) for M, x in zip(Ms, xs))

        super().__init__(f, Ms[0].shape[0], tuple(M.shape[1] for M in Ms) if len(Ms) > 1 else Ms[0].shape[1],
                         approximation=approximation, backward=backward)
        self.Ms, self.cuts = Ms, cuts

    def factor(self, dims):
        m = self.out_dim
        return fg.Factor([{"out": np.eye(m), **{i: -M for i, M in zip(self.inputs, self.Ms)}}])


def _source(form, status, seed=1):
    return lambda: fg.Source(**source_kwargs(np.random.default_rng(seed), form, status, 2))


def _observation(form, status, seed=2):
    def make():
        kw = source_kwargs(np.random.default_rng(seed), form, status, 2)
        if form == "moments":
            return fg.Observation(kw["mean"], kw["cov"])
        return fg.Observation(np.random.default_rng(seed + 1).standard_normal(2), precision=kw["precision"])

    return make


SOURCES = [(f, s) for f in ("moments", "canonical") for s in ("definite", "singular", "zero")]
COMPOSITES = [
    ("measurement-tall", lambda: fg.MeasurementBlock(MATRICES["tall"])),
    ("measurement-wide", lambda: fg.MeasurementBlock(MATRICES["wide"])),
    ("input-singular", lambda: fg.InputBlock(MATRICES["singular"])),
    ("input-wide", lambda: fg.InputBlock(MATRICES["wide"])),
    ("stack", lambda: fg.Stack(2, 1)),
]

#: Node factories per rule kind: ``[(id, make_node)]``.
FACTORIES = {
    "equality": [("degree-3", lambda: fg.Equality(3)), ("degree-2", lambda: fg.Equality(2))],
    "addition": [("addition", fg.Addition)],
    "subtraction": [("subtraction", fg.Subtraction)],
    "matmul": [(k, lambda A=A: fg.MatMul(A)) for k, A in MATRICES.items()],
    "measurement": [(k, lambda C=A: fg.MeasurementBlock(C)) for k, A in MATRICES.items()],
    "input": [(k, lambda B=A: fg.InputBlock(B)) for k, A in MATRICES.items()],
    "stack": [("2+1", lambda: fg.Stack(2, 1)), ("1+2", lambda: fg.Stack(1, 2))],
    "source": [(f"{f}-{s}", _source(f, s)) for f, s in SOURCES],
    "observation": [(f"{f}-{s}", _observation(f, s)) for f, s in SOURCES],
    "composite": [
        ("noisymap-tall", lambda: NoisyMap(MATRICES["tall"], np.diag([0.5, 0.2, 1.0]))),
        ("noisymap-singular-noise", lambda: NoisyMap(MATRICES["square"], np.diag([1.0, 0.0]))),
    ] + COMPOSITES,
    "local": [
        ("matmul-tall", lambda: fg.MatMul(MATRICES["tall"])),
        ("matmul-wide", lambda: fg.MatMul(MATRICES["wide"])),
        ("matmul-singular", lambda: fg.MatMul(MATRICES["singular"])),
        ("addition", fg.Addition),
        ("subtraction", fg.Subtraction),
        ("equality", lambda: fg.Equality(3)),
        ("user-scale-zero", lambda: test_user_node.Scale(0.0)),
    ] + COMPOSITES,
    "user_scale": [("c=1.7", lambda: test_user_node.Scale(1.7)), ("c=0", lambda: test_user_node.Scale(0.0))],
    "user_first_scale": [("c=1.5", lambda: test_plan.FirstScale(1.5))],
    "user_picky": [("c=2", lambda: test_plan.Picky(2.0))],
    "nonlinear": [
        ("unscented-tall", lambda: LinearMap([MATRICES["tall"]], fg.Unscented(alpha=0.7, beta=2.0))),
        ("cubature-wide", lambda: LinearMap([MATRICES["wide"]], "cubature")),
        ("gauss-hermite-square", lambda: LinearMap([MATRICES["square"]], fg.GaussHermite(2))),
        ("linearization-two-inputs", lambda: LinearMap([MATRICES["square"], MATRICES["tall"].T], "linearization")),
        ("cubature-divide-tall", lambda: LinearMap([MATRICES["tall"]], "cubature", backward="divide")),
        ("unscented-divide-two-inputs", lambda: LinearMap([MATRICES["square"], MATRICES["tall"].T], "unscented",
                                                          backward="divide")),
        ("linearised-tall", lambda: LinearMap([MATRICES["tall"]], "cubature").linearized(MATRICES["tall"], np.zeros(3),
                                                                                       np.zeros((3, 3)))),
        ("linearised-two-inputs", lambda: LinearMap([MATRICES["square"], MATRICES["wide"]], "unscented").linearized(
            np.hstack([MATRICES["square"], MATRICES["wide"]]), np.zeros(2), np.zeros((2, 2)))),
        # a linearisation with an offset and noise: the node means its inside (matrices, N(b, Omega), sums)
        ("linearised-noisy", lambda: fg.Nonlinear(np.sin, 3, 2).linearized(MATRICES["tall"], [0.3, -1.0, 0.5],
                                                                          np.diag([0.4, 0.0, 1.5]))),
        ("linearised-noisy-two-inputs", lambda: fg.Nonlinear(lambda a, b: a + b, 2, (2, 2)).linearized(
            np.hstack([MATRICES["square"], MATRICES["singular"][:2, :2]]), [1.0, 2.0], [[0.5, 0.1], [0.1, 0.3]])),
    ],
}


def _statuses(n):
    return ("definite", "singular", "zero") if n > 1 else ("definite", "zero")


def _specs_for(iface, form, n):
    """Every inbound message of ``form`` on ``iface``: each status (a dual one realised as in DUAL_BACKWARD)."""
    if form == "dual":
        return [Spec("dual", st, sf) for sf, st in DUAL_BACKWARD if n > 1 or st != "singular"]
    return [Spec(form, st) for st in _statuses(n)]


def _form_patterns(rule, node, out):
    """The ``{interface: form}`` assignments the rule reads for outgoing ``out``, without conversions."""
    if isinstance(rule.inputs, tuple):
        return [dict(rule.inputs)]
    others = [i for i in node.interfaces if i != out]
    # a dual rule reads its reference, a nonlinear node's backward rule its linearisation point
    own = [None, "moments"] if isinstance(rule.inputs, DualOf) or getattr(rule.inputs, "reads_own", False) else [None]
    found = []
    for forms in itertools.product(("moments", "canonical", "dual"), repeat=len(others)):
        for mine in own:
            want = dict(zip(others, forms))
            if mine is not None:
                want[out] = mine
            avail = {i: Inbound(f, "dual" if f == "dual" else "definite", True) for i, f in want.items()}
            pairs = rule.inputs.assign(node, out, avail)
            if pairs is not None and dict(pairs) == want and len(pairs) == len(want):
                found.append(want)
    return found


def _context(node, out, want):
    """Sources a dual input's reference needs beyond what the rule reads: ``(specs, reference)``.

    A dual message is expressed against the forward message on its edge, which depends on every other
    interface. Interfaces the rule does not read (the sum's other summand behind a dual rule) get a definite
    source in the graph; a rule that does not read its own outgoing interface (the generic rules) gets one
    there for the references only (:func:`tests.fgraph.rulecheck.check_rule`'s ``reference``)."""
    if "dual" not in want.values():
        return {}, {}
    extra = {i: Spec("moments", "definite") for i in node.interfaces if i != out and i not in want}
    return extra, ({} if out in want else {out: Spec("moments", "definite")})


def _cases(rule, make):
    """``(out, specs, reference, k)`` for every outgoing interface and form pattern of ``rule`` on ``make()``."""
    node = make()
    dims = fg.model.interface_dims(node)
    outs = node.interfaces if rule.interface == "*" else (rule.interface,)
    for out in outs:
        for want in _form_patterns(rule, node, out):
            ifaces = list(want)
            extra, reference = _context(node, out, want)
            combos = list(itertools.product(*(_specs_for(i, want[i], dims.get(i, N_FREE)) for i in ifaces)))
            step = max(1, len(combos) // PER_CASE)
            for k, combo in enumerate(combos[::step]):
                yield out, {**dict(zip(ifaces, combo)), **extra}, reference, k


def _rule_id(rule):
    return f"{rule.kind}-{rule.interface}-{rule.name}"


RULES = sorted(all_rules(), key=_rule_id)


def walk(rule) -> tuple:
    """Check ``rule`` on every case of its factories against the dense model; ``(tried, checked)``, the
    number of cases built and the number its check took (and that were compared)."""
    checked, tried = 0, 0
    for _, make in FACTORIES[rule.kind]:
        for out, specs, reference, k in _cases(rule, make):
            tried += 1
            own = specs.pop(out) if getattr(rule.inputs, "reads_own", False) else None
            got = check_rule(rule, make, out, specs, seed=k, n=N_FREE, rtol=RTOL, probes=2,
                             scales=bool(specs), reference=reference, own=own)
            checked += got.result is not None
    return tried, checked


def test_the_walk_covers_the_registry():
    """The walk below is parametrised by every registered rule, once, and each has node factories: a rule
    registered without an entry in FACTORIES (or after this module was collected) would escape it."""
    registry = all_rules()
    walked = [_rule_id(r) for r in RULES]
    assert len(walked) == len(set(walked)) == len(registry)
    assert set(walked) == {_rule_id(r) for r in registry}
    missing = sorted({_rule_id(r) for r in registry if not FACTORIES.get(r.kind)})
    assert not missing, f"rules without node factories in {__name__}.FACTORIES: {missing}"


@pytest.mark.parametrize("rule", RULES, ids=[_rule_id(r) for r in RULES])
def test_rule_equals_dense_conditioning_of_the_declared_factor(rule):
    tried, checked = walk(rule)
    assert checked > 0, f"{rule.name}: its check refused all {tried} cases; the walk checked nothing"


# --------------------------------------------------------------------------- the walk catches wrong rules
def _broken(kind, iface, name, func):
    """The registered rule ``name`` with another function (not registered: the registry stays as it is)."""
    (rule,) = [r for r in all_rules() if (r.kind, r.interface, r.name) == (kind, iface, name)]
    return dataclasses.replace(rule, name=f"{name}_broken", func=func)


def _transposed_matrix(node, x):
    """``A' m`` in place of ``A m``: right for symmetric matrices only."""
    A = la.T(node.A)
    return fg.Gaussian.moments(la.mv(A, x.mean), la.sym(A @ x.cov @ la.T(A)), x.log_scale, check=False)


def _no_jacobian(node, y):
    """``matmul_in_moments`` without the Jacobian ``1 / |det A|`` of its scale."""
    m = np.linalg.solve(node.A, y.mean[..., None])[..., 0]
    M = np.linalg.solve(node.A, y.cov)
    V = la.sym(la.T(np.linalg.solve(node.A, la.T(M))))
    return fg.Gaussian.moments(m, V, y.log_scale, check=False)


def _dual_sign(node, *msgs, out):
    """``equality_dual`` with the sign of ``xi_tilde`` flipped."""
    good = equality.equality_dual(node, *msgs, out=out)
    return fg.Gaussian.dual(-good.xi_tilde, good.W_tilde, good.ref)


WRONG = [
    ("matmul", "out", "matmul_out_moments", _transposed_matrix),
    ("matmul", "in", "matmul_in_moments", _no_jacobian),
    ("equality", "*", "equality_dual", _dual_sign),
]


@pytest.mark.parametrize("kind, iface, name, func", WRONG, ids=[w[2] for w in WRONG])
def test_the_walk_catches_a_wrong_rule(kind, iface, name, func):
    with pytest.raises(AssertionError, match="error"):
        walk(_broken(kind, iface, name, func))


def test_a_rule_that_drops_the_inbound_scales_is_caught_by_the_nonzero_log_scales():
    """``out = in1 + in2`` with the right mean and covariance but the scale ``exp(0)``: the sources of
    moment-form messages are normalised, so only inbound messages with non-zero log scales expose it."""

    def unit_scale(node, x, y):
        return fg.Gaussian.moments(x.mean + y.mean, x.cov + y.cov, 0.0, check=False)

    rule = _broken("addition", "out", "addition_out_moments_moments", unit_scale)
    specs = {"in1": Spec("moments", "definite"), "in2": Spec("moments", "singular")}
    check_rule(rule, fg.Addition, "out", specs, n=N_FREE, rtol=RTOL, scales=False)
    with pytest.raises(AssertionError, match="log evidence"):
        check_rule(rule, fg.Addition, "out", specs, n=N_FREE, rtol=RTOL, scales=True)
