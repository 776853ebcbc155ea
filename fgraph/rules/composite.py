"""Shortcut rules of the built-in composite nodes.

The shortcut rules fuse the inside of a composite into one update, so that no singular intermediate message
is formed (Loeliger et al. 2007, Table 4 and Table 6). Each one is a composition of the elementary identities
of :mod:`~fgraph.rules.equality`, :mod:`~fgraph.rules.addition` and :mod:`~fgraph.rules.matmul`.

* **Measurement block** ``= with a matrix branch`` (``out = in``, ``branch = C in``): forward, the Kalman
  update ``m_out = m - V C' xi_b``, ``V_out = V - V C' W_b C V`` where ``(xi_b, W_b)`` is the branch message
  in dual form against ``N(C m, C V C')`` (the innovation); backward, ``W_in = W_out + C' W_b C``; in dual
  form ``W_tilde_in = F' W_tilde_out F + C' W_b C`` and ``xi_tilde_in = F' xi_tilde_out + C' xi_b`` with
  ``F = I - V C' W_b C`` (the modified Bryson-Frazier smoother).
* **Input block** ``+ with a matrix branch`` (``out = in1 + B in2``).
* **Stack** ``out = [in1; in2]``: block-diagonal forward messages, Schur complements backward.

Any other composite is evaluated by message passing on its inside
(:func:`fgraph.inference.composites.composite_inside`).
"""

from __future__ import annotations

import numpy as np

from fgraph import linalg as la
from fgraph.messages.gaussian import Gaussian, _to_dual
from fgraph.rules.registry import register
from fgraph.rules.addition import sum_canonical, sum_mixed, sum_moments
from fgraph.messages.products import product_mixed

__all__ = ["innovation", "condition"]


def _scale(*s):
    return None if any(v is None for v in s) else sum(s)


def _forward(M, x: Gaussian) -> Gaussian:
    """``M x`` in moments."""
    return Gaussian("moments", la.mv(M, x._mean), la.sym(la.congruence(la.T(M), x._cov)), x.log_scale)


def _backward(M, y: Gaussian) -> Gaussian:
    """``mu(M x)`` in canonical form."""
    Mt = la.T(M)
    return Gaussian("canonical", la.mv(Mt, y._xi), la.sym(la.congruence(M, y._prec)), y.log_scale)


def innovation(pred: Gaussian, obs: Gaussian):
    """The observation message ``obs`` in dual form against the predicted ``pred`` and the log normaliser.

    Returns ``(dual message, log integral pred * obs)``; the log normaliser is None without scales.
    """
    scaled = pred.log_scale is not None and obs.log_scale is not None
    if obs.form == "dual":
        return _to_dual(obs, pred), None
    V, m = pred._cov, pred._mean
    k = pred.dim
    if obs.form == "moments":
        S = V + obs._cov
        L = la.chol(S, "innovation covariance (prediction plus observation noise)")
        Wt = la.sym(la.solve(S, np.broadcast_to(np.eye(k), S.shape), "innovation covariance"))
        diff = m - obs._mean
        xt = la.mv(Wt, diff)
        ls = None
        if scaled:
            logdet = la.logdet_chol(L)
            ls = pred.log_scale + obs.log_scale - 0.5 * (k * la.LOG2PI + logdet + la.dot(diff, xt))
        return Gaussian.dual(xt, Wt, pred, check=False), ls
    W, xi = obs._prec, obs._xi
    M = np.eye(k) + W @ V
    what = "matrix I + W V (innovation of a canonical observation)"
    Wt = la.sym(la.solve(M, W, what))
    r = la.mv(W, m) - xi
    xt = la.solve_vec(M, r, what)
    ls = None
    if scaled:
        ls = (pred.log_scale + obs.log_scale - 0.5 * la.logdet_pos(M, what) - 0.5 * la.dot(m, la.mv(W, m))
              + la.dot(xi, m) + 0.5 * la.dot(la.mv(V, xt), r))
    return Gaussian.dual(xt, Wt, pred, check=False), ls


# --------------------------------------------------------------------------- measurement block
def _st_meas_out(node, st):
    """With the branch in moments, an exact (singular) branch covariance removes variance along it."""
    x, b = st
    if x == "zero":
        return "zero"
    return "definite" if x == "definite" and b == "definite" else "singular"


