"""Rules of the addition node ``out = in1 + in2`` and the subtraction node ``out = in1 - in2``.

Every rule is one identity, :func:`sum_messages`, the message of ``a + b`` for independent ``a`` and ``b``
(Watson et al. 2019 Figure 1b), in the form the inputs allow:

* moments, moments -> moments: ``m = m_a + m_b``, ``V = V_a + V_b``;
* moments, canonical -> canonical: ``W = (I + W_b V_a)^-1 W_b``, ``xi = (I + W_b V_a)^-1 xi_b + W m_a``,
  inversion-free for any PSD ``V_a`` and ``W_b`` (a point mass plus a vague message is vague);
* canonical, canonical -> canonical: ``H = (W_a + W_b)^-1``, ``W = W_b H W_a``,
  ``xi = W_b H xi_a + W_a H xi_b`` (needs ``W_a + W_b`` definite).

The backward rules are sibling calls: toward ``in1`` the message is ``integral mu_out(x + y) mu_in2(y) dy``,
the sum of ``out`` and the reflection of ``in2``. Subtraction maps onto the same identities. In dual form
the pair passes through unchanged (Loeliger et al. 2007, Table 5): ``xi_tilde_in = xi_tilde_out``.
"""

from __future__ import annotations

import numpy as np

from fgraph import linalg as la
from fgraph.messages.gaussian import Gaussian
from fgraph.rules.registry import register

__all__ = ["sum_messages", "sum_moments", "sum_mixed", "sum_canonical"]


def _scale(a, b):
    return None if a is None or b is None else a + b


def sum_moments(a: Gaussian, b: Gaussian) -> Gaussian:
    """``a + b`` in moments: means and covariances add."""
    return Gaussian("moments", a._mean + b._mean, a._cov + b._cov, _scale(a.log_scale, b.log_scale))


def sum_mixed(a: Gaussian, b: Gaussian) -> Gaussian:
    """``a + b`` with ``a`` in moments and ``b`` canonical, in canonical form (no inversion of V or W)."""
    V, m, W, xi = a._cov, a._mean, b._prec, b._xi
    if not V.any():  # a point mass at m (an offset): the same formulas with S = I, exactly
        shape = np.broadcast_shapes(W.shape, V.shape)
        Wz = W if W.shape == shape else np.broadcast_to(W, shape)  # passed through (messages are symmetric)
        ls = _scale(a.log_scale, b.log_scale)
        if ls is not None:
            ls = ls - 0.5 * la.quad(m, Wz) - la.dot(xi, m)
        return Gaussian("canonical", xi + la.mv(Wz, m), Wz, ls)
    S = np.eye(a.dim) + W @ V
    what = "matrix I + W V (sum of a moment-form and a canonical message)"
    Wz, xd = la.solve_pair(S, W, xi, what)
    Wz = la.sym(Wz)
    xiz = xd + la.mv(Wz, m)
    ls = _scale(a.log_scale, b.log_scale)
    if ls is not None:
        # xi' (I + V W)^-1 V xi = (V xi)' S^-1 xi (push-through): no second solve
        ls = (ls - 0.5 * la.logdet_pos(S, what) + 0.5 * la.dot(la.mv(V, xi), xd) - 0.5 * la.quad(m, Wz)
              - la.dot(xd, m))
    return Gaussian("canonical", xiz, Wz, ls)


def sum_canonical(a: Gaussian, b: Gaussian) -> Gaussian:
    """``a + b`` with both canonical, in canonical form (needs ``W_a + W_b`` positive definite)."""
    Ws = a._prec + b._prec
    what = "sum of the two precisions (sum of canonical messages)"
    L = la.chol(Ws, what)
    H_Wa = la.solve(Ws, a._prec, what)  # H W_a
    Wz = la.sym(b._prec @ H_Wa)
    xiz = la.mv(b._prec, la.solve_vec(Ws, a._xi, what)) + la.mv(la.T(H_Wa), b._xi)
    ls = _scale(a.log_scale, b.log_scale)
    if ls is not None:
        d = a._xi - b._xi
        logdet = la.logdet_chol(L)
        ls = ls + 0.5 * (a.dim * la.LOG2PI - logdet + la.dot(d, la.solve_vec(Ws, d, what)))
    return Gaussian("canonical", xiz, Wz, ls)


