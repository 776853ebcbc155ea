"""The state-space model as a chain factor graph: one section, built once.

The model is assembled as an :class:`fgraph.Chain` (:func:`build_chain`): a head and ``T - 1`` copies of
one section. :func:`build_graph` is the same chain unrolled (:meth:`fgraph.Chain.unroll`) into an ordinary
:class:`fgraph.Graph`, so the two layouts are the same factors by construction.

The head is the prior ``N(m0, P0)`` (the source ``"prior"`` on ``xp[0]``) and the measurement of
``y[0]``; the section ``t = 1..T-1`` is the transition into step ``t`` and the measurement of ``y[t]``
(the unrolled names in brackets)::

                                                       y[t]  (observation "obs[t]" on the branch "y[t]")
                                                        |
    x[t-1] --[A]-- xa[t] --[+]-- xp[t] --[=|C]-- x[t] --> section t+1
          "A[t]"     "plus[t]" |         "meas[t]"
                              w[t]  (source "noise[t]": N(B u[t-1] + b, Q) of step t-1)

Section ``t`` holds the model's transition parameters of step ``t - 1`` (``A[t-1]``, ``Q[t-1]``, the
offset ``B u[t-1] + b``: ``x[t] = A x[t-1] + ...``) and the observation parameters of step ``t``. Each
element of the engine's scans is then the update of a prediction by one observation (the grouping of
Särkkä and García-Fernández's parallel Kalman filter), the forward messages on the carry edges are the
filtered densities, and an observation's information enters through ``C Q C' + R`` rather than as a
precision ``C' R^-1 C`` of its own, which keeps near-singular observation noise accurate. The measurement
block ``=|C`` is the composite ``out = in``, ``branch = C in``; the observation node on its branch
carries the value ``y[t] - D_t u_t - d_t`` and the noise ``R_t``. Parameters that change along time are
:func:`fgraph.per_step` arrays, so the section is built once whatever ``T`` is. A single step (``T = 1``)
has no section: :func:`build_graph` then builds the head alone.

Missing observations
    When some entry of ``y`` is missing, the observation is written in canonical form with the precision
    ``P_o' R_oo^-1 P_o`` (zero on the missing rows; all zero for a fully missing step), which is the same
    factor as dropping the missing rows.

Messages
    The forward message on ``xp[t]`` is the one-step prediction ``p(x[t] | y[0:t-1])`` (the prior at
    ``t = 0``), the forward message on ``x[t]`` the filtered density ``p(x[t] | y[0:t])``, the marginal
    of ``x[t]`` (and of ``xp[t]``, the same variable) the smoothed density.

Examples
--------
>>> import numpy as np
>>> from kalman import LGSSM, build_chain, build_graph
>>> model = LGSSM(A=0.9, C=1.0, Q=1.0, R=0.5, m0=[0.0], P0=1.0)
>>> y = [[0.3], [np.nan], [1.2]]
>>> build_chain(model, y).chain
<Chain 'kalman': 2 sections of 5 nodes>
>>> graph = build_graph(model, y)
>>> graph.state, graph.predicted
(('x[0]', 'x[1]', 'x[2]'), ('xp[0]', 'xp[1]', 'xp[2]'))
>>> graph.measurement, graph.dynamics
(('meas[0]', 'meas[1]', 'meas[2]'), ('A[1]', 'A[2]'))
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import fgraph as fg

from kalman.model import LGSSM, check_inputs, check_observations

__all__ = ["ChainGraph", "KalmanChain", "build_chain", "build_graph"]

#: Names of the section's carry-in and carry-out edges (the unrolled carry edges are ``x[0..T-1]``).
CARRY = ("x", "x_next")


@dataclass(frozen=True, eq=False)
class KalmanChain:
    """The model as a :class:`fgraph.Chain`: one section repeated, not unrolled (see the module docstring).

    Attributes
    ----------
    chain : fgraph.Chain
        ``T - 1`` sections on the carry edges ``("x", "x_next")``; head: the prior and the measurement of
        ``y[0]``; no tail.
    model : LGSSM
    T, n, m : int
        Horizon, state and observation dimensions.
    batch_shape : tuple of int
        Leading batch dimensions of the data (``()`` for one sequence).
    observed : ndarray of bool, shape (..., T, m)
        Which entries of ``y`` were observed.
    """

    chain: fg.Chain
    model: LGSSM
    T: int
    n: int
    m: int
    batch_shape: tuple
    observed: np.ndarray


@dataclass(frozen=True, eq=False)
class ChainGraph:
    """The model's chain unrolled into one graph, with the names to read it.

    Attributes
    ----------
    graph : fgraph.Graph
        The unrolled chain (:meth:`fgraph.Chain.unroll` of :attr:`KalmanChain.chain`, sections numbered
        from 1; for ``T = 1`` the head alone).
    model : LGSSM
        The model it was built from.
    T, n, m : int
        Horizon, state and observation dimensions.
    batch_shape : tuple of int
        Leading batch dimensions of the data (``()`` for one sequence).
    state : tuple of str, length T
        Edge ``x[t]``: forward message = filtered density, marginal = smoothed density.
    filtered : tuple of str, length T
        The edges whose forward message is the filtered density of ``x[t]``: ``state`` itself.
    predicted : tuple of str, length T
        Edge ``xp[t]``: forward message = one-step prediction ``p(x[t] | y[0:t-1])`` (the prior at
        ``t = 0``).
    measurement : tuple of str, length T
        Measurement-block node ``meas[t]`` from ``xp[t]`` onto ``x[t]``.
    observation : tuple of str, length T
        Observation node ``obs[t]`` on the measurement branch ``y[t]``.
    dynamics : tuple of str, length T-1
        Matrix node ``A[t+1]``: ``xa[t+1] = A_t x[t]``.
    transition : tuple of str, length T-1
        Addition node ``plus[t+1]``: ``xp[t+1] = xa[t+1] + w[t+1]`` (interfaces ``out``, ``in1`` =
        ``xa[t+1]``, ``in2`` = ``w[t+1]``).
    noise : tuple of str, length T-1
        Source node ``noise[t+1]`` of ``w[t+1] ~ N(B_t u_t + b_t, Q_t)``.
    observed : ndarray of bool, shape (..., T, m)
        Which entries of ``y`` were observed.
    """

    graph: fg.Graph
    model: LGSSM
    T: int
    n: int
    m: int
    batch_shape: tuple
    state: tuple
    filtered: tuple
    predicted: tuple
    measurement: tuple
    observation: tuple
    dynamics: tuple
    transition: tuple
    noise: tuple
    observed: np.ndarray

    def forward_messages(self) -> list:
        """Keys of the forward messages on the predicted and state edges."""
        g = self.graph
        return [g.edges[e].tail_end() for t in range(self.T) for e in (self.predicted[t], self.state[t])]

    def section(self, t: int) -> list:
        """Names of the nodes of step ``t``: its transition (from step ``t - 1``; the prior at ``t = 0``)
        and its measurement."""
        names = ["prior"] if t == 0 else [self.dynamics[t - 1], self.noise[t - 1], self.transition[t - 1]]
        return names + [self.measurement[t], self.observation[t]]


@dataclass(frozen=True)
class _Data:
    """Checked data, steps first: ``value = y - D u - d`` and ``mask`` of shape ``(T, ..., m)``, the
    transition offsets ``c = B u + b`` of shape ``(T-1, ..., n)`` (None without inputs or ``b``)."""

    T: int
    batch: tuple
    value: np.ndarray
    mask: np.ndarray
    c: np.ndarray | None
    observed: np.ndarray


def _prepare(model: LGSSM, y, u, min_steps: int = 1) -> _Data:
    if not isinstance(model, LGSSM):
        raise fg.ParameterError(f"expected an LGSSM model first, got {type(model).__name__}")
    y = check_observations(model, y)
    T = y.shape[-2]
    if T < min_steps:
        raise fg.DimensionError("a chain needs T >= 2 observations; use build_graph for a single step")
    u = check_inputs(model, u, T)
    batch = tuple(np.broadcast_shapes(y.shape[:-2], () if u is None else u.shape[:-2]))
    y = np.broadcast_to(y, batch + y.shape[-2:])
    c, e = model.offsets(T, u)
    nb = len(batch)

    def steps_first(a):  # (..., T, k) -> (T, ..., k)
        return np.moveaxis(np.broadcast_to(a, batch + a.shape[-2:]), nb, 0)

    observed = ~np.isnan(y)
    has_c = u is not None or model.b is not None
    return _Data(T=T, batch=batch, value=steps_first(y - e), mask=steps_first(observed),
                 c=steps_first(c) if has_c else None, observed=observed)


def _precision_embedding(R: np.ndarray, mask: np.ndarray, what: str) -> np.ndarray:
    """Precision ``P_o' R_oo^-1 P_o`` of the observed rows, for every element of ``mask`` (shape (..., m))."""
    m = R.shape[-1]
    W = np.zeros(mask.shape + (m,))
    flat_mask = mask.reshape(-1, m)
    flat_W = W.reshape(-1, m, m)
    patterns, inverse = np.unique(flat_mask, axis=0, return_inverse=True)
    for k, pat in enumerate(patterns):
        idx = np.flatnonzero(pat)
        if idx.size == 0:
            continue
        try:
            L = np.linalg.cholesky(R[np.ix_(idx, idx)])
        except np.linalg.LinAlgError:
            raise fg.NumericalError(
                f"{what}: the observed block of R is singular, which a precision cannot hold"
            ) from None
        Linv = np.linalg.solve(L, np.eye(idx.size))
        sel = np.flatnonzero(np.ravel(inverse) == k)
        flat_W[np.ix_(sel, idx, idx)] = Linv.T @ Linv
    return W


