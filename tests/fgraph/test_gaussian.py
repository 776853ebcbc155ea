"""Tests of the Gaussian message type (fgraph.messages.gaussian): conversions with exact scales, degenerate messages,
batches, sampling and input validation.

References are independent of the engine: scipy's multivariate normal density evaluated pointwise,
numerical integration, plain numpy inverses for the closed forms of the dual pair (Loeliger et al. 2007,
eqs. II.10-II.13) and the dense product of two Gaussians.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate as si
import scipy.stats as ss

import fgraph as fg
from fgraph.messages.gaussian import FORMS
from tests.fgraph.rulecheck import assert_close, dual_moments, psd, spd

RTOL = 1e-8


def _moments(rng, n, batch=(), status="definite", log_scale=0.0):
    shape = tuple(batch)
    m = rng.standard_normal(shape + (n,))
    if status == "definite":
        V = np.stack([spd(rng, n) for _ in range(int(np.prod(shape)))]).reshape(shape + (n, n))
    elif status == "singular":
        V = np.stack([psd(rng, n, n - 1) for _ in range(int(np.prod(shape)))]).reshape(shape + (n, n))
    else:
        V = np.zeros(shape + (n, n))
    ls = np.full(shape, log_scale) if shape else log_scale
    return fg.Gaussian.moments(m, V, ls)


def _log_moments(msg, x):
    """``log_scale + log N(x; mean, cov)`` by scipy (unbatched, definite cov)."""
    return float(msg.log_scale) + ss.multivariate_normal(msg.mean, msg.cov).logpdf(x)


def _log_canonical(msg, x):
    """``log_scale - x'Wx/2 + xi'x`` from the native canonical parameters."""
    xi, W = msg.native()
    return float(msg.log_scale) - 0.5 * x @ W @ x + xi @ x


# --------------------------------------------------------------------------- moments <-> canonical
@pytest.mark.parametrize("n", [1, 2, 4])
@pytest.mark.parametrize("log_scale", [0.0, -1.3])
def test_moments_to_canonical_pointwise(n, log_scale):
    """The canonical form is the same function: equal log values at random points, scale included."""
    rng = np.random.default_rng(n)
    m = _moments(rng, n, log_scale=log_scale)
    c = m.to("canonical")
    assert c.form == "canonical" and c.dim == n
    assert_close(c.precision @ m.cov, np.eye(n), "precision times cov", RTOL)
    assert_close(c.xi, np.linalg.solve(m.cov, m.mean), "xi", RTOL)
    for x in rng.standard_normal((4, n)):
        assert_close(_log_canonical(c, x), _log_moments(m, x), "log value", RTOL)


@pytest.mark.parametrize("n", [1, 2, 4])
@pytest.mark.parametrize("log_scale", [0.0, 0.8])
def test_canonical_to_moments_pointwise(n, log_scale):
    rng = np.random.default_rng(10 + n)
    W = spd(rng, n)
    xi = rng.standard_normal(n)
    c = fg.Gaussian.canonical(xi, W, log_scale)
    m = c.to("moments")
    assert m.form == "moments"
    assert_close(m.cov @ W, np.eye(n), "cov times precision", RTOL)
    assert_close(m.mean, np.linalg.solve(W, xi), "mean", RTOL)
    for x in rng.standard_normal((4, n)):
        assert_close(_log_moments(m, x), _log_canonical(c, x), "log value", RTOL)
    back = m.to("canonical")
    for a, b in zip(back.native(), c.native()):
        assert_close(a, b, "round trip", RTOL)
    assert_close(back.log_scale, c.log_scale, "round-trip scale", RTOL)


def test_canonical_scale_by_numerical_integration():
    """The mass of ``exp(c - W x^2 / 2 + xi x)`` is ``exp(log_scale)`` of its moment form."""
    c = fg.Gaussian.canonical([0.7], [[1.9]], -0.4)
    xi, W = c.xi[0], c.precision[0, 0]
    mass, _ = si.quad(lambda x: np.exp(-0.4 - 0.5 * W * x * x + xi * x), -np.inf, np.inf, epsabs=1e-13)
    assert_close(np.log(mass), c.to("moments").log_scale, "log mass", 1e-9)


def test_two_dimensional_scale_by_numerical_integration():
    W = np.array([[2.0, 0.6], [0.6, 1.0]])
    c = fg.Gaussian.canonical([0.3, -0.5], W, 0.2)
    f = lambda y, x: np.exp(_log_canonical(c, np.array([x, y])))
    mass, _ = si.dblquad(f, -12, 12, -12, 12, epsabs=1e-12)
    assert_close(np.log(mass), c.to("moments").log_scale, "log mass", 1e-8)


@pytest.mark.parametrize("batch", [(3,), (2, 3)])
def test_batched_conversions(batch):
    """Batched conversions equal the conversion of each element."""
    rng = np.random.default_rng(4)
    m = _moments(rng, 3, batch, log_scale=0.5)
    c = m.to("canonical")
    assert c.batch_shape == batch and np.shape(c.log_scale) == batch
    for idx in np.ndindex(*batch):
        one = fg.Gaussian.moments(m.mean[idx], m.cov[idx], 0.5).to("canonical")
        assert_close(c.precision[idx], one.precision, f"precision {idx}", RTOL)
        assert_close(c.xi[idx], one.xi, f"xi {idx}", RTOL)
        assert_close(c.log_scale[idx], one.log_scale, f"scale {idx}", RTOL)


@pytest.mark.parametrize("n", [2, 4])
def test_conversions_of_a_batch_of_data_through_one_matrix(n):
    """Many vectors against one covariance (or precision), as a batch of data sequences through one model
    gives them: the conversions equal scipy's density parameters computed vector by vector."""
    rng = np.random.default_rng(n)
    V = spd(rng, n)
    means = rng.standard_normal((50, 30, n))
    c = fg.Gaussian.moments(means, V, np.zeros((50, 30))).to("canonical")
    assert c.precision.shape == (n, n) and c.xi.shape == (50, 30, n)
    W = np.linalg.solve(V, np.eye(n))
    assert_close(c.precision, W, "precision", RTOL)
    assert_close(c.xi, means @ W.T, "xi", RTOL)
    ref = [ss.multivariate_normal(m, V).logpdf(np.zeros(n)) for m in means.reshape(-1, n)]
    assert_close(c.log_scale.reshape(-1), np.array(ref), "log scale (the density at 0)", RTOL)
    back = fg.Gaussian.canonical(c.xi, c.precision, c.log_scale).to("moments")
    assert_close(back.mean, means, "mean", RTOL)
    assert_close(back.cov, V, "cov", RTOL)
    assert_close(back.log_scale, np.zeros((50, 30)), "scale", 1e-9)


