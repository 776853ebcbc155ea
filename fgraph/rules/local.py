"""Numeric fallback rules: any message of a node with known relations, by local dense elimination.

Closed-form rules cover the messages the scheduler can plan from structure alone. A few degenerate messages
are well defined but fall outside them: a point mass pulled back through an injective matrix, a partially
vague message pushed through a matrix, products whose definiteness only the numbers reveal. For those the
scheduler evaluates the inbound messages and tries these rules, which integrate the node's function against
its inbound messages densely (:func:`fgraph.rules.elimination.local_message`) and keep the result if it is a finite
measure (moment form) or a function without deltas (canonical form).
"""

from __future__ import annotations

from fgraph.exceptions import FGraphError
from fgraph.model.nodes import covariance_status
from fgraph.rules.elimination import local_message
from fgraph.rules.registry import Generic, register

__all__ = []


def _try(form):
    def check(node, out, msgs):
        try:
            res = local_message(node, out, msgs, form)
        except (FGraphError, ValueError, ArithmeticError):
            return None
        if not res.is_finite():
            return None
        return covariance_status(res.native()[1])

    return check


@register("local", "*", Generic(), "moments", check=_try("moments"), priority=8.0, wants_out=True, numeric=True)
def local_moments(node, *msgs, out):
    """The message as a finite measure, by dense elimination around the node."""
    others = [i for i in node.interfaces if i != out]
    return local_message(node, out, dict(zip(others, msgs)), "moments")


@register("local", "*", Generic(), "canonical", check=_try("canonical"), priority=8.5, wants_out=True,
          numeric=True)
def local_canonical(node, *msgs, out):
    """The message as a function without deltas, by dense elimination around the node."""
    others = [i for i in node.interfaces if i != out]
    return local_message(node, out, dict(zip(others, msgs)), "canonical")
