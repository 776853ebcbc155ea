"""Rules of the nonlinear node ``out = f(in1, ..., ink)`` before it is linearised (the adaptive node).

Both directions linearise ``f`` with the node's approximation about the *forward* messages of its inputs
(their product, the inputs being independent under them), ``f(z) ~ A z + b + e``, ``e ~ N(0, Omega)``
(:mod:`fgraph.messages.approximations`), and then pass the message through that linear-Gaussian factor
exactly:

* ``nonlinear_out_moments``: ``N(A m + b, A P A' + Omega)``, the unscented / cubature / extended prediction;
* ``nonlinear_in_canonical``: backward to input ``j``, through ``out = A_j x_j + v`` with
  ``v = sum_{i != j} A_i x_i + b + e`` integrated out under the other inputs' forward messages: no division of
  Gaussians, and with the forward message of ``x_j`` itself as the linearisation point (the rule reads it,
  as dual-form rules do). Multiplied by that forward message it gives the unscented / cubature / extended
  Rauch-Tung-Striebel smoother's marginal.

A linearised node is an ordinary linear-Gaussian composite, and these rules step aside for it. A vague
forward message into the node cannot be propagated through ``f`` (it has no mean to linearise about): the
scheduler then finds no rule and says so, naming the node.
"""

from __future__ import annotations

import numpy as np

from fgraph import linalg as la
from fgraph.messages.gaussian import Gaussian
from fgraph.rules.addition import sum_mixed
from fgraph.rules.registry import AllOthers, register

__all__ = ["nonlinear_out_moments", "nonlinear_in_canonical", "input_belief", "SelfAndOthers"]


def _scale(msgs):
    ls = [m.log_scale for m in msgs]
    return None if any(v is None for v in ls) else sum(ls)


def input_belief(msgs) -> tuple:
    """The stacked mean ``(..., n)`` and block-diagonal covariance ``(..., n, n)`` of independent inputs in
    moment form, and their dimensions."""
    dims = tuple(m.dim for m in msgs)
    batch = np.broadcast_shapes(*(m.batch_shape for m in msgs))
    n = sum(dims)
    mean = np.concatenate([np.broadcast_to(m._mean, batch + (m.dim,)) for m in msgs], axis=-1)
    P = np.zeros(batch + (n, n))
    at = 0
    for m in msgs:
        P[..., at:at + m.dim, at:at + m.dim] = m._cov
        at += m.dim
    return mean, P, dims


def _linearize(node, msgs):
    mean, P, dims = input_belief(msgs)
    f = node.stacked(dims)
    A, b, Om = node.approximation.slr(f, mean, P, out_dim=node.out_dim, what=f"nonlinear node {node.name!r}")
    return A, b, Om, mean, P, dims


def _st_out(node, st):
    if node.is_linearized:
        return None  # a linear-Gaussian composite: its own rules
    if all(s == "zero" for s in st):
        return "zero"
    return "?singular"


@register("nonlinear", "out", AllOthers("moments"), "moments", check=_st_out)
def nonlinear_out_moments(node, *xs):
    """``N(A m + b, A P A' + Omega)`` with ``(A, b, Omega)`` the node's approximation about the inputs."""
    A, b, Om, mean, P, _ = _linearize(node, xs)
    return Gaussian("moments", la.mv(A, mean) + b, la.sym(la.congruence(la.T(A), P) + Om), _scale(xs))


class SelfAndOthers:
    """The backward inputs of a nonlinear node: the forward message on the outgoing input interface itself
    (moments), the message on ``out`` (canonical) and the other inputs' forward messages (moments)."""

    #: The rule reads the message on its own outgoing interface.
    reads_own = True

    def __str__(self):
        return "self=moments (linearisation point), out=canonical, rest=moments"

    def assign(self, node, out, avail):
        if out == "out":
            return None
        return [(out, "moments"), ("out", "canonical")] + [(i, "moments") for i in node.inputs if i != out]


def _st_in(node, st):
    if node.is_linearized:
        return None
    return "zero" if st[1] == "zero" else "?singular"


@register("nonlinear", "*", SelfAndOthers(), "canonical", check=_st_in, wants_out=True)
def nonlinear_in_canonical(node, x_fwd, y, *others, out):
    """Backward to an input through the linearisation about the inputs' forward messages."""
    order = list(node.inputs)
    j = order.index(out)
    rest = iter(others)
    msgs = [x_fwd if i == out else next(rest) for i in order]
    A, b, Om, mean, P, dims = _linearize(node, msgs)
    cuts = np.cumsum((0,) + dims)
    Aj = A[..., :, cuts[j]:cuts[j + 1]]
    keep = np.ones(cuts[-1], bool)
    keep[cuts[j]:cuts[j + 1]] = False
    A_o = A[..., :, keep]
    c = la.mv(A_o, mean[..., keep]) + b
    V = la.sym(la.congruence(la.T(A_o), P[..., keep, :][..., :, keep]) + Om)
    v = Gaussian("moments", -c, V, _scale(others) if others else 0.0)
    on_Ax = sum_mixed(v, y)  # the message on A_j x_j: mu_out convolved with the rest
    return Gaussian("canonical", la.mv(la.T(Aj), on_Ax._xi), la.sym(la.congruence(Aj, on_Ax._prec)),
                    on_Ax.log_scale)
