"""The estimation-control duality on one engine: LQR's backward pass is a Kalman filter's forward pass.

Kalman (1960) noticed that the Riccati recursion of LQR,

    P_t = Q_t + A_t' [P_{t+1} - P_{t+1} B_t (R_t + B_t' P_{t+1} B_t)^-1 B_t' P_{t+1}] A_t,   P_T = Qf,

is the covariance recursion of a Kalman filter run *backwards in time* on the *dual* system

    xd_{k+1} = A_t' xd_k + w_k,   w_k ~ N(0, Q_t)        (transition A -> A', state cost -> process noise)
    y_k      = B_t' xd_k + v_k,   v_k ~ N(0, R_t)        (input matrix -> measurement matrix C = B')
    xd_0 ~ N(0, Qf),                                     with t = T - 1 - k,

whose predicted covariance is ``Pi_k = P_{T-k}``. :func:`duality` builds both factor graphs (the LQR graph
with :mod:`i2c.lqr`, the dual filter with kalman's builder on the time-reversed model of :func:`dual_model`),
runs the engine on each, and compares what the two recursions produce: the precisions of the LQR
graph's backward messages and the covariances of the dual graph's forward messages, the LQR gains and the
dual Kalman gains (``K_t = -L_k' A_t``), the inverse maximum-entropy control covariance and the innovation
covariance. :func:`correspondence_table` lists the corresponding quantities (like the paper's (Watson et al. 2019)
Table 1, extended by the dual filter) with their numbers; :func:`format_table` prints it;
:func:`draw_side_by_side` draws the two graphs next to each other, time axes aligned.

Examples
--------
>>> import numpy as np
>>> from i2c.lqr import LQRProblem
>>> from i2c.duality import duality
>>> prob = LQRProblem(A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], Q=np.eye(2), R=[[1.0]],
...                   x0=[1.0, 0.0], horizon=20)
>>> d = duality(prob)
>>> bool(d.max_rel_diff_P < 1e-10), bool(d.max_rel_diff_K < 1e-10)
(True, True)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

import fgraph as fg
from fgraph.exceptions import ParameterError

from kalman import LGSSM, ChainGraph, FilterResult, build_graph, kalman_filter

from i2c.lqr import LQRProblem, LQRSolution, _frozen, solve_lqr

__all__ = [
    "Correspondence",
    "DualKalmanGraph",
    "Duality",
    "correspondence_table",
    "dual_kalman_graph",
    "dual_model",
    "duality",
    "format_table",
    "format_values",
    "table_markdown",
]


def dual_model(problem: LQRProblem) -> tuple[LGSSM, np.ndarray]:
    """The dual system of an LQR problem, time reversed, as a Kalman model and its data.

    Dual step ``k = 0..T`` is LQR step ``t = T - 1 - k``: transition ``A_t'``, process noise ``Q_t``,
    measurement matrix ``C_k = B_t'`` and noise ``R_t``, prior ``N(0, Qf)``. The measurements are zero (the
    covariance recursion does not depend on the data, nor on the problem's affine terms and goals, which
    have no counterpart in Kalman's duality); the last state ``xd_T`` is not measured (its row of ``y`` is
    NaN, so ``C_T`` and ``R_T`` are placeholders that no factor uses).

    Parameters
    ----------
    problem : LQRProblem

    Returns
    -------
    model : kalman.LGSSM
        ``T + 1`` steps, state dimension ``n``, observation dimension ``m``.
    y : ndarray, shape (T + 1, m)
        Zeros, the last row NaN.
    """
    if not isinstance(problem, LQRProblem):
        raise ParameterError(f"the dual system takes an LQRProblem, got {type(problem).__name__}")
    p = problem
    n, m, T = p.n, p.m, p.horizon
    rev = np.arange(T)[::-1]  # dual step k uses LQR step T - 1 - k
    C = np.concatenate([np.swapaxes(p.B[rev], 1, 2), np.zeros((1, m, n))])
    R = np.concatenate([p.R[rev], np.eye(m)[None]])
    model = LGSSM(A=np.swapaxes(p.A[rev], 1, 2), C=C, Q=p.Q[rev], R=R, m0=np.zeros(n), P0=p.Qf)
    y = np.zeros((T + 1, m))
    y[T] = np.nan
    return model, y


@dataclass(frozen=True, eq=False)
class DualKalmanGraph:
    """The Kalman filter graph of the dual system, time reversed: :func:`kalman.build_graph` of
    :func:`dual_model`, its nodes labelled with their LQR meaning (``C=B'``, ``A'``).

    Attributes
    ----------
    graph : fgraph.Graph
    problem : LQRProblem
    model : kalman.LGSSM
        The dual system (:func:`dual_model`).
    y : ndarray, shape (T + 1, m)
        Its (zero) measurements, the last one missing.
    kalman : kalman.ChainGraph
        The names of the graph's edges and nodes per dual step.
    x : tuple of str
        Edges ``x[0] .. x[T]`` of the dual states ``xd_0 .. xd_T``; ``xd_k`` corresponds to the LQR state
        ``x_{T-k}``.
    filtered : tuple of str
        Edges ``x[k]`` after each measurement update (``k < T``): their forward messages are the filtered
        densities.
    """

    graph: fg.Graph
    problem: LQRProblem
    model: LGSSM
    y: np.ndarray
    kalman: ChainGraph
    x: tuple
    filtered: tuple


def dual_kalman_graph(problem: LQRProblem) -> DualKalmanGraph:
    """Build the dual Kalman filter graph of an LQR problem with kalman's builder (see :func:`dual_model`)."""
    model, y = dual_model(problem)
    kg = build_graph(model, y, name="dual Kalman filter", labels={"C": "C=B'", "A": "A'"})
    return DualKalmanGraph(graph=kg.graph, problem=problem, model=model, y=y, kalman=kg, x=kg.state,
                           filtered=kg.filtered[:-1])


