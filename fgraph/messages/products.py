"""Products of Gaussian messages on one edge: the identities behind the equality node, edge marginals and
the evidence.

In canonical form the parameters add, ``xi = sum xi_i`` and ``W = sum W_i``; in moment form two messages
combine through ``G = (V_1 + V_2)^-1`` (Loeliger et al. 2007, Table 2). The mixed product (one moment-form
message, the other canonical) needs neither covariance nor precision to be invertible:
``V = (I + V W)^-1 V``, ``m = (I + V W)^-1 (m + V xi)``, which is what lets a point mass meet a vague message
exactly. Each product also returns the log of its normaliser (``log_scale``), so that the product of the two
messages on an edge gives the evidence of the whole graph (Watson et al. 2019 eq. 5 for the marginal).
"""

from __future__ import annotations

import numpy as np

from fgraph import linalg as la
from fgraph.exceptions import NumericalError
from fgraph.messages.gaussian import Gaussian

__all__ = [
    "add_scales",
    "has_definite_cov",
    "product_canonical",
    "product_moments",
    "product_mixed",
    "product",
    "log_integral",
    "marginal",
    "dual_marginal",
]


def add_scales(*scales):
    """Sum of log scales; None when any is None (a dual message carries no scale)."""
    if any(s is None for s in scales):
        return None
    return sum(scales)


def _total(arrays: list) -> np.ndarray:
    """The sum of arrays (broadcast): the first two added into a new array and the rest into it, without the
    temporary copy of ``sum()``'s start value ``0 + a``."""
    if len(arrays) == 1:
        return np.array(arrays[0], dtype=float)  # a new array, as sum() gave (messages share no buffers)
    out = arrays[0] + arrays[1]
    for a in arrays[2:]:
        if np.broadcast_shapes(out.shape, a.shape) == out.shape:
            out += a
        else:
            out = out + a
    return out


def product_canonical(msgs) -> Gaussian:
    """Product of canonical messages: ``xi = sum xi_i``, ``W = sum W_i``, scales multiply."""
    xi, W = _total([m._xi for m in msgs]), _total([m._prec for m in msgs])
    return Gaussian("canonical", xi, W, add_scales(*(m.log_scale for m in msgs)))


def product_moments(a: Gaussian, b: Gaussian) -> Gaussian:
    """Product of two moment-form messages (Loeliger et al. 2007, eqs. II.5-II.6).

    ``G = (V_a + V_b)^-1``, ``m = m_a + V_a G (m_b - m_a)``, ``V = V_a G V_b`` (which is ``V_a - V_a G V_a``
    without its cancellation: exactly zero where either factor is a point mass, accurate where one covariance
    is tiny against the other); the normaliser is ``N(m_a; m_b, V_a + V_b)``. Needs ``V_a + V_b`` positive
    definite. Where neither covariance is definite, ``V`` is confined to the intersection of their ranges
    (:func:`_on_common_range`), which round-off alone would leave with a spurious spread across it.
    """
    S = a._cov + b._cov
    L = la.chol(S, "sum of the two covariances (moment-form product)")
    d = b._mean - a._mean
    K = la.T(la.solve(S, a._cov))  # V_a S^-1
    V = la.sym(K @ b._cov)
    if not (has_definite_cov(a) or has_definite_cov(b)):
        V = _on_common_range(V, a._cov, b._cov)
    m = a._mean + la.mv(K, d)
    ls = add_scales(a.log_scale, b.log_scale)
    if ls is not None:
        Sd = la.solve_vec(S, d)
        logdet = la.logdet_chol(L)
        ls = ls - 0.5 * (a.dim * la.LOG2PI + logdet + la.dot(d, Sd))
    return Gaussian("moments", m, V, ls)


def product_mixed(a: Gaussian, c: Gaussian) -> Gaussian:
    """Product of a moment-form message ``a`` and a canonical one ``c``, in moment form.

    ``S = I + V W``, ``V_out = S^-1 V``, ``m_out = S^-1 (m + V xi) = m + V_out b`` with ``b = xi - W m``
    (``S^-1 = I - V_out W``: only the matrices are solved for, so a batch of data through shared matrices
    costs one factorisation). Defined for any PSD ``V`` and ``W`` (``S`` has positive eigenvalues), so point
    masses and vague messages pass exactly. The normaliser is
    ``E_{N(m, V)}[exp(-x'Wx/2 + xi'x)] = |S|^{-1/2} exp(-m'Wm/2 + xi'm + b' V_out b / 2)``.
    """
    V, m, W, xi = a._cov, a._mean, c._prec, c._xi
    if not V.any():  # a point mass at m: the same formulas with S = I and V_out = 0, exactly
        shape = np.broadcast_shapes(m.shape, xi.shape, W.shape[:-1])
        ls = add_scales(a.log_scale, c.log_scale)
        if ls is not None:
            ls = ls - 0.5 * la.quad(m, W) + la.dot(xi, m)
        return Gaussian("moments", m if m.shape == shape else np.broadcast_to(m, shape),
                        np.zeros(np.broadcast_shapes(V.shape, W.shape)), ls)
    S = np.eye(a.dim) + V @ W
    what = "matrix I + V W (mixed product)"
    Vout = la.sym(la.solve(S, V, what))
    b = xi - la.mv(W, m)
    mout = m + la.mv(Vout, b)
    ls = add_scales(a.log_scale, c.log_scale)
    if ls is not None:
        ls = ls + (-0.5 * la.logdet_pos(S, what) - 0.5 * la.quad(m, W) + la.dot(xi, m)
                   + 0.5 * la.quad(b, Vout))
    return Gaussian("moments", mout, Vout, ls)