def test_same_form_is_the_same_object():
    m = _moments(np.random.default_rng(0), 2)
    assert m.to("moments") is m
    c = m.to("canonical")
    assert c.to("canonical") is c


# --------------------------------------------------------------------------- singular conversions
@pytest.mark.parametrize(
    "msg, form, match",
    [
        pytest.param(fg.Gaussian.point([1.0, 2.0]), "canonical", "covariance", id="point-to-canonical"),
        pytest.param(
            fg.Gaussian.moments([0.0, 0.0], np.diag([1.0, 0.0])),
            "canonical",
            "covariance",
            id="singular-cov-to-canonical",
        ),
        pytest.param(fg.Gaussian.vague(2), "moments", "precision", id="vague-to-moments"),
        pytest.param(
            fg.Gaussian.canonical([0.0, 0.0], np.diag([0.0, 3.0])),
            "moments",
            "precision",
            id="singular-precision-to-moments",
        ),
        pytest.param(
            fg.Gaussian.moments([0.0, 0.0], [[1.0, 1.0], [1.0, 1.0 + 1e-15]]),
            "canonical",
            "singular within",
            id="round-off-singular",
        ),
    ],
)
def test_conversions_that_need_a_singular_inverse_raise(msg, form, match):
    with pytest.raises(fg.NumericalError, match=match):
        msg.to(form)


def test_lazy_parameters_of_a_point_mass():
    p = fg.Gaussian.point([1.0, 2.0])
    assert_close(p.mean, [1.0, 2.0], "mean", RTOL)
    with pytest.raises(fg.NumericalError):
        _ = p.precision
    with pytest.raises(fg.NumericalError):
        _ = p.xi
    with pytest.raises(fg.NumericalError):
        _ = fg.Gaussian.vague(2).cov


