"""The state-space model as a chain factor graph: one section, built once.

The model is assembled as an :class:`fgraph.Chain` (:func:`build_chain`): a head, ``T - 1`` copies of one
section, and a tail. :func:`build_graph` is the same chain unrolled (:meth:`fgraph.Chain.unroll`) into an
ordinary :class:`fgraph.Graph`, so the two layouts are the same factors by construction.

The section ``t = 0..T-2``, from :mod:`fgraph` nodes (the unrolled names in brackets)::

                  y[t]  (observation node "obs[t]" on the branch edge "y[t]")
                   |
    x[t] --[=|C]-- xf[t] --[A]-- xa[t] --[+]-- x[t+1] --> section t+1
          "meas[t]"          "A[t]"   | "plus[t]"
                                     w[t]  (source "noise[t]": N(B_t u_t + b_t, Q_t))

The head is the prior ``N(m0, P0)``, the source ``"prior"`` on ``x[0]``; the tail is the measurement block
``"meas[T-1]"`` of the last observation (edges ``xf[T-1]``, ``y[T-1]``), with no tail at all when ``y[T-1]``
is fully missing. The measurement block ``=|C`` is the composite ``out = in``, ``branch = C in``; the
observation node on its branch carries the value ``y[t] - D_t u_t - d_t`` and the noise ``R_t``. Parameters
that change along time are :func:`fgraph.per_step` arrays, so the section is built once whatever ``T`` is.
A single step (``T = 1``) has no section: :func:`build_graph` then joins the head and the tail, built by the
same functions.

Missing observations
    When some entry of ``y`` is missing, the observation is written in canonical form with the precision
    ``P_o' R_oo^-1 P_o`` (zero on the missing rows; all zero for a fully missing step), which is the same
    factor as dropping the missing rows. A fully missing last step has no measurement block (then the
    filtered edge of step ``T - 1`` is ``x[T-1]`` itself).

Messages
    The forward message on ``x[t]`` is the one-step prediction ``p(x[t] | y[0:t-1])`` (the prior at
    ``t = 0``), the forward message on ``xf[t]`` the filtered density ``p(x[t] | y[0:t])``, the marginal
    of ``x[t]`` the smoothed density.

Examples
--------
>>> import numpy as np
>>> from kalman import LGSSM, build_chain, build_graph
>>> model = LGSSM(A=0.9, C=1.0, Q=1.0, R=0.5, m0=[0.0], P0=1.0)
>>> y = [[0.3], [np.nan], [1.2]]
>>> build_chain(model, y).chain
<Chain 'kalman': 2 sections of 5 nodes>
>>> graph = build_graph(model, y)
>>> graph.state, graph.filtered
(('x[0]', 'x[1]', 'x[2]'), ('xf[0]', 'xf[1]', 'xf[2]'))
>>> graph.measurement
('meas[0]', 'meas[1]', 'meas[2]')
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
        ``T - 1`` sections on the carry edges ``("x", "x_next")``; head: the prior, tail: the last
        measurement (None when ``y[T-1]`` is fully missing).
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
        The unrolled chain (:meth:`fgraph.Chain.unroll` of :attr:`KalmanChain.chain`; for ``T = 1`` the
        prior and the measurement of ``y[0]``).
    model : LGSSM
        The model it was built from.
    T, n, m : int
        Horizon, state and observation dimensions.
    batch_shape : tuple of int
        Leading batch dimensions of the data (``()`` for one sequence).
    state : tuple of str, length T
        Edge ``x[t]``: forward message = one-step prediction, marginal = smoothed density.
    filtered : tuple of str, length T
        Edge ``xf[t]`` whose forward message is the filtered density of ``x[t]`` (``x[T-1]`` when the last
        step is fully missing).
    measurement : tuple of (str or None), length T
        Measurement-block node ``meas[t]`` (None for a fully missing last step).
    observation : tuple of (str or None), length T
        Observation node ``obs[t]`` on the measurement branch ``y[t]``.
    dynamics : tuple of str, length T-1
        Matrix node ``A[t]``: ``xa[t] = A_t xf[t]``.
    transition : tuple of str, length T-1
        Addition node ``plus[t]``: ``x[t+1] = xa[t] + w[t]`` (interfaces ``out``, ``in1`` = ``xa[t]``,
        ``in2`` = ``w[t]``).
    noise : tuple of str, length T-1
        Source node ``noise[t]`` of ``w[t] ~ N(B_t u_t + b_t, Q_t)``.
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
    measurement: tuple
    observation: tuple
    dynamics: tuple
    transition: tuple
    noise: tuple
    observed: np.ndarray

    def forward_messages(self) -> list:
        """Keys of the forward messages on state and filtered edges."""
        g = self.graph
        keys, seen = [], set()
        for t in range(self.T):
            for e in (self.state[t], self.filtered[t]):
                end = g.edges[e].tail_end()
                if end not in seen:
                    seen.add(end)
                    keys.append(end)
        return keys

    def section(self, t: int) -> list:
        """Names of the nodes of step ``t`` (the prior with step 0)."""
        names = [self.measurement[t], self.observation[t]]
        if t < self.T - 1:
            names += [self.dynamics[t], self.noise[t], self.transition[t]]
        if t == 0:
            names = ["prior"] + names
        return [v for v in names if v is not None]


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
                f"{what}: the observed block of R is singular; with missing entries it must be definite"
            ) from None
        Linv = np.linalg.solve(L, np.eye(idx.size))
        sel = np.flatnonzero(np.ravel(inverse) == k)
        flat_W[np.ix_(sel, idx, idx)] = Linv.T @ Linv
    return W


def _measure(g: fg.Graph, model: LGSSM, data: _Data, steps: slice | int, in_: str, suffix: str,
             label: str = "C") -> None:
    """The measurement block of ``y`` at ``steps`` on the edge ``in_``: ``"meas" + suffix`` onto
    ``"xf" + suffix``, its observation ``"obs" + suffix`` on the branch ``"y" + suffix``.

    A slice of steps makes the parameters :func:`fgraph.per_step` (the section), an int one step (the tail).
    """
    per = isinstance(steps, slice)
    wrap = fg.per_step if per else (lambda a: a)

    def param(name):
        v = getattr(model, name)
        return wrap(np.asarray(v)[steps]) if name in model.per_step else v

    value, mask = data.value[steps], data.mask[steps]
    xf, yb = f"xf{suffix}", f"y{suffix}"
    g.measurement(param("C"), xf, in_, yb, name=f"meas{suffix}", label=label)
    if mask.all():
        g.observe(yb, wrap(value), param("R"), name=f"obs{suffix}")
        return
    R = np.asarray(model.R)
    if per:
        first = steps.start or 0
        W = np.stack([_precision_embedding(R[first + k] if "R" in model.per_step else R, mask[k],
                                           f"step {first + k}") for k in range(value.shape[0])])
    else:
        W = _precision_embedding(R[steps] if "R" in model.per_step else R, mask, f"step {steps}")
    g.observe(yb, wrap(np.where(mask, value, 0.0)), precision=wrap(W), name=f"obs{suffix}")


def _section(model: LGSSM, data: _Data, name: str, labels: dict) -> fg.Graph:
    """The section of steps ``0..T-2``: measurement, transition matrix, noise, sum."""
    T, n = data.T, model.n
    steps = slice(0, T - 1)
    cin, cout = CARRY

    def param(p):
        v = getattr(model, p)
        return fg.per_step(np.asarray(v)[steps]) if p in model.per_step else v

    sec = fg.Graph(f"{name} section")
    _measure(sec, model, data, steps, cin, "", labels["C"])
    sec.matmul(param("A"), "xa", "xf", name="A", label=labels["A"])
    mean = np.zeros(n) if data.c is None else fg.per_step(data.c)
    sec.source("w", mean, param("Q"), name="noise")
    sec.addition(cout, "xa", "w", name="plus")
    return sec


def _prior(g: fg.Graph, model: LGSSM, edge: str) -> None:
    g.source(edge, model.m0, model.P0, name="prior")


def _labels(labels) -> dict:
    out = {"C": "C", "A": "A"}
    for key, text in (labels or {}).items():
        if key not in out:
            raise fg.ParameterError(f"labels: the drawn matrices are 'A' and 'C', got {key!r}")
        out[key] = str(text)
    return out


def _chain(model: LGSSM, data: _Data, name: str, labels: dict) -> KalmanChain:
    T = data.T
    cin, cout = CARRY
    head = fg.Graph(f"{name} prior")
    _prior(head, model, cin)
    tail = None
    if data.mask[T - 1].any():
        tail = fg.Graph(f"{name} last measurement")
        _measure(tail, model, data, T - 1, cout, f"[{T - 1}]", labels["C"])  # unrolled: meas[T-1], xf[T-1]
    chain = fg.Chain(_section(model, data, name, labels), T - 1, carry=CARRY, head=head, tail=tail, name=name)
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
    NumericalError
        When the observed block of ``R_t`` is singular at a step with missing entries.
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
    DimensionError, ParameterError, NumericalError
        As :func:`build_chain`.
    """
    data, labels = _prepare(model, y, u), _labels(labels)
    T = data.T
    last = bool(data.mask[T - 1].any())
    if T >= 2:
        g = _chain(model, data, name, labels).chain.unroll()
    else:  # no section: the head and the tail on one edge
        g = fg.Graph(name)
        _prior(g, model, "x[0]")
        if last:
            _measure(g, model, data, 0, "x[0]", "[0]", labels["C"])
    meas = [f"meas[{t}]" for t in range(T - 1)] + [f"meas[{T - 1}]" if last else None]
    return ChainGraph(
        graph=g,
        model=model,
        T=T,
        n=model.n,
        m=model.m,
        batch_shape=data.batch,
        state=tuple(f"x[{t}]" for t in range(T)),
        filtered=tuple(f"xf[{t}]" for t in range(T - 1)) + (f"xf[{T - 1}]" if last else f"x[{T - 1}]",),
        measurement=tuple(meas),
        observation=tuple(None if v is None else "obs" + v[4:] for v in meas),
        dynamics=tuple(f"A[{t}]" for t in range(T - 1)),
        transition=tuple(f"plus[{t}]" for t in range(T - 1)),
        noise=tuple(f"noise[{t}]" for t in range(T - 1)),
        observed=data.observed,
    )