def sum_messages(a: Gaussian, b: Gaussian) -> Gaussian:
    """The message of ``a + b`` by the identity the forms of ``a`` and ``b`` call for."""
    if a.form == "moments" and b.form == "moments":
        return sum_moments(a, b)
    if a.form == "moments":
        return sum_mixed(a, b)
    if b.form == "moments":
        return sum_mixed(b, a)
    return sum_canonical(a, b)


# --------------------------------------------------------------------------- status propagation
def _st_moments(node, st):
    if "definite" in st:
        return "definite"
    return "zero" if all(s == "zero" for s in st) else "singular"


def _st_mixed_first_moments(node, st):
    return st[1]  # rank of the result is the rank of the canonical message's precision


def _st_mixed_first_canonical(node, st):
    return st[0]


def _st_canonical(node, st):
    if "definite" not in st:
        return "?zero" if "zero" in st else "?singular"  # W_a + W_b may or may not be definite
    if "zero" in st:
        return "zero"
    return "definite" if all(s == "definite" for s in st) else "singular"


_CHECKS = {
    ("moments", "moments"): _st_moments,
    ("moments", "canonical"): _st_mixed_first_moments,
    ("canonical", "moments"): _st_mixed_first_canonical,
    ("canonical", "canonical"): _st_canonical,
}
_OUT = {("moments", "moments"): "moments"}


def _dual_check(node, st):
    return "dual" if st[1] in ("definite", "singular", "zero") else None


def _register_family(kind: str, iface: str, first: str, second: str, reflect: str, sign: float):
    """Register the four form combinations for message ``iface`` = sum(first, reflect? second) and the dual."""
    for fa in ("moments", "canonical"):
        for fb in ("moments", "canonical"):
            out_form = _OUT.get((fa, fb), "canonical")

            def rule(node, a, b, _reflect=reflect):
                if _reflect == "first":
                    a = a.reflect()
                elif _reflect == "second":
                    b = b.reflect()
                return sum_messages(a, b)

            rule.__doc__ = f"Message toward {iface!r} of the {kind} node from {first}={fa} and {second}={fb}."
            priority = 0.0 if out_form == ("moments" if iface == "out" else "canonical") else 0.2
            register(kind, iface, {first: fa, second: fb}, out_form, check=_CHECKS[(fa, fb)],
                     priority=priority, name=f"{kind}_{iface}_{fa}_{fb}")(rule)
    if iface == "out":
        return  # "out" is the forward side: no dual rule

    def dual_rule(node, z, ref, _sign=sign):
        return Gaussian.dual(_sign * z._xt, z._Wt, ref, check=False)

    dual_rule.__doc__ = f"Dual message toward {iface!r}: the pair passes through ({'negated' if sign < 0 else 'as is'})."
    register(kind, iface, {"out": "dual", iface: "moments"}, "dual", check=_dual_check,
             name=f"{kind}_{iface}_dual")(dual_rule)


# addition: out = in1 + in2
_register_family("addition", "out", "in1", "in2", reflect="", sign=1.0)
_register_family("addition", "in1", "out", "in2", reflect="second", sign=1.0)
_register_family("addition", "in2", "out", "in1", reflect="second", sign=1.0)
# subtraction: out = in1 - in2, i.e. in1 = out + in2
_register_family("subtraction", "out", "in1", "in2", reflect="second", sign=1.0)
_register_family("subtraction", "in1", "out", "in2", reflect="", sign=1.0)
_register_family("subtraction", "in2", "in1", "out", reflect="second", sign=-1.0)