# --------------------------------------------------------------------------- dual form
def _dense_product(fm, fV, bwd):
    """Normalised product of N(fm, fV) (definite) and a canonical or moment-form message, by inverses."""
    P = np.linalg.inv(fV)
    if bwd.form == "moments":
        Wb = np.linalg.inv(bwd.cov)
        h = P @ fm + Wb @ bwd.mean
    else:
        Wb = bwd.precision
        h = P @ fm + bwd.xi
    V = np.linalg.inv(P + Wb)
    return V @ h, V


DUAL_BWD = [
    pytest.param("moments", "definite", id="moments-definite"),
    pytest.param("canonical", "definite", id="canonical-definite"),
    pytest.param("canonical", "singular", id="canonical-singular"),
    pytest.param("canonical", "zero", id="vague"),
]


def _bwd(rng, form, status, n):
    if form == "moments":
        return _moments(rng, n, status=status)
    W = {"definite": spd(rng, n), "singular": psd(rng, n, n - 1), "zero": np.zeros((n, n))}[status]
    return fg.Gaussian.canonical(W @ rng.standard_normal(n), W)


@pytest.mark.parametrize(
    "n, form, status",
    [
        pytest.param(n, *p.values, id=f"n{n}-{p.id}")
        for n in (1, 3)
        for p in DUAL_BWD
        if not (n == 1 and p.values[1] == "singular")
    ],
)
def test_to_dual_definition(n, form, status):
    """``W_t = (V_f + V_b)^-1``, ``xi_t = W_t (m_f - m_b)`` (where V_b exists), and the implied marginal is
    the product of the two messages."""
    rng = np.random.default_rng(20 + n)
    f = _moments(rng, n)
    b = _bwd(rng, form, status, n)
    d = b.to("dual", ref=f)
    assert d.form == "dual" and d.ref is f and d.log_scale is None
    if status == "definite":
        Vb = b.cov if form == "moments" else np.linalg.inv(b.precision)
        mb = b.mean if form == "moments" else Vb @ b.xi
        Wt = np.linalg.inv(f.cov + Vb)
        assert_close(d.W_tilde, Wt, "W_tilde", RTOL)
        assert_close(d.xi_tilde, Wt @ (f.mean - mb), "xi_tilde", RTOL)
    if status == "zero":
        assert not np.any(d.W_tilde) and not np.any(d.xi_tilde)
    m, V = dual_moments(f.mean, f.cov, d)
    m_ref, V_ref = _dense_product(f.mean, f.cov, b)
    assert_close(m, m_ref, "marginal mean", RTOL)
    assert_close(V, V_ref, "marginal cov", RTOL)


@pytest.mark.parametrize("form, status", DUAL_BWD)
def test_dual_back_to_canonical_and_moments(form, status):
    """A dual message converts back to the backward message it came from."""
    rng = np.random.default_rng(31)
    f = _moments(rng, 3)
    b = _bwd(rng, form, status, 3)
    d = b.to("dual", ref=f)
    c = d.to("canonical")
    ref_c = b if form == "canonical" else b.to("canonical")
    assert_close(c.precision, ref_c.precision, "precision", RTOL)
    assert_close(c.xi, ref_c.xi, "xi", RTOL)
    if status == "definite":
        mo = d.to("moments")
        ref_m = b if form == "moments" else b.to("moments")
        assert_close(mo.mean, ref_m.mean, "mean", RTOL)
        assert_close(mo.cov, ref_m.cov, "cov", RTOL)


def test_dual_of_infinite_precision_does_not_convert_to_canonical():
    """A backward message with zero covariance along a direction has infinite precision there: its dual
    pair exists, its canonical form does not."""
    rng = np.random.default_rng(7)
    f = _moments(rng, 3)
    b = _moments(rng, 3, status="singular")
    d = b.to("dual", ref=f)
    m, V = dual_moments(f.mean, f.cov, d)
    # the product N(f) N(b) with singular V_b, directly: condition f on the exact part of b
    S = f.cov + b.cov
    K = f.cov @ np.linalg.inv(S)
    assert_close(m, f.mean + K @ (b.mean - f.mean), "marginal mean", RTOL)
    assert_close(V, f.cov - K @ f.cov, "marginal cov", RTOL)
    with pytest.raises(fg.NumericalError, match="infinite precision"):
        d.to("canonical")


