"""Messages described for display, and the colours of the views.

:func:`summarize` turns a message of any form into a :class:`MessageValue`: its kind, mean and covariance
where they exist, and text for labels and panels. The drawings (arrow labels from a posterior, see
:func:`fgraph.view.to_dot`) and the step-through (:mod:`fgraph.view.animate`) both describe messages with
it, and colour them with the constants defined here.

Examples
--------
>>> import fgraph as fg
>>> from fgraph.view import summarize
>>> summarize(fg.Gaussian.moments([1.0], [[0.25]])).text
'mean 1, 2σ interval [0, 2]'
>>> summarize(fg.Gaussian.vague(2)).kind
'vague'
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fgraph.exceptions import FGraphError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.nodes import covariance_status

__all__ = [
    "MessageValue",
    "summarize",
    "FORWARD_COLOR",
    "BACKWARD_COLOR",
    "CONSUMED_COLOR",
    "CURRENT_FILL",
    "PENDING_COLOR",
]

#: Colour of forward messages (Okabe-Ito blue).
FORWARD_COLOR = "#0072B2"
#: Colour of backward messages (Okabe-Ito vermillion).
BACKWARD_COLOR = "#D55E00"
#: Colour of the messages the highlighted message reads (Okabe-Ito bluish green).
CONSUMED_COLOR = "#009E73"
#: Fill of the node that computes the highlighted message (Okabe-Ito yellow).
CURRENT_FILL = "#F0E442"
#: Colour of messages not computed yet at the highlighted step.
PENDING_COLOR = "#C8C8C8"


# --------------------------------------------------------------------------- message values
@dataclass(frozen=True, eq=False)
class MessageValue:
    """What a message says, ready to display.

    Attributes
    ----------
    kind : {"gaussian", "point", "vague", "partial", "dual"}
        A proper Gaussian (possibly with singular covariance), a point mass, the vague message, a partly
        vague message (singular precision: no mean), or a dual pair that has no canonical form.
    form : str
        The form the message was computed in.
    dim : int
    mean : ndarray of shape (dim,) or None
        Mean (``kind`` gaussian or point).
    cov : ndarray of shape (dim, dim) or None
        Covariance (``kind`` gaussian or point).
    text : str
        One line, e.g. ``"mean 1, 2σ interval [0, 2]"``.
    short : str
        A few characters for arrow labels, e.g. ``"1 ± 1"`` (mean ± 2 sigma).
    note : str
        Extra information (batch element shown, precision rank), or ``""``.
    """

    kind: str
    form: str
    dim: int
    mean: np.ndarray | None
    cov: np.ndarray | None
    text: str
    short: str
    note: str = ""

    def to_json(self) -> dict:
        """Plain data (lists, no arrays) for pages and files."""
        return {
            "kind": self.kind, "form": self.form, "dim": self.dim, "text": self.text, "short": self.short,
            "note": self.note,
            "mean": None if self.mean is None else [float(v) for v in self.mean],
            "cov": None if self.cov is None else [[float(v) for v in row] for row in self.cov],
        }


def _fmt(x: float) -> str:
    s = f"{float(x):.4g}"
    return "0" if s in ("-0", "-0.0") else s


def _vec(v) -> str:
    return "(" + ", ".join(_fmt(x) for x in v) + ")"


def _ellipse_axes(cov: np.ndarray):
    """2-sigma semi-axes (major, minor) and the major axis' angle in degrees of a 2x2 covariance."""
    w, U = np.linalg.eigh(cov)
    w = np.clip(w, 0.0, None)
    major = U[:, 1]
    angle = math.degrees(math.atan2(major[1], major[0]))
    if angle <= -90:
        angle += 180
    elif angle > 90:
        angle -= 180
    return 2 * math.sqrt(w[1]), 2 * math.sqrt(w[0]), angle


