"""Rules of the matrix node ``out = A in`` (Watson et al. 2019 Figure 1a; Loeliger et al. 2007, Tables 2-3).

Forward messages stay in moment form (``m_out = A m``, ``V_out = A V A'``) and backward messages in
canonical form (``xi_in = A' xi``, ``W_in = A' W A``): both hold for any ``A``, square, tall, wide or
singular, and invert nothing. Forward-canonical and backward-moment rules exist for invertible ``A`` only;
they carry the Jacobian ``|det A|^-1`` in the scale. A vague message stays vague through a matrix with full
row rank. In dual form, ``xi_tilde_in = A' xi_tilde_out`` and ``W_tilde_in = A' W_tilde_out A``.
"""

from __future__ import annotations

import weakref

import numpy as np

from fgraph import linalg as la
from fgraph.messages.gaussian import Gaussian
from fgraph.rules.registry import register

__all__ = ["pushforward_canonical"]


def _logabsdet(A):
    return np.linalg.slogdet(A)[1]


def _st_out_moments(node, st):
    s = st[0]
    if s == "zero" or node.ranks["zero"]:
        return "zero"
    return "definite" if s == "definite" and node.ranks["full_row_rank"] else "singular"


@register("matmul", "out", {"in": "moments"}, "moments", check=_st_out_moments)
def matmul_out_moments(node, x):
    """``m = A m_in``, ``V = A V_in A'``."""
    A = node.A
    return Gaussian("moments", la.mv(A, x._mean), la.sym(la.congruence(la.T(A), x._cov)), x.log_scale)


@register("matmul", "out", {"in": "canonical"}, "canonical", priority=0.5,
          check=lambda node, st: st[0] if node.ranks["invertible"] else None)
def matmul_out_canonical(node, x):
    """Invertible ``A``: ``W = A^-T W_in A^-1``, ``xi = A^-T xi_in``; scale ``/ |det A|``."""
    At = la.T(node.A)
    M = la.solve(At, x._prec, "matrix A'")  # A^-T W
    W = la.sym(la.T(la.solve(At, la.T(M), "matrix A'")))
    xi = la.solve_vec(At, x._xi, "matrix A'")
    ls = None if x.log_scale is None else x.log_scale - _logabsdet(node.A)
    return Gaussian("canonical", xi, W, ls)


def _range_null(A):
    """``(A^+, N, log det(A A'))`` of a full-row-rank ``A``: pseudo-inverse, orthonormal null-space basis."""
    m = A.shape[-2]
    U, S, Vh = np.linalg.svd(A, full_matrices=True)
    V1 = la.T(Vh[..., :m, :])
    pinv = (V1 / S[..., None, :]) @ la.T(U)
    return pinv, la.T(Vh[..., m:, :]), 2.0 * np.sum(np.log(S), -1)


def pushforward_canonical(A, x: Gaussian, cache=None) -> Gaussian:
    """``integral delta(y - A x) mu(x) dx`` of a canonical ``mu`` through a full-row-rank ``A``.

    With ``x = A^+ y + N s`` (``N`` an orthonormal basis of the null space, Jacobian ``det(AA')^{-1/2}``),
    the ``s`` block is integrated out: ``W_y = P'WP - P'WN (N'WN)^-1 N'WP`` with ``P = A^+``, and likewise
    ``xi``. Needs ``N' W N`` positive definite (the message is finite along the null space).
    """
    P, N, logdet_AAt = _range_null(A) if cache is None else cache
    W, xi = x._prec, x._xi
    Wyy = la.T(P) @ W @ P
    xy = la.mv(la.T(P), xi)
    ls = x.log_scale
    if N.shape[-1] == 0:
        return Gaussian("canonical", xy, la.sym(Wyy), None if ls is None else ls - 0.5 * logdet_AAt)
    what = "information along the null space of the matrix (pushing a canonical message forward)"
    Wss = la.T(N) @ W @ N
    Wsy = la.T(N) @ W @ P
    xs = la.mv(la.T(N), xi)
    L = la.chol(Wss, what)
    X = la.solve(Wss, Wsy, what)
    y = la.solve_vec(Wss, xs, what)
    Wout = la.sym(Wyy - la.T(Wsy) @ X)
    xout = xy - la.mv(la.T(Wsy), y)
    if ls is not None:
        k = Wss.shape[-1]
        logdet = la.logdet_chol(L)
        ls = ls + 0.5 * (k * la.LOG2PI - logdet + la.dot(xs, y)) - 0.5 * logdet_AAt
    return Gaussian("canonical", xout, Wout, ls)