@pytest.mark.parametrize(
    "form, status",
    DUAL_BWD
    + [
        pytest.param("moments", "singular", id="moments-singular"),
        pytest.param("moments", "zero", id="point-mass"),
    ],
)
def test_rebase_dual(form, status):
    """Rebasing the dual pair onto another forward message equals converting the backward message against
    that one directly, also for backward messages with infinite precision somewhere."""
    rng = np.random.default_rng(41)
    f1, f2 = _moments(rng, 3), _moments(rng, 3)
    b = _bwd(rng, form, status, 3) if form == "canonical" else _moments(rng, 3, status=status)
    d1 = b.to("dual", ref=f1)
    d2 = d1.to("dual", ref=f2)
    direct = b.to("dual", ref=f2)
    assert d2.ref is f2
    assert_close(d2.W_tilde, direct.W_tilde, "W_tilde", RTOL)
    assert_close(d2.xi_tilde, direct.xi_tilde, "xi_tilde", RTOL)
    assert d1.to("dual", ref=f1) is d1


def test_dual_errors():
    f = _moments(np.random.default_rng(1), 2)
    with pytest.raises(fg.ParameterError, match="forward message"):
        f.to("dual")
    with pytest.raises(fg.ParameterError, match="dual pair"):
        _ = f.xi_tilde
    with pytest.raises(fg.ParameterError, match="dual pair"):
        _ = f.W_tilde
    with pytest.raises(fg.DimensionError, match="dimension 1.*2"):
        fg.Gaussian.dual([0.0], [[1.0]], f)
    with pytest.raises(fg.DimensionError):
        fg.Gaussian.point([0.0, 0.0, 0.0]).to("dual", ref=f)
    with pytest.raises(fg.ParameterError, match="unknown form"):
        f.to("information")
    assert FORMS == ("moments", "canonical", "dual")


def test_dual_of_exactly_singular_sum_raises():
    """A point-mass backward message against a point-mass forward message: no dual pair."""
    f = fg.Gaussian.point([0.0, 0.0])
    b = fg.Gaussian.moments([1.0, 0.0], np.diag([1.0, 0.0]))
    with pytest.raises(fg.NumericalError, match="singular"):
        b.to("dual", ref=f)


def test_dual_of_numerically_singular_sum_raises():
    """Regression: a sum of covariances singular up to round-off gave W_tilde ~ 1e17 instead of an error."""
    rng = np.random.default_rng(0)
    X = rng.standard_normal((3, 2))
    f = fg.Gaussian.point([0.0, 0.0, 0.0])
    b = fg.Gaussian.moments(rng.standard_normal(3), X @ X.T)  # rank 2: V_fwd + V_bwd singular
    with pytest.raises(fg.NumericalError):
        b.to("dual", ref=f)


# --------------------------------------------------------------------------- point, vague, reflect
@pytest.mark.parametrize("value, shape", [(3.0, (1,)), ([1.0, 2.0], (2,)), (np.ones((4, 3)), (4, 3))])
def test_point(value, shape):
    p = fg.Gaussian.point(value)
    assert p.form == "moments" and p.is_point_mass() and not p.is_vague()
    assert p.mean.shape == shape and p.cov.shape == shape + shape[-1:]
    assert not np.any(p.cov)
    assert p.batch_shape == shape[:-1] and np.shape(p.log_scale) == shape[:-1]
    assert not np.any(p.log_scale)


def test_point_validation_names_it():
    with pytest.raises(fg.ParameterError, match="clamp x3.*NaN"):
        fg.Gaussian.point([1.0, np.nan], what="clamp x3")


@pytest.mark.parametrize("dim, batch", [(1, ()), (3, ()), (2, (4,)), (2, (2, 3))])
def test_vague(dim, batch):
    v = fg.Gaussian.vague(dim, batch)
    assert v.form == "canonical" and v.is_vague() and not v.is_point_mass()
    assert v.dim == dim and v.batch_shape == batch and np.shape(v.log_scale) == batch
    assert not np.any(v.precision) and not np.any(v.xi) and not np.any(v.log_scale)
    # the vague message is the identity of the product: the product with a message is that message
    from fgraph.messages.products import product

    m = _moments(np.random.default_rng(dim), dim, batch)
    p = product(m, v)
    assert_close(p.mean, m.mean, "mean", RTOL)
    assert_close(p.cov, m.cov, "cov", RTOL)
    assert_close(p.log_scale, np.broadcast_to(m.log_scale, batch), "scale", RTOL)


