"""Rules of the equality node, and the product identities that also give edge marginals and evidence.

The equality node multiplies its inbound messages (seed paper Figure 1c; Loeliger et al. 2007, Table 2):
in canonical form the parameters add, ``xi = sum xi_i`` and ``W = sum W_i``; in moment form two messages
combine through ``G = (V_1 + V_2)^-1``. The mixed rule (one moment-form message, the rest canonical) needs
neither covariance nor precision to be invertible: ``V = (I + V W)^-1 V``, ``m = (I + V W)^-1 (m + V xi)``,
which is what lets a point mass meet a vague message exactly.

Each product also returns the log of its normaliser (``log_scale``), so that the product of the two messages
on an edge gives the evidence of the whole graph (seed paper eq. 5 for the marginal).
"""

from __future__ import annotations

import numpy as np

from .. import _linalg as la
from ..exceptions import NumericalError
from ..gaussian import Gaussian
from . import AllOthers, DualOf, MixedDual, OneOf, register

__all__ = [
    "product_canonical",
    "product_moments",
    "product_mixed",
    "product",
    "log_integral",
    "marginal",
    "dual_marginal",
]


def _add_scales(*scales):
    if any(s is None for s in scales):
        return None
    return sum(scales)


def product_canonical(msgs) -> Gaussian:
    """Product of canonical messages: ``xi = sum xi_i``, ``W = sum W_i``, scales multiply."""
    xi = sum(m._xi for m in msgs)
    W = sum(m._prec for m in msgs)
    return Gaussian("canonical", xi, W, _add_scales(*(m.log_scale for m in msgs)))


def product_moments(a: Gaussian, b: Gaussian) -> Gaussian:
    """Product of two moment-form messages (Loeliger et al. 2007, eqs. II.5-II.6).

    ``G = (V_a + V_b)^-1``, ``m = m_a + V_a G (m_b - m_a)``, ``V = V_a - V_a G V_a``; the normaliser is
    ``N(m_a; m_b, V_a + V_b)``. Needs ``V_a + V_b`` positive definite.
    """
    S = a._cov + b._cov
    L = la.chol(S, "sum of the two covariances (moment-form product)")
    d = b._mean - a._mean
    K = la.T(la.solve(S, a._cov))  # V_a S^-1
    V = la.sym(a._cov - K @ a._cov)
    m = a._mean + la.mv(K, d)
    ls = _add_scales(a.log_scale, b.log_scale)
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
        ls = _add_scales(a.log_scale, c.log_scale)
        if ls is not None:
            ls = ls - 0.5 * la.quad(m, W) + la.dot(xi, m)
        return Gaussian("moments", m if m.shape == shape else np.broadcast_to(m, shape),
                        np.zeros(np.broadcast_shapes(V.shape, W.shape)), ls)
    S = np.eye(a.dim) + V @ W
    what = "matrix I + V W (mixed product)"
    Vout = la.sym(la.solve(S, V, what))
    b = xi - la.mv(W, m)
    mout = m + la.mv(Vout, b)
    ls = _add_scales(a.log_scale, c.log_scale)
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
        if _any_definite(a):
            return product_mixed(b, a.to("canonical"))
        if _any_definite(b):
            return product_mixed(a, b.to("canonical"))
        return product_moments(a, b)  # raises the clear error
    if a.form == "moments":
        return product_mixed(a, b)
    if b.form == "moments":
        return product_mixed(b, a)
    return product_canonical([a, b])


def _any_definite(m: Gaussian) -> bool:
    try:
        np.linalg.cholesky(m._cov)
        return True
    except np.linalg.LinAlgError:
        return False


def _definite_sum(a: Gaussian, b: Gaussian) -> bool:
    try:
        np.linalg.cholesky(a._cov + b._cov)
        return True
    except np.linalg.LinAlgError:
        return False


def marginal(fwd: Gaussian, bwd: Gaussian, edge: str = "edge") -> Gaussian:
    """Marginal ``p(x)`` on an edge from its two messages (seed paper eq. 5), in moment form.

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


# --------------------------------------------------------------------------- registered rules
def _status_sum_any(node, st):
    if "definite" in st:
        return "definite"
    return "zero" if all(s == "zero" for s in st) else "singular"


@register("equality", "*", AllOthers("canonical"), "canonical", check=_status_sum_any, wants_out=True)
def equality_canonical(node, *msgs, out):
    """All inbound canonical: parameters add (seed Fig. 1c)."""
    return product_canonical(msgs)


def _check_mixed(node, st):
    return st[0]


@register("equality", "*", OneOf("moments", "canonical"), "moments", check=_check_mixed, wants_out=True)
def equality_mixed(node, a, *cs, out):
    """One inbound in moments, the rest canonical: the inversion-free mixed product."""
    if not cs:
        return a
    return product_mixed(a, product_canonical(cs) if len(cs) > 1 else cs[0])


@register("equality", "*", MixedDual("canonical"), "moments",
          check=lambda node, st: "zero" if st[0] == "zero" else "singular", priority=0.3,
          wants_out=True)
def equality_mixed_dual(node, a, d, *cs, out):
    """One inbound in moments, one dual, the rest canonical: the product in moments without converting the
    dual message (exact even where the backward message has infinite precision); carries no scale."""
    from ..gaussian import _rebase_dual

    if cs:
        a = product_mixed(a, product_canonical(cs) if len(cs) > 1 else cs[0])
    return dual_marginal(a, _rebase_dual(d, a))


def _check_moments(node, st):
    nondef = sum(s != "definite" for s in st)
    if nondef > 1:
        return "?zero" if "zero" in st else "?singular"  # the sums of covariances may be singular
    if "zero" in st:
        return "zero"
    return "definite" if nondef == 0 else "singular"


@register("equality", "*", AllOthers("moments"), "moments", check=_check_moments, priority=0.1, wants_out=True)
def equality_moments(node, *msgs, out):
    """All inbound in moments: pairwise ``G = (V_1 + V_2)^-1`` products, the non-definite one first."""
    order = sorted(msgs, key=lambda m: _any_definite(m))
    acc = order[0]
    for m in order[1:]:
        acc = product_moments(acc, m)
    return acc


def _check_dual(node, st):
    return None if st[0] not in ("definite", "singular", "zero") else "dual"


@register("equality", "*", DualOf("canonical"), "dual", check=_check_dual, wants_out=True)
def equality_dual(node, x_fwd, z_dual, *rest, out):
    """Backward dual message (Loeliger et al. 2007, Table 6 with an identity branch).

    With the other branches' product written in dual form against the forward message ``x_fwd``,
    ``(xi_b, W_b)``, and ``F = I - V_x W_b``: ``W_tilde = W_b + F' W_z F``, ``xi_tilde = xi_b + F' xi_z``.
    """
    from ..gaussian import _to_dual

    V = x_fwd.cov
    if rest:
        side = _to_dual(product_canonical(rest) if len(rest) > 1 else rest[0], x_fwd)
        Wb, xb = side._Wt, side._xt
    else:
        return Gaussian.dual(z_dual._xt, z_dual._Wt, x_fwd)
    F = np.eye(x_fwd.dim) - V @ Wb
    Wt = la.sym(Wb + la.T(F) @ z_dual._Wt @ F)
    xt = xb + la.mv(la.T(F), z_dual._xt)
    return Gaussian.dual(xt, Wt, x_fwd)