@dataclass(frozen=True, eq=False)
class Correspondence:
    """One row of the correspondence table: a quantity of LQR, where it lives in each graph, its values.

    Attributes
    ----------
    name : str
    lqr : str
        The quantity in the dynamic-programming solution of LQR.
    lqr_graph : str
        Where it appears in the LQR factor graph.
    dual_graph : str
        The corresponding quantity of the dual Kalman filter graph.
    lqr_value, dual_value : ndarray or None
        Their values at the table's step (None where a side has no counterpart).
    """

    name: str
    lqr: str
    lqr_graph: str
    dual_graph: str
    lqr_value: np.ndarray | None = None
    dual_value: np.ndarray | None = None

    @property
    def max_abs_diff(self) -> float | None:
        """Largest absolute difference of the two values (None without both)."""
        if self.lqr_value is None or self.dual_value is None:
            return None
        return float(np.max(np.abs(np.asarray(self.lqr_value) - np.asarray(self.dual_value))))


@dataclass(frozen=True, eq=False)
class Duality:
    """LQR and its dual Kalman filter, both solved on fgraph, in LQR time ``t``.

    Attributes
    ----------
    problem : LQRProblem
    lqr : LQRSolution
        Solved on the LQR graph (:func:`i2c.lqr.solve_lqr`).
    dual : DualKalmanGraph
    dual_filter : kalman.FilterResult
        The Kalman filter of the dual graph (its forward messages), in dual time ``k``.
    P : ndarray, shape (T + 1, n, n)
        Value matrices from the LQR graph's backward messages.
    P_dual : ndarray, shape (T + 1, n, n)
        The dual filter's predicted covariances, ``P_dual[t] = Pi_{T-t}``.
    K : ndarray, shape (T, m, n)
        LQR feedback gains (the conditional ``p(u_t | x_t)``).
    K_dual : ndarray, shape (T, m, n)
        ``-L_{T-1-t}' A_t`` from the dual Kalman gains ``L_k = Pi_k C_k' S_k^-1``.
    S : ndarray, shape (T, m, m)
        ``R_t + B_t' P_{t+1} B_t`` (the inverse of the maximum-entropy control covariance), from the LQR graph's
        conditional ``p(u_t | x_t)``.
    S_dual : ndarray, shape (T, m, m)
        The dual innovation covariances ``C_k Pi_k C_k' + R_t``.
    max_rel_diff_P, max_rel_diff_K, max_rel_diff_S : float
        Largest differences, relative to the largest entry of each quantity.
    """

    problem: LQRProblem
    lqr: LQRSolution = field(repr=False)
    dual: DualKalmanGraph = field(repr=False)
    dual_filter: FilterResult = field(repr=False)
    P: np.ndarray
    P_dual: np.ndarray
    K: np.ndarray
    K_dual: np.ndarray
    S: np.ndarray
    S_dual: np.ndarray
    max_rel_diff_P: float
    max_rel_diff_K: float
    max_rel_diff_S: float