def _measure(g: fg.Graph, model: LGSSM, data: _Data, steps: slice | int, in_: str, out: str, suffix: str,
             label: str = "C") -> None:
    """The measurement block of ``y`` at ``steps`` from the edge ``in_`` onto ``out``: ``"meas" + suffix``,
    its observation ``"obs" + suffix`` on the branch ``"y" + suffix``.

    A slice of steps makes the parameters :func:`fgraph.per_step` (the section), an int one step (the head).
    """
    per = isinstance(steps, slice)
    wrap = fg.per_step if per else (lambda a: a)

    def param(name):
        v = getattr(model, name)
        return wrap(np.asarray(v)[steps]) if name in model.per_step else v

    value, mask = data.value[steps], data.mask[steps]
    yb = f"y{suffix}"
    if mask.all():
        g.measurement(param("C"), out, in_, yb, name=f"meas{suffix}", label=label)
        g.observe(yb, wrap(value), param("R"), name=f"obs{suffix}")
        return
    R = np.asarray(model.R)
    try:
        if per:
            first = steps.start or 0
            W = np.stack([_precision_embedding(R[first + k] if "R" in model.per_step else R, mask[k],
                                               f"step {first + k}") for k in range(value.shape[0])])
        else:
            W = _precision_embedding(R[steps] if "R" in model.per_step else R, mask, f"step {steps}")
    except fg.NumericalError:  # an observed block without noise, which no precision holds
        Cb, Rb = _blanked(_at(model, "C", steps, mask.ndim), _at(model, "R", steps, mask.ndim), mask)
        g.measurement(wrap(Cb), out, in_, yb, name=f"meas{suffix}", label=label)
        g.observe(yb, wrap(np.where(mask, value, 0.0)), wrap(Rb), name=f"obs{suffix}")
        return
    g.measurement(param("C"), out, in_, yb, name=f"meas{suffix}", label=label)
    g.observe(yb, wrap(np.where(mask, value, 0.0)), precision=wrap(W), name=f"obs{suffix}")