def dual_marginal(fwd: Gaussian, bwd: Gaussian) -> Gaussian:
    """Marginal from a forward message and a dual backward message (Loeliger et al. 2007, eqs. II.12-13).

    ``m = m_fwd - V_fwd xi_tilde``, ``V = V_fwd - V_fwd W_tilde V_fwd``.
    """
    V, m = fwd.cov, fwd.mean
    return Gaussian("moments", m - la.mv(V, bwd._xt), la.sym(V - V @ bwd._Wt @ V), None)


def product(a: Gaussian, b: Gaussian) -> Gaussian:
    """Product of two messages on one edge in whichever identity their forms allow.

    Dual messages are combined with the forward message they refer to (``a`` or ``b``).
    """
    if b.form == "dual":
        return dual_marginal(a, b)
    if a.form == "dual":
        return dual_marginal(b, a)
    if a.form == "moments" and b.form == "moments":
        if _definite_sum(a, b):
            return product_moments(a, b)
        if has_definite_cov(a):
            return product_mixed(b, a.to("canonical"))
        if has_definite_cov(b):
            return product_mixed(a, b.to("canonical"))
        return product_moments(a, b)  # raises the clear error
    if a.form == "moments":
        return product_mixed(a, b)
    if b.form == "moments":
        return product_mixed(b, a)
    return product_canonical([a, b])


def has_definite_cov(m: Gaussian) -> bool:
    """Whether the covariance of the moment-form ``m`` has a Cholesky factor (is definite)."""
    try:
        np.linalg.cholesky(m._cov)
        return True
    except np.linalg.LinAlgError:
        return False


def _null_basis(V):
    """Eigenvectors of the PSD ``V`` (shape ``(..., n, n)``) at round-off of its largest eigenvalue, as
    columns, the others zeroed: shape ``(..., n, n)``."""
    w, U = np.linalg.eigh(V)
    cut = V.shape[-1] * np.finfo(float).eps * np.abs(w).max(axis=-1, keepdims=True)
    return U * (w <= cut)[..., None, :]


def _on_common_range(V, Va, Vb):
    """``P V P`` with ``P`` the projector onto ``range(V_a) ∩ range(V_b)``, the complement of the span of
    both null spaces (exactly zero where they span everything); null directions count as one where they
    agree to ``sqrt(eps)``, the accuracy with which round-off determines them. Shapes ``(..., n, n)``."""
    N = np.concatenate([_null_basis(Va), _null_basis(Vb)], axis=-1)
    U, sv, _ = np.linalg.svd(N, full_matrices=False)
    R = U * (sv <= np.sqrt(np.finfo(float).eps))[..., None, :]  # a basis of the common range
    P = R @ la.T(R)
    return la.sym(P @ V @ P)


def _definite_sum(a: Gaussian, b: Gaussian) -> bool:
    try:
        np.linalg.cholesky(a._cov + b._cov)
        return True
    except np.linalg.LinAlgError:
        return False


def marginal(fwd: Gaussian, bwd: Gaussian, edge: str = "edge") -> Gaussian:
    """Marginal ``p(x)`` on an edge from its two messages (Watson et al. 2019 eq. 5), in moment form.

    Raises
    ------
    NumericalError
        When the product is improper (both messages vague in some direction).
    """
    p = product(fwd, bwd)
    if p.form == "canonical":
        try:
            p = p.to("moments")
        except NumericalError:
            raise NumericalError(
                f"the marginal on edge {edge!r} is improper: the messages carry no information about some "
                f"direction (precision of the product is singular)"
            ) from None
    return Gaussian("moments", p._mean, p._cov, None)


def log_integral(a: Gaussian, b: Gaussian, edge: str = "edge") -> np.ndarray:
    """``log integral a(x) b(x) dx``, the log evidence when ``a`` and ``b`` are the two messages on an edge."""
    if a.log_scale is None or b.log_scale is None:
        raise NumericalError(f"the messages on edge {edge!r} carry no scale (dual form): no evidence there")
    p = product(a, b)
    if p.form == "canonical":
        try:
            p = p.to("moments")
        except NumericalError:
            raise NumericalError(f"the evidence is not finite: the product on edge {edge!r} is improper") from None
    return p.log_scale