def _rel(a, b) -> float:
    scale = max(float(np.max(np.abs(a))), float(np.max(np.abs(b))), np.finfo(float).tiny)
    return float(np.max(np.abs(a - b)) / scale)


def duality(problem: LQRProblem) -> Duality:
    """Solve an LQR problem and its dual Kalman filter on fgraph and compare the two recursions.

    Parameters
    ----------
    problem : LQRProblem

    Returns
    -------
    Duality
    """
    sol = solve_lqr(problem, layout="graph")  # the unrolled graph: its stack nodes are named per step
    dk = dual_kalman_graph(problem)
    filt = kalman_filter(dk.model, dk.y, chain=dk.kalman)  # the forward messages of the drawn graph
    p = problem
    T = p.horizon
    Pi = filt.predicted_covs  # Pi_0 .. Pi_T
    P_dual = Pi[::-1]
    C = dk.model.C[:T]  # C_k = B_t', t = T - 1 - k
    S = C @ Pi[:T] @ np.swapaxes(C, 1, 2) + dk.model.R[:T]
    L = np.swapaxes(np.linalg.solve(S, C @ Pi[:T]), 1, 2)  # Pi C' S^-1 (S symmetric)
    K_dual = -(np.swapaxes(L, 1, 2) @ p.A[::-1])[::-1]  # -L_k' A_t, put in LQR time
    S_dual = S[::-1]
    cov_u = np.stack([sol.posterior.conditional(s, target="in2", given="in1").cov for s in sol.graph.stack])
    S_lqr = np.stack([np.linalg.solve(c, np.eye(p.m)) / sol.graph.alpha for c in cov_u])
    S_lqr = 0.5 * (S_lqr + np.swapaxes(S_lqr, -1, -2))
    return Duality(problem=p, lqr=sol, dual=dk, dual_filter=filt, P=sol.P, P_dual=_frozen(P_dual), K=sol.K,
                   K_dual=_frozen(K_dual), S=_frozen(S_lqr), S_dual=_frozen(S_dual),
                   max_rel_diff_P=_rel(sol.P, P_dual), max_rel_diff_K=_rel(sol.K, K_dual),
                   max_rel_diff_S=_rel(S_lqr, S_dual))