def test_reflect_pointwise():
    """``reflect`` is the message of ``-x``: ``mu(-x)`` at every point, in both forms."""
    rng = np.random.default_rng(3)
    m = _moments(rng, 3, log_scale=0.3)
    c = m.to("canonical")
    for x in rng.standard_normal((3, 3)):
        assert_close(_log_moments(m.reflect(), x), _log_moments(m, -x), "moments", RTOL)
        assert_close(_log_canonical(c.reflect(), x), _log_canonical(c, -x), "canonical", RTOL)


def test_reflect_dual():
    """Reflecting a dual message reflects its reference: the implied marginal is reflected."""
    rng = np.random.default_rng(5)
    f, b = _moments(rng, 2), _moments(rng, 2)
    d = b.to("dual", ref=f)
    r = d.reflect()
    m, V = dual_moments(r.ref.mean, r.ref.cov, r)
    m0, V0 = dual_moments(f.mean, f.cov, d)
    assert_close(m, -m0, "mean", RTOL)
    assert_close(V, V0, "cov", RTOL)


def test_with_scale_native_and_finite():
    m = _moments(np.random.default_rng(2), 2)
    s = m.with_scale(-2.0)
    assert s.form == m.form and float(s.log_scale) == -2.0
    assert s.native()[0] is m.native()[0]
    assert m.is_finite()
    assert not fg.Gaussian.moments([0.0, 0.0], np.eye(2), np.inf, check=False).is_finite()


# --------------------------------------------------------------------------- batches
def test_index_batch_elements():
    rng = np.random.default_rng(6)
    m = _moments(rng, 2, (3, 4), log_scale=0.0).with_scale(rng.standard_normal((3, 4)))
    c = m.to("canonical")
    for msg in (m, c):
        one = msg[1]
        assert one.batch_shape == (4,)
        col = msg[:, 2]
        assert col.batch_shape == (3,)
        for a, b in zip(msg[1, 2].native(), msg.native()):
            assert_close(a, b[1, 2], "element (1, 2)", RTOL)
        assert_close(msg[1, 2].log_scale, msg.log_scale[1, 2], "scale of (1, 2)", RTOL)
    f = _moments(rng, 2, (3,))
    d = _moments(rng, 2, (3,)).to("dual", ref=f)
    assert d[2].ref.batch_shape == ()
    assert_close(d[2].ref.mean, f.mean[2], "reference of a dual element", RTOL)
    assert_close(d[2].W_tilde, d.W_tilde[2], "W_tilde of a dual element", RTOL)


def test_index_message_built_with_default_scale():
    """Regression: a batched message built with the default scalar scale could not be indexed."""
    m = fg.Gaussian.moments(np.zeros((3, 2)), np.stack([np.eye(2)] * 3))
    assert m[1].batch_shape == ()
    assert np.shape(m.log_scale) == (3,)


def test_batch_shape_from_both_parameters():
    """Regression: the batch shape was taken from the vector parameter only."""
    m = fg.Gaussian.moments(np.zeros(2), np.stack([np.eye(2), 2 * np.eye(2), 3 * np.eye(2)]))
    assert m.batch_shape == (3,) and np.shape(m.log_scale) == (3,)
    assert_close(m[2].cov, 3 * np.eye(2), "covariance of element 2", RTOL)
    assert m[2].mean.shape == (2,) and m[2].batch_shape == ()
    b = fg.Gaussian.canonical(np.zeros((3, 2)), np.eye(2))  # batched xi, shared precision
    assert b.batch_shape == (3,)
    assert_close(b[1].precision, np.eye(2), "precision of element 1", RTOL)


def test_index_batched_dual_with_shared_reference():
    f = fg.Gaussian.moments(np.zeros(2), np.eye(2))
    d = fg.Gaussian.moments(np.zeros((3, 2)), np.eye(2)).to("dual", ref=f)
    assert d.batch_shape == (3,)
    one = d[1]
    assert one.batch_shape == () and one.ref.batch_shape == ()
    assert_close(one.W_tilde, 0.5 * np.eye(2), "W_tilde of element 1", RTOL)


