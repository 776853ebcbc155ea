"""Scan elements: the fused combine of same-shaped elements equals the general one, and a chain of
elements composes to the dense answer of its joint Gaussian."""

import numpy as np
import pytest

from fgraph.chain import sections
from fgraph.scan import carry, elements, scans
from fgraph.scan.elements import Elements
from fgraph.messages.gaussian import Gaussian


def _elements(rng, N, n, constant_J=False):
    def spd(k):
        X = rng.standard_normal((k, n, n))
        return X @ np.swapaxes(X, -1, -2) / n + 0.2 * np.eye(n)

    J = spd(1) if constant_J else spd(N)
    return Elements(0.5 * rng.standard_normal((N, n, n)), rng.standard_normal((N, n)), spd(N),
                         rng.standard_normal((N, n)), np.broadcast_to(J, (N, n, n)).copy() if not constant_J
                         else J, rng.standard_normal(N))


def test_fused_combine_equals_the_general_combine():
    rng = np.random.default_rng(3)
    e1, e2 = _elements(rng, 7, 3), _elements(rng, 7, 3)
    fast = elements.combine(e1, e2)  # every field (7, ...): the fused path
    # the same e2 with its precision stored once per step (7 copies) and once for all (a length-1 step
    # axis) takes the general path when the copies are equal
    e2c = Elements(e2.A, e2.b, e2.C, e2.eta, e2.J[:1], e2.c)
    e2s = Elements(e2.A, e2.b, e2.C, e2.eta, np.broadcast_to(e2.J[:1], e2.J.shape).copy(), e2.c)
    slow, fast_c = elements.combine(e1, e2c), elements.combine(e1, e2s)
    for a, b in zip(slow.fields(), fast_c.fields()):
        np.testing.assert_allclose(np.broadcast_to(a, np.broadcast_shapes(a.shape, b.shape)), b, rtol=1e-12,
                                   atol=1e-12)
    assert all(np.all(np.isfinite(x)) for x in fast.fields())


def _constant_elements(rng, N, n, data=()):
    """Elements whose matrices are one for all steps (fields of leading length 1), vectors per step with
    optional data axes."""
    one = _elements(rng, 1, n)
    lead = (1,) * (1 + len(data))  # the chains' layout: (steps, *data, core), length 1 where constant
    A, C, J = (x.reshape(lead + (n, n)) for x in (one.A, one.C, one.J))
    return Elements(A, rng.standard_normal((N,) + data + (n,)), C, rng.standard_normal((N,) + data + (n,)), J,
                         rng.standard_normal((N,) + data))


def _head(rng, n):
    return Elements(np.zeros((1, n, n)), rng.standard_normal((1, n)), np.eye(n)[None], np.zeros((1, n)),
                         np.zeros((1, n, n)), np.zeros(1))


def _assert_same_elements(x, y, rtol=1e-10):
    for a, b in zip(x.fields(), y.fields()):
        shape = np.broadcast_shapes(a.shape, b.shape)
        np.testing.assert_allclose(np.broadcast_to(a, shape), np.broadcast_to(b, shape), rtol=rtol, atol=1e-10)


def test_shared_combine_equals_the_general_combine():
    rng = np.random.default_rng(11)
    e1, e2 = _constant_elements(rng, 9, 3, data=(2,)), _constant_elements(rng, 9, 3, data=(2,))
    shared = elements._combine_shared(e1, e2, elements._single(e1.A, e1.C, e1.J, e2.A, e2.C, e2.J), None)
    assert shared.A.shape == (1, 1, 3, 3) and shared.b.shape == (9, 2, 3)  # matrices kept once
    full = [Elements(*(np.broadcast_to(x, (9,) + x.shape[1:]).copy() for x in e.fields())) for e in (e1, e2)]
    _assert_same_elements(shared, elements.combine(*full))