def correspondence_table(d: Duality, t: int = 0) -> list:
    """The corresponding quantities of LQR, its factor graph and the dual Kalman filter, with values at ``t``.

    Parameters
    ----------
    d : Duality
    t : int
        LQR time step of the values (``0 <= t < T``); the dual step is ``k = T - 1 - t`` (``T - t`` for
        the value matrix).

    Returns
    -------
    list of Correspondence
    """
    p = d.problem
    T = p.horizon
    if not 0 <= t < T:
        raise ParameterError(f"step t must be in [0, {T}), got {t!r}")
    k = T - 1 - t
    names, nodes = d.dual.kalman, d.dual.graph.nodes
    prior = nodes["prior"].message.cov
    meas = nodes[names.measurement[k]]
    At = nodes[names.dynamics[k]].A
    W = nodes[names.noise[k]].message.cov
    V = nodes[names.observation[k]].message.cov
    lg = d.lqr.graph
    alpha = lg.alpha
    Wq = lg.graph.nodes[f"costx{t}"].message.precision / alpha
    Wr = lg.graph.nodes[f"costu{t}"].message.precision / alpha
    Wf = lg.graph.nodes[f"costx{T}"].message.precision / alpha
    AB = lg.graph.nodes[f"AB{t}"].A
    return [
        Correspondence("dynamics", "A_t", "matrix node [A_t B_t] (first n columns)",
                       f"dual transition A'_t at step k = T-1-t = {k} (shown transposed)", AB[:, :p.n], At.T),
        Correspondence("input matrix", "B_t", "matrix node [A_t B_t] (last m columns)",
                       "dual measurement matrix C_k = B_t' (shown transposed)", AB[:, p.n:], meas.C.T),
        Correspondence("state weight", "Q_t", "precision of the state cost observation / alpha",
                       "process noise covariance of w_k", Wq, W),
        Correspondence("input weight", "R_t", "precision of the input cost observation / alpha",
                       "measurement noise covariance of v_k", Wr, V),
        Correspondence("terminal weight", "Qf = P_T", "precision of the terminal cost observation / alpha",
                       "prior covariance of xd_0", Wf, prior),
        Correspondence("value matrix", "P_t", "precision of the backward message on x_t / alpha",
                       f"covariance of the forward message on xp[{T - t}] (predicted density of xd_{T - t})",
                       d.P[t], d.P_dual[t]),
        Correspondence("control precision", "R_t + B_t' P_{t+1} B_t",
                       "precision of p(u_t | x_t) / alpha (inverse maximum-entropy covariance)",
                       "innovation covariance C_k Pi_k C_k' + R", d.S[t], d.S_dual[t]),
        Correspondence("feedback gain", "K_t = -(R + B'PB)^-1 B'P A",
                       "slope of the conditional p(u_t | x_t) at the stack node",
                       "-L_k' A_t with the Kalman gain L_k = Pi_k C_k' S_k^-1", d.K[t], d.K_dual[t]),
        Correspondence("linear term", "p_t", "-(precision-weighted mean of the backward message on x_t) / alpha",
                       "none (the covariance recursion does not see goals or affine terms)", d.lqr.p[t], None),
        Correspondence("time", "t = 0 .. T (backward pass)", "backward messages, x_T to x_0",
                       "forward pass, xd_0 to xd_T: state xd_k is x_{T-k}, step k uses A_t, B_t of t = T-1-k",
                       None, None),
    ]


def _fmt(v) -> str:
    if v is None:
        return "-"
    a = np.atleast_1d(np.asarray(v, float))
    if a.size > 6:
        return f"{a.shape} array, max|.| {np.max(np.abs(a)):.4g}"
    return np.array2string(a, precision=4, suppress_small=False, separator=", ").replace("\n", "")


def format_table(rows, *, values: bool = True) -> str:
    """A plain-text table of :class:`Correspondence` rows (with their numbers and differences)."""
    head = ["quantity", "LQR", "LQR factor graph", "dual Kalman graph"]
    if values:
        head += ["LQR value", "dual value", "max |diff|"]
    lines = []
    for r in rows:
        line = [r.name, r.lqr, r.lqr_graph, r.dual_graph]
        if values:
            diff = r.max_abs_diff
            line += [_fmt(r.lqr_value), _fmt(r.dual_value), "-" if diff is None else f"{diff:.2e}"]
        lines.append(line)
    widths = [max(len(str(x[i])) for x in [head] + lines) for i in range(len(head))]
    out = [" | ".join(h.ljust(w) for h, w in zip(head, widths)), "-+-".join("-" * w for w in widths)]
    out += [" | ".join(str(c).ljust(w) for c, w in zip(line, widths)) for line in lines]
    return "\n".join(out)


