"""Notebook displays as small HTML tables: a message, and a titled list of named messages and facts.

Used by the ``_repr_html_`` of :class:`~fgraph.Gaussian`, the posteriors, chains and models; it sits in the
lowest layer that displays something, so that each of them can import it.

Examples
--------
>>> import numpy as np
>>> from fgraph import Gaussian
>>> from fgraph.messages.html import gaussian_html
>>> "<table" in gaussian_html(Gaussian.moments([1.0, 2.0], np.eye(2)))
True
"""

from __future__ import annotations

import html

from typing import TYPE_CHECKING, Callable, Iterable, Sequence

import numpy as np

if TYPE_CHECKING:  # (the message type imports this module)
    from fgraph.messages.gaussian import Gaussian

__all__ = ["gaussian_html", "facts_table", "posterior_table", "posterior_html"]

#: Largest matrix shown entry by entry; larger ones (and batches) show their shape and the first element.
_SHOWN = 6


def _array(a) -> str:
    a = np.asarray(a)
    with np.printoptions(precision=4, suppress=True, threshold=50, edgeitems=3):
        return f"<pre style='margin:0'>{html.escape(np.array2string(a))}</pre>"


def gaussian_html(g: "Gaussian") -> str:
    """A message as an HTML table: its form, dimension and batch shape, and its parameters (the first
    element of a batch, and only the shape of matrices larger than 6 x 6).

    Parameters
    ----------
    g : Gaussian

    Returns
    -------
    str
    """
    names = {"moments": ("mean", "cov"), "canonical": ("xi", "precision"), "dual": ("xi_tilde", "W_tilde")}
    a, b = g.native()
    first = "" if not g.batch_shape else " (first of the batch)"
    rows = [("form", html.escape(g.form)), ("dim", str(g.dim))]
    if g.batch_shape:
        rows.append(("batch shape", html.escape(str(g.batch_shape))))
    a0 = a.reshape((-1,) + a.shape[-1:])[0]
    b0 = b.reshape((-1,) + b.shape[-2:])[0]
    va, vb = names[g.form]
    rows.append((va + first, _array(a0)))
    rows.append((vb + first, _array(b0) if g.dim <= _SHOWN else f"{g.dim} x {g.dim} matrix"))
    if g.log_scale is not None and not g.batch_shape:
        rows.append(("log scale", f"{float(g.log_scale):.6g}"))
    return _table("Gaussian message", rows)


def facts_table(title: str, rows: Iterable) -> str:
    """A titled two-column HTML table of ``(name, text)`` rows (the text is escaped).

    Parameters
    ----------
    title : str
    rows : iterable of (str, object)
    """
    return _table(title, [(k, html.escape(str(v))) for k, v in rows])


def posterior_table(title: str, rows: Iterable, log_evidence: float | None = None, facts: Iterable = ()) -> str:
    """A titled HTML table of facts, named marginals (mean and standard deviations of each) and the evidence.

    Parameters
    ----------
    title : str
    rows : iterable of (str, Gaussian)
        Marginals in moment form.
    log_evidence : float, optional
    facts : iterable of (str, object)
        Rows shown first (the text is escaped).
    """
    out = [(html.escape(str(k)), html.escape(str(v))) for k, v in facts]
    for name, g in rows:
        sd = np.sqrt(np.clip(np.diagonal(g.cov, axis1=-2, axis2=-1), 0.0, None))
        shape = f" (batch {g.batch_shape})" if g.batch_shape else ""
        out.append((html.escape(str(name)) + shape, _array(g.mean) + "<br>&plusmn; " + _array(sd)))
    if log_evidence is not None:
        out.append(("log evidence", f"{log_evidence:.6g}"))
    return _table(title, out)


def posterior_html(title: str, names: Sequence[str], read: Callable, evidence: Callable, facts: Iterable = (),
                   limit: int = 12) -> str:
    """A posterior's display: some facts, the marginals of the first ``limit`` of ``names`` that can be
    read, and the log evidence where it can be formed.

    Parameters
    ----------
    title : str
    names : sequence of str
    read : callable
        ``read(name) -> Gaussian`` in moment form; names it raises a toolkit error for are left out.
    evidence : callable
        ``evidence() -> float or array``; left out when it raises a toolkit error.
    facts : iterable of (str, object)
        Rows shown first.
    limit : int
    """
    from fgraph.exceptions import FGraphError

    names = list(names)
    rows = []
    for name in names[:limit]:
        try:
            rows.append((name, read(name)))
        except FGraphError:
            continue
    try:
        ev = float(np.sum(evidence()))
    except FGraphError:
        ev = None
    facts = list(facts) + ([("not shown", f"{len(names) - limit} more")] if len(names) > limit else [])
    return posterior_table(title, rows, ev, facts)


def _table(title: str, rows) -> str:
    body = "".join(f"<tr><th style='text-align:left;vertical-align:top'>{k}</th><td style='text-align:left'>{v}"
                   f"</td></tr>" for k, v in rows)
    return f"<table><caption style='text-align:left'><b>{html.escape(title)}</b></caption>{body}</table>"
