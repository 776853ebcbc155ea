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

A linearised node is an exact linear-Gaussian factor: ``nonlinear_out_moments`` and
``nonlinear_in_linearized`` pass messages through its own ``(A, b, Omega)`` (and where their inputs are not
in moment form, the generic composite rule runs its inside). A vague message on ``out`` goes back vague
(``nonlinear_in_vague``, no linearisation point needed). A vague forward message into an adaptive node
cannot be propagated through ``f`` (it has no mean to linearise about): the scheduler then finds no rule and
says so, naming the node.
"""

from __future__ import annotations

import numpy as np

from fgraph import linalg as la
from fgraph.messages.gaussian import Gaussian
from fgraph.rules.addition import sum_mixed
from fgraph.rules.registry import AllOthers, register

__all__ = ["nonlinear_out_moments", "nonlinear_in_canonical", "nonlinear_in_vague", "nonlinear_in_linearized",
           "nonlinear_in_linearized_moments", "OutMomentsAndOthers",
           "input_belief", "in_order", "SelfAndOthers", "OutAndOthers"]


def _scale(msgs):
    ls = [m.log_scale for m in msgs]
    return None if any(v is None for v in ls) else sum(ls)


def input_belief(msgs) -> tuple:
    """The stacked mean ``(..., n)`` and block-diagonal covariance ``(..., n, n)`` of independent inputs in
    moment form, and their dimensions."""
    dims = tuple(m.dim for m in msgs)
    if len(msgs) == 1:  # one input: its own moments (read-only views over the batch)
        m = msgs[0]
        batch = m.batch_shape
        return np.broadcast_to(m._mean, batch + (m.dim,)), np.broadcast_to(m._cov, batch + (m.dim, m.dim)), dims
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
    """The node's linearisation (its own once linearised, else its approximation about ``msgs``)."""
    mean, P, dims = input_belief(msgs)
    if node.is_linearized:
        return node.A, node.b, node.Omega, mean, P, dims
    return node.regression(mean, P, dims) + (mean, P, dims)


def _st_out(node, st):
    if all(s == "zero" for s in st) and (not node.is_linearized or not np.any(node.Omega)):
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
    if node.is_linearized or node.backward != "linearized":
        return None
    return "zero" if st[1] == "zero" else "?singular"


@register("nonlinear", "*", SelfAndOthers(), "canonical", check=_st_in, wants_out=True)
def nonlinear_in_canonical(node, x_fwd, y, *others, out):
    """Backward to an input through the linearisation about the inputs' forward messages."""
    A, b, Om, _, _, dims = _linearize(node, in_order(node, x_fwd, others, out))
    return _backward(A, b, Om, dims, node.inputs.index(out), y, others)


def in_order(node, x_fwd, others, out) -> list:
    """The forward messages of all inputs in interface order: ``x_fwd`` on ``out``, ``others`` elsewhere."""
    rest = iter(others)
    return [x_fwd if i == out else next(rest) for i in node.inputs]


def _split(A, b, Om, dims, j, others):
    """``out = A_j x_j + v``: the columns ``A_j`` of input ``j`` and the mean and covariance of ``v``, the
    other inputs (under their forward messages ``others``, in interface order) through their columns plus
    ``b`` and the noise ``N(0, Omega)``."""
    cuts = np.cumsum((0,) + tuple(dims))
    Aj = A[..., :, cuts[j]:cuts[j + 1]]
    if not others:
        return Aj, b, Om
    keep = np.ones(cuts[-1], bool)
    keep[cuts[j]:cuts[j + 1]] = False
    A_o = A[..., :, keep]
    mean, P, _ = input_belief(list(others))
    return Aj, la.mv(A_o, mean) + b, la.sym(la.congruence(la.T(A_o), P) + Om)


def _backward(A, b, Om, dims, j, y, others):
    """The message to input ``j`` (canonical ``y`` on ``out``) through ``out = A z + b + e`` with the other
    inputs integrated out under their forward messages."""
    Aj, c, V = _split(A, b, Om, dims, j, others)
    v = Gaussian("moments", -c, V, _scale(others) if others else 0.0)
    on_Ax = sum_mixed(v, y)  # the message on A_j x_j: mu_out convolved with the rest
    return Gaussian("canonical", la.mv(la.T(Aj), on_Ax._xi), la.sym(la.congruence(Aj, on_Ax._prec)),
                    on_Ax.log_scale)


class OutAndOthers:
    """The message on ``out`` (canonical) and the other inputs' forward messages (moments)."""

    def __str__(self):
        return "out=canonical, rest=moments"

    def assign(self, node, out, avail):
        if out == "out":
            return None
        return [("out", "canonical")] + [(i, "moments") for i in node.inputs if i != out]


def _st_in_vague(node, st):
    return "zero" if not node.is_linearized and st[0] == "zero" else None


def _st_in_linearized(node, st):
    if not node.is_linearized:
        return None
    return "zero" if st[0] == "zero" or not np.any(node.A) else "?singular"


@register("nonlinear", "*", OutAndOthers(), "canonical", check=_st_in_linearized, wants_out=True)
def nonlinear_in_linearized(node, y, *others, out):
    """Backward to an input through the node's own linearisation (no linearisation point needed)."""
    return _backward(node.A, node.b, node.Omega, node.in_dims, node.inputs.index(out), y, others)


@register("nonlinear", "*", OutAndOthers(), "canonical", check=_st_in_vague, wants_out=True, priority=-0.5)
def nonlinear_in_vague(node, y, *others, out):
    """A vague message on ``out`` goes back vague, whatever the function (no linearisation point needed)."""
    n = node.in_dims[node.inputs.index(out)] if None not in node.in_dims else None
    if n is None:
        raise ValueError("nonlinear_in_vague needs the input dimensions")  # pragma: no cover - dims are known
    batch = np.broadcast_shapes(y.batch_shape, *(m.batch_shape for m in others))
    ls = _scale((y,) + others)
    return Gaussian("canonical", np.zeros(batch + (n,)), np.zeros(batch + (n, n)), ls)


class OutMomentsAndOthers(OutAndOthers):
    """The message on ``out`` in moment form and the other inputs' forward messages (moments)."""

    def __str__(self):
        return "out=moments, rest=moments"

    def assign(self, node, out, avail):
        pairs = super().assign(node, out, avail)
        return None if pairs is None else [("out", "moments")] + pairs[1:]


def _st_in_linearized_moments(node, st):
    return "?singular" if node.is_linearized and st[0] == "definite" else None


@register("nonlinear", "*", OutMomentsAndOthers(), "canonical", check=_st_in_linearized_moments, wants_out=True)
def nonlinear_in_linearized_moments(node, y, *others, out):
    """Backward to an input of a linearised node from a definite moment-form message on ``out`` (an
    observation's): the likelihood ``N(m_y; A_j x + c, V_y + V)`` of the input, ``V`` the noise and the other
    inputs' spread."""
    Aj, c, V = _split(node.A, node.b, node.Omega, node.in_dims, node.inputs.index(out), others)
    S = la.sym(y._cov + V)
    what = f"noise of the message into linearised node {node.name!r} (V_out + Omega)"
    L = la.chol(S, what)
    r = y._mean - c
    SiA = la.solve(S, Aj, what)
    Sir = la.solve_vec(S, r, what)
    ls = _scale((y,) + others)
    if ls is not None:
        ls = ls - 0.5 * (S.shape[-1] * la.LOG2PI + la.logdet_chol(L) + la.dot(r, Sir))
    return Gaussian("canonical", la.mv(la.T(Aj), Sir), la.sym(la.T(Aj) @ SiA), ls)
