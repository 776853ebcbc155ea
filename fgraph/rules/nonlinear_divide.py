"""The backward rule of an adaptive nonlinear node by joint -> marginalise -> divide (``backward="divide"``).

ForneyLab's backward rule for a deterministic node without an inverse (its PR #87): the joint Gaussian of the
stacked inputs ``z`` and the output under the node's approximation about the inputs' forward messages,

    z ~ N(m, P),    out | z ~ N(A z + b, Omega),    so    Cov(z, out) = C = P A',  Var(out) = S = A P A' + Omega,

conditioned on the message ``(xi_y, W_y)`` on ``out``: ``M = (I + W_y S)^-1``,
``m' = m + C M (xi_y - W_y (A m + b))``, ``P' = P - C M W_y C'``; marginalised onto input ``j`` and divided by
its forward message: ``W = P'_jj^-1 - P_jj^-1``, ``xi = P'_jj^-1 m'_j - P_jj^-1 m_j``. In exact arithmetic this
is the message of the linearised factor (``nonlinear_in_canonical``); the division is where round-off or an
inconsistent approximation shows, so a result that is not positive semidefinite is refused by name.
"""

from __future__ import annotations

import numpy as np

from fgraph import linalg as la
from fgraph.exceptions import NumericalError
from fgraph.messages.gaussian import Gaussian
from fgraph.rules.nonlinear import SelfAndOthers, _linearize, in_order
from fgraph.rules.registry import register
from fgraph.validate import definite_factor

__all__ = ["nonlinear_in_divide", "divided"]

#: Relative size of a negative eigenvalue of the divided precision that is round-off.
_RTOL = 1e-9


def _st_in_divide(node, st):
    if node.is_linearized or node.backward != "divide":
        return None
    if st[0] != "definite" or any(s != "definite" for s in st[2:]):
        return None  # a division needs definite forward messages
    return "zero" if st[1] == "zero" else "?singular"


@register("nonlinear", "*", SelfAndOthers(), "canonical", check=_st_in_divide, wants_out=True)
def nonlinear_in_divide(node, x_fwd, y, *others, out):
    """Backward to an input: the joint with ``out`` conditioned on ``out``'s message, marginalised, divided."""
    A, b, Om, m, P, dims = _linearize(node, in_order(node, x_fwd, others, out))
    C = P @ la.T(A)
    S = la.sym(la.congruence(la.T(A), P) + Om)
    W_y, xi_y = y._prec, y._xi
    eye = np.broadcast_to(np.eye(S.shape[-1]), S.shape)
    M = np.linalg.solve(eye + W_y @ S, eye)
    ybar = la.mv(A, m) + b
    r = xi_y - la.mv(W_y, ybar)
    post_m = m + la.mv(C @ M, r)
    post_P = la.sym(P - C @ M @ W_y @ la.T(C))
    cuts = np.cumsum((0,) + tuple(dims))
    j = node.inputs.index(out)
    sl = slice(cuts[j], cuts[j + 1])
    msg = divided(post_m[..., sl], post_P[..., sl, sl], x_fwd._mean, x_fwd._cov, node.name, out)
    scales = [y.log_scale] + [o.log_scale for o in others]
    if any(v is None for v in scales):
        return Gaussian("canonical", msg._xi, msg._prec, None)
    # the mass of the message under the forward one: E[y(out)] for out ~ N(ybar, S), times the others' scales
    log_mass = (sum(scales) - 0.5 * la.slogdet(eye + S @ W_y)[1] + la.dot(xi_y, ybar)
                - 0.5 * la.dot(ybar, la.mv(W_y, ybar)) + 0.5 * la.dot(r, la.mv(S @ M, r)))
    return Gaussian("canonical", msg._xi, msg._prec, log_mass + msg.log_scale)


def divided(post_mean, post_cov, fwd_mean, fwd_cov, node: str = "?", iface: str = "in") -> Gaussian:
    """``N(post_mean, post_cov) / N(fwd_mean, fwd_cov)`` in canonical form, refused unless positive semidefinite.

    Parameters
    ----------
    post_mean, fwd_mean : ndarray, shape (..., n)
    post_cov, fwd_cov : ndarray, shape (..., n, n)
        Positive definite.
    node, iface : str
        Name the message in errors.

    Returns
    -------
    Gaussian
        Canonical form; its scale is the quotient's constant, ``log [N(x; post) / N(x; fwd)]`` less
        ``xi' x - x' W x / 2``.
    """
    what = f"nonlinear node {node!r}, joint -> marginalise -> divide towards {iface!r}"
    Lp, Lf = definite_factor(post_cov), definite_factor(fwd_cov)
    if Lp is None or Lf is None:
        raise NumericalError(f"{what}: the {'posterior' if Lp is None else 'forward'} covariance of the input is "
                             f"not positive definite, so it cannot be divided; use backward='linearized'")
    Wp = la.solve(post_cov, np.broadcast_to(la.eye(post_cov.shape[-1]), post_cov.shape), what)
    Wf = la.solve(fwd_cov, np.broadcast_to(la.eye(fwd_cov.shape[-1]), fwd_cov.shape), what)
    W = la.sym(Wp - Wf)
    w = np.linalg.eigvalsh(W)
    scale = np.maximum(np.abs(np.linalg.eigvalsh(Wp)).max(axis=-1), 1e-300)
    if (w.min(axis=-1) < -_RTOL * scale).any():
        raise NumericalError(f"{what}: the divided precision is not positive semidefinite (smallest eigenvalue "
                             f"{w.min():.3g} against a scale of {scale.max():.3g}): the posterior is wider than "
                             f"the forward message; use backward='linearized' (no division)")
    xi_p, xi_f = la.mv(Wp, post_mean), la.mv(Wf, fwd_mean)
    constant = 0.5 * (la.dot(fwd_mean, xi_f) - la.dot(post_mean, xi_p) - la.logdet_chol(Lp) + la.logdet_chol(Lf))
    return Gaussian("canonical", xi_p - xi_f, W, constant)
