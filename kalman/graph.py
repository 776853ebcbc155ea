"""The state-space model as a chain factor graph.

A Forney-style factor graph of ``T`` sections.

Section ``t`` of the chain, built from :mod:`fgraph` nodes::

            y[t] (observation node "obs{t}" on the branch edge "y{t}")
             |
    x{t} --[=|C]-- xf{t} --[A]-- xa{t} --[+]-- x{t+1} --> section t+1
          "meas{t}"          "A{t}"    | "plus{t}"
                                      w{t}  (source "noise{t}": N(B_t u_t + b_t, Q_t))

The prior ``N(m0, P0)`` is the source ``"prior"`` on ``x0``. The measurement block ``=|C`` is the composite
``out = in``, ``branch = C in``; the observation node on its branch carries the value
``y[t] - D_t u_t - d_t`` and the noise ``R_t``. The last section ends in the open half edge ``xf{T-1}``.

Missing observations
    Rows of ``y[t]`` that are NaN are dropped: the measurement uses the observed rows of ``C_t`` and the
    observed block of ``R_t``; a fully missing ``y[t]`` gets no measurement block at all (then the
    filtered edge of section ``t`` is ``x{t}`` itself). In a batch of sequences whose missing entries
    differ at a step, the observation is written in canonical form with the precision
    ``P_o' R_oo^-1 P_o`` (zero on the missing rows), which is the same factor.

Messages
    The forward message on ``x{t}`` is the one-step prediction ``p(x[t] | y[0:t-1])`` (the prior at
    ``t = 0``), the forward message on ``xf{t}`` the filtered density ``p(x[t] | y[0:t])``, the marginal
    of ``x{t}`` the smoothed density. :func:`build_graph` is the one place the chain is assembled, so that
    a faster construction can replace it behind the same :class:`ChainGraph` record.

Examples
--------
>>> import numpy as np
>>> from kalman import LGSSM, build_graph
>>> model = LGSSM(A=0.9, C=1.0, Q=1.0, R=0.5, m0=[0.0], P0=1.0)
>>> chain = build_graph(model, [[0.3], [np.nan], [1.2]])
>>> chain.state, chain.filtered
(('x0', 'x1', 'x2'), ('xf0', 'x1', 'xf2'))
>>> chain.measurement
('meas0', None, 'meas2')
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import fgraph as fg

from kalman.model import LGSSM, check_inputs, check_observations

__all__ = ["ChainGraph", "KalmanChain", "build_graph", "build_chain"]


@dataclass(frozen=True, eq=False)
class ChainGraph:
    """A model assembled as a chain graph, with names to read it.

    Attributes
    ----------
    graph : fgraph.Graph
        The chain of ``T`` sections.
    model : LGSSM
        The model it was built from.
    T, n, m : int
        Horizon, state and observation dimensions.
    batch_shape : tuple of int
        Leading batch dimensions of the data (``()`` for one sequence).
    state : tuple of str, length T
        Edge ``x[t]``: forward message = one-step prediction, marginal = smoothed density.
    filtered : tuple of str, length T
        Edge whose forward message is the filtered density of ``x[t]`` (``state[t]`` where ``y[t]`` is
        fully missing).
    measurement : tuple of (str or None), length T
        Measurement-block node of step ``t`` (None where ``y[t]`` is fully missing).
    observation : tuple of (str or None), length T
        Observation node on the measurement branch.
    dynamics : tuple of str, length T-1
        Matrix node ``xa[t] = A_t xf[t]``.
    transition : tuple of str, length T-1
        Addition node ``x[t+1] = xa[t] + w[t]`` (interfaces ``out``, ``in1`` = ``xa[t]``, ``in2`` = ``w[t]``).
    noise : tuple of str, length T-1
        Source node of ``w[t] ~ N(B_t u_t + b_t, Q_t)``.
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
        """Names of the nodes of section ``t``."""
        names = [self.measurement[t], self.observation[t]]
        if t < self.T - 1:
            names += [self.dynamics[t], self.noise[t], self.transition[t]]
        if t == 0:
            names = ["prior"] + names
        return [v for v in names if v is not None]


