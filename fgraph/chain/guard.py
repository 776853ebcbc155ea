"""The accuracy check of the time-parallel strategies: their messages against the section's own rules.

The scans combine sections as elements whose fields hold a section's evidence as a precision and its
transition as a covariance (:mod:`fgraph.scan.elements`). Where precisions and covariances of very
different sizes meet (near-singular observation noise beside ordinary process noise, cost weights of
ratio ``1e16``), the combines cancel digits that the rules, which work on one message at a time and in
the form that suits it, keep. Rather than bound that loss a priori, the run measures it: every forward
message ``x[t+1]`` the scan produced is recomputed from the scan's own ``x[t]`` by the section's forward
schedule (one run batched over all ``t``), every backward message likewise, and the largest one-step
discrepancy relative to the messages' scale is compared with :data:`TOLERANCE`. A scan that misses it is
replaced by the sequential sweep (:mod:`fgraph.chain.parallel`), and the plan says why.

The scale of a moment-form message is ``max |m| + sqrt(max |V|)`` for its mean (a mean error is measured
against the spread) and ``max |V|`` for its covariance; of a canonical one ``max |xi| + sqrt(max |W|)`` and
``max |W|``; of a log-scale ``1 + max |c|``. The maxima run over steps and batch, so the figure is the
error relative to the scale of the whole sequence of messages.
"""

from __future__ import annotations

import numpy as np

from fgraph.exceptions import FGraphError
from fgraph.messages.gaussian import Gaussian

from .model import _open_end
from .schedule import _run_section, _sig

__all__ = ["TOLERANCE", "forward_mismatch", "backward_mismatch", "scan_inaccuracy"]

#: The largest one-step discrepancy, relative to the messages' scale, a time-parallel run may show.
TOLERANCE = 1e-8


#: At most this many (section, batch element) pairs are checked: every section of a chain up to this
#: length, else sections evenly spaced along it (fewer where each holds a batch of problems, but at least
#: :data:`MIN_STEPS`), so that the check costs a bounded fraction of a long run and holds no per-step array
#: of the whole chain that the run does not.
CHECK_STEPS = 512
MIN_STEPS = 16


def forward_mismatch(chain, sched, fwd) -> float:
    """The largest discrepancy between the forward messages ``fwd`` (moment form, ``x[0..T]`` stacked)
    and the section's forward rules applied to them: ``rules(fwd[t])`` against ``fwd[t + 1]`` (for every
    ``t`` of the checked sections)."""
    steps, nodes = _checked_sections(chain, _width(_take(fwd, slice(0, 1))))
    prev = _take(fwd, steps)
    s = sched.forward_schedule(_sig(prev))
    out = _run_section(s, nodes, {chain.carry[0]: prev})[s.entries[-1].message]
    return _mismatch(_take(fwd, _shifted(steps)), out)


def backward_mismatch(chain, sched, bwd: Gaussian, keep=(), kept: dict | None = None) -> float:
    """The same for the backward messages ``bwd`` (canonical form, ``x[0..T]`` stacked):
    ``rules(bwd[t + 1])`` against ``bwd[t]``.

    Where every section is checked, the section messages ``keep`` lists that the check's run computed are
    put in ``kept`` (``{(node, interface): Gaussian}`` stacked over the sections): the messages of the
    section's backward schedule from the scan's backward messages, which a read-out would compute again."""
    steps, nodes = _checked_sections(chain, _width(bwd[0:1]))
    cin, cout = chain.carry
    nxt = bwd[_shifted(steps)]
    s = sched.backward_schedule(_sig(nxt))
    msgs = _run_section(s, nodes, {cout: nxt})
    if kept is not None and steps.step == 1:
        kept.update({tuple(e): msgs[tuple(e)] for e in keep if tuple(e) in msgs})
    return _mismatch(bwd[steps], msgs[_open_end(chain.section, cin)])


def _width(msg: Gaussian) -> int:
    """Problems per step of a stack of messages (the product of its batch axes after the step axis)."""
    mean, cov = msg.native()
    shape = np.broadcast_shapes(np.shape(mean)[1:-1], np.shape(cov)[1:-2])
    return int(np.prod(shape, dtype=np.int64))


def _checked_sections(chain, width: int = 1) -> tuple[slice, dict]:
    """The sections to check (every one, or every ``k``-th of a long chain) and their nodes."""
    T = chain.length
    stride = -(-T // max(MIN_STEPS, CHECK_STEPS // max(width, 1)))
    steps = slice(0, T, stride)
    nodes = dict(chain.section.nodes) if stride == 1 else {k: v.at(steps) for k, v in chain.section.nodes.items()}
    return steps, nodes


def _take(msgs, index: slice) -> Gaussian:
    """``msgs[index]``; ``msgs`` may be a function that builds the messages at ``index`` alone (the steady
    state's, whose per-step covariances are otherwise never stored)."""
    return msgs(index) if callable(msgs) else msgs[index]


def _shifted(steps: slice) -> slice:
    return slice(steps.start + 1, steps.stop + 1, steps.step)


def scan_inaccuracy(chain, sched, fwd: Gaussian | None = None, bwd: Gaussian | None = None, keep=(),
                    kept: dict | None = None) -> str | None:
    """Why the scan's messages cannot be trusted, or None when they agree with the section's rules to
    :data:`TOLERANCE`. A rule that fails on the scan's messages counts as a disagreement. ``keep``, ``kept``:
    section messages of the backward check's run to keep (:func:`backward_mismatch`)."""
    for name, msgs, measure in (("forward", fwd, forward_mismatch), ("backward", bwd, backward_mismatch)):
        if msgs is None:
            continue
        try:
            with np.errstate(all="ignore"):
                err = measure(chain, sched, msgs) if name == "forward" else measure(chain, sched, msgs, keep, kept)
        except FGraphError as exc:
            return f"the section's rules fail on the scan's {name} messages ({exc})"
        if not err <= TOLERANCE:
            return (f"the scan's {name} messages miss the section's own rules by {err:.2g} of their scale "
                    f"(tolerance {TOLERANCE:g}): precisions and covariances of very different sizes cancel in "
                    "the scan's combines")
    return None


def _mismatch(scan: Gaussian, rules: Gaussian) -> float:
    """Relative discrepancy of two stacks of messages (see the module docstring), in the scan's form."""
    form = scan.form if scan.form in ("moments", "canonical") else "moments"
    a, b = scan.to(form), rules.to(form)
    (x1, X1), (x2, X2) = a.native(), b.native()
    x1, x2 = np.asarray(x1, float), np.asarray(x2, float)
    X1, X2 = np.asarray(X1, float), np.asarray(X2, float)
    if not (np.all(np.isfinite(x1)) and np.all(np.isfinite(X1))):
        return np.inf
    sX = float(np.max(np.abs(X2), initial=0.0))
    sx = float(np.max(np.abs(x2), initial=0.0)) + np.sqrt(sX)
    err = max(_rel(np.max(np.abs(x1 - x2), initial=0.0), sx), _rel(np.max(np.abs(X1 - X2), initial=0.0), sX))
    if a.log_scale is not None and b.log_scale is not None:
        c1, c2 = np.asarray(a.log_scale, float), np.asarray(b.log_scale, float)
        if not np.all(np.isfinite(c1)):
            return np.inf
        err = max(err, float(np.max(np.abs(c1 - c2), initial=0.0)) / (1.0 + float(np.max(np.abs(c2), initial=0.0))))
    return err


def _rel(diff: float, scale: float) -> float:
    if diff == 0.0:
        return 0.0
    return float(diff) / scale if scale > 0.0 else np.inf
