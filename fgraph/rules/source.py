"""Rules of the Gaussian source (prior) and of the observation (and clamp) node.

A source ``N(out; m, V)`` sends its own density as the message; an observation ``N(value; in, V)`` sends
the likelihood ``N(in; value, V)``, which as a function of ``in`` is the same Gaussian. Each is sent in the
form it was given in (moments for a covariance, canonical for a precision), with the scale that normalises it.
A clamp is the point mass ``cov = 0``.
"""

from __future__ import annotations

from fgraph.rules.registry import register

__all__ = []


def _given(form):
    return lambda node, st: node.status if node.message.form == form else None


@register("source", "out", {}, "moments", check=_given("moments"))
def source_out_moments(node):
    """The source's ``N(m, V)``."""
    return node.message


@register("source", "out", {}, "canonical", check=_given("canonical"))
def source_out_canonical(node):
    """The source's canonical ``(xi, W)`` (a vague prior has ``W = 0``)."""
    return node.message


@register("observation", "in", {}, "moments", check=_given("moments"))
def observation_in_moments(node):
    """The likelihood ``N(in; value, V)``; a clamp is the point mass at ``value``."""
    return node.message


@register("observation", "in", {}, "canonical", check=_given("canonical"))
def observation_in_canonical(node):
    """The likelihood in canonical form, for a noise given by its precision (possibly singular)."""
    return node.message