def _md(text) -> str:
    """A Markdown table cell: a ``|`` inside it would end the cell."""
    return str(text).replace("|", "\\|")


def table_markdown(d: Duality, steps=None) -> str:
    """The correspondence table (:func:`correspondence_table`) at several steps, as Markdown.

    Parameters
    ----------
    d : Duality
    steps : sequence of int, optional
        LQR time steps (default ``0``, ``T // 2`` and ``T - 1``).

    Returns
    -------
    str
        One section per step: quantity, its LQR symbol, where it sits in each graph, both values and their
        largest difference.
    """
    T = d.problem.horizon
    steps = sorted({0, T // 2, T - 1}) if steps is None else list(steps)
    out = ["# LQR and its dual Kalman filter: the correspondence (Watson et al. 2019, Table 1)", "",
           f"Problem: n = {d.problem.n}, m = {d.problem.m}, T = {T}. Largest relative differences over all steps: "
           f"value matrix {d.max_rel_diff_P:.2e}, gain {d.max_rel_diff_K:.2e}, control precision "
           f"{d.max_rel_diff_S:.2e}.", "",
           "LQR step t pairs with dual step k = T-1-t (its matrices A_t', B_t', Q_t, R_t) and with the dual "
           "state xd_{T-t} (the value matrix P_t is the predicted covariance of xd_{T-t}).", ""]
    for t in steps:
        out += [f"## LQR step t = {t} (dual step k = {T - 1 - t}, dual state xd_{T - t})", "",
                "| quantity | LQR | LQR factor graph | dual Kalman graph | LQR value | dual value | max abs diff |",
                "| --- | --- | --- | --- | --- | --- | --- |"]
        for r in correspondence_table(d, t):
            diff = r.max_abs_diff
            cells = [r.name, r.lqr, r.lqr_graph, r.dual_graph, _fmt(r.lqr_value), _fmt(r.dual_value),
                     "-" if diff is None else f"{diff:.2e}"]
            out.append("| " + " | ".join(_md(c) for c in cells) + " |")
        out.append("")
    return "\n".join(out)


def _cell_lines(v) -> list:
    """A value as lines: one per row of a matrix, so that nothing is cut off."""
    if v is None:
        return ["-"]
    a = np.asarray(v, float)
    if a.ndim < 2 or a.size > 36:
        return [_fmt(v)]
    text = np.array2string(a, precision=4, suppress_small=False, separator=", ")
    return [line.strip() for line in text.splitlines()]


def format_values(rows, width: int = 100) -> str:
    """The values of :class:`Correspondence` rows in at most ``width`` columns: quantity, LQR value, dual
    value, largest difference (the descriptions are in :func:`table_markdown`). A matrix takes one line per
    row; a value wider than its column is cut with an ellipsis."""
    lines = []
    for r in rows:
        if r.lqr_value is None and r.dual_value is None:
            continue
        diff = r.max_abs_diff
        left, right = _cell_lines(r.lqr_value), _cell_lines(r.dual_value)
        for i in range(max(len(left), len(right))):
            first = i == 0
            lines.append([r.name if first else "", left[i] if i < len(left) else "",
                          right[i] if i < len(right) else "",
                          ("-" if diff is None else f"{diff:.1e}") if first else ""])
    room = (width - 3 * 3 - 9 - 18) // 2  # three separators, the difference and the quantity columns
    head = ["quantity", "LQR value", "dual value", "max|diff|"]

    def cut(text, n):
        return text if len(text) <= n else text[:n - 1] + "\u2026"

    lines = [[cut(c[0], 18), cut(c[1], room), cut(c[2], room), c[3]] for c in lines]
    widths = [max(len(x[i]) for x in [head] + lines) for i in range(4)]
    out = [" | ".join(h.ljust(w) for h, w in zip(head, widths)).rstrip(), "-+-".join("-" * w for w in widths)]
    out += [" | ".join(c.ljust(w) for c, w in zip(line, widths)).rstrip() for line in lines]
    return "\n".join(out)
