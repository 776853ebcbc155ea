"""Rules of the equality node: the product of its inbound messages (Watson et al. 2019 Figure 1c).

The product identities themselves are :mod:`fgraph.messages.products`, which also give edge marginals and
the evidence.
"""

from __future__ import annotations

import numpy as np

from fgraph import linalg as la
from fgraph.messages.gaussian import Gaussian, _rebase_dual, _to_dual
from fgraph.messages.products import (
    dual_marginal,
    has_definite_cov,
    product_canonical,
    product_mixed,
    product_moments,
)
from fgraph.rules.registry import AllOthers, DualOf, MixedDual, OneOf, register

__all__ = [
    "equality_canonical",
    "equality_mixed",
    "equality_mixed_dual",
    "equality_moments",
    "equality_dual",
]


# --------------------------------------------------------------------------- registered rules
def _status_sum_any(node, st):
    if "definite" in st:
        return "definite"
    return "zero" if all(s == "zero" for s in st) else "singular"


@register("equality", "*", AllOthers("canonical"), "canonical", check=_status_sum_any, wants_out=True)
def equality_canonical(node, *msgs, out):
    """All inbound canonical: parameters add (Watson et al. 2019, Fig. 1c)."""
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
    order = sorted(msgs, key=lambda m: has_definite_cov(m))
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
    V = x_fwd.cov
    if rest:
        side = _to_dual(product_canonical(rest) if len(rest) > 1 else rest[0], x_fwd)
        Wb, xb = side._Wt, side._xt
    else:
        return Gaussian.dual(z_dual._xt, z_dual._Wt, x_fwd, check=False)
    F = np.eye(x_fwd.dim) - V @ Wb
    Wt = la.sym(Wb + la.T(F) @ z_dual._Wt @ F)
    xt = xb + la.mv(la.T(F), z_dual._xt)
    return Gaussian.dual(xt, Wt, x_fwd, check=False)
