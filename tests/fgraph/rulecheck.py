"""Checking a single message-update rule against the dense joint Gaussian of a tiny graph.

A rule computes the message out of a node ``n`` through interface ``o`` from the inbound messages on the
other interfaces. The tiny graph holds the node (its interfaces on edges named after the interfaces) and, on
each inbound edge, a :class:`fgraph.Source` that realises the inbound message exactly (moments: any PSD
covariance, zero for a point mass; canonical: any PSD precision, zero for the vague message). The rule's
output ``mu`` is then pinned down by a few random positive definite *probe* sources on edge ``o``:

* the normalised product ``mu x probe`` has the dense marginal of edge ``o``;
* ``log integral mu x probe`` is the dense log evidence.

One probe determines precision, xi and scale of ``mu`` already; :func:`check_against_dense` uses three. The
product with the probe is computed here in closed form with plain numpy (not with the engine's product
identities, which :mod:`tests.fgraph.test_rules_equality` tests on their own).

Dual-form messages carry no scale; they are checked through the marginal they imply together with the
forward message they are expressed against (Loeliger et al. 2007, eqs. II.12-13).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import fgraph as fg
from fgraph.rules import candidates
from fgraph.inference.schedule import Inbound
from tests.dense import DenseModel

__all__ = [
    "DUAL_BACKWARD",
    "LOG2PI",
    "RTOL",
    "Outcome",
    "Spec",
    "against_probe",
    "arguments",
    "assert_close",
    "assert_status",
    "check_against_dense",
    "check_dual_against_dense",
    "check_rule",
    "dual_moments",
    "element",
    "elements",
    "forward_reference",
    "inbound_messages",
    "matrix",
    "predict",
    "probe",
    "psd",
    "representable_forms",
    "rule_named",
    "source_kwargs",
    "spd",
    "status_of",
    "tiny_graph",
]

#: Default relative tolerance (each test module sets its own, once).
RTOL = 1e-8

#: Backward messages to express in dual form, as (source form, status): a moment-form one must be definite
#: (the dual pair needs V_fwd + V_bwd invertible), a canonical one may be anything, including vague.
DUAL_BACKWARD = [
    ("moments", "definite"),
    ("canonical", "definite"),
    ("canonical", "singular"),
    ("canonical", "zero"),
]
LOG2PI = float(np.log(2 * np.pi))


# --------------------------------------------------------------------------- random parameters
def spd(rng, n, scale=1.0):
    """A well-conditioned symmetric positive definite ``n x n`` matrix."""
    X = rng.standard_normal((n, n))
    return scale * (X @ X.T / n + 0.5 * np.eye(n))


def psd(rng, n, rank):
    """A symmetric positive semidefinite ``n x n`` matrix of the given rank (exactly symmetric)."""
    X = rng.standard_normal((n, rank))
    M = X @ X.T
    return 0.5 * (M + M.T)


def matrix(rng, m, n, kind="full"):
    """A random ``m x n`` matrix: ``"full"`` (full rank, well conditioned), ``"singular"`` (rank
    ``min(m, n) - 1``) or ``"zero"``."""
    if kind == "zero":
        return np.zeros((m, n))
    if kind == "singular":
        r = min(m, n) - 1
        return rng.standard_normal((m, r)) @ rng.standard_normal((r, n)) / np.sqrt(n)
    A = rng.standard_normal((m, n)) / np.sqrt(n)
    if m == n:
        A += np.eye(n)
    return A


def source_kwargs(rng, form, status, n, batch=()):
    """Keyword arguments of a Source whose message is in ``form`` with the given ``status``.

    ``status`` is ``"definite"``, ``"singular"`` (rank ``n - 1``; rank 0 for ``n = 1`` is ``"zero"``) or
    ``"zero"`` (a point mass in moments, the vague message in canonical form). ``batch`` adds leading
    dimensions with independent draws.
    """
    if batch:
        parts = [source_kwargs(rng, form, status, n) for _ in range(int(np.prod(batch)))]
        return {
            k: np.stack([p[k] for p in parts]).reshape(tuple(batch) + parts[0][k].shape) for k in parts[0]
        }
    mean = rng.standard_normal(n)
    if status == "definite":
        M = spd(rng, n)
    elif status == "singular":
        M = psd(rng, n, n - 1)
    elif status == "zero":
        M = np.zeros((n, n))
    else:  # pragma: no cover - test misuse
        raise ValueError(status)
    if form == "moments":
        return {"mean": mean, "cov": M}
    return {"precision": M, "xi": M @ mean}  # xi in the range of the precision


@dataclass(frozen=True)
class Spec:
    """An inbound message for a rule test: ``form`` in which the rule reads it and ``status`` of its matrix.

    For ``form == "dual"`` the Source realises the backward message in ``source_form`` and the test converts
    it to the dual pair against the dense forward message on its edge.
    """

    form: str
    status: str
    source_form: str | None = None

    @property
    def realised(self) -> str:
        return self.source_form or ("canonical" if self.form == "dual" else self.form)

    def __str__(self) -> str:
        s = {"definite": "pd", "singular": "sing", "zero": "pt" if self.realised == "moments" else "vague"}
        base = f"{self.form[0]}{s[self.status]}"
        return base if self.form != "dual" else f"d({self.realised[0]}{s[self.status]})"


# --------------------------------------------------------------------------- graphs
def tiny_graph(make_node, inbound: dict, probe_on: str | None = None, probe_params=None, name="n",
               scales=None):
    """Graph with the node ``name`` (interfaces on edges of the same names), a Source per inbound interface
    (``inbound[iface]`` are its keyword arguments, the node is ``src_<iface>``) and optionally a probe.

    ``scales``: ``{iface: s}`` multiplies the inbound source on ``iface`` by ``exp(s)`` (its message's log
    scale grows by ``s``), so that rules are seen to carry scales through."""
    g = fg.Graph("rule-check")
    node = make_node()
    g.add(node, *node.interfaces, name=name)
    for iface, kw in inbound.items():
        src = fg.Source(**kw)
        if scales and iface in scales:
            src.message = src.message.with_scale(src.message.log_scale + scales[iface])
        g.add(src, iface, name=f"src_{iface}")
    if probe_on is not None:
        p, P = probe_params
        g.add(fg.Source(p, P), probe_on, name="probe")
    return g


def inbound_messages(g, inbound) -> dict:
    """The messages of the inbound sources, ``{iface: Gaussian}`` (normalised, with their own scale)."""
    return {iface: g.nodes[f"src_{iface}"].message for iface in inbound}


def forward_reference(make_graph, edge, exclude, batch_index=()):
    """The message on ``edge`` from everything but node ``exclude``, as a moment-form Gaussian (dense).

    This is the forward message that a dual-form backward message on ``edge`` is expressed against.
    """
    g = make_graph()
    keep = set(g.nodes) - {exclude}
    dm = DenseModel(g, batch_index=batch_index, nodes=keep)
    dm.solve()
    m, V = dm.marginal(edge)
    return m, V


# --------------------------------------------------------------------------- closed forms (plain numpy)
def probe(n, seed):
    """A random positive definite probe ``(mean, cov)`` of dimension ``n``."""
    rng = np.random.default_rng(10_000 + 7 * seed + n)
    return 0.7 * rng.standard_normal(n), spd(rng, n, scale=1.5)


def _logdet(M):
    sign, ld = np.linalg.slogdet(M)
    assert sign > 0, "expected a positive definite matrix"
    return ld


def against_probe(msg: fg.Gaussian, p, P):
    """``(mean, cov, log Z)`` of the product of one (unbatched) message with the probe ``N(p, P)``.

    Moment form ``c N(m, V)``: ``S = V + P``, mean ``m + V S^-1 (p - m)``, cov ``V - V S^-1 V``,
    ``log Z = c + log N(m; p, S)``. Canonical ``exp(c - x'Wx/2 + xi'x)``: ``L = W + P^-1``,
    ``h = xi + P^-1 p``, mean ``L^-1 h``, cov ``L^-1``,
    ``log Z = c - (log|P| + log|L| + p'P^-1 p - h'L^-1 h) / 2``. ``log Z`` is None without a scale.
    """
    c = None if msg.log_scale is None else float(msg.log_scale)
    n = msg.dim
    if msg.form == "moments":
        m, V = msg.native()
        S = V + P
        G = np.linalg.solve(S, np.column_stack([p - m, V]))
        mean = m + V @ G[:, 0]
        cov = V - V @ G[:, 1:]
        lz = None
        if c is not None:
            lz = c - 0.5 * (n * LOG2PI + _logdet(S) + (p - m) @ G[:, 0])
        return mean, 0.5 * (cov + cov.T), lz
    if msg.form == "canonical":
        xi, W = msg.native()
        Pi = np.linalg.solve(P, np.column_stack([p, np.eye(n)]))
        Pp, Pinv = Pi[:, 0], Pi[:, 1:]
        L = W + 0.5 * (Pinv + Pinv.T)
        h = xi + Pp
        cov = np.linalg.solve(L, np.eye(n))
        mean = cov @ h
        lz = None
        if c is not None:
            lz = c - 0.5 * (_logdet(P) + _logdet(L) + p @ Pp - h @ mean)
        return mean, 0.5 * (cov + cov.T), lz
    raise AssertionError(f"against_probe: dual messages have no probe product ({msg!r})")


def dual_moments(fwd_mean, fwd_cov, dual: fg.Gaussian):
    """Marginal ``(m_f - V_f xt, V_f - V_f Wt V_f)`` implied by a dual backward message (one element)."""
    xt, Wt = dual.native()
    return fwd_mean - fwd_cov @ xt, fwd_cov - fwd_cov @ Wt @ fwd_cov


# --------------------------------------------------------------------------- assertions
def assert_close(actual, expected, what="value", rtol=RTOL):
    """``max|actual - expected| <= rtol * (1 + max|expected|)``, with a message that names ``what``."""
    actual = np.asarray(actual, float)
    expected = np.asarray(expected, float)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape}, expected {expected.shape}"
    assert np.all(np.isfinite(actual)), f"{what}: not finite: {actual}"
    err = float(np.max(np.abs(actual - expected))) if actual.size else 0.0
    tol = rtol * (1.0 + (float(np.max(np.abs(expected))) if expected.size else 0.0))
    assert err <= tol, f"{what}: error {err:.3g} > {tol:.3g}\nactual   {actual}\nexpected {expected}"


def status_of(msg: fg.Gaussian) -> str:
    """The status the scheduler would give a message: ``"dual"`` or the status of its native matrix."""
    if msg.form == "dual":
        return "dual"
    M = msg.native()[1]
    if not np.any(M):
        return "zero"
    w = np.linalg.eigvalsh(M)
    return "definite" if np.min(w) > 1e-10 * np.max(np.abs(w)) else "singular"


def assert_status(msg: fg.Gaussian, predicted: str, scale: float = 1.0):
    """The native matrix of ``msg`` has the status a rule's check predicted.

    ``"zero"``: exactly zero; ``"definite"``: positive definite (per batch element); ``"singular"`` is a
    conservative claim (not promised definite), so only symmetry and semidefiniteness are checked;
    ``"dual"``: the message is in dual form. A leading ``"?"`` (risky) is ignored. Round-off is judged
    relative to the larger of the matrix's own size and ``scale`` (the size of the inputs).
    """
    predicted = predicted.lstrip("?")
    assert predicted in ("zero", "singular", "definite", "dual"), f"predicted an unknown status {predicted!r}"
    if predicted == "dual":
        assert msg.form == "dual", f"predicted a dual message, got {msg.form}"
        return
    M = np.asarray(msg.native()[1])
    assert np.array_equal(M, np.swapaxes(M, -1, -2)), "native matrix is not exactly symmetric"
    if predicted == "zero":
        assert not np.any(M), f"predicted status 'zero', but the matrix is not exactly zero:\n{M}"
        return
    w = np.linalg.eigvalsh(M)
    top = np.max(np.abs(w), axis=-1)
    assert np.all(w.min(axis=-1) >= -1e-9 * np.maximum(top, scale)), f"matrix is not PSD: eigenvalues {w}"
    if predicted == "definite":
        assert np.all(w.min(axis=-1) > 1e-9 * top), f"predicted 'definite', eigenvalues {w}"


def elements(shape):
    """Batch indices of ``shape`` (one empty index for an unbatched message)."""
    return list(np.ndindex(*shape)) if shape else [()]


def element(msg: fg.Gaussian, idx):
    """Batch element ``idx`` of ``msg`` (whose batch shape may be a suffix of ``idx``'s).

    Built from the native parameters rather than by ``msg[idx]``, so that a scale that is a scalar for a
    batched message (broadcast) does not get in the way; :mod:`tests.fgraph.test_gaussian` tests indexing.
    """
    if not msg.batch_shape:
        return msg
    idx = idx[len(idx) - len(msg.batch_shape) :]
    a, b = msg.native()
    if msg.form == "dual":
        return fg.Gaussian.dual(a[idx], b[idx], element(msg.ref, idx))
    ls = None if msg.log_scale is None else np.broadcast_to(msg.log_scale, msg.batch_shape)[idx]
    make = fg.Gaussian.moments if msg.form == "moments" else fg.Gaussian.canonical
    return make(a[idx], b[idx], ls, check=False)


def check_against_dense(make_graph, edge, msg, *, rtol=RTOL, probes=3, scale=True):
    """Check ``msg`` (the message toward ``edge``) against the dense joint with probes on ``edge``.

    ``make_graph(probe_params)`` returns a fresh graph with the probe source on ``edge``. With ``scale``
    False (messages that carry no scale) only the marginals are compared. Batched messages are compared
    element by element (:class:`DenseModel` with ``batch_index``).
    """
    if scale:
        assert msg.log_scale is not None, "the message carries no scale"
        # a scalar scale of a batched message broadcasts
        assert np.broadcast_shapes(np.shape(msg.log_scale), msg.batch_shape) == msg.batch_shape, (
            "log_scale does not broadcast to the batch shape"
        )
    for k in range(probes):
        p, P = probe(msg.dim, k)
        g = make_graph((p, P))
        for idx in elements(msg.batch_shape):
            dm = DenseModel(g, batch_index=idx)
            dm.solve()
            m_ref, V_ref = dm.marginal(edge)
            m, V, lz = against_probe(element(msg, idx), p, P)
            where = f"edge {edge!r}, probe {k}, batch element {idx}"
            assert_close(m, m_ref, f"mean ({where})", rtol)
            assert_close(V, V_ref, f"cov ({where})", rtol)
            if scale:
                assert_close(lz, dm.logZ, f"log evidence ({where})", rtol)


def check_dual_against_dense(g, edge, msg, fwd, *, rtol=RTOL):
    """Check a dual message on ``edge`` through the marginal it implies with the forward message ``fwd``
    (moment form): against the dense marginal of ``edge`` in the full graph ``g``."""
    assert msg.form == "dual", f"expected a dual message, got {msg.form}"
    for idx in elements(msg.batch_shape):
        dm = DenseModel(g, batch_index=idx)
        dm.solve()
        m_ref, V_ref = dm.marginal(edge)
        f = element(fwd, idx)
        m, V = dual_moments(f.mean, f.cov, element(msg, idx))
        assert_close(m, m_ref, f"mean from dual message (edge {edge!r}, element {idx})", rtol)
        assert_close(V, V_ref, f"cov from dual message (edge {edge!r}, element {idx})", rtol)


# --------------------------------------------------------------------------- rules
def rule_named(kind, iface, name):
    """The registered rule ``name`` among the candidates of ``(kind, iface)``."""
    for r in candidates(kind, iface):
        if r.name == name:
            return r
    raise AssertionError(
        f"no rule {name!r} for ({kind}, {iface}); have {[r.name for r in candidates(kind, iface)]}"
    )


def arguments(rule, node, out, msgs: dict):
    """The ``(interface, form)`` pairs a rule reads, in its argument order, for the given messages."""
    if isinstance(rule.inputs, tuple):
        return list(rule.inputs)
    avail = {i: Inbound(m.form, status_of(m), True) for i, m in msgs.items()}
    pairs = rule.inputs.assign(node, out, avail)
    assert pairs is not None, f"{rule.name}: the input pattern does not fit the messages {avail}"
    return pairs


def predict(rule, node, out, msgs: dict):
    """``(args, predicted status)`` of ``rule`` for the message through ``out``; the status is None when
    the rule's check says the rule does not apply. The messages must be in the forms the rule reads."""
    pairs = arguments(rule, node, out, msgs)
    for iface, form in pairs:
        assert msgs[iface].form == form, f"{rule.name}: {iface} must be {form}, got {msgs[iface].form}"
    args = [msgs[i] for i, _ in pairs]
    if rule.numeric:  # a numeric fallback decides from the messages themselves
        pred = rule.check(node, out, {i: m for (i, _), m in zip(pairs, args)})
    elif rule.out == "*":
        infos = [(i, Inbound(m.form, status_of(m), False)) for (i, _), m in zip(pairs, args)]
        pred = rule.check(node, (out, infos))
    else:
        pred = rule.check(node, [status_of(m) for m in args])
    if isinstance(pred, tuple):
        pred = pred[0]
    return args, pred


def representable_forms(g, edge, batch_index=()) -> set:
    """Forms in which the message toward ``edge`` (everything in ``g``, which has nothing else on
    ``edge``) exists, by the dense model: ``"moments"`` for a finite measure, ``"canonical"`` for a
    function without deltas."""
    dm = DenseModel(g, batch_index=batch_index)
    forms = set()
    if dm.H.shape[0] and np.linalg.matrix_rank(dm.H) < dm.H.shape[0]:
        return forms  # contradictory (zero) or redundant (a delta of a delta) constraints: no message at all
    try:
        dm.solve()
        finite = True
    except (ValueError, np.linalg.LinAlgError):
        finite = False
    if finite:
        forms.add("moments")
        _, V = dm.marginal(edge)
        w = np.linalg.eigvalsh(V)
        if w.min() > 1e-9 * max(1.0, w.max()):
            forms.add("canonical")
    elif dm.representable(edge):
        forms.add("canonical")
    return forms


@dataclass
class Outcome:
    """What :func:`check_rule` found: the result (None if the check refused or the rule raised)."""

    result: fg.Gaussian | None
    predicted: str | None
    raised: Exception | None
    graph: object
    messages: dict
    inconsistent: bool = False


def check_rule(
    rule,
    make_node,
    out,
    specs: dict,
    *,
    seed=0,
    n=None,
    batch=(),
    node_batch=(),
    rtol=RTOL,
    probes=3,
    dense_node=None,
    scales=False,
    reference=None,
    own=None,
):
    """Realise the inbound ``specs`` by sources, apply ``rule`` and check its message against the dense model.

    * the rule's check decides whether it applies (``Outcome.predicted`` None: not called);
    * the result has the predicted status (:func:`assert_status`) and the declared form;
    * a moment or canonical result matches the dense model with probes (its scale too, unless an input is
      dual); a dual result implies the dense marginal together with the forward message it refers to;
    * a rule may raise NumericalError only where the message does not exist: for a status predicted
      "risky" (``"?..."``) where the dense model has no message in the rule's output form, otherwise only
      where it has none in any form (contradictory point masses, deltas of deltas).

    ``n`` gives the dimension of interfaces whose dimension the node does not imply; ``batch`` is the batch
    shape of the inbound messages and ``node_batch`` that of the node's matrix. Where the two broadcast,
    the dense model (which takes one batch index for everything) is built from ``dense_node`` (the node
    with its matrix broadcast to the full batch) and from the inbound parameters broadcast likewise. With
    ``scales`` the inbound messages carry random non-zero log scales (see :func:`tiny_graph`).

    ``reference`` (``{interface: Spec}``) adds sources that only the forward messages of dual inputs see: the
    rest of a larger graph, for a rule that reads a dual message but not what its reference depends on
    (a generic rule reads no message on its outgoing interface, the reference of a dual input may).

    A result without a scale (``log_scale`` None) from inputs that all carry one is accepted only where the
    message has infinite mass: the dense model with a probe on ``out`` has no finite evidence.

    ``own`` (a Spec) is the message on the outgoing interface itself for a rule that reads it as its
    linearisation point (the nonlinear node's backward rules): passed to the rule, absent from the dense
    model, whose message does not depend on it when the node's function is linear.
    """
    full = np.broadcast_shapes(tuple(batch), tuple(node_batch))
    rng = np.random.default_rng(seed)
    dims = fg.model.interface_dims(make_node())
    kwargs = {i: source_kwargs(rng, s.realised, s.status, dims.get(i, n), batch) for i, s in specs.items()}
    ref_kwargs = {i: source_kwargs(rng, s.realised, s.status, dims.get(i, n), batch)
                  for i, s in (reference or {}).items()}
    logs = {i: float(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 2.0)) for i in specs} if scales else None

    nb = len(batch)
    dense_kwargs = {
        i: {k: np.broadcast_to(v, full + np.shape(v)[nb:]) for k, v in kw.items()} for i, kw in kwargs.items()
    }

    def make_graph(pp=None, probe_on=None):
        return tiny_graph(dense_node or make_node, dense_kwargs, probe_on, pp, scales=logs)

    def make_reference_graph():
        wide = {**dense_kwargs, **{i: {k: np.broadcast_to(v, full + np.shape(v)[nb:]) for k, v in kw.items()}
                                   for i, kw in ref_kwargs.items()}}
        return tiny_graph(dense_node or make_node, wide)

    g0 = tiny_graph(make_node, kwargs, scales=logs)
    node = g0.nodes["n"]
    msgs = inbound_messages(g0, kwargs)
    if own is not None:
        msgs[out] = fg.Source(**source_kwargs(rng, own.realised, own.status, dims.get(out, n), batch)).message
    g = make_graph()
    if any(s.form == "dual" for s in specs.values()):
        # a dual message needs the forward message on its edge and the marginal there: with contradictory
        # point masses among the random inbound messages neither exists, and the case says nothing
        for idx in elements(full):
            dm = DenseModel(g, batch_index=idx)
            if dm.H.shape[0] and np.linalg.matrix_rank(dm.H) < dm.H.shape[0]:
                return Outcome(None, None, None, g, msgs, inconsistent=True)
    for i, s in specs.items():
        if s.form != "dual":
            continue
        try:
            refs = [forward_reference(make_reference_graph, i, f"src_{i}", idx) for idx in elements(full)]
        except ValueError:  # no finite forward message on the edge to express the dual message against
            return Outcome(None, None, None, g, msgs, inconsistent=True)
        m = np.stack([r[0] for r in refs]).reshape(full + refs[0][0].shape)
        V = np.stack([r[1] for r in refs]).reshape(full + refs[0][1].shape)
        # the dense covariance of a point mass is zero up to round-off (which the user-input check refuses)
        V = 0.5 * (V + np.swapaxes(V, -1, -2))
        V[np.abs(V) < 1e-13] = 0.0
        msgs[i] = msgs[i].to("dual", ref=fg.Gaussian.moments(m, V, check=False))
    args, pred = predict(rule, node, out, msgs)
    if pred is None:
        return Outcome(None, None, None, g, msgs)
    try:
        res = rule(node, *args, out=out)
    except fg.NumericalError as exc:
        assert out not in specs, f"{rule.name} raised {exc}"
        for idx in elements(full):
            forms = representable_forms(g, out, idx)
            if pred.startswith("?"):
                assert rule.out not in forms, (
                    f"{rule.name} raised ({exc}), but the dense model has the message in {rule.out} form"
                )
            else:
                assert not forms, (
                    f"{rule.name} raised ({exc}) although its check promised {pred!r} and the "
                    f"dense model has the message in {forms} form"
                )
        return Outcome(None, pred, exc, g, msgs)
    if rule.out != "*":
        assert res.form == rule.out, f"{rule.name} declares {rule.out} but returned {res.form}"
    assert res.batch_shape == full, f"batch shape {res.batch_shape}, expected {full}"
    assert_status(res, pred)
    if res.form == "dual":
        check_dual_against_dense(g, out, res, msgs[out], rtol=rtol)
        assert res.ref is msgs[out], "a dual result must refer to the forward message on its edge"
    else:
        scale = all(s.form != "dual" for s in specs.values())
        if scale and res.log_scale is None:
            p, P = probe(res.dim, 0)
            for idx in elements(full):
                dm = DenseModel(make_graph((p, P), out), batch_index=idx)
                try:
                    dm.solve()
                except ValueError:
                    continue
                raise AssertionError(f"{rule.name} dropped the scale of a message of finite mass "
                                     f"(dense log evidence {dm.logZ:.6g} with a probe, element {idx})")
            return Outcome(res, pred, None, g, msgs)
        check_against_dense(lambda pp: make_graph(pp, out), out, res, rtol=rtol, probes=probes, scale=scale)
    return Outcome(res, pred, None, g, msgs)