@pytest.mark.parametrize("N, n, data", [(400, 3, ()), (300, 2, ()), (33, 7, (4,)), (20, 9, ())])
def test_shared_doubling_equals_the_general_scans(N, n, data):
    """Sections whose matrices do not change: the scans that share the matrices give the general scans'
    prefix (forward) and suffix (backward) products, with and without data axes on the vectors."""
    rng = np.random.default_rng(N + n)
    el = _constant_elements(rng, N, n, data)
    head = _head(rng, n)
    tail = Elements(np.zeros((1, n, n)), np.zeros((1, n)), np.zeros((1, n, n)), rng.standard_normal((1, n)),
                         np.eye(n)[None], np.zeros(1))
    assert carry._shares(el) and not scans._doubles(N + 1, n)  # long or wide: not the split scans
    _assert_same_elements(carry.prefix_from(head, el),
                          scans.prefix_scan(Elements.concat([head, el]), source=True))
    _assert_same_elements(carry.suffix_to(el, tail), scans.suffix_scan(Elements.concat([el, tail]), sink=True))


def _check_prefix_against_dense(el, head, pre):
    """x0 ~ N(m0, P0); x[t+1] = A_t x[t] + b_t + N(0, C_t) with evidence exp(-x'J_t x/2 + eta_t'x) on x[t]:
    the prefix products' (b, C) on x[t] equal the dense conditional of x[t] given the evidence before it."""
    N, n = len(el), el.C.shape[-1]
    el = Elements(*(el.full(x) for x in el.fields()))
    m0, P0 = head.b[0], head.C[0]
    D = n * (N + 1)
    Lam, h = np.zeros((D, D)), np.zeros(D)
    Lam[:n, :n] += np.linalg.inv(P0)
    h[:n] += np.linalg.solve(P0, m0)
    for t in range(N):
        i, j = slice(n * t, n * t + n), slice(n * t + n, n * t + 2 * n)
        A, b, C = el.A[t], el.b[t], el.C[t]
        Ci = np.linalg.inv(C)
        Lam[j, j] += Ci
        Lam[i, i] += A.T @ Ci @ A
        Lam[i, j] -= A.T @ Ci
        Lam[j, i] -= Ci @ A
        h[j] += Ci @ b
        h[i] -= A.T @ Ci @ b
    for k in range(1, N + 1):  # x[k] given the evidence on x[0..k-1]
        L, hh = Lam.copy(), h.copy()
        for t in range(k):
            i = slice(n * t, n * t + n)
            L[i, i] += el.J[t]
            hh[i] += el.eta[t]
        # the later states carry no evidence here, so integrating them out leaves x[k]'s marginal alone
        cov = np.linalg.inv(L)[n * k:n * k + n, n * k:n * k + n]
        mean = np.linalg.solve(L, hh)[n * k:n * k + n]
        np.testing.assert_allclose(pre.C[k], cov, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(pre.b[k], mean, rtol=1e-9, atol=1e-12)


def test_prefix_products_give_the_forward_messages_of_the_joint_gaussian():
    rng = np.random.default_rng(5)
    el = _elements(rng, 6, 2)
    head = _head(rng, 2)
    _check_prefix_against_dense(el, head, scans.prefix_scan(Elements.concat([head, el]), source=True))


def test_shared_prefix_products_give_the_forward_messages_of_the_joint_gaussian():
    rng = np.random.default_rng(6)
    el = _constant_elements(rng, 13, 7)
    head = _head(rng, 7)
    assert carry._shares(el)  # blocks wider than the doubling's
    _check_prefix_against_dense(el, head, carry.prefix_from(head, el))


@pytest.mark.parametrize("constant", [False, True])
@pytest.mark.parametrize("data", [(), (3,)])
def test_split_scans_equal_the_element_scans(data, constant):
    """Short narrow chains split each scan into a matrix scan and an affine one: the same forward means,
    covariances and log scales (and backward information vectors, precisions and scales) as the element
    scans, with data axes or not, per-step matrices or one set for all sections."""
    rng = np.random.default_rng(21 + len(data))
    N, n = 37, 3
    el = _elements(rng, N, n)
    lead = (1,) * len(data)
    el = Elements(el.A.reshape((N,) + lead + (n, n)), rng.standard_normal((N,) + data + (n,)),
                       el.C.reshape((N,) + lead + (n, n)), rng.standard_normal((N,) + data + (n,)),
                       el.J.reshape((N,) + lead + (n, n)), rng.standard_normal((N,) + data))
    if constant:  # one set of matrices for all sections: the complete products' matrices by shared doubling
        el = _constant_elements(rng, N, n, data)
    head = _head(rng, n)
    assert not carry._shares(el)
    done = []
    split = carry.prefix_from(head, el, filtered=done)
    ref = scans.prefix_scan(Elements.concat([head, el]), source=True)
    # the filtered messages it gives on the way are the product of each forward message with its evidence
    here = sections.filtered(el, Gaussian("moments", ref.b, ref.C, None))
    np.testing.assert_allclose(done[0].mean, here.mean, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(done[0].cov, here.cov, rtol=1e-10, atol=1e-10)
    for a, b in ((split.b, ref.b), (split.C, ref.C), (split.c, ref.c)):
        shape = np.broadcast_shapes(a.shape, b.shape)
        np.testing.assert_allclose(np.broadcast_to(a, shape), np.broadcast_to(b, shape), rtol=1e-10, atol=1e-10)
    if not data:
        _check_prefix_against_dense(el, head, split)
    tail = Elements(np.zeros((1, n, n)), np.zeros((1, n)), np.zeros((1, n, n)), rng.standard_normal((1, n)),
                         np.eye(n)[None], np.zeros(1))
    split = carry.suffix_to(el, tail)
    ref = scans.suffix_scan(Elements.concat([el, tail]), sink=True)
    for a, b in ((split.eta, ref.eta), (split.J, ref.J), (split.c, ref.c)):
        shape = np.broadcast_shapes(a.shape, b.shape)
        np.testing.assert_allclose(np.broadcast_to(a, shape), np.broadcast_to(b, shape), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("N, n", [(1, 8), (2, 8), (41, 8), (300, 3), (301, 3)])
def test_odd_even_prefix_from_the_head_equals_the_scan_of_the_joined_sequence(N, n):
    """prefix_from's odd-even scan works on views of the sections with the head apart; the products are those
    of combining the sequence with the head in front one element at a time (per-step matrices, odd and
    even N)."""
    rng = np.random.default_rng(N * n)
    eye = np.eye(n)
    el = Elements(0.5 * rng.standard_normal((N, n, n)), rng.standard_normal((N, n)),
                       np.broadcast_to(0.3 * eye, (N, n, n)).copy(), rng.standard_normal((N, n)),
                       np.broadcast_to(0.2 * eye, (N, n, n)).copy(), rng.standard_normal(N))
    head = _head(rng, n)
    sequential = scans._sweep(Elements.concat([head, el]), lambda a, b: elements.combine(a, b, source=True))
    _assert_same_elements(scans._prefix_odd_even(head, el, None), sequential, rtol=1e-12)


def test_doubling_rows_grow_a_buffer_when_a_level_broadcasts_wider():
    """_write_rows: a level whose products carry an axis the earlier ones lack gets a wider buffer, the
    rows before it broadcast into it."""
    done, fresh = np.arange(6.0).reshape(2, 3), np.ones((2, 4, 3))
    buf = scans._write_rows(None, done[:1], done[1:], 1, 4)  # rows 0 and 1
    out = scans._write_rows(buf, buf[:2], fresh, 2, 4)  # rows 2 and 3, with a new axis
    assert out.shape == (4, 4, 3)
    np.testing.assert_array_equal(out[:2], np.broadcast_to(done[:, None], (2, 4, 3)))
    np.testing.assert_array_equal(out[2:], fresh)
    # rows with fewer axes than the buffer broadcast from the right, their step axis kept first (4 rows into
    # a buffer whose next axis also has length 4: nothing is misread)
    buf = np.zeros((8, 4, 3))
    rows = np.arange(12.0).reshape(4, 3)
    out = scans._write_rows(buf, buf[:4], rows, 4, 8)
    assert out is buf
    np.testing.assert_array_equal(out[4:], np.broadcast_to(rows[:, None], (4, 4, 3)))


@pytest.mark.parametrize("N, n, data", [(40, 9, ()), (33, 7, (4,))])
def test_shared_suffix_into_a_batch_of_tails_equals_the_general_scan(N, n, data):
    """Sections that do not change, shared by a batch of problems that end in different tails (their own
    terminal precisions and vectors): the shared doubling's sink combines broadcast the one set of section
    matrices against the tails' batch and give the general scan's suffix products."""
    rng = np.random.default_rng(N)
    el = _constant_elements(rng, N, n, data)
    el = Elements(*(x.reshape(x.shape[:1] + (1,) + x.shape[1:]) for x in el.fields()), N=el.N)
    B, ones = 5, (1,) * len(data)
    M = rng.standard_normal((B, n, n))
    J = (M @ np.swapaxes(M, -1, -2) + np.eye(n)).reshape((1, B) + ones + (n, n))
    tail = Elements(np.zeros((1, 1) + ones + (n, n)), np.zeros((1, 1) + ones + (n,)),
                         np.zeros((1, 1) + ones + (n, n)), rng.standard_normal((1, B) + data + (n,)), J,
                         np.zeros((1, B) + data))
    assert carry._shares(el)
    got = carry.suffix_to(el, tail)
    assert got.J.shape[:2] == (N + 1, B)
    _assert_same_elements(got, scans.suffix_scan(Elements.concat([el, tail]), sink=True))



def _fixed_elements(rng, n, batch=()):
    """One section for every step, data included: every field of leading length 1 (``batch``: axes after it)."""
    one = _elements(rng, 1, n)
    return Elements(*(np.broadcast_to(x.reshape(x.shape[:1] + (1,) * len(batch) + x.shape[1:]),
                                           x.shape[:1] + batch + x.shape[1:]).copy() for x in one.fields()), N=1)


@pytest.mark.parametrize("N, n, batch", [(1, 9, ()), (2, 8, ()), (3, 7, ()), (60, 20, ()), (300, 3, ()),
                                         (45, 7, (3,))])
@pytest.mark.parametrize("scales", [True, False])
def test_suffix_of_identical_sections_in_homogeneous_coordinates_equals_the_general_scan(N, n, batch, scales):
    """Sections that are all the same, data included: the suffix products in homogeneous coordinates (the
    affine element as a linear one on ``[x; 1]``, the log-scale's quadratic terms in the corner of ``J~``)
    give the general scan's messages and scales, over a batch of problems with their own sections."""
    rng = np.random.default_rng(N * n)
    one = _fixed_elements(rng, n, batch)
    el = Elements(*one.fields(), N=N)
    M = rng.standard_normal(batch + (n, n))
    tail = Elements(np.zeros((1, n, n)), np.zeros((1, n)), np.zeros((1, n, n)),
                         rng.standard_normal((1,) + batch + (n,)), (M @ np.swapaxes(M, -1, -2) + np.eye(n))[None],
                         rng.standard_normal((1,) + batch))
    assert carry._fixed(el) and carry._shares(el)
    growth = []
    got = carry._fixed_suffix(el, tail, growth, scales)
    full = Elements(*(np.broadcast_to(x, (N,) + x.shape[1:]) for x in el.fields()))
    ref = scans.suffix_scan(Elements.concat([full, tail]), sink=True)
    assert got.J.shape == (N + 1,) + batch + (n, n) and got.eta.shape == (N + 1,) + batch + (n,)
    for a, b in ((got.eta, ref.eta), (got.J, ref.J)) + (((got.c, ref.c),) if scales else ()):
        np.testing.assert_allclose(a, np.broadcast_to(b, a.shape), rtol=1e-9, atol=1e-9)
    assert len(growth) == max(0, int(np.ceil(np.log2(N + 1))) - 1)  # one product E^2d per level but the last