def _st_meas_out_canonical(node, st):
    """``(V^-1 + C' W_b C)^-1`` is definite whenever ``V`` is."""
    return st[0]


@register("measurement", "out", {"in": "moments", "branch": "canonical"}, "moments", check=_st_meas_out_canonical)
def measurement_out_moments_canonical(node, x, b):
    """Kalman update with the branch message in canonical form (inversion-free)."""
    return _measurement_update(node, x, b)


@register("measurement", "out", {"in": "moments", "branch": "moments"}, "moments", check=_st_meas_out,
          priority=0.1)
def measurement_out_moments_moments(node, x, b):
    """Kalman update with the branch message in moment form: ``G = (V_b + C V C')^-1``."""
    return _measurement_update(node, x, b)


def _measurement_update(node, x, b):
    return condition(x, node.C, b)


def condition(x: Gaussian, C, b: Gaussian) -> Gaussian:
    """The moment-form message ``x`` reweighted by the message ``b`` of ``C x`` (a Kalman update).

    ``(xi_b, W_b)`` is ``b`` in dual form against the prediction ``N(C m, C V C')``; then
    ``m' = m - V C' xi_b`` and ``V' = V - V C' W_b C V``. The scale gains ``log integral pred * b``.
    """
    pred = _forward(C, x)
    d, lz = innovation(pred, b)  # pred carries x's scale already
    K = x._cov @ la.T(C)
    m = x._mean - la.mv(K, d._xt)
    V = la.sym(x._cov - K @ d._Wt @ la.T(K))
    return Gaussian("moments", m, V, lz)


@register("measurement", "in", {"out": "moments", "branch": "canonical"}, "moments",
          check=_st_meas_out_canonical, priority=0.4)
def measurement_in_moments_canonical(node, z, b):
    """Toward ``in`` as a measure: the ``out`` message reweighted by the branch (the update, mirrored)."""
    return condition(z, node.C, b)


@register("measurement", "in", {"out": "moments", "branch": "moments"}, "moments", check=_st_meas_out,
          priority=0.5)
def measurement_in_moments_moments(node, z, b):
    """Toward ``in`` as a measure, with the branch in moment form."""
    return condition(z, node.C, b)


def _st_meas_can(node, st):
    a, b = st
    if a == "zero" and b == "zero":
        return "zero"
    if a == "definite" or (b == "definite" and node.ranks["full_col_rank"]):
        return "definite"
    return "singular"


@register("measurement", "in", {"out": "canonical", "branch": "canonical"}, "canonical", check=_st_meas_can)
def measurement_in_canonical(node, z, b):
    """``xi = xi_out + C' xi_b``, ``W = W_out + C' W_b C``."""
    bb = _backward(node.C, b)
    return Gaussian("canonical", z._xi + bb._xi, la.sym(z._prec + bb._prec), _scale(z.log_scale, bb.log_scale))


@register("measurement", "out", {"in": "canonical", "branch": "canonical"}, "canonical", check=_st_meas_can,
          priority=0.5)
def measurement_out_canonical(node, x, b):
    """Forward in canonical form (e.g. from a vague prior): ``xi = xi_in + C' xi_b``, ``W = W_in + C' W_b C``."""
    return measurement_in_canonical(node, x, b)


def _st_dual(node, st):
    return "dual"


def _measurement_dual(node, z, x, b):
    C = node.C
    pred = _forward(C, x)
    d = _to_dual(b, pred)
    Ct = la.T(C)
    F = np.eye(x.dim) - x._cov @ Ct @ d._Wt @ C
    Ft = la.T(F)
    Wt = la.sym(Ft @ z._Wt @ F + Ct @ d._Wt @ C)
    xt = la.mv(Ft, z._xt) + la.mv(Ct, d._xt)
    return Gaussian.dual(xt, Wt, x, check=False)


@register("measurement", "in", {"out": "dual", "in": "moments", "branch": "canonical"}, "dual", check=_st_dual)
def measurement_in_dual_canonical(node, z, x, b):
    """Modified Bryson-Frazier step with the branch in canonical form."""
    return _measurement_dual(node, z, x, b)


