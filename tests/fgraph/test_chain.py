"""Chains: the section schedule run along T steps (sequentially and by parallel scans) equals the unrolled
graph's messages and the dense joint answer."""

import numpy as np
import pytest

import fgraph as fg
from tests.dense import DenseModel

RTOL = 1e-8


def _spd(rng, n, scale=1.0):
    X = rng.standard_normal((n, n))
    return scale * (X @ X.T / n + 0.3 * np.eye(n))


def random_chain(seed, T=None, batch=(), n=None, changing=False):
    """A random linear-Gaussian chain: measurement, optional input block, transition (``changing``: always
    one per section), noise."""
    rng = np.random.default_rng(seed)
    T = int(rng.integers(1, 30)) if T is None else T
    n = int(rng.integers(1, 5)) if n is None else n
    m = int(rng.integers(1, 4))
    sec = fg.Graph("section")
    C = rng.standard_normal(batch + (m, n)) if rng.random() < 0.5 else fg.per_step(rng.standard_normal((T,) + batch + (m, n)))
    sec.measurement(C, "xf", "x", "yb", name="meas")
    y = fg.per_step(rng.standard_normal((T,) + batch + (m,)))
    if rng.random() < 0.3:  # observations given by precision, partly missing (zero precision at some steps)
        W = np.stack([_spd(rng, m) * (rng.random() > 0.3) for _ in range(T)])
        sec.observe("yb", y, precision=fg.per_step(np.broadcast_to(W.reshape((T,) + (1,) * len(batch) + (m, m)),
                                                                     (T,) + batch + (m, m)).copy()), name="y")
    else:
        sec.observe("yb", y, _spd(rng, m), name="y")
    A = fg.per_step(0.8 * np.eye(n) + 0.2 * rng.standard_normal((T, n, n))) if rng.random() < 0.6 or changing \
        else 0.9 * np.eye(n) + 0.1 * rng.standard_normal((n, n))
    src = "xf"
    if rng.random() < 0.5:
        k = int(rng.integers(1, 3))
        sec.input_block(rng.standard_normal((n, k)), "xu", "xf", "u", name="inp")
        sec.source("u", rng.standard_normal(k), _spd(rng, k), name="uprior")
        src = "xu"
    sec.matmul(A, "xa", src, name="A")
    Q = _spd(rng, n, 0.2)
    if rng.random() < 0.2 and n > 1:
        Q[0, :] = Q[:, 0] = 0.0  # a deterministic component
    sec.source("w", np.zeros(n), Q, name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("head")
    head.source("x", rng.standard_normal(batch + (n,)), _spd(rng, n), name="prior")
    tail = None
    if rng.random() < 0.4:
        tail = fg.Graph("tail")
        tail.observe("x_next", rng.standard_normal(n), _spd(rng, n), name="final")
    return fg.Chain(sec, T, carry=("x", "x_next"), head=head, tail=tail)


def _close(a, b, scale):
    return np.max(np.abs(np.asarray(a) - np.asarray(b))) <= RTOL * scale


def _check_against_unrolled(chain, post, inner=("xf",)):
    T = chain.length
    g = chain.unroll()
    ref = DenseModel(g)
    ref.solve()
    M = post.marginal("x")
    for t in range(T + 1):
        m, V = ref.marginal(f"x[{t}]")
        scale = 1.0 + np.max(np.abs(V)) + np.max(np.abs(m))
        assert _close(M.mean[t], m, scale) and _close(M.cov[t], V, scale), f"carry x[{t}] differs"
    for edge in inner:
        got = post.marginal(edge)
        for t in range(T):
            m, V = ref.marginal(f"{edge}[{t}]")
            scale = 1.0 + np.max(np.abs(V)) + np.max(np.abs(m))
            assert _close(got.mean[t], m, scale) and _close(got.cov[t], V, scale), f"{edge}[{t}] differs"
    np.testing.assert_allclose(post.log_evidence, ref.logZ, rtol=RTOL)


@pytest.mark.parametrize("seed", range(30))
@pytest.mark.parametrize("method", ["sequential", "parallel"])
def test_random_chains_match_the_dense_reference(seed, method):
    chain = random_chain(seed)
    post = fg.run(chain, method=method)
    _check_against_unrolled(chain, post)


@pytest.mark.parametrize("seed", range(10))
def test_parallel_equals_sequential_to_round_off(seed):
    chain = random_chain(seed, T=150)
    a = fg.run(chain, method="sequential")
    b = fg.run(chain, method="parallel")
    assert b.method == "parallel"
    ma, mb = a.marginal("x"), b.marginal("x")
    scale = 1.0 + np.max(np.abs(ma.cov)) + np.max(np.abs(ma.mean))
    assert _close(ma.mean, mb.mean, scale) and _close(ma.cov, mb.cov, scale)
    np.testing.assert_allclose(a.log_evidence, b.log_evidence, rtol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("T", [2, 3, 6, 17])
def test_wide_carry_short_chains_scan_odd_even_and_match_the_dense_reference(T):
    """Carry edges wider than the doubling's limit take the odd-even scans even on short chains."""
    from fgraph.scan import scans

    chain = random_chain(40 + T, T=T, n=scans._SHORT_DIM + 2)
    post = fg.run(chain, method="parallel")
    assert post.method == "parallel" and post.fallback is None
    _check_against_unrolled(chain, post)


def test_dual_backward_messages_on_a_chain():
    chain = random_chain(3, T=12)
    post = fg.run(chain, backward="dual")
    assert post.method == "sequential" and post.backward(0).form == "dual"
    _check_against_unrolled(chain, post)


def test_batched_chain_equals_each_problem():
    chain = random_chain(5, T=20, batch=(3,))
    post = fg.run(chain, method="parallel")
    M = post.marginal("x")
    assert M.mean.shape[:2] == (21, 3)
    for b in range(3):
        # the unrolled graph of the batched chain is a batched graph: compare with the dense model per element
        g = chain.unroll()
        ref = DenseModel(g, batch_index=(b,))
        ref.solve()
        for t in range(21):
            m, V = ref.marginal(f"x[{t}]")
            np.testing.assert_allclose(M.mean[t, b], m, rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(M.cov[t, b], V, rtol=1e-8, atol=1e-10)


def _constant_batched_chain(B, T, seed=3):
    """A chain whose parameters all carry a batch axis of length ``B`` and none varies along the chain."""
    rng = np.random.default_rng(seed)
    n = 2
    sec = fg.Graph("constant section")
    sec.measurement(rng.standard_normal((B, 1, n)), "xf", "x", "yb", name="meas")
    sec.observe("yb", rng.standard_normal((B, 1)), np.stack([_spd(rng, 1) for _ in range(B)]), name="y")
    sec.matmul(0.9 * np.eye(n) + 0.1 * rng.standard_normal((B, n, n)), "xa", "xf", name="A")
    sec.source("w", rng.standard_normal((B, n)), np.stack([_spd(rng, n, 0.2) for _ in range(B)]), name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("head")
    head.source("x", rng.standard_normal((B, n)), _spd(rng, n), name="prior")
    return fg.Chain(sec, T, carry=("x", "x_next"), head=head)


@pytest.mark.parametrize("B, T", [(3, 3), (4, 6), (40, 6)])
def test_batched_chain_without_per_step_parameters(B, T):
    """No parameter has a step axis, so the batch axis leads every parameter; even when B == T it must not
    be taken for the step axis (B = 40: the batch sweeps instead of scanning)."""
    chain = _constant_batched_chain(B, T)
    post = fg.run(chain, method="parallel")
    M = post.marginal("x")
    g = chain.unroll()
    for b in (0, B - 1):
        ref = DenseModel(g, batch_index=(b,))
        ref.solve()
        for t in range(T + 1):
            m, V = ref.marginal(f"x[{t}]")
            np.testing.assert_allclose(M.mean[t, b], m, rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(np.broadcast_to(M.cov[t], (B, 2, 2))[b], V, rtol=1e-8, atol=1e-10)


def _constant_wide_chain(seed, T, n, tail=True):
    """Section matrices that do not change along the chain (the data do), with a carry wider than the short
    doubling's: the scans share the section matrices across each doubling level."""
    rng = np.random.default_rng(seed)
    m = 3
    sec = fg.Graph("constant wide section")
    sec.measurement(rng.standard_normal((m, n)), "xf", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step(rng.standard_normal((T, m))), _spd(rng, m), name="y")
    Qo, _ = np.linalg.qr(rng.standard_normal((n, n)))
    sec.matmul(0.97 * Qo, "xa", "xf", name="A")
    sec.source("w", fg.per_step(0.1 * rng.standard_normal((T, n))), _spd(rng, n, 0.2), name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("head")
    head.source("x", rng.standard_normal(n), _spd(rng, n), name="prior")
    end = None
    if tail:
        end = fg.Graph("tail")
        end.observe("x_next", rng.standard_normal(n), _spd(rng, n), name="final")
    return fg.Chain(sec, T, carry=("x", "x_next"), head=head, tail=end)


@pytest.mark.slow
@pytest.mark.parametrize("T, tail", [(24, True), (13, False)])
def test_constant_wide_chains_share_matrices_and_match_the_dense_reference(T, tail):
    from fgraph.scan import carry, scans

    chain = _constant_wide_chain(T, T, scans._SHORT_DIM + 2, tail)
    post = fg.run(chain, method="parallel")
    assert post.method == "parallel" and post.fallback is None
    assert carry._shares(post.elements())
    _check_against_unrolled(chain, post)
    # the backward messages (information-form suffix scan) against the sequential sweep
    seq = fg.run(chain, method="sequential")
    for t in (0, T // 2, T):
        a, b = post.backward(t), seq.backward(t)
        scale = 1.0 + np.max(np.abs(a.precision))
        assert _close(a.precision, b.precision, scale) and _close(a.xi, b.xi, scale + np.max(np.abs(a.xi)))


def test_section_posterior_gives_joints_and_conditionals():
    chain = random_chain(8, T=6)
    post = fg.run(chain, method="parallel")
    g = chain.unroll()
    ref = DenseModel(g)
    ref.solve()
    t = 3
    sp = post.section(t)
    J = sp.joint(edges=["x", "x_next"])
    m, V = ref.joint([f"x[{t}]", f"x[{t + 1}]"])
    np.testing.assert_allclose(J.mean, m, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(J.cov, V, rtol=1e-8, atol=1e-10)
    allsec = post.sections()
    np.testing.assert_allclose(allsec.marginal("xa").mean[t], ref.marginal(f"xa[{t}]")[0], rtol=1e-8, atol=1e-10)


def test_point_mass_start_falls_back_to_the_information_scan():
    rng = np.random.default_rng(0)
    sec = fg.Graph("s")
    sec.measurement(np.eye(2), "xf", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step(rng.standard_normal((80, 2))), np.eye(2), name="y")
    sec.matmul(np.array([[1.0, 0.1], [0.0, 1.0]]), "xa", "xf", name="A")
    sec.source("w", np.zeros(2), np.diag([0.0, 0.1]), name="w")  # deterministic position, noisy velocity
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("h")
    head.clamp("x", [0.0, 1.0], name="x0")
    chain = fg.Chain(sec, 80, carry=("x", "x_next"), head=head)
    a = fg.run(chain, method="parallel")
    b = fg.run(chain, method="sequential")
    np.testing.assert_allclose(a.marginal("x").mean, b.marginal("x").mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(a.marginal("x").cov, b.marginal("x").cov, rtol=1e-8, atol=1e-12)


def test_unstable_transitions_run_sequentially_to_keep_the_accuracy():
    """An unobserved unstable chain: products of its elements over long spans grow like 1.25^span, past what
    the scan resolves; the parallel run notices and falls back to the sequential sweep."""
    rng = np.random.default_rng(1)
    sec = fg.Graph("unstable")
    sec.matmul(np.array([[1.25, 0.3], [0.0, 1.1]]), "xa", "x", name="A")
    sec.source("w", fg.per_step(rng.standard_normal((150, 2))), 0.01 * np.eye(2), name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("h")
    head.source("x", [0.0, 0.0], np.eye(2), name="prior")
    tail = fg.Graph("t")
    tail.observe("x_next", [1.0, -1.0], 0.1 * np.eye(2), name="end")
    chain = fg.Chain(sec, 150, carry=("x", "x_next"), head=head, tail=tail)
    a = fg.run(chain, method="parallel")
    b = fg.run(chain, method="sequential")
    assert a.method == "sequential" and "grew" in a.fallback and b.fallback is None
    ma, mb = a.marginal("x"), b.marginal("x")
    np.testing.assert_allclose(ma.mean, mb.mean, rtol=1e-12, atol=1e-12)
    stable = fg.run(random_chain(4, T=150), method="parallel")
    assert stable.method == "parallel" and stable.fallback is None


def test_schedule_size_does_not_depend_on_the_length():
    short, long = random_chain(2, T=5), random_chain(2, T=500)
    assert len(fg.schedule(short)) == len(fg.schedule(long))


def test_chain_errors():
    sec = fg.Graph("s")
    sec.matmul(fg.per_step(np.ones((4, 1, 1))), "x_next", "x", name="A")
    with pytest.raises(fg.DimensionError, match="per-step parameters for 4 sections"):
        fg.Chain(sec, 5)
    with pytest.raises(fg.GraphError, match="no carry edge 'z'"):
        fg.Chain(sec, 4, carry=("z", "x_next"))
    bad = fg.Graph("b")
    bad.matmul(np.ones((2, 1)), "x_next", "x", name="A")
    with pytest.raises(fg.DimensionError, match="carry-in 'x' has dimension 1"):
        fg.Chain(bad, 3)
    with pytest.raises(fg.GraphError, match="at least one section"):
        fg.Chain(sec, 0)


@pytest.mark.parametrize("batch", [(), (3,)])
def test_linear_part_without_offsets_equals_the_general_probes(batch, monkeypatch):
    """Section elements from the offset-free linear run equal those of the general (n + 1)-probe run, which
    a node that cannot drop its offsets (``without_offsets() -> None``) forces."""
    from fgraph.chain import schedule_chain, sections
    from fgraph.model.nodes import Source

    chain = random_chain(6, T=40, batch=batch)
    cs = schedule_chain(chain)
    fast = sections.section_elements(chain, cs)
    monkeypatch.setattr(Source, "without_offsets", lambda self: None)
    slow = sections.section_elements(chain, cs)
    for name in ("A", "b", "C", "eta", "J", "c"):
        a, b = getattr(fast, name), getattr(slow, name)
        shape = np.broadcast_shapes(a.shape, b.shape)
        np.testing.assert_allclose(np.broadcast_to(a, shape), np.broadcast_to(b, shape), rtol=1e-10, atol=1e-12,
                                   err_msg=name)


def _invariant_chain(T, batch=(), seed=0, unobserved_every=0):
    """A time-invariant chain (only the data vary along it): the parallel run reaches the covariances'
    fixed point and solves the means by linear recurrences."""
    rng = np.random.default_rng(seed)
    n, m = 3, 2
    sec = fg.Graph("invariant")
    sec.measurement(rng.standard_normal((m, n)), "xf", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step(rng.standard_normal((T,) + batch + (m,))), _spd(rng, m), name="y")
    Qo, _ = np.linalg.qr(rng.standard_normal((n, n)))
    sec.matmul(0.9 * Qo, "xa", "xf", name="A")
    sec.source("w", fg.per_step(0.1 * rng.standard_normal((T,) + batch + (n,))), _spd(rng, n, 0.2), name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("head")
    head.source("x", rng.standard_normal(batch + (n,)), _spd(rng, n), name="prior")
    tail = fg.Graph("tail")
    tail.observe("x_next", rng.standard_normal(batch + (n,)), _spd(rng, n), name="final")
    return fg.Chain(sec, T, carry=("x", "x_next"), head=head, tail=tail)


def test_a_covariance_recursion_too_slow_for_its_budget_gives_up_once_its_rate_is_known():
    """The steady state's budget of transient steps is not spent where the recursion, contracting as it
    does, would not settle within it."""
    from fgraph.chain import steady

    slow = [0.9 ** t for t in range(2 * steady._RATE_SPAN)]  # 1e-13 after ~280 steps
    assert steady._too_slow(slow, budget=124) and not steady._too_slow(slow, budget=400)
    assert not steady._too_slow(slow[:steady._RATE_SPAN], budget=124)  # too early to read a rate
    assert not steady._too_slow([1.0] * (2 * steady._RATE_SPAN), budget=124)  # not contracting yet


def test_the_steady_states_rate_is_read_from_the_last_span_of_steps():
    """Fast at first (0.5 per step), slow later (0.95): the last span's rate says about 400 steps, an
    earlier span's would say about 50, and the rate squared about 210."""
    from fgraph.chain import steady

    span = steady._RATE_SPAN
    fast = [0.5 ** t for t in range(2 * span)]
    changes = fast + [fast[-1] * 0.95 ** k for k in range(1, span + 1)]
    assert steady._too_slow(changes, budget=300) and not steady._too_slow(changes, budget=500)
    assert not steady._too_slow(changes[:-1] + [0.0], budget=124)  # settled exactly: nothing to predict
    stalled = changes[:-1 - span] + [0.0] + changes[-span:]
    assert not steady._too_slow(stalled, budget=124)  # no rate from a span that starts at zero


def test_the_steady_states_budget_and_change_measure():
    """The budget: an eighth of the chain, at least 32 steps and at most 1,024 (and never more than the
    chain); the change of the covariances relative to their size, whatever that size."""
    from fgraph.chain import steady

    assert [steady.transient_budget(T) for T in (20, 100, 1000, 100_000)] == [20, 32, 125, 1024]
    C = np.array([[2.0, 0.5], [0.5, 1.0]])
    for size in (1e-8, 1.0, 1e8):
        assert steady._change(size * 1.01 * C, size * C) == pytest.approx(0.01, rel=1e-12)
    assert steady._converged(C * (1 + 1e-14), C) and not steady._converged(C * (1 + 1e-12), C)


def test_a_slowly_settling_time_invariant_chain_falls_back_to_the_scan_with_the_reason():
    """Weak observations of a slow rotation: the covariances settle after more steps than the steady
    state's budget (an eighth of the chain); the scan runs instead, with the same answer."""
    rng = np.random.default_rng(4)
    T = 1000
    sec = fg.Graph("slow")
    sec.measurement([[1.0, 0.0]], "xf", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step(rng.standard_normal((T, 1))), [[50.0]], name="y")
    c, s = np.cos(0.05), np.sin(0.05)
    sec.matmul(0.995 * np.array([[c, -s], [s, c]]), "xa", "xf", name="A")
    sec.source("w", [0.0, 0.0], 0.01 * np.eye(2), name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("head")
    head.source("x", [0.0, 0.0], np.eye(2), name="prior")
    chain = fg.Chain(sec, T, carry=("x", "x_next"), head=head)
    a, b = fg.run(chain), fg.run(chain, method="sequential")
    assert a.plan.requested == "auto" and a.plan.strategy == "parallel"
    assert "fixed point" in a.fallback
    ma, mb = a.marginal("x"), b.marginal("x")
    scale = 1.0 + np.max(np.abs(mb.cov)) + np.max(np.abs(mb.mean))
    assert _close(ma.mean, mb.mean, scale) and _close(np.broadcast_to(ma.cov, mb.cov.shape), mb.cov, scale)


@pytest.mark.parametrize("batch, T", [((), 600), ((40,), 600), ((40,), 20)])
def test_time_invariant_chain_reaches_the_same_answer_as_the_sequential_sweep(batch, T):
    """Long chains settle to the covariances' fixed point; a batch of data sequences through shared matrices
    takes the same path even when they never settle (T = 20: every step is transient)."""
    chain = _invariant_chain(T, batch)
    a = fg.run(chain)
    b = fg.run(chain, method="sequential")
    assert a.plan.strategy == "steady-state" and a.fallback is None
    ma, mb = a.marginal("x"), b.marginal("x")
    scale = 1.0 + np.max(np.abs(mb.cov)) + np.max(np.abs(mb.mean))
    assert _close(ma.mean, mb.mean, scale) and _close(np.broadcast_to(ma.cov, mb.cov.shape), mb.cov, scale)
    fa, fb = a.forward(), _stack(b.forward())
    assert _close(fa.mean, fb.mean, scale) and _close(np.broadcast_to(fa.cov, fb.cov.shape), fb.cov, scale)
    np.testing.assert_allclose(a.log_evidence, b.log_evidence, rtol=1e-9)
    ca = a.cross_cov()
    steps = [0, T // 2 - 1, T - 1]
    cb = np.stack([b.section(t).joint(edges=["x", "x_next"]).cov[..., :3, 3:] for t in steps])
    assert _close(np.broadcast_to(ca[steps], cb.shape), cb, scale)


def _stack(msgs):
    return fg.Gaussian("moments", np.stack([m.to("moments").mean for m in msgs]),
                       np.stack([np.broadcast_to(m.to("moments").cov, m.to("moments").mean.shape + (3,))
                                 for m in msgs]), None)


def test_section_messages_equal_the_section_posterior_and_name_bad_ends():
    chain = random_chain(7, T=12)
    g = chain.section
    want = [("A", "out"), g.other_end("A", "out"), ("meas", "out"), ("meas", "in")]
    a = fg.run(chain).section_messages(want)  # a targeted schedule, before any section posterior exists
    full = fg.run(chain).sections()
    for e in want:
        ma, mb = a[e], full.message(*e)
        mb = mb.to(ma.form) if ma.form != mb.form else mb
        np.testing.assert_allclose(ma.native()[0], mb.native()[0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(ma.native()[1], mb.native()[1], rtol=1e-10, atol=1e-12)
    with pytest.raises(fg.GraphError, match="nowhere"):
        fg.run(chain).section_messages([("nowhere", "out")])


@pytest.mark.parametrize("method", ["sequential", "parallel"])
def test_either_strategy_run_backward_only_without_scales_gives_the_same_messages(method):
    """``scales=False``: the backward messages of a run with scales, without their log-scales (None)."""
    chain = random_chain(4, T=12)
    bare = fg.run(chain, method=method, forward=False, scales=False).backward()
    ref = fg.run(chain, method=method, forward=False).backward()
    assert bare.log_scale is None and ref.log_scale is not None
    scale = 1.0 + np.max(np.abs(ref.precision)) + np.max(np.abs(ref.xi))
    assert _close(bare.precision, ref.precision, scale) and _close(bare.xi, ref.xi, scale)


@pytest.mark.parametrize("forward", [True, False])
@pytest.mark.parametrize("method", ["sequential", "parallel"])
def test_kept_section_messages_equal_the_section_posterior(method, forward):
    """``keep=``: the section messages a sequential sweep kept as it computed them (a time-parallel run
    computes them on request) equal those of the section posterior of a full time-parallel run."""
    chain = random_chain(5, T=12)
    g = chain.section
    want = [("A", "in"), g.other_end("A", "out")] if not forward else [("A", "out"), ("meas", "in"), ("A", "in")]
    post = fg.run(chain, method=method, forward=forward, keep=want)
    got = post.section_messages(want)
    full = fg.run(chain, method="parallel").sections()
    for e in want:
        ma, mb = got[e], full.message(*e)
        mb = mb.to(ma.form) if ma.form != mb.form else mb
        for a, b in zip(ma.native(), mb.native()):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * (1 + np.abs(b).max()))


def test_a_backward_only_scan_keeps_the_section_messages_its_check_computed(monkeypatch):
    """A backward-only scan of a chain short enough for every section to be checked keeps the section
    messages ``keep=`` asks for from its check's run: reading them runs no section schedule again."""
    from fgraph.chain import posterior

    chain = random_chain(5, T=12)
    want = [("A", "in"), chain.section.other_end("A", "out")]
    post = fg.run(chain, method="parallel", forward=False, keep=want)
    assert post.plan.strategy == "parallel"

    def no_run(*args, **kwargs):
        raise AssertionError("the section's schedule ran again for messages the run had kept")

    monkeypatch.setattr(posterior, "_run_section", no_run)
    got = post.section_messages(want)
    assert set(got) == set(want) and all(got[e].batch_shape[:1] == (12,) for e in want)


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("method", ["sequential", "parallel"])
def test_backward_only_run_gives_the_likelihood_of_the_future(seed, method):
    """``forward=False`` computes the backward messages alone: the one on ``x[0]`` is the likelihood of all
    the chain's evidence, i.e. (up to scale) the posterior of ``x[0]`` under a flat prior, which the dense
    model of the chain without its head gives; the others equal a full run's."""
    chain = random_chain(seed, T=12)
    post = fg.run(chain, method=method, forward=False)
    full = fg.run(chain, method=method)
    assert post.method == full.method
    b, ref = post.backward(), full.backward()
    scale = 1.0 + np.max(np.abs(ref.precision)) + np.max(np.abs(ref.xi))
    assert _close(b.precision, ref.precision, scale) and _close(b.xi, ref.xi, scale)
    headless = fg.Chain(chain.section, chain.length, carry=chain.carry, tail=chain.tail)
    dense = DenseModel(headless.unroll())
    dense.solve()
    m, V = dense.marginal("x[0]")
    J0, eta0 = b.precision[0], b.xi[0]
    n = m.shape[-1]
    np.testing.assert_allclose(J0 @ V, np.eye(n), atol=1e-8 * (1 + np.abs(J0).max() * np.abs(V).max()))
    np.testing.assert_allclose(J0 @ m, eta0, atol=1e-8 * (1 + np.abs(eta0).max()))


def test_backward_only_run_refuses_what_needs_the_forward_messages():
    chain = random_chain(3, T=10)
    post = fg.run(chain, forward=False)
    with pytest.raises(fg.ScheduleError, match="backward messages only"):
        post.marginal("x")
    with pytest.raises(fg.ScheduleError, match="backward messages only"):
        post.log_evidence
    assert set(post.section_messages([("A", "in")])) == {("A", "in")}  # needs the carry-out message only
    with pytest.raises(fg.ScheduleError, match="needs the forward message on the carry edge 'x'"):
        post.section_messages([("A", "out")])
    with pytest.raises(fg.ScheduleError, match="nothing to compute"):
        fg.run(chain, forward=False, smooth=False)
    with pytest.raises(fg.ScheduleError, match="canonical backward messages"):
        fg.run(chain, forward=False, backward="dual")


@pytest.mark.parametrize("seed, n, batch", [(s, n, b) for s in range(4) for n, b in ((3, ()), (9, ()), (3, (40,)))])
def test_backward_only_run_without_scales_gives_the_same_messages(seed, n, batch):
    """``scales=False`` (split scans for narrow chains, shared doubling for wide ones, a sweep for batches)
    changes nothing but the log-scales, which it leaves out; a full run refuses it (its scales are its
    evidence)."""
    chain = random_chain(seed, T=40, n=n, batch=batch)
    ref = fg.run(chain, forward=False).backward()
    post = fg.run(chain, forward=False, scales=False)
    b = post.backward()
    scale = 1.0 + np.max(np.abs(ref.precision)) + np.max(np.abs(ref.xi))
    assert _close(b.precision, ref.precision, scale) and _close(b.xi, ref.xi, scale)
    assert b.log_scale is None and ref.log_scale is not None
    with pytest.raises(fg.ScheduleError, match="scales=False is for backward-only runs"):
        fg.run(chain, scales=False)


def test_backward_only_run_knows_definite_messages_only_when_they_are():
    """The status a parallel backward-only run gives its carry messages without testing them (sections
    whose own precision is one definite matrix, a definite tail) is the status the test finds; without a
    tail (a vague last message) it gives none."""
    from fgraph.model.nodes import covariance_status

    known = 0
    for seed in range(40):
        ch = random_chain(seed, T=30, n=1)
        tail = fg.Graph("tail")
        tail.observe("x_next", [0.5], [[2.0]], name="final")
        for chain, definite_tail in ((fg.Chain(ch.section, 30, carry=ch.carry, head=ch.head, tail=tail), True),
                                     (fg.Chain(ch.section, 30, carry=ch.carry, head=ch.head), False)):
            status = fg.run(chain, forward=False, method="parallel")._bwd_status()
            if not definite_tail:
                assert status is None
            elif status is not None:
                known += 1
                b = fg.run(chain, forward=False, method="parallel").backward()
                assert covariance_status(b.precision[1:]) == status == "definite"
    assert known >= 5  # the sections with one measurement matrix (about half of them)


@pytest.mark.parametrize("T", [1, 2, 7, 64, 300])
@pytest.mark.parametrize("B, n", [(2, 3), (40, 3), (2, 9)])  # doubled; swept (a batch; wide matrices)
def test_affine_recurrence_equals_the_loop(T, B, n):
    from fgraph.scan.scans import affine_recurrence

    rng = np.random.default_rng(T)
    K = 0.6 / np.sqrt(n / 3) * rng.standard_normal((T, B, n, n))
    u = rng.standard_normal((T, B, n))
    x0 = rng.standard_normal(n)
    ref = [np.broadcast_to(x0, (B, n))]
    for t in range(T):
        ref.append(np.einsum("bij,bj->bi", K[t], ref[-1]) + u[t])
    ref = np.stack(ref)
    got = affine_recurrence(K, u, x0)
    assert got.shape == (T + 1, B, n)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())


@pytest.mark.slow
@pytest.mark.parametrize("seed, batch", [(0, ()), (2, ()), (5, ()), (7, (3,))])
def test_a_long_chain_whose_sections_change_is_smoothed_block_by_block(seed, batch):
    """Past two blocks of sections that change, the smoother runs block by block (its memory: the forward
    messages and the marginals it returns, plus one block's work); marginals on the carry and inside the
    sections, the evidence, the filtered densities and the cross-covariances equal the dense reference
    and the sequential sweep."""
    chain = random_chain(seed, T=71, batch=batch, changing=True)
    post = fg.run(chain, block=16)  # the default plan, with blocks of 16 sections
    assert post.plan.strategy == "blocked" and post.plan.block == 16 and post.fallback is None
    if not batch:  # the dense reference is for one problem; a batch is checked against the sequential sweep
        _check_against_unrolled(chain, post)
    seq = fg.run(chain, method="sequential")
    np.testing.assert_allclose(post.log_evidence, seq.log_evidence, rtol=1e-9)
    filt = fg.run(chain, block=16, smooth=False)  # the filter alone, block by block too
    assert filt.plan.strategy == "blocked" and filt.fallback is None
    np.testing.assert_allclose(filt.log_evidence, seq.log_evidence, rtol=1e-9)
    for a, b in ((filt.forward().mean, seq.forward().mean), (filt.forward().cov, seq.forward().cov),
                 (filt.filtered().mean, seq.filtered().mean)):
        assert _close(a, b, 1.0 + np.max(np.abs(b)))
    for a, b in ((post.marginal().mean, seq.marginal().mean), (post.marginal().cov, seq.marginal().cov),
                 (post.marginal("xf").mean, seq.marginal("xf").mean),
                 (post.forward().mean, seq.forward().mean), (post.forward().cov, seq.forward().cov),
                 (post.filtered().mean, seq.filtered().mean), (post.filtered().cov, seq.filtered().cov),
                 (post.cross_cov(), seq.cross_cov())):
        scale = 1.0 + np.max(np.abs(b))
        assert _close(a, b, scale)


def test_blocks_of_a_chain_with_singular_predictions_use_the_information_scan():
    """A clamped start and a deterministic component: the predicted covariances are singular, the blocked
    RTS smoother declines, and the run takes the information-form scan over the whole chain."""
    rng = np.random.default_rng(0)
    T = 80
    sec = fg.Graph("s")
    sec.measurement(np.eye(2), "xf", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step(rng.standard_normal((T, 2))), np.eye(2), name="y")
    sec.matmul(fg.per_step(np.array([[1.0, 0.1], [0.0, 1.0]]) + 0.01 * rng.standard_normal((T, 2, 2))), "xa",
               "xf", name="A")
    sec.source("w", np.zeros(2), np.diag([0.0, 0.1]), name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("h")
    head.clamp("x", [0.0, 1.0], name="x0")
    chain = fg.Chain(sec, T, carry=("x", "x_next"), head=head)
    a, b = fg.run(chain, block=16), fg.run(chain, method="sequential")
    assert a.plan.requested == "auto" and a.plan.strategy == "parallel" and "singular" in a.fallback
    np.testing.assert_allclose(a.marginal("x").mean, b.marginal("x").mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(a.marginal("x").cov, b.marginal("x").cov, rtol=1e-8, atol=1e-12)


def test_blocks_whose_products_grow_run_sequentially():
    """An unobserved unstable chain whose transitions change: the element products within a block grow
    past what the scan resolves, and the blocked run falls back to the sequential sweep as the unblocked
    one does."""
    rng = np.random.default_rng(1)
    T = 130
    sec = fg.Graph("unstable")
    sec.matmul(fg.per_step(np.array([[1.25, 0.3], [0.0, 1.1]]) + 0.01 * rng.standard_normal((T, 2, 2))), "xa", "x",
               name="A")
    sec.source("w", fg.per_step(rng.standard_normal((T, 2))), 0.01 * np.eye(2), name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("h")
    head.source("x", [0.0, 0.0], np.eye(2), name="prior")
    tail = fg.Graph("t")
    tail.observe("x_next", [1.0, -1.0], 0.1 * np.eye(2), name="end")
    chain = fg.Chain(sec, T, carry=("x", "x_next"), head=head, tail=tail)
    a, b = fg.run(chain, method="blocked", block=64), fg.run(chain, method="sequential")
    assert a.plan.strategy == "sequential" and "grew" in a.fallback
    np.testing.assert_allclose(a.marginal("x").mean, b.marginal("x").mean, rtol=1e-12, atol=1e-12)


def test_which_chains_change_their_matrices():
    """Blocks are for sections whose matrices change; data that change along a chain of fixed matrices
    leave the scan its one set of matrices (and the steady state)."""
    from fgraph.chain.plan import matrices_change as _matrices_change

    assert _matrices_change(random_chain(3, T=20, changing=True))
    assert not _matrices_change(_invariant_chain(20))
    assert not _matrices_change(_invariant_chain(20, batch=(2,)))


def test_the_plan_is_data_printed_with_the_schedule():
    """Scheduling a chain plans its run: the plan is a value on the schedule, printed with it, and the
    same plan comes back on the posterior of a run with that schedule."""
    chain = _invariant_chain(600)
    sched = fg.schedule(chain)
    assert isinstance(sched.plan, fg.ChainPlan) and sched.plan.strategy == "steady-state"
    assert "plan: steady-state" in str(sched)
    post = fg.run(chain, sched)
    assert post.plan == sched.plan and post.method == "parallel"
    short = fg.schedule(_invariant_chain(3))
    assert short.plan.strategy == "sequential" and "plan: sequential" in str(short)
    seq = fg.schedule(chain, method="sequential")
    assert fg.run(chain, seq).plan.strategy == "sequential"


def test_a_strategy_that_cannot_run_is_replaced_and_the_plan_says_why():
    """``method="steady-state"`` on sections whose matrices change cannot reach a fixed point: the run
    scans instead and its plan records the request and the reason."""
    chain = random_chain(3, T=40, changing=True)
    post = fg.run(chain, method="steady-state")
    assert post.plan.requested == "steady-state" and post.plan.strategy != "steady-state"
    assert "change" in post.fallback and "steady-state" in str(post.plan)
    ref = fg.run(chain, method="sequential")
    np.testing.assert_allclose(post.marginal("x").mean, ref.marginal("x").mean, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("options, match", [
    ({"method": "fastest"}, "method must be one of"),
    ({"method": ["parallel"]}, "method must be one of"),
    ({"block": 0}, "block must be a positive number"),
    ({"block": 2.5}, "block must be a positive number"),
    ({"block": True}, "block must be a positive number"),
])
def test_a_bad_strategy_or_block_is_refused_by_name(options, match):
    chain = random_chain(1, T=10)
    with pytest.raises(fg.ScheduleError, match=match):
        fg.run(chain, **options)
    with pytest.raises(fg.ScheduleError, match=match):
        fg.schedule(chain, **options)


def _sharp_sensor_chain(T, r=1e-12, seed=0):
    """A chain whose section measures its carry-in through two sensors of noise ``r I`` before a rotating
    transition: the observation's precision ``1 / r`` meets the process noise in the scan's combines."""
    rng = np.random.default_rng(seed)
    n, m = 3, 2
    Qo, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A, C = 0.95 * Qo, rng.standard_normal((m, n))
    x, ys = np.zeros(n), []
    for _ in range(T + 1):
        ys.append(C @ x + np.sqrt(r) * rng.standard_normal(m))
        x = A @ x + np.sqrt(0.1) * rng.standard_normal(n)
    y = np.array(ys)
    sec = fg.Graph("sharp")
    sec.measurement(C, "xf", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step(y[:T]), r * np.eye(m), name="y")
    sec.matmul(A, "xa", "xf", name="A")
    sec.source("w", np.zeros(n), 0.1 * np.eye(n), name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("head")
    head.source("x", np.zeros(n), np.eye(n), name="prior")
    chain = fg.Chain(sec, T, carry=("x", "x_next"), head=head)
    return chain, (A, C, 0.1 * np.eye(n), r * np.eye(m), np.zeros(n), np.eye(n), y)


def test_a_scan_that_loses_its_accuracy_hands_over_and_says_why():
    """Observation noise 1e-12 beside process noise 0.1: the scan's forward messages miss the section's
    rules; the run takes the sequential sweep, whose predictions agree with a 50-digit filter."""
    from tests.precise import kalman as precise_kalman

    chain, (A, C, Q, R, m0, P0, y) = _sharp_sensor_chain(400)
    ref = precise_kalman(A, C, Q, R, m0, P0, y)
    post = fg.run(chain, method="parallel", smooth=False)
    assert post.plan.requested == "parallel" and post.plan.strategy == "sequential"
    assert "miss the section's own rules" in post.fallback
    fwd = post.forward()
    scale = max(1.0, np.max(np.abs(ref["predicted_means"])))
    assert np.max(np.abs(fwd.mean - ref["predicted_means"])) < 1e-9 * scale
    assert np.max(np.abs(fwd.cov - ref["predicted_covs"])) < 1e-9 * max(1.0, np.max(ref["predicted_covs"]))


def test_a_scan_that_misses_over_the_whole_chain_runs_in_short_blocks_before_it_goes_sequential():
    """Observation noise 3e-6: the scan over 1,000 sections misses the rules by about 1e-7, in blocks of 256
    sections by 7e-8, in blocks of 32 it keeps them (a plan that says all this), and its predictions agree
    with a 50-digit filter."""
    from tests.precise import kalman as precise_kalman

    chain, (A, C, Q, R, m0, P0, y) = _sharp_sensor_chain(1000, r=3e-6)
    post = fg.run(chain, method="parallel", smooth=False)
    assert post.plan.strategy == "blocked" and post.plan.block == 32
    assert "miss the section's own rules" in post.fallback and "blocks of 32" in post.fallback
    assert "blocks of 256 sections missed too" in post.fallback
    ref = precise_kalman(A, C, Q, R, m0, P0, y)
    fwd = post.forward()
    assert np.max(np.abs(fwd.mean - ref["predicted_means"])) < 1e-8 * max(1.0, np.max(np.abs(ref["predicted_means"])))
    assert np.max(np.abs(fwd.cov - ref["predicted_covs"])) < 1e-8 * max(1.0, np.max(ref["predicted_covs"]))


def _shared_model_chain(T: int, problems: int):
    """``problems`` observation sequences through one model: batched means, covariances shared."""
    rng = np.random.default_rng(9)
    sec = fg.Graph("shared model")
    sec.measurement([[1.0, 0.0]], "xm", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step(rng.standard_normal((T, problems, 1))), [[0.3]], name="y")
    sec.matmul([[0.95, 0.1], [-0.1, 0.9]], "xa", "xm", name="A")
    sec.source("w", np.zeros(2), 0.05 * np.eye(2), name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("prior")
    head.source("x", [0.0, 0.0], np.eye(2), name="x0")
    return fg.Chain(sec, T, carry=("x", "x_next"), head=head)


@pytest.mark.parametrize("batch", [(64,), (8, 8), "shared"], ids=["64", "8x8", "64 through one model"])
def test_the_check_of_a_long_batched_chain_reads_every_kth_section_bounding_its_work(batch):
    """600 sections of 64 problems each: the check looks at ``CHECK_STEPS`` (section, problem) pairs at
    most, here ``MIN_STEPS`` = 16 sections (every 38th), whatever the batch's axes and whether the
    covariances carry them. A disturbed message into a checked section is reported; one between them is
    not seen (the check samples; it does not bound the error of unchecked sections)."""
    from fgraph.chain.guard import CHECK_STEPS, MIN_STEPS, TOLERANCE, forward_mismatch

    T = 600
    if batch == "shared":
        chain, batch = _shared_model_chain(T, 64), (64,)
    else:
        chain = random_chain(8, T=T, batch=batch, n=2)
    post = fg.run(chain, method="parallel", smooth=False)
    fwd = post.forward()
    sched = fg.schedule(chain)
    assert forward_mismatch(chain, sched, fwd) < 1e-10
    stride = -(-T // max(MIN_STEPS, CHECK_STEPS // int(np.prod(batch))))
    assert stride == 38

    def disturbed(t):
        mean = fwd.mean.copy()
        mean[t] += 1e-6 * np.max(np.abs(fwd.mean))
        return fg.Gaussian("moments", mean, fwd.cov, fwd.log_scale)

    assert forward_mismatch(chain, sched, disturbed(stride + 1)) > 10 * TOLERANCE  # out of section 38
    assert forward_mismatch(chain, sched, disturbed(5)) < 1e-10  # sections 4 and 5 are not checked


def test_the_accuracy_check_reads_the_messages_not_the_model():
    """The same chain with ordinary noise passes the check, and the check measures a disturbed scan: a
    forward message shifted by 1e-6 of its scale is reported."""
    from fgraph.chain.guard import TOLERANCE, forward_mismatch

    chain, _ = _sharp_sensor_chain(64, r=0.5)
    post = fg.run(chain, method="parallel", smooth=False)
    assert post.plan.strategy == "parallel" and post.fallback is None
    fwd = post.forward()
    sched = fg.schedule(chain)
    assert forward_mismatch(chain, sched, fwd) < 1e-12
    bad = fg.Gaussian("moments", fwd.mean + 1e-6 * (np.arange(fwd.mean.shape[0]) == 30)[:, None], fwd.cov,
                      fwd.log_scale)
    assert forward_mismatch(chain, sched, bad) > 10 * TOLERANCE


def _driven_chain(T: int = 25):
    """A known start driven by a scalar input without process noise (x' = A x + B u, u ~ N(0, 1)), its
    position observed: the forward covariance of x[1] has rank 1, the later ones are badly conditioned."""
    sec = fg.Graph("driven section")
    sec.matmul([[1.0, 0.1], [-0.2, 0.95]], "xa", "x", name="A")
    sec.source("u", [0.0], [[1.0]], name="u")
    sec.matmul([[0.0], [0.1]], "bu", "u", name="B")
    sec.addition("xp", "xa", "bu", name="plus")
    sec.measurement([[1.0, 0.0]], "x_next", "xp", "y", name="C")
    sec.observe("y", fg.per_step(np.sin(np.arange(T))[:, None]), [[0.5]], name="obs")
    head = fg.Graph("start")
    head.clamp("x", [1.0, -0.5], name="x0")
    return fg.Chain(sec, T, carry=("x", "x_next"), head=head)


@pytest.mark.parametrize("method", ["sequential", "parallel"])
def test_sections_of_a_chain_with_singular_forward_covariances_match_the_dense_reference(method):
    """The section posteriors read after a scan whose marginals came out directly need backward messages,
    which the marginals do not determine where a forward covariance is singular (or nearly): the run then
    computes them, and every section edge matches dense conditioning of the unrolled graph."""
    chain = _driven_chain()
    post = fg.run(chain, method=method)
    ref = DenseModel(chain.unroll())
    ref.solve()
    secs = post.sections()
    for edge in ("xa", "xp", "bu"):
        got = secs.marginal(edge)
        for t in range(chain.length):
            m, V = ref.marginal(f"{edge}[{t}]")
            scale = 1.0 + np.max(np.abs(V)) + np.max(np.abs(m))
            assert _close(got.mean[t], m, scale) and _close(got.cov[t], V, scale), f"{edge}[{t}] differs"


def test_a_chain_with_a_sensor_without_noise_runs_with_dual_backward_messages_and_says_so():
    """A position read exactly (a clamp through a 1 x 2 matrix): the canonical backward message ``x`` with
    ``C x = y`` has no Gaussian form, so the run takes dual ones, the plan says why, and the marginals and
    the log evidence match dense conditioning of the unrolled graph."""
    T = 12
    rng = np.random.default_rng(2)
    sec = fg.Graph("exact sensor")
    sec.matmul([[1.0, 0.1], [-0.2, 0.95]], "xa", "x", name="A")
    sec.source("w", [0.0, 0.0], 0.1 * np.eye(2), name="w")
    sec.addition("xp", "xa", "w", name="plus")
    sec.measurement([[1.0, 0.0]], "x_next", "xp", "y", name="C")
    sec.clamp("y", fg.per_step(rng.standard_normal((T, 1))), name="reading")
    head = fg.Graph("start")
    head.source("x", [0.0, 0.0], np.eye(2), name="prior")
    chain = fg.Chain(sec, T, carry=("x", "x_next"), head=head)
    post = fg.run(chain)
    assert "no Gaussian form" in post.fallback and "dual form" in post.fallback
    _check_against_unrolled(chain, post, inner=("xa", "xp"))



@pytest.mark.parametrize("method", ["sequential", "parallel"])
def test_edges_an_equality_node_ties_to_the_carry_read_the_carry_marginals_equal_to_dense_conditioning(method):
    """``x`` split by an equality node into an observed branch and the transition's input: both branches
    hold the carry's variable (``Chain.carry_ties``), and their marginals, read from the carry's, match dense
    conditioning of the unrolled graph in every section."""
    rng = np.random.default_rng(5)
    T = 9
    sec = fg.Graph("split section")
    sec.equality("x", "xo", "xt", name="eq")
    sec.matmul(rng.standard_normal((1, 2)), "yo", "xo", name="C")
    sec.observe("yo", fg.per_step(rng.standard_normal((T, 1))), [[0.3]], name="y")
    sec.matmul([[0.9, 0.2], [-0.1, 0.8]], "xa", "xt", name="A")
    sec.source("w", np.zeros(2), 0.1 * np.eye(2), name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("prior")
    head.source("x", [0.5, -1.0], np.eye(2), name="x0")
    chain = fg.Chain(sec, T, carry=("x", "x_next"), head=head)
    assert chain.carry_ties() == {"x": 0, "xo": 0, "xt": 0, "x_next": 1}
    post = fg.run(chain, method=method)
    ref = DenseModel(chain.unroll())
    ref.solve()
    for edge in ("xo", "xt", "x_next"):
        got = post.marginal(edge)
        assert got.mean.shape == (T, 2)
        for t in range(T):
            m, V = ref.marginal(f"x[{t + 1}]" if edge == "x_next" else f"{edge}[{t}]")
            scale = 1.0 + np.max(np.abs(V)) + np.max(np.abs(m))
            assert _close(got.mean[t], m, scale) and _close(got.cov[t], V, scale), f"{edge}[{t}] differs"


def test_the_sequential_smoother_computes_each_message_once(rule_calls):
    """The sequential smoother of T = 30 sections: the messages no carry message reaches (the noise
    source's, the observation's) are computed once for all sections, batched; the backward sweep takes the
    forward sweep's messages out of the transition and the measurement instead of computing them again.
    Its answers match dense conditioning of the unrolled graph."""
    T = 30
    rng = np.random.default_rng(4)
    sec = fg.Graph("tracked section")
    sec.measurement([[1.0, 0.0]], "xm", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step(rng.standard_normal((T, 1))), [[0.2]], name="y")
    sec.matmul(fg.per_step(np.eye(2) + 0.1 * rng.standard_normal((T, 2, 2))), "xa", "xm", name="A")
    sec.source("w", np.zeros(2), 0.05 * np.eye(2), name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("prior")
    head.source("x", [0.0, 1.0], np.eye(2), name="x0")
    chain = fg.Chain(sec, T, carry=("x", "x_next"), head=head)
    counts = rule_calls
    post = fg.run(chain, method="sequential")
    assert post.plan.strategy == "sequential"
    assert counts[("w", "out")] == 1 and counts[("y", "in")] == 1  # batched over the sections: once
    assert counts[("A", "out")] == T and counts[("meas", "out")] == T  # the forward sweep's, reused
    assert counts[("A", "in")] == T  # a backward message: once per section
    ref = DenseModel(chain.unroll())
    ref.solve()
    marg = post.marginal()
    for t in range(T + 1):
        m, V = ref.marginal(f"x[{t}]")
        scale = 1.0 + np.max(np.abs(V)) + np.max(np.abs(m))
        assert _close(marg.mean[t], m, scale) and _close(marg.cov[t], V, scale), f"x[{t}] differs"


def test_the_accuracy_check_of_messages_that_are_all_exactly_zero_reports_no_miss():
    """A known zero start through a transition without noise: every forward message is the point mass at
    zero, so the messages' scale is zero; the check measures no discrepancy (zero over a zero scale is
    agreement, not an infinite miss), and a disturbed mean is reported."""
    from fgraph.chain.guard import forward_mismatch

    sec = fg.Graph("still")
    sec.matmul([[0.9, 0.1], [0.0, 0.8]], "x_next", "x", name="A")
    head = fg.Graph("start")
    head.clamp("x", [0.0, 0.0], name="x0")
    chain = fg.Chain(sec, 10, carry=("x", "x_next"), head=head)
    fwd = fg.run(chain, method="sequential", smooth=False).forward()
    assert not fwd.mean.any() and not fwd.cov.any()
    sched = fg.schedule(chain)
    assert forward_mismatch(chain, sched, fwd) == 0.0
    mean = fwd.mean.copy()
    mean[4, 0] = 1e-3
    assert forward_mismatch(chain, sched, fg.Gaussian("moments", mean, fwd.cov, None)) > 0.0