def test_incompatible_batch_shapes_are_refused():
    """Regression: mean and cov batch shapes that do not broadcast were accepted."""
    with pytest.raises(fg.DimensionError, match="prior p.*broadcast"):
        fg.Gaussian.moments(np.zeros((2, 2)), np.stack([np.eye(2)] * 3), what="prior p")
    with pytest.raises(fg.DimensionError, match="broadcast"):
        fg.Gaussian.canonical(np.zeros((2, 2)), np.stack([np.eye(2)] * 3))


# --------------------------------------------------------------------------- sampling
@pytest.mark.parametrize("status", ["definite", "singular", "zero"])
def test_sample_statistics(status):
    rng = np.random.default_rng(8)
    m = _moments(rng, 3, status=status)
    N = 40_000
    x = m.sample(np.random.default_rng(123), (N,))
    assert x.shape == (N, 3)
    se = np.sqrt(np.diag(m.cov) / N)
    assert np.all(np.abs(x.mean(0) - m.mean) <= 5 * se + 1e-12)
    emp = np.cov(x.T)
    assert np.max(np.abs(emp - m.cov)) <= 0.05 * max(1.0, np.max(np.abs(m.cov)))
    if status != "definite":  # no spread along the null space of the covariance
        w, U = np.linalg.eigh(m.cov)
        null = U[:, w < 1e-9 * max(w.max(), 1.0)]
        spread = np.max(np.abs(x - m.mean))  # the null-space leak is round-off relative to the samples' scale
        assert np.max(np.abs((x - m.mean) @ null)) <= 1e-13 * spread


def test_sample_batched_shape_and_seed():
    m = _moments(np.random.default_rng(9), 2, (4,))
    a = m.sample(np.random.default_rng(1), (5, 6))
    b = m.sample(np.random.default_rng(1), (5, 6))
    assert a.shape == (5, 6, 4, 2)
    assert np.array_equal(a, b)
    x = m.sample(np.random.default_rng(2), (20_000,))
    for k in range(4):
        se = np.sqrt(np.diag(m.cov[k]) / 20_000)
        assert np.all(np.abs(x[:, k].mean(0) - m.mean[k]) <= 5 * se)


def test_sample_from_canonical():
    c = fg.Gaussian.canonical([1.0, 0.0], np.array([[2.0, 0.5], [0.5, 1.0]]))
    x = c.sample(np.random.default_rng(4), (40_000,))
    mean = np.linalg.solve(c.precision, c.xi)
    assert np.all(np.abs(x.mean(0) - mean) < 0.03)


# --------------------------------------------------------------------------- validation
BAD = [
    # (id, constructor, args, exception, message fragment)
    (
        "asymmetric",
        "moments",
        ([0.0, 0.0], [[1.0, 0.5], [0.0, 1.0]]),
        fg.ParameterError,
        "cov of prior p.*symmetric",
    ),
    (
        "indefinite",
        "moments",
        ([0.0, 0.0], [[1.0, 2.0], [2.0, 1.0]]),
        fg.ParameterError,
        "cov of prior p.*indefinite",
    ),
    ("nan-mean", "moments", ([np.nan, 0.0], np.eye(2)), fg.ParameterError, "mean of prior p.*NaN"),
    (
        "inf-cov",
        "moments",
        ([0.0, 0.0], [[1.0, 0.0], [0.0, np.inf]]),
        fg.ParameterError,
        "cov of prior p.*inf",
    ),
    (
        "complex-cov",
        "moments",
        ([0.0, 0.0], np.eye(2) * (1 + 1j)),
        fg.ParameterError,
        "cov of prior p.*complex",
    ),
    ("complex-mean", "moments", ([0.0, 1j], np.eye(2)), fg.ParameterError, "mean of prior p.*complex"),
    (
        "object",
        "moments",
        (np.array([0.0, "a"], dtype=object), np.eye(2)),
        fg.ParameterError,
        "mean of prior p.*object",
    ),
    ("string", "moments", ("ab", np.eye(2)), fg.ParameterError, "mean of prior p.*dtype"),
    ("ragged", "moments", ([[0.0], [0.0, 1.0]], np.eye(2)), fg.ParameterError, "mean of prior p"),
    ("cov-too-big", "moments", ([0.0, 0.0], np.eye(3)), fg.DimensionError, "cov of prior p.*2"),
    ("cov-not-square", "moments", ([0.0, 0.0], np.ones((2, 3))), fg.DimensionError, "cov of prior p"),
    ("cov-vector", "moments", ([0.0, 0.0], [1.0, 1.0]), fg.DimensionError, "cov of prior p.*matrix"),
    (
        "precision-indefinite",
        "canonical",
        ([0.0, 0.0], [[0.0, 1.0], [1.0, 0.0]]),
        fg.ParameterError,
        "precision of prior p.*indefinite",
    ),
    (
        "precision-asymmetric",
        "canonical",
        ([0.0, 0.0], [[1.0, 0.0], [0.3, 1.0]]),
        fg.ParameterError,
        "precision of prior p.*symmetric",
    ),
    ("xi-nan", "canonical", ([0.0, np.nan], np.eye(2)), fg.ParameterError, "xi of prior p.*NaN"),
    ("precision-shape", "canonical", ([0.0, 0.0, 0.0], np.eye(2)), fg.DimensionError, "precision of prior p"),
]