def _at(model: LGSSM, name: str, steps: slice | int, ndim: int) -> np.ndarray:
    """Model matrix ``name`` at ``steps`` with the batch axes of a mask of ``ndim`` axes (steps first)."""
    M = np.asarray(getattr(model, name), float)
    if name not in model.per_step:
        return M
    M = M[steps]
    if isinstance(steps, slice):  # (k, ..., rows, cols): the batch axes between the steps and the matrix
        return M.reshape(M.shape[:1] + (1,) * (ndim - 2) + M.shape[1:])
    return M


def _blanked(C: np.ndarray, R: np.ndarray, mask: np.ndarray) -> tuple:
    """``C`` and ``R`` with the entries that ``mask`` (shape (..., m)) marks missing taken out: their rows of
    ``C`` and rows and columns of ``R`` zero and ``1 / (2 pi)`` on the diagonal of ``R`` in their place, so
    that a missing entry observed as 0 is the factor ``N(0; 0, 1 / (2 pi)) = 1``: exact, and in moment
    form, for an observed block of ``R`` that is singular. Shapes ``(..., m, n)`` and ``(..., m, m)``."""
    m = mask.shape[-1]
    both = mask[..., :, None] & mask[..., None, :]
    Rb = np.where(both, R, 0.0) + np.eye(m) * ((~mask)[..., None, :] / (2.0 * np.pi))
    return np.where(mask[..., None], C, 0.0), Rb