@register("measurement", "in", {"out": "dual", "in": "moments", "branch": "moments"}, "dual", check=_st_dual)
def measurement_in_dual_moments(node, z, x, b):
    """Modified Bryson-Frazier step with the branch in moment form."""
    return _measurement_dual(node, z, x, b)


@register("measurement", "branch", {"in": "moments", "out": "canonical"}, "moments",
          check=lambda node, st: "definite" if st[0] == "definite" and node.ranks["full_row_rank"] else
          ("zero" if st[0] == "zero" else "singular"))
def measurement_branch_moments(node, x, z):
    """Toward the branch: ``C`` applied to the product of ``in`` and ``out``."""
    return _forward(node.C, product_mixed(x, z))


def _st_branch_canonical(node, st):
    if not node.ranks["full_row_rank"] or all(x == "zero" for x in st):
        return None
    return "definite" if "definite" in st else "?singular"


@register("measurement", "branch", {"in": "canonical", "out": "canonical"}, "canonical",
          check=_st_branch_canonical, priority=0.5)
def measurement_branch_canonical(node, x, z):
    """Toward the branch from canonical messages: their product pushed forward through ``C``."""
    from fgraph.messages.products import product_canonical
    from fgraph.rules.matmul import pushforward_canonical

    return pushforward_canonical(node.C, product_canonical([x, z]))


@register("measurement", "branch", {"in": "moments", "out": "moments"}, "moments", priority=0.6,
          check=lambda node, st: ("definite" if all(s == "definite" for s in st) and node.ranks["full_row_rank"]
                                  else ("singular" if "definite" in st else "?singular")))
def measurement_branch_moments_moments(node, x, z):
    """Toward the branch: ``C`` applied to the moment-form product of ``in`` and ``out``."""
    from fgraph.messages.products import product_moments

    return _forward(node.C, product_moments(x, z))


# --------------------------------------------------------------------------- input block
def _matrix_sum_canonical(B, x: Gaussian, u: Gaussian) -> Gaussian:
    """``integral mu_x(z - B u) mu_u(u) du`` with both canonical (Loeliger et al. 2007, Table 4).

    ``H = W_u + B' W_x B``, ``W = W_x - W_x B H^-1 B' W_x``, ``xi = xi_x + W_x B H^-1 (xi_u - B' xi_x)``.
    """
    Bt = la.T(B)
    Wx, xx = x._prec, x._xi
    WB = Wx @ B
    H = u._prec + Bt @ WB
    what = "information of the input block's in2 (W_u + B' W B)"
    L = la.chol(H, what)
    r = u._xi - la.mv(Bt, xx)
    X = la.solve(H, la.T(WB), what)
    y = la.solve_vec(H, r, what)
    W = la.sym(Wx - WB @ X)
    xi = xx + la.mv(WB, y)
    if B.shape[-1] == B.shape[-2] and not np.any(u._prec) and np.linalg.matrix_rank(B).min() == B.shape[-1]:
        W, xi = np.zeros_like(W), np.zeros_like(xi)  # a vague input through an invertible B: exactly vague
    ls = None if x.log_scale is None or u.log_scale is None else x.log_scale + u.log_scale
    if ls is not None:
        logdet = la.logdet_chol(L)
        ls = ls + 0.5 * (H.shape[-1] * la.LOG2PI - logdet + la.dot(r, y))
    return Gaussian("canonical", xi, W, ls)


def _st_matrix_sum(node, st):
    x, u = st
    feasible = u == "definite" or (x == "definite" and node.ranks["full_col_rank"])
    # with a definite W_u the result (W_x^-1 + B W_u^-1 B')^-1 has the rank of W_x; otherwise B u removes
    # the information along the range of B (all of it for an invertible B and a vague u)
    if u == "definite" or x == "zero":
        out = x
    elif u == "zero" and node.ranks["invertible"]:
        out = "zero"
    else:
        out = "singular"
    return out if feasible else "?" + out


@register("input", "out", {"in1": "canonical", "in2": "canonical"}, "canonical", check=_st_matrix_sum,
          priority=0.4)
def input_out_canonical_canonical(node, x, u):
    """Both canonical (e.g. a vague input): ``B u`` integrated out in precision form."""
    return _matrix_sum_canonical(node.B, x, u)


@register("input", "in1", {"out": "canonical", "in2": "canonical"}, "canonical", check=_st_matrix_sum,
          priority=0.4)
