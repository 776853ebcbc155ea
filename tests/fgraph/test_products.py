"""Products of two messages on an edge (fgraph/messages/products.py) against densities written out here:
batches that broadcast, point masses meeting canonical messages with batch axes, and errors that name the
matrix that failed."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from fgraph.exceptions import NumericalError
from fgraph.messages.gaussian import Gaussian
from fgraph.messages.products import log_integral, marginal, product, product_canonical, product_mixed

rng = np.random.default_rng(7)


def spd(n, scale=1.0):
    A = rng.standard_normal((n, n))
    return scale * (A @ A.T + n * np.eye(n))


def log_canonical_density(c: Gaussian, x):
    """``log c(x) = log_scale - x' W x / 2 + xi' x`` of a canonical message, evaluated directly."""
    W, xi = c.native()[1], c.native()[0]
    return c.log_scale - 0.5 * np.einsum("...i,...ij,...j->...", x, W, x) + np.einsum("...i,...i->...", xi, x)


def test_a_canonical_product_of_three_messages_broadcasts_a_later_batch_over_the_first_two():
    n = 3
    one = [Gaussian.canonical(rng.standard_normal(n), spd(n), log_scale=0.5) for _ in range(2)]
    batch = Gaussian.canonical(rng.standard_normal((4, n)), np.stack([spd(n) for _ in range(4)]),
                               log_scale=np.arange(4.0))
    for msgs in (one + [batch], [batch] + one):
        p = product_canonical(msgs)
        xi = sum(m.native()[0] for m in msgs)
        W = sum(m.native()[1] for m in msgs)
        assert p.batch_shape == (4,)
        np.testing.assert_allclose(p.native()[0], xi, rtol=1e-14)
        np.testing.assert_allclose(p.native()[1], W, rtol=1e-14)
        np.testing.assert_allclose(p.log_scale, 1.0 + np.arange(4.0))
    single = product_canonical([one[0]])
    assert single.native()[0] is not one[0].native()[0]  # (a new array: messages share no buffers)
    np.testing.assert_array_equal(single.native()[0], one[0].native()[0])


@pytest.mark.parametrize("batched", ["canonical", "canonical data", "canonical matrices", "point mass"])
def test_a_point_mass_times_a_canonical_message_is_the_point_mass_scaled_by_the_density_there(batched):
    n = 2
    m = rng.standard_normal((3, n)) if batched == "point mass" else rng.standard_normal(n)
    a = Gaussian("moments", m, np.zeros((n, n)), np.full(m.shape[:-1], 0.25))
    if batched.startswith("canonical"):
        # the batch in both arrays, in the data alone (one precision) or in the matrices alone
        xi = rng.standard_normal(n) if batched == "canonical matrices" else rng.standard_normal((3, n))
        W = spd(n) if batched == "canonical data" else np.stack([spd(n) for _ in range(3)])
        c = Gaussian.canonical(xi, W, log_scale=np.array([0.1, 0.2, 0.3]))
    else:
        c = Gaussian.canonical(rng.standard_normal(n), spd(n), log_scale=-0.4)
    for p in (product_mixed(a, c), product(a, c), product(c, a)):
        assert p.form == "moments" and p.batch_shape == (3,)
        mean, cov = p.native()
        assert mean.shape == (3, n) and np.broadcast_shapes(cov.shape, (3, n, n)) == (3, n, n)
        np.testing.assert_array_equal(mean, np.broadcast_to(m, (3, n)))
        assert not cov.any()
        np.testing.assert_allclose(p.log_scale, a.log_scale + log_canonical_density(c, m), rtol=1e-13)


def test_a_moment_product_equals_the_product_of_the_densities():
    n = 3
    a = Gaussian.moments(rng.standard_normal(n), spd(n), log_scale=0.3)
    b = Gaussian.moments(rng.standard_normal(n), spd(n, 0.1), log_scale=-0.2)
    p = product(a, b)
    x = rng.standard_normal(n)
    ref = (0.3 - 0.2 + multivariate_normal(a.mean, a.cov).logpdf(x) + multivariate_normal(b.mean, b.cov).logpdf(x))
    got = p.log_scale + multivariate_normal(p.mean, p.cov).logpdf(x)
    assert got == pytest.approx(ref, rel=1e-12)
    assert log_integral(a, b) == pytest.approx(p.log_scale, rel=1e-14)
    np.testing.assert_allclose(marginal(a, b).mean, p.mean, rtol=1e-14)
    assert marginal(a, b).log_scale is None


def test_two_point_masses_apart_are_refused_naming_the_sum_of_their_covariances():
    a = Gaussian.moments([0.0, 1.0], np.zeros((2, 2)))
    b = Gaussian.moments([1.0, 1.0], np.zeros((2, 2)))
    with pytest.raises(NumericalError, match=r"^the sum of the two covariances \(moment-form product\) is "):
        product(a, b)


@pytest.mark.parametrize("n, match", [(2, r"^cannot solve with the matrix I \+ V W \(mixed product\): it is singular"),
                                      (1, r"^the matrix I \+ V W \(mixed product\) has a non-positive determinant")])
def test_a_mixed_product_of_messages_that_are_no_density_names_the_matrix(n, match):
    # (no valid messages: a precision -V^-1 makes I + V W = 0, and -2 V^-1 makes its determinant -1 in 1-D)
    a = Gaussian.moments(np.zeros(n), np.eye(n))
    c = Gaussian("canonical", np.zeros(n), -np.eye(n) * (1.0 if n == 2 else 2.0), np.array(0.0))
    with pytest.raises(NumericalError, match=match):
        product_mixed(a, c)