def _section(model: LGSSM, data: _Data, name: str, labels: dict) -> fg.Graph:
    """The section of steps ``1..T-1``: the transition from the step before (its matrix, noise and sum)
    and the measurement."""
    T, n = data.T, model.n
    moves = slice(0, T - 1)  # the transition parameters of steps 0..T-2
    cin, cout = CARRY

    def param(p):
        v = getattr(model, p)
        return fg.per_step(np.asarray(v)[moves]) if p in model.per_step else v

    sec = fg.Graph(f"{name} section")
    sec.matmul(param("A"), "xa", cin, name="A", label=labels["A"])
    mean = np.zeros(n) if data.c is None else fg.per_step(data.c)
    sec.source("w", mean, param("Q"), name="noise")
    sec.addition("xp", "xa", "w", name="plus")
    _measure(sec, model, data, slice(1, T), "xp", cout, "", labels["C"])
    return sec


def _head(g: fg.Graph, model: LGSSM, data: _Data, edge: str, labels: dict) -> None:
    """The prior on ``xp[0]`` and the measurement of ``y[0]`` onto ``edge``."""
    g.source("xp[0]", model.m0, model.P0, name="prior")
    _measure(g, model, data, 0, "xp[0]", edge, "[0]", labels["C"])


def _labels(labels) -> dict:
    out = {"C": "C", "A": "A"}
    for key, text in (labels or {}).items():
        if key not in out:
            raise fg.ParameterError(f"labels: the drawn matrices are 'A' and 'C', got {key!r}")
        out[key] = str(text)
    return out


def _chain(model: LGSSM, data: _Data, name: str, labels: dict) -> KalmanChain:
    T = data.T
    head = fg.Graph(f"{name} prior")
    _head(head, model, data, CARRY[0], labels)
    chain = fg.Chain(_section(model, data, name, labels), T - 1, carry=CARRY, head=head, name=name)
    return KalmanChain(chain=chain, model=model, T=T, n=model.n, m=model.m, batch_shape=data.batch,
                       observed=data.observed)


def build_chain(model: LGSSM, y, u=None, *, name: str = "kalman", labels: dict | None = None) -> KalmanChain:
    """Assemble the model and observations as a chain of sections (see the module docstring).

    Parameters
    ----------
    model : LGSSM
    y : array_like, shape (..., T, m)
        Observations (NaN: missing), ``T >= 2``; leading dimensions are a batch of sequences.
    u : array_like, shape (..., T, p), optional
        Known inputs.
    name : str
        Name of the chain.
    labels : dict, optional
        Labels of the matrices ``"A"`` and ``"C"`` in drawings (default: their names).

    Returns
    -------
    KalmanChain

    Raises
    ------
    DimensionError, ParameterError
        For data that do not fit the model (see :func:`kalman.model.check_observations`), or ``T < 2``.

    Notes
    -----
    Missing entries are taken out of the observation by the precision of the observed block of ``R_t``;
    where that block is singular (sensors without noise), by zero rows of ``C_t`` and a unit factor in
    moment form instead.
    """
    return _chain(model, _prepare(model, y, u, min_steps=2), name, _labels(labels))


def build_graph(model: LGSSM, y, u=None, *, name: str = "kalman", labels: dict | None = None) -> ChainGraph:
    """The chain of :func:`build_chain` unrolled into one graph, with the names of its edges and nodes.

    Parameters
    ----------
    model : LGSSM
    y : array_like, shape (..., T, m)
        Observations; NaN marks missing entries; ``T >= 1``. Leading dimensions are a batch of sequences.
    u : array_like, shape (..., T, p), optional
        Known inputs.
    name : str
        Name of the graph.
    labels : dict, optional
        Labels of the matrices ``"A"`` and ``"C"`` in drawings (default: their names).

    Returns
    -------
    ChainGraph

    Raises
    ------
    DimensionError, ParameterError
        As :func:`build_chain`.
    """
    data, labels = _prepare(model, y, u), _labels(labels)
    T = data.T
    if T >= 2:
        g = _chain(model, data, name, labels).chain.unroll(first=1)
    else:  # no section: the head alone
        g = fg.Graph(name)
        _head(g, model, data, "x[0]", labels)
    return ChainGraph(
        graph=g,
        model=model,
        T=T,
        n=model.n,
        m=model.m,
        batch_shape=data.batch,
        state=tuple(f"x[{t}]" for t in range(T)),
        filtered=tuple(f"x[{t}]" for t in range(T)),
        predicted=tuple(f"xp[{t}]" for t in range(T)),
        measurement=tuple(f"meas[{t}]" for t in range(T)),
        observation=tuple(f"obs[{t}]" for t in range(T)),
        dynamics=tuple(f"A[{t}]" for t in range(1, T)),
        transition=tuple(f"plus[{t}]" for t in range(1, T)),
        noise=tuple(f"noise[{t}]" for t in range(1, T)),
        observed=data.observed,
    )