_RANGE_NULL: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()  # node -> _range_null(node.A)


def _node_range_null(node):
    cache = _RANGE_NULL.get(node)
    if cache is None:
        cache = _RANGE_NULL[node] = _range_null(node.A)
    return cache


def _st_push(node, st):
    if not node.ranks["full_row_rank"] or node.ranks["invertible"]:
        return None
    if st[0] == "zero":
        return None  # the vague message stays vague (matmul_out_vague)
    return "definite" if st[0] == "definite" else "?singular"


@register("matmul", "out", {"in": "canonical"}, "canonical", priority=0.55, check=_st_push)
def matmul_out_canonical_wide(node, x):
    """Wide ``A`` of full row rank: the null space of ``A`` is integrated out (Schur complement)."""
    return pushforward_canonical(node.A, x, _node_range_null(node))


@register("matmul", "out", {"in": "canonical"}, "canonical", priority=0.6,
          check=lambda node, st: "zero" if st[0] == "zero" and node.ranks["full_row_rank"]
          and not node.ranks["invertible"] else None)
def matmul_out_vague(node, x):
    """A vague message through a wide matrix of full row rank stays vague (its scale is not finite)."""
    m = node.A.shape[-2]
    shape = np.broadcast_shapes(x.batch_shape, node.A.shape[:-2])
    return Gaussian("canonical", np.zeros(shape + (m,)), np.zeros(shape + (m, m)), None)


def _st_in_canonical(node, st):
    s = st[0]
    if s == "zero" or node.ranks["zero"]:
        return "zero"
    return "definite" if s == "definite" and node.ranks["full_col_rank"] else "singular"


@register("matmul", "in", {"out": "canonical"}, "canonical", check=_st_in_canonical)
def matmul_in_canonical(node, y):
    """``xi = A' xi_out``, ``W = A' W_out A``."""
    A = node.A
    At = la.T(A)
    return Gaussian("canonical", la.mv(At, y._xi), la.sym(la.congruence(A, y._prec)), y.log_scale)


@register("matmul", "in", {"out": "moments"}, "moments", priority=1.5,
          check=lambda node, st: st[0] if node.ranks["invertible"] else None)
def matmul_in_moments(node, y):
    """Invertible ``A``: ``m = A^-1 m_out``, ``V = A^-1 V_out A^-T``; scale ``/ |det A|``."""
    A = node.A
    m = la.solve_vec(A, y._mean, "matrix A")
    M = la.solve(A, y._cov, "matrix A")
    V = la.sym(la.T(la.solve(A, la.T(M), "matrix A")))
    ls = None if y.log_scale is None else y.log_scale - _logabsdet(A)
    return Gaussian("moments", m, V, ls)


@register("matmul", "in", {"out": "dual", "in": "moments"}, "dual",
          check=lambda node, st: "dual")
def matmul_in_dual(node, y, x_fwd):
    """``xi_tilde = A' xi_tilde_out``, ``W_tilde = A' W_tilde_out A`` (against the forward message on in)."""
    At = la.T(node.A)
    return Gaussian.dual(la.mv(At, y._xt), la.sym(la.congruence(node.A, y._Wt)), x_fwd, check=False)