@pytest.mark.parametrize("cid, ctor, args, exc, match", BAD, ids=[b[0] for b in BAD])
def test_validation(cid, ctor, args, exc, match):
    with pytest.raises(exc, match=match):
        getattr(fg.Gaussian, ctor)(*args, what="prior p")


def test_validation_accepts_round_off_and_semidefinite():
    V = np.array([[1.0, 1.0], [1.0, 1.0]])  # singular PSD
    V[0, 1] += 1e-14  # asymmetric by round-off
    m = fg.Gaussian.moments([0.0, 0.0], V)
    assert np.array_equal(m.cov, m.cov.T)
    assert fg.Gaussian.moments(0.5, 2.0).dim == 1  # scalars are 1-dimensional
    assert fg.Gaussian.moments([0, 1], [[1, 0], [0, 1]]).mean.dtype == float  # integers are fine


def test_check_false_skips_validation():
    m = fg.Gaussian.moments([0.0, 0.0], [[1.0, 2.0], [2.0, 1.0]], check=False)
    assert m.form == "moments"


@pytest.mark.parametrize("index", [3, -1, (slice(1, 4),), (2, 0), (slice(None), 1), (slice(None, None, -1),),
                                   (slice(0, 5, 2), -2)])
def test_indexing_keeps_shared_parameters_shared(index):
    """A covariance that is the same along a batch axis stays length 1 there under indexing; the values are
    those of the broadcast message."""
    rng = np.random.default_rng(0)
    mean = rng.standard_normal((6, 3, 2))
    M = rng.standard_normal((6, 1, 2, 2))
    cov = M @ np.swapaxes(M, -1, -2) + np.eye(2)
    g = fg.Gaussian.moments(mean, cov)
    got = g[index]
    idx = index if isinstance(index, tuple) else (index,)
    want_mean = np.broadcast_to(mean, (6, 3, 2))[idx]
    want_cov = np.broadcast_to(cov, (6, 3, 2, 2))[idx]
    np.testing.assert_array_equal(got.mean, want_mean)
    np.testing.assert_array_equal(np.broadcast_to(got.cov, want_cov.shape), want_cov)
    assert got.batch_shape == want_mean.shape[:-1]
    assert got.cov.size <= want_cov.size


def test_indexing_out_of_range_is_an_index_error():
    g = fg.Gaussian.moments(np.zeros((4, 3, 2)), np.eye(2)[None, None])
    with pytest.raises(IndexError):
        g[:, 5]


def test_a_message_built_from_lists_is_the_message_built_from_arrays():
    a = fg.Gaussian("moments", [0.5, 1.0], [[2.0, 0.1], [0.1, 1.0]], None)
    b = fg.Gaussian("moments", np.array([0.5, 1.0]), np.array([[2.0, 0.1], [0.1, 1.0]]), None)
    assert a.dim == 2 and a.batch_shape == ()
    np.testing.assert_array_equal(a.to("canonical").precision, b.to("canonical").precision)