def _gaussian_value(form, mean, cov, note) -> MessageValue:
    n = mean.shape[-1]
    if not np.any(cov):
        if n == 1:
            text, short = f"point mass at {_fmt(mean[0])}", f"= {_fmt(mean[0])}"
        else:
            text, short = f"point mass at {_vec(mean)}", f"= {_vec(mean)}"
        return MessageValue("point", form, n, mean, cov, text, short, note)
    std = np.sqrt(np.clip(np.diagonal(cov), 0.0, None))
    if n == 1:
        m, s = mean[0], std[0]
        text = f"mean {_fmt(m)}, 2\u03c3 interval [{_fmt(m - 2 * s)}, {_fmt(m + 2 * s)}]"
        short = f"{_fmt(m)} \u00b1 {2 * s:.2g}"
    elif n == 2:
        a, b, ang = _ellipse_axes(cov)
        text = (f"mean {_vec(mean)}; 2\u03c3 ellipse: semi-axes {_fmt(a)}, {_fmt(b)}, major axis at "
                f"{ang:.0f}\u00b0")
        short = _vec(mean)
    else:
        shown = 6
        tail = ", ..." if n > shown else ""
        text = (f"mean [{', '.join(_fmt(v) for v in mean[:shown])}{tail}]; std [" +
                ", ".join(_fmt(v) for v in std[:shown]) + f"{tail}]")
        short = "(" + ", ".join(_fmt(v) for v in mean[:3]) + (", ...)" if n > 3 else ")")
    return MessageValue("gaussian", form, n, mean, cov, text, short, note)


def _select(msg, idx):
    """Batch element ``idx`` of a message (its parameters only; the scale is not needed for display)."""
    a, b = msg.native()
    a, b = np.asarray(a)[idx], np.asarray(b)[idx]
    if msg.form == "dual":
        return Gaussian.dual(a, b, _select(msg.ref, idx) if msg.ref.batch_shape else msg.ref, check=False)
    if msg.form == "moments":
        return Gaussian.moments(a, b, check=False)
    return Gaussian.canonical(a, b, check=False)


def summarize(msg, batch_index=None) -> MessageValue:
    """Describe a message (any form) for display.

    Forms are converted only where that is exact: no regularisation.

    Parameters
    ----------
    msg : Gaussian
    batch_index : tuple of int, optional
        Batch element to show for batched messages (default: the first).

    Returns
    -------
    MessageValue

    Examples
    --------
    >>> import numpy as np, fgraph as fg
    >>> summarize(fg.Gaussian.canonical([2.0], [[4.0]])).mean
    array([0.5])
    >>> summarize(fg.Gaussian.point([1.0, 2.0])).text
    'point mass at (1, 2)'
    >>> summarize(fg.Gaussian.canonical([1.0, 0.0], np.diag([1.0, 0.0]))).kind
    'partial'
    """
    note = ""
    if msg.batch_shape:
        shape = tuple(int(s) for s in msg.batch_shape)
        idx = tuple(batch_index) if batch_index is not None else (0,) * len(shape)
        msg = _select(msg, idx)
        note = f"batch element {idx} of batch shape {shape}"
    n = msg.dim
    form = msg.form
    if form == "moments":
        mean, cov = msg.native()
        return _gaussian_value(form, np.array(mean, float), np.array(cov, float), note)
    if form == "dual":
        xt, Wt = msg.native()
        if not np.any(Wt) and not np.any(xt):
            return MessageValue("vague", form, n, None, None, "vague (zero precision: no information)",
                                "vague", note)
        try:
            msg = msg.to("canonical")
        except FGraphError:
            text = (f"dual pair \u03be\u0303 {_vec(xt)}, W\u0303 diagonal {_vec(np.diagonal(Wt))} "
                    f"(no canonical form: a point mass in some direction)")
            return MessageValue("dual", form, n, None, None, text, "dual", note)
    xi, W = msg.xi, msg.precision
    status = covariance_status(W)
    if status == "zero":
        if np.any(xi):
            text = f"improper: zero precision with \u03be {_vec(xi)} (no mean)"
            return MessageValue("partial", form, n, None, None, text, "improper", note)
        return MessageValue("vague", form, n, None, None, "vague (zero precision: no information)",
                            "vague", note)
    if status == "singular":
        rank = int(np.linalg.matrix_rank(W))
        text = (f"partly vague: precision of rank {rank} of {n} (no mean); \u03be {_vec(xi)}, "
                f"precision diagonal {_vec(np.diagonal(W))}")
        return MessageValue("partial", form, n, None, None, text, f"rank {rank}/{n}",
                            (note + "; " if note else "") + f"precision rank {rank} of {n}")
    moments = msg.to("moments")
    return _gaussian_value(form, np.array(moments.mean, float), np.array(moments.cov, float), note)