def input_in1_canonical_canonical(node, z, u):
    """``integral mu_out(x + B u) mu_2(u) du``: the same identity with ``-B``."""
    return _matrix_sum_canonical(-node.B, z, u)

def _st_sum(node, st):
    """``V_1 + B V_2 B'``: definite with a definite ``V_1``, or a definite ``V_2`` and ``B`` of full row rank."""
    x, u = st
    if x == "definite" or (u == "definite" and node.ranks["full_row_rank"]):
        return "definite"
    return "zero" if x == "zero" and (u == "zero" or node.ranks["zero"]) else "singular"


@register("input", "out", {"in1": "moments", "in2": "moments"}, "moments", check=_st_sum)
def input_out_moments(node, x, u):
    """``m = m_1 + B m_2``, ``V = V_1 + B V_2 B'``."""
    return sum_moments(x, _forward(node.B, u))


@register("input", "out", {"in1": "canonical", "in2": "moments"}, "canonical",
          check=lambda node, st: st[0], priority=0.3)
def input_out_canonical(node, x, u):
    """``in1`` canonical (e.g. vague), ``in2`` in moments: inversion-free mixed sum."""
    return sum_mixed(_forward(node.B, u), x)


@register("input", "in1", {"out": "canonical", "in2": "moments"}, "canonical", check=lambda node, st: st[0])
def input_in1_canonical(node, z, u):
    """``W = (I + W_out B V_2 B')^-1 W_out`` (Loeliger et al. 2007, Table 4), inversion-free."""
    return sum_mixed(_forward(node.B, u).reflect(), z)


@register("input", "in1", {"out": "moments", "in2": "moments"}, "moments", check=_st_sum, priority=0.3)
def input_in1_moments(node, z, u):
    """``m = m_out - B m_2``, ``V = V_out + B V_2 B'``."""
    return sum_moments(z, _forward(node.B, u).reflect())


@register("input", "in1", {"out": "dual", "in1": "moments"}, "dual", check=_st_dual)
def input_in1_dual(node, z, x):
    """The dual pair passes through the sum unchanged."""
    return Gaussian.dual(z._xt, z._Wt, x, check=False)


@register("input", "in2", {"out": "canonical", "in1": "moments"}, "canonical",
          check=lambda node, st: "zero" if st[0] == "zero" else "singular")
def input_in2_canonical_moments(node, z, x):
    """``B'`` applied to the sum of ``out`` and the reflected ``in1``."""
    return _backward(node.B, sum_mixed(x.reflect(), z))


@register("input", "in2", {"out": "canonical", "in1": "canonical"}, "canonical",
          check=lambda node, st: ("singular" if "definite" in st else "?singular"), priority=0.3)
def input_in2_canonical_canonical(node, z, x):
    """``B'`` applied to the canonical sum of ``out`` and the reflected ``in1``."""
    return _backward(node.B, sum_canonical(x.reflect(), z))


@register("input", "in2", {"out": "dual", "in2": "moments"}, "dual", check=_st_dual)
def input_in2_dual(node, z, u):
    """``xi_tilde = B' xi_tilde_out``, ``W_tilde = B' W_tilde_out B``."""
    Bt = la.T(node.B)
    return Gaussian.dual(la.mv(Bt, z._xt), la.sym(Bt @ z._Wt @ node.B), u, check=False)


# --------------------------------------------------------------------------- stack
def _blockdiag(a, b):
    shape = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    n1, n2 = a.shape[-1], b.shape[-1]
    out = np.zeros(shape + (n1 + n2, n1 + n2))
    out[..., :n1, :n1] = a
    out[..., n1:, n1:] = b
    return out


def _concat(a, b):
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    return np.concatenate([np.broadcast_to(a, shape + a.shape[-1:]), np.broadcast_to(b, shape + b.shape[-1:])], -1)


def _st_stack(node, st):
    if all(s == "zero" for s in st):
        return "zero"
    return "definite" if all(s == "definite" for s in st) else "singular"


@register("stack", "out", {"in1": "moments", "in2": "moments"}, "moments", check=_st_stack)
def stack_out_moments(node, x, u):
    """``m = [m_1; m_2]``, ``V = blockdiag(V_1, V_2)``."""
    return Gaussian("moments", _concat(x._mean, u._mean), _blockdiag(x._cov, u._cov),
                    _scale(x.log_scale, u.log_scale))


