"""Any composite node without rules of its own: its messages by message passing on its inside.

The registered rule (``composite_inside``) schedules the inside graph for the message it is asked for, with
the inbound messages on the other terminals as boundary messages, and runs that schedule. It belongs to the
inference layer because it is inference: the rules below know nothing of schedules.
"""

from __future__ import annotations

import weakref

from fgraph.exceptions import FGraphError
from fgraph.inference.engine import run
from fgraph.inference.schedule import Inbound, Schedule, schedule
from fgraph.model.graph import inside
from fgraph.model.nodes import covariance_status
from fgraph.rules.registry import Generic, register

__all__ = ["inside_schedule", "composite_inside"]

# per composite node: inside schedules by (terminal, inbound infos), and by (terminal, inbound forms) for the
# run, which knows the forms of its messages but not their structural statuses
_SCHEDULES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
_BY_FORMS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def inside_schedule(node, out: str, infos) -> Schedule:
    """The schedule on a composite's inside that computes its message through terminal ``out``.

    ``infos`` lists ``(interface, Inbound)`` for the inbound messages on the other terminals. Derived once
    per node and key.
    """
    cache = _SCHEDULES.setdefault(node, {})
    key = (out, tuple(infos))
    sched = cache.get(key)
    if sched is None:
        inner = inside(node)
        (end,) = inner.edges[out].ends
        boundary = {i: info for i, info in infos}
        sched = schedule(inner, messages=[end], boundary=boundary)
        cache[key] = sched
    return sched


def _check_inside(node, st_infos):
    """Schedule the inside for this message; the result's (status, form), or None when it cannot be done."""
    out, infos = st_infos
    try:
        sched = inside_schedule(node, out, infos)
    except FGraphError:
        return None
    # the run looks the schedule up by the inbound forms (it cannot know the structural statuses)
    _BY_FORMS.setdefault(node, {})[(out, tuple((i, a.form) for i, a in infos))] = sched
    last = sched.entries[-1]
    return (last.status, last.form)


@register("composite", "*", Generic(), "*", check=_check_inside, priority=5.0, wants_out=True)
def composite_inside(node, *msgs, out):
    """Any composite: message passing on its inside, with the inbound messages on its terminals."""
    others = [i for i in node.interfaces if i != out]
    key = (out, tuple((i, m.form) for i, m in zip(others, msgs)))
    sched = _BY_FORMS.get(node, {}).get(key)
    if sched is None:  # called outside a schedule: derive the inside schedule from the messages themselves
        infos = [(i, Inbound(m.form, "dual" if m.form == "dual" else covariance_status(m.native()[1]), False))
                 for i, m in zip(others, msgs)]
        sched = inside_schedule(node, out, infos)
    post = run(inside(node), sched, boundary=dict(zip(others, msgs)), plan="sequential")
    last = sched.entries[-1]
    return post.message(last.node, last.interface)
