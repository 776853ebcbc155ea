"""Exact inference on any linear-Gaussian graph, with cycles or without: the joint of all edges solved as one
sparse saddle-point system.

Every edge is a block of one vector ``z`` (``N`` numbers). Each node contributes the function it declares
(:meth:`fgraph.Node.factor`; a generic composite its inside graph): its linear relations ``E z = 0``, its
canonical terms ``exp(c - z'Wz/2 + xi'z)`` and its moment terms ``exp(c) N(S z; m, V)``. A moment term keeps
its covariance as it is: with a multiplier ``mu = V^-1 (S z - m)`` for each, the posterior mode and the
multipliers ``lam`` of the relations solve

    [[W, E', S'], [E, 0, 0], [S, 0, -V]] [z; lam; mu] = [xi; 0; m],

which needs no inverse of ``V``: a point mass (``V = 0``, a clamp) is an exact constraint and a tiny
covariance stays accurate; a vague message is ``W = 0``. The top-left ``N x N`` block of the inverse of that
matrix ``K`` is the posterior covariance of ``z``, so an edge's marginal costs one multi-column solve with
the factorisation of ``K`` (:func:`fgraph.inference.factorize.lu`: LAPACK for a small system, SuperLU for a
large one, neither given a matrix it can tell is singular). The log evidence is

    log Z = sum c - (sum_j k_j) / 2 log 2 pi + (N - r) / 2 log 2 pi - log|det K| / 2 + e(z*),

``k_j`` the dimension of moment term ``j``, ``r`` the number of relations and ``e(z*)`` the exponent at the
mode (``-z'Wz/2 + xi'z - sum_j mu_j'(S_j z - m_j)/2``): the deltas of the relations by the coarea formula
and the moment terms' normalisers folded into ``det K`` (which is why a point mass needs no special case).

Where ``K`` is singular the graph is examined densely (up to :data:`DENSE_LIMIT` unknowns): relations that
repeat others are dropped; constraints that contradict each other, and directions of ``z`` that no factor
informs (an improper posterior) are refused with the edges they concern, unless every such direction misses
the edges asked for, whose marginals are then exact anyway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from fgraph.bulk import paused_collector
from fgraph.validate import edge_list
from fgraph.exceptions import DimensionError, NumericalError, ScheduleError
from fgraph.inference import factorize
from fgraph.inference.engine import LinearGaussian, conditional_interfaces
from fgraph.inference.reduced import reduce_system
from fgraph.inference.terms import collect
from fgraph.messages.gaussian import Gaussian
from fgraph.model.graph import Graph

__all__ = ["ExactPosterior", "infer_exact", "DENSE_LIMIT"]

LOG2PI = math.log(2.0 * math.pi)
#: Unknowns (edge dimensions, relations and moment terms together) up to which a singular system is
#: examined densely; above it a singular system is refused.
DENSE_LIMIT = 3000
_RANK_TOL = 1e-10  # singular values below this fraction of the largest count as zero
_CHUNK = 128  # right-hand sides per solve when the marginals are read


@dataclass(frozen=True, eq=False)
class ExactPosterior:
    """The exact posterior of a linear-Gaussian graph (:func:`infer_exact`).

    Attributes
    ----------
    graph : Graph
    targets : tuple of str
        The edges the posterior was asked for (every edge by default); reading others raises.
    batch_shape : tuple of int
        Leading batch dimensions (the graph's nodes' batch axes, broadcast).
    method : {"reduced", "saddle"}
        How it was solved: the positive definite precision left by substituting the relations, with
        marginals by selected inversion (:mod:`fgraph.inference.reduced`), or the saddle-point system.
    reason : str or None
        Why the exact method ran where message passing was asked for (:func:`fgraph.infer` on a graph with a
        message that has no Gaussian form); ``None`` when it was asked for.
    """

    graph: Graph
    targets: tuple
    batch_shape: tuple
    _systems: list = field(repr=False)
    method: str = "saddle"
    reason: str | None = None
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def marginal(self, edge: str) -> Gaussian:
        """The posterior marginal of ``edge`` in moment form, shape ``batch_shape + (n,)``."""
        if self.method == "reduced":  # every target's marginal at once, on the first read (one pass)
            table = self._cache.get("marginals")
            if table is None:
                table = self._cache["marginals"] = self._marginal_table()
            got = table.get(edge)
            if got is not None:
                return got
        return self.joint([edge])

    def _marginal_table(self) -> dict:
        by_dim: dict = {}
        for e in dict.fromkeys(self.targets):
            by_dim.setdefault(self.graph.edges[e].dim, []).append(e)
        table = {}
        for edges in by_dim.values():
            got = self.marginals(edges)
            for k, e in enumerate(edges):
                table[e] = Gaussian("moments", got.mean[k], got.cov[k], None)
        return table

    def marginals(self, edges=None) -> Gaussian:
        """The marginals of many edges of one dimension at once, stacked on a leading axis.

        Parameters
        ----------
        edges : sequence of str, optional
            Edges of one dimension ``n`` (default: every target).

        Returns
        -------
        Gaussian
            In moment form, mean ``(k, *batch_shape, n)`` and covariance ``(k, *batch_shape, n, n)`` for
            ``k`` edges: ``post.marginals(edges)[i]`` is the marginal of ``edges[i]``.

        Raises
        ------
        ScheduleError
            For an edge that is not a target.
        DimensionError
            For edges of different dimensions.
        """
        edges = list(self.targets if edges is None else [edges] if isinstance(edges, str) else edges)
        self._check(edges)
        dims = {self.graph.edges[e].dim for e in edges}
        if len(dims) > 1:
            raise DimensionError(f"marginals() stacks edges of one dimension, got dimensions {sorted(dims)}: "
                                 "ask for each dimension separately")
        parts = [s.marginal_stack(edges) for s in self._systems]
        means = np.stack([p[0] for p in parts], axis=1)  # (k, systems, n)
        covs = np.stack([p[1] for p in parts], axis=1)
        k, n = len(edges), means.shape[-1]
        return Gaussian("moments", means.reshape((k,) + self.batch_shape + (n,)),
                        covs.reshape((k,) + self.batch_shape + (n, n)), None)

    def _check(self, edges):
        known, targets = self.graph.edges, self._target_set
        for e in edges:
            if e not in targets:
                if e not in known:
                    raise ScheduleError(f"no edge {e!r} in graph {self.graph.name!r}")
                raise ScheduleError(f"edge {e!r} was not among the targets of this exact posterior")

    @property
    def _target_set(self) -> frozenset:
        got = self._cache.get("targets")
        if got is None:
            got = self._cache["targets"] = frozenset(self.targets)
        return got

    def joint(self, edges) -> Gaussian:
        """The joint posterior of ``edges`` (their blocks concatenated in order), in moment form."""
        edges = [edges] if isinstance(edges, str) else list(edges)
        self._check(edges)
        key = tuple(edges)
        got = self._cache.get(key)
        if got is None and not self.batch_shape:
            mean, cov = self._systems[0].joint(edges)
            got = self._cache[key] = Gaussian("moments", mean, cov, None)
        if got is None:
            parts = [s.joint(edges) for s in self._systems]
            means = np.stack([p[0] for p in parts]).reshape(self.batch_shape + parts[0][0].shape)
            covs = np.stack([p[1] for p in parts]).reshape(self.batch_shape + parts[0][1].shape)
            got = self._cache[key] = Gaussian("moments", means, covs, None)
        return got

    def conditional(self, node: str, target, given) -> LinearGaussian:
        """The conditional ``p(target | given)`` of the posterior between interfaces of ``node``, from the joint
        of their edges: ``K = V_tg V_gg^-1``, ``k = m_t - K m_g``, ``cov = V_tt - K V_gt``.

        Parameters
        ----------
        node : str
        target, given : str or sequence of str
            Interfaces of ``node``.

        Returns
        -------
        LinearGaussian
            ``target | given ~ N(K given + k, cov)``, shapes ``batch_shape + (n_t, n_g)``, ``(n_t,)``,
            ``(n_t, n_t)``.

        Raises
        ------
        NumericalError
            Where the joint spread of ``given`` is singular (a point mass in the posterior): the joint does
            not determine the conditional there; message passing reads it around the node.
        """
        g = self.graph
        target, given = conditional_interfaces(g, node, target, given)
        t_edges, g_edges = [g.conn[node][i] for i in target], [g.conn[node][i] for i in given]
        joint = self.joint(t_edges + g_edges)
        nt = sum(g.edges[e].dim for e in t_edges)
        m, V = joint.mean, joint.cov
        Vgg = V[..., nt:, nt:]
        try:
            L = np.linalg.cholesky(Vgg)
        except np.linalg.LinAlgError:
            raise NumericalError(
                f"graph {g.name!r}: the posterior spread of {', '.join(map(repr, g_edges))} (given, at node "
                f"{node!r}) is singular, so the joint does not determine the conditional; message passing "
                f"reads it from the messages around the node") from None
        Y = np.linalg.solve(L, np.swapaxes(V[..., :nt, nt:], -1, -2))  # L^-1 V_gt
        K = np.swapaxes(np.linalg.solve(np.swapaxes(L, -1, -2), Y), -1, -2)
        k = m[..., :nt] - np.einsum("...ij,...j->...i", K, m[..., nt:])
        cov = V[..., :nt, :nt] - K @ V[..., nt:, :nt]
        return LinearGaussian(K, k, 0.5 * (cov + np.swapaxes(cov, -1, -2)))

    @property
    def log_evidence(self):
        """``log`` of the integral of the product of all factors, shape ``batch_shape``."""
        vals = np.array([s.log_evidence() for s in self._systems])
        return vals.reshape(self.batch_shape) if self.batch_shape else float(vals[0])


@paused_collector
def infer_exact(graph: Graph, targets=None) -> ExactPosterior:
    """Exact posterior of a linear-Gaussian graph, loopy or not (see the module docstring).

    Parameters
    ----------
    graph : Graph
    targets : sequence of str, optional
        Edges whose marginals will be read (default: every edge). A direction that no factor informs is
        refused only where it reaches a target.

    Returns
    -------
    ExactPosterior

    Raises
    ------
    NumericalError
        For an improper posterior on a target edge or contradicting constraints, naming the edges.
    ScheduleError
        For an unknown target, or a singular system too large to examine.
    """
    if not isinstance(graph, Graph):
        raise ScheduleError(f"exact inference takes a Graph, got {type(graph).__name__}")
    if targets is None:
        targets = tuple(graph.edges)
    else:
        targets = tuple(edge_list(targets, "targets"))
        for e in targets:
            if e not in graph.edges:
                raise ScheduleError(f"target {e!r} is not an edge of graph {graph.name!r}")
    grouped = collect(graph)
    batch = grouped.batch_shape
    fast = reduce_system(grouped, graph.name)
    if fast is not None:
        return ExactPosterior(graph=graph, targets=targets, batch_shape=(), _systems=[fast], method="reduced")
    terms, offsets, N = grouped.as_list(), grouped.edge_offsets(), grouped.size
    systems = [_System(terms, offsets, N, idx, targets, graph.name) for idx in np.ndindex(*batch)]
    return ExactPosterior(graph=graph, targets=targets, batch_shape=batch, _systems=systems)


# ---------------------------------------------------------------------------------------------- assembly
def _pick(a, idx: tuple, core: int) -> np.ndarray:
    """Batch element ``idx`` of ``a`` (batch axes right-aligned with ``idx``, size-1 axes broadcast)."""
    a = np.asarray(a, float)
    nb = a.ndim - core
    if nb <= 0:
        return a
    sub = idx[len(idx) - nb:]
    return a[tuple(0 if a.shape[k] == 1 else i for k, i in enumerate(sub))]


class _System:
    """One batch element's saddle-point system, factorised once and solved on demand."""

    def __init__(self, terms, offsets, N, idx, targets, graph_name):
        self.offsets, self.N, self.targets, self.graph_name = offsets, N, targets, graph_name
        rows, cols, vals = [], [], []
        rhs_z = np.zeros(N)
        self.c = 0.0
        self.W_entries = []  # (slice, W, xi) of the canonical terms, for the exponent at the mode
        rel_rows = []  # (edge-blocks of one relation block)
        moms = []
        for kind, *data in terms:
            if kind == "rel":
                rel_rows.append({e: _pick(M, idx, 2) for e, M in data[0].items()})
                continue
            edge, msg = data
            o, n = offsets[edge]
            if msg.log_scale is not None:
                self.c += float(_pick(msg.log_scale, idx, 0))
            if kind == "can":
                W, xi = _pick(msg.precision, idx, 2), _pick(msg.xi, idx, 1)
                r, cc = np.nonzero(W)
                rows += list(o + r)
                cols += list(o + cc)
                vals += list(W[r, cc])
                rhs_z[o:o + n] += xi
                self.W_entries.append((slice(o, o + n), W, xi))
            else:
                moms.append((o, n, _pick(msg.mean, idx, 1), _pick(msg.cov, idx, 2)))
        # relations: rows N .. N + r - 1
        at = N
        self.rel_blocks = []
        for block in rel_rows:
            r = next(iter(block.values())).shape[0]
            for e, M in block.items():
                o, n = offsets[e]
                rr, cc = np.nonzero(M)
                rows += list(at + rr) + list(o + cc)
                cols += list(o + cc) + list(at + rr)
                vals += list(M[rr, cc]) * 2
            self.rel_blocks.append((at, r, block))
            at += r
        self.r = at - N
        # moment terms: rows N + r ..
        self.moms = []
        rhs_m = []
        for o, n, m, V in moms:
            rr = np.arange(n)
            rows += list(at + rr) + list(o + rr)
            cols += list(o + rr) + list(at + rr)
            vals += [1.0] * (2 * n)
            vr, vc = np.nonzero(V)
            rows += list(at + vr)
            cols += list(at + vc)
            vals += list(-V[vr, vc])
            self.moms.append((at, o, n, m))
            rhs_m.append(m)
            at += n
        self.k = at - N - self.r
        self.size = at
        self.K = sp.csc_matrix((vals, (rows, cols)), shape=(at, at))
        self.rhs = np.concatenate([rhs_z, np.zeros(self.r)] + rhs_m)
        self.gauge = None  # dense path: constraints fixing the directions no factor informs
        self._blocks = None
        self._factor()

    # ------------------------------------------------------------------ factorisation
    def _factor(self):
        self.lu = None
        self.dense = None
        if self.size == 0:
            self.x = np.zeros(0)
            return
        # (factorize.lu refuses, rather than hands SuperLU, a matrix it can tell is singular)
        lu = factorize.lu(self.K)
        if lu is not None:
            with np.errstate(all="ignore"):
                x = lu.solve(self.rhs)
            if np.all(np.isfinite(x)) and self._residual_ok(self.K, x, self.rhs) and lu.conditioned():
                self.lu, self.x = lu, x
                return
        self._dense_analysis()

    def _residual_ok(self, K, x, b) -> bool:
        scale = (abs(K).max() if K.nnz else 1.0) * (np.max(np.abs(x), initial=0.0) + 1.0) + np.max(np.abs(b), initial=0.0)
        return float(np.max(np.abs(K @ x - b), initial=0.0)) <= 1e-9 * scale

    def _dense_analysis(self):
        """A singular system, examined by an eigendecomposition of ``K``: repeated relations, contradicting
        constraints and directions no factor informs."""
        if self.size > DENSE_LIMIT:
            raise ScheduleError(
                f"graph {self.graph_name!r}: its exact system ({self.size} unknowns) is singular and too large to "
                f"examine (more than {DENSE_LIMIT}): some direction has no information or constraints repeat")
        K = self.K.toarray()
        w, U = np.linalg.eigh(K)
        top = np.max(np.abs(w), initial=0.0)
        null = U[:, np.abs(w) <= _RANK_TOL * max(top, 1e-300)]
        N = self.N
        bad_edges, gauge = set(), []
        for v in null.T:
            zv = v[:N]
            if np.linalg.norm(zv) > 1e-8:  # a direction of z that no factor informs
                touched = self._edges_of(zv)
                if touched & set(self.targets):
                    bad_edges |= touched & set(self.targets)
                gauge.append(zv / np.linalg.norm(zv))
            elif abs(v @ self.rhs) > 1e-8 * (np.linalg.norm(self.rhs) + 1.0):
                raise NumericalError(
                    f"graph {self.graph_name!r}: contradicting constraints on the edges "
                    f"{_names(self._edges_of(self._constraint_edges(v)))}: clamps, point masses and deterministic "
                    "relations that no value satisfies")
        if bad_edges:
            raise NumericalError(
                f"graph {self.graph_name!r}: the posterior is improper on the edges {_names(bad_edges)}: no factor "
                "informs some direction of them (a vague message with nothing to meet it)")
        # repeated constraints drop out and uninformed directions off the targets are fixed at zero: solve the
        # saddle system in the least-squares sense on the range of K, with the gauge rows added
        G = np.array(gauge).reshape(-1, N)
        g = len(G)
        Kg = np.zeros((self.size + g, self.size + g))
        Kg[:self.size, :self.size] = K
        Kg[self.size:, :N] = G
        Kg[:N, self.size:] = G.T
        self.dense = Kg
        self.gauge = g
        b = np.concatenate([self.rhs, np.zeros(g)])
        self.x = scipy.linalg.lstsq(Kg, b, lapack_driver="gelsd")[0][:self.size]
        self._pinv = None

    def _edges_of(self, zv) -> set:
        return {e for e, (o, n) in self.offsets.items() if np.max(np.abs(zv[o:o + n]), initial=0.0) > 1e-8}

    def _constraint_edges(self, v) -> np.ndarray:
        """The ``z``-blocks that the constraints weighted by ``v`` (its relation and moment parts) involve."""
        return np.abs(self.K[:self.N, self.N:] @ v[self.N:]) + np.abs(self._moment_edges(v))

    def _moment_edges(self, v) -> np.ndarray:
        out = np.zeros(self.N)
        for at, o, n, _ in self.moms:
            out[o:o + n] += np.abs(v[at:at + n])
        return out

    # ------------------------------------------------------------------ answers
    def _solve(self, B: np.ndarray) -> np.ndarray:
        if self.lu is not None:
            return self.lu.solve(B)
        if self._pinv is None:
            self._pinv = np.linalg.pinv(self.dense, rcond=_RANK_TOL)[:self.size, :self.size]
        return self._pinv @ B

    def marginals(self) -> dict:
        """The covariance block of every target edge, by multi-column solves of at most ``_CHUNK`` columns."""
        if self._blocks is None:
            blocks = {}
            todo = [e for e in dict.fromkeys(self.targets)]
            while todo:
                part, cols = [], 0
                while todo and (cols == 0 or cols + self.offsets[todo[0]][1] <= _CHUNK):
                    part.append(todo.pop(0))
                    cols += self.offsets[part[-1]][1]
                idx = np.concatenate([np.arange(o, o + n) for o, n in (self.offsets[e] for e in part)])
                B = np.zeros((self.size, idx.size))
                B[idx, np.arange(idx.size)] = 1.0
                X = self._solve(B)
                at = 0
                for e in part:
                    o, n = self.offsets[e]
                    blocks[e] = X[o:o + n, at:at + n]
                    at += n
            self._blocks = blocks
        return self._blocks

    def marginal_stack(self, edges) -> tuple:
        """Means ``(k, n)`` and covariances ``(k, n, n)`` of ``edges`` (one dimension ``n``)."""
        parts = [self.joint([e]) for e in edges]
        n = self.offsets[edges[0]][1] if edges else 0
        return (np.array([p[0] for p in parts]).reshape(len(edges), n),
                np.array([p[1] for p in parts]).reshape(len(edges), n, n))

    def joint(self, edges):
        idx = np.concatenate([np.arange(o, o + n) for o, n in (self.offsets[e] for e in edges)])
        if len(edges) == 1:
            cov = self.marginals()[edges[0]]
        else:
            B = np.zeros((self.size, idx.size))
            B[idx, np.arange(idx.size)] = 1.0
            cov = self._solve(B)[idx]
        cov = 0.5 * (cov + cov.T)
        if not (np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(cov) >= -1e-9 * max(1.0, np.max(np.abs(cov))))):
            raise NumericalError(f"graph {self.graph_name!r}: the posterior of {_names(edges)} is not proper")
        return self.x[idx], cov

    def log_evidence(self) -> float:
        if self.lu is None:
            raise NumericalError(
                f"graph {self.graph_name!r}: the evidence is not finite: constraints repeat or some direction has "
                "no information (its integral diverges)")
        N, x = self.N, self.x
        z = x[:N]
        e = 0.0
        for sl, W, xi in self.W_entries:
            e += -0.5 * z[sl] @ W @ z[sl] + xi @ z[sl]
        for at, o, n, m in self.moms:
            e -= 0.5 * x[at:at + n] @ (z[o:o + n] - m)
        logdet = self.lu.logabsdet()
        return self.c - 0.5 * self.k * LOG2PI + 0.5 * (N - self.r) * LOG2PI - 0.5 * logdet + e


def _names(edges) -> str:
    names = sorted(edges)
    more = f" and {len(names) - 5} more" if len(names) > 5 else ""
    return ", ".join(repr(e) for e in names[:5]) + more