@register("stack", "out", {"in1": "canonical", "in2": "canonical"}, "canonical", check=_st_stack, priority=0.3)
def stack_out_canonical(node, x, u):
    """``xi = [xi_1; xi_2]``, ``W = blockdiag(W_1, W_2)``."""
    return Gaussian("canonical", _concat(x._xi, u._xi), _blockdiag(x._prec, u._prec),
                    _scale(x.log_scale, u.log_scale))


def _stack_schur(node, s, other, keep: str):
    """Backward through the stack with ``other`` canonical: Schur complement of the eliminated block."""
    n1 = node.n1
    a, b = (slice(0, n1), slice(n1, None)) if keep == "in1" else (slice(n1, None), slice(0, n1))
    W, xi = s._prec, s._xi
    Wkk, Wke = W[..., a, a], W[..., a, b]
    Wee = W[..., b, b] + other._prec
    xe = xi[..., b] + other._xi
    what = f"information of the eliminated block of stack node {node.name!r}"
    L = la.chol(Wee, what)
    X, y = la.solve_pair(Wee, la.T(Wke), xe, what)  # Wee^-1 [Wek, xe]: one factorisation
    Wout = la.sym(Wkk - Wke @ X)
    xout = xi[..., a] - la.mv(Wke, y)
    ls = _scale(s.log_scale, other.log_scale)
    if ls is not None:
        k = Wee.shape[-1]
        logdet = la.logdet_chol(L)
        ls = ls + 0.5 * (k * la.LOG2PI - logdet + la.dot(xe, y))
    return Gaussian("canonical", xout, Wout, ls)


def _stack_condition(node, s, other, keep: str):
    """Backward through the stack with ``out`` in moments: the measure on ``out`` reweighted by the other
    block's message, then its ``keep`` block."""
    S_other = node.S2 if keep == "in1" else node.S1
    S_keep = node.S1 if keep == "in1" else node.S2
    return _forward(la.T(S_keep), condition(s, la.T(S_other), other))


def _stack_mixed(node, s, other, keep: str):
    """Backward through the stack with ``other`` in moments: the inversion-free mixed sum."""
    S_other = node.S2 if keep == "in1" else node.S1
    S_keep = node.S1 if keep == "in1" else node.S2
    return _backward(S_keep, sum_mixed(_forward(S_other, other).reflect(), s))


def _st_schur(node, st):
    return "singular" if "definite" in st else "?singular"


for _keep, _other in (("in1", "in2"), ("in2", "in1")):

    def _mixed(node, s, o, _k=_keep):
        return _stack_mixed(node, s, o, _k)

    def _schur(node, s, o, _k=_keep):
        return _stack_schur(node, s, o, _k)

    def _cond(node, s, o, _k=_keep):
        return _stack_condition(node, s, o, _k)

    def _dual(node, s, ref, _k=_keep):
        sl = slice(0, node.n1) if _k == "in1" else slice(node.n1, None)
        return Gaussian.dual(s._xt[..., sl], s._Wt[..., sl, sl], ref, check=False)

    _mixed.__doc__ = f"Toward {_keep}: the other block in moments, marginalised by the mixed sum."
    _schur.__doc__ = f"Toward {_keep}: the other block canonical, marginalised by a Schur complement."
    _dual.__doc__ = f"Toward {_keep}: the matching blocks of the dual pair."
    register("stack", _keep, {"out": "canonical", _other: "moments"}, "canonical",
             check=lambda node, st: st[0], name=f"stack_{_keep}_canonical_moments")(_mixed)
    register("stack", _keep, {"out": "canonical", _other: "canonical"}, "canonical", check=_st_schur,
             priority=0.2, name=f"stack_{_keep}_canonical_canonical")(_schur)
    register("stack", _keep, {"out": "dual", _keep: "moments"}, "dual", check=_st_dual,
             name=f"stack_{_keep}_dual")(_dual)
    for _f in ("moments", "canonical"):
        register("stack", _keep, {"out": "moments", _other: _f}, "moments", priority=0.5,
                 check=lambda node, st: st[0] if st[0] != "definite" or st[1] != "zero" else "?singular",
                 name=f"stack_{_keep}_moments_{_f}")(_cond)