def _precision_embedding(R: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Precision ``P_o' R_oo^-1 P_o`` of the observed rows per element."""
    m = R.shape[-1]
    W = np.zeros(mask.shape + (m,))
    flat_mask = mask.reshape(-1, m)
    flat_W = W.reshape(-1, m, m)
    patterns, inverse = np.unique(flat_mask, axis=0, return_inverse=True)
    for k, pat in enumerate(patterns):
        idx = np.flatnonzero(pat)
        if idx.size == 0:
            continue
        Roo = R[np.ix_(idx, idx)]
        L = np.linalg.cholesky(Roo)
        Linv = np.linalg.solve(L, np.eye(idx.size))
        block = Linv.T @ Linv
        sel = np.flatnonzero(np.ravel(inverse) == k)
        flat_W[np.ix_(sel, idx, idx)] = block
    return W


def _prepare(model: LGSSM, y, u, min_steps: int = 1):
    """The checked data of a model: ``(y, u, T, batch, c, e, observed)`` with ``y`` and the offsets ``c, e``
    (of the dynamics and the observations) broadcast to the batch of sequences."""
    y = check_observations(model, y)
    T = y.shape[-2]
    if T < min_steps:
        raise fg.DimensionError("a chain needs T >= 2 observations; use build_graph for a single step")
    u = check_inputs(model, u, T)
    batch = np.broadcast_shapes(y.shape[:-2], () if u is None else u.shape[:-2])
    y = np.broadcast_to(y, batch + y.shape[-2:])
    c, e = model.offsets(T, u)
    c = np.broadcast_to(c, batch + c.shape[-2:])
    e = np.broadcast_to(e, batch + e.shape[-2:])
    return y, u, T, batch, c, e, ~np.isnan(y)


def build_graph(model: LGSSM, y, u=None, *, name: str = "kalman") -> ChainGraph:
    """Assemble the model and observations as a chain factor graph.

    Parameters
    ----------
    model : LGSSM
    y : array_like, shape (..., T, m)
        Observations; NaN marks missing entries. Leading dimensions are a batch of sequences.
    u : array_like, shape (..., T, p), optional
        Known inputs.
    name : str
        Name of the graph.

    Returns
    -------
    ChainGraph

    Raises
    ------
    DimensionError, ParameterError
        For data that do not fit the model (see :func:`kalman.model.check_observations`).
    NumericalError
        When the observed block of a singular ``R_t`` cannot be inverted in a batch with differing
        missing entries (give such data one sequence at a time).
    """
    y, u, T, batch, c, e, observed = _prepare(model, y, u)
    n, m = model.n, model.m
    g = fg.Graph(name)
    g.source("x0", model.m0, model.P0, name="prior")
    state, filtered, meas, obs, dyn, trans, noise = [], [], [], [], [], [], []
    zero_mean = np.zeros(n)
    for t in range(T):
        x = f"x{t}"
        state.append(x)
        mask = observed[..., t, :]
        C, R = model.param("C", t), model.param("R", t)
        value = y[..., t, :] - e[..., t, :]
        if not mask.any():
            xf = x
            meas.append(None)
            obs.append(None)
        else:
            xf = f"xf{t}"
            first = mask.reshape(-1, m)[0]
            uniform = bool(np.all(mask == first))
            if uniform and first.all():
                g.measurement(C, out=xf, in_=x, branch=f"y{t}", name=f"meas{t}", label="C")
                g.observe(f"y{t}", value, R, name=f"obs{t}")
            elif uniform:
                idx = np.flatnonzero(first)
                g.measurement(C[idx], out=xf, in_=x, branch=f"y{t}", name=f"meas{t}", label="C")
                g.observe(f"y{t}", value[..., idx], R[np.ix_(idx, idx)], name=f"obs{t}")
            else:
                try:
                    W = _precision_embedding(R, mask)
                except np.linalg.LinAlgError:
                    raise fg.NumericalError(
                        f"step {t}: the observed block of R[{t}] is singular; with a batch whose missing "
                        f"entries differ it must be definite (give the sequences one at a time)"
                    ) from None
                g.measurement(C, out=xf, in_=x, branch=f"y{t}", name=f"meas{t}", label="C")
                g.observe(f"y{t}", np.where(mask, value, 0.0), precision=W, name=f"obs{t}")
            meas.append(f"meas{t}")
            obs.append(f"obs{t}")
        filtered.append(xf)
        if t < T - 1:
            xa, w = f"xa{t}", f"w{t}"
            g.matmul(model.param("A", t), out=xa, in_=xf, name=f"A{t}", label="A")
            mean = c[..., t, :] if (u is not None or model.b is not None) else zero_mean
            g.source(w, mean, model.param("Q", t), name=f"noise{t}")
            g.addition(f"x{t + 1}", xa, w, name=f"plus{t}")
            dyn.append(f"A{t}")
            noise.append(f"noise{t}")
            trans.append(f"plus{t}")
    return ChainGraph(
        graph=g,
        model=model,
        T=T,
        n=n,
        m=m,
        batch_shape=tuple(batch),
        state=tuple(state),
        filtered=tuple(filtered),
        measurement=tuple(meas),
        observation=tuple(obs),
        dynamics=tuple(dyn),
        transition=tuple(trans),
        noise=tuple(noise),
        observed=observed,
    )


@dataclass(frozen=True, eq=False)
class KalmanChain:
    """The model as a :class:`fgraph.Chain`: one section repeated, not unrolled.

    Section ``t`` (``t = 0..T-2``) is the measurement block of ``y[t]`` on the carry edge ``x`` (its
    observation written in canonical form when entries are missing: zero precision on missing rows, the
    same factor as dropping them), the transition matrix ``A_t`` and the sum with the noise
    ``N(B_t u_t + b_t, Q_t)`` onto ``x_next``; the head is the prior on ``x[0]``, the tail the measurement
    of ``y[T-1]``. Per-step parameters are :func:`fgraph.per_step` arrays, so building costs one section
    whatever ``T`` is, and :func:`fgraph.run` runs it by parallel scans over time.

    Attributes
    ----------
    chain : fgraph.Chain
    model : LGSSM
    T, n, m : int
    batch_shape : tuple of int
    observed : ndarray of bool, shape (..., T, m)
    """

    chain: fg.Chain
    model: LGSSM
    T: int
    n: int
    m: int
    batch_shape: tuple
    observed: np.ndarray


def _observation(g, edge, value, mask, R, per_step_R: bool, *, name):
    """Observe ``edge`` per step (leading axis of ``value``) with the rows where ``mask`` holds."""
    if mask.all():
        g.observe(edge, fg.per_step(value), fg.per_step(R) if per_step_R else R, name=name)
        return
    W = np.stack([_precision_embedding(np.asarray(R[k] if per_step_R else R), mask[k])
                  for k in range(value.shape[0])])
    g.observe(edge, fg.per_step(np.where(mask, value, 0.0)), precision=fg.per_step(W), name=name)


def build_chain(model: LGSSM, y, u=None, *, name: str = "kalman") -> KalmanChain:
    """Assemble the model and observations as a chain of sections (see :class:`KalmanChain`).

    Parameters
    ----------
    model : LGSSM
    y : array_like, shape (..., T, m)
        Observations (NaN: missing); ``T >= 2``.
    u : array_like, shape (..., T, p), optional

    Returns
    -------
    KalmanChain
    """
    y, u, T, batch, c, e, observed = _prepare(model, y, u, min_steps=2)
    n, m = model.n, model.m
    nb = len(batch)

    def steps_first(a):  # (..., T, k) -> (T, ..., k)
        return np.moveaxis(np.asarray(a), nb, 0)

    value = steps_first(y - e)
    mask = steps_first(observed)

    def param(name_, lo, hi):
        v = getattr(model, name_)
        if name_ in model.per_step:
            return fg.per_step(np.asarray(v)[lo:hi])
        return v

    sec = fg.Graph(f"{name} section")
    C_sec = param("C", 0, T - 1)
    sec.measurement(C_sec, "xf", "x", "yb", name="meas", label="C")
    R = np.asarray(model.R)
    per_R = "R" in model.per_step
    _observation(sec, "yb", value[: T - 1], mask[: T - 1], R[: T - 1] if per_R else R, per_R, name="obs")
    sec.matmul(param("A", 0, T - 1), "xa", "xf", name="A", label="A")
    if u is not None or model.b is not None:
        sec.source("w", fg.per_step(steps_first(c)), param("Q", 0, T - 1), name="noise")
    else:
        sec.source("w", np.zeros(n), param("Q", 0, T - 1), name="noise")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph(f"{name} prior")
    head.source("x", model.m0, model.P0, name="prior")
    tail = fg.Graph(f"{name} last measurement")
    C_last = model.param("C", T - 1)
    R_last = model.param("R", T - 1)
    last_mask = mask[T - 1]
    if last_mask.any():
        tail.measurement(C_last, "xf", "x_next", "yb", name="meas", label="C")
        if last_mask.all():
            tail.observe("yb", value[T - 1], R_last, name="obs")
        else:
            W = _precision_embedding(np.asarray(R_last), last_mask)
            tail.observe("yb", np.where(last_mask, value[T - 1], 0.0), precision=W, name="obs")
    else:
        tail = None
    chain = fg.Chain(sec, T - 1, carry=("x", "x_next"), head=head, tail=tail, name=name)
    return KalmanChain(chain=chain, model=model, T=T, n=n, m=m, batch_shape=tuple(batch), observed=observed)
