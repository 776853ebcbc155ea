"""Exact Gaussian inference on a small region of a graph, for joints and conditionals around nodes.

A region is a set of nodes; its variables are the edges touching it (composites contribute their insides).
Deterministic nodes give linear constraints, sources, observations and the inbound messages from outside
the region give quadratic (soft) terms; a moment-form message with a singular covariance contributes soft
terms on the range of its covariance and constraints on the rest. The posterior of the region is the
Gaussian restricted to the constraint set, parametrised by an orthonormal basis ``N`` of the null space of
the constraints: ``v = v_0 + N s`` with ``s`` Gaussian of precision ``N' J N``.

This is the engine's slow, general path (used for any node or edge set without a faster registered rule).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from .exceptions import NumericalError
from .gaussian import Gaussian
from .nodes import Addition, Composite, Equality, MatMul, Observation, Source, Subtraction

__all__ = ["LocalSystem", "node_relations"]

_EIG_RTOL = 1e-12


def node_relations(node):
    """Linear relations ``sum_i M_i x_i = 0`` of a deterministic node, as dicts ``{interface: M_i}``;
    None for nodes that are soft factors (sources, observations)."""
    if isinstance(node, Equality):
        return [("x1", "xj", j) for j in node.interfaces[1:]]
    if isinstance(node, Subtraction):
        return [{"out": 1.0, "in1": -1.0, "in2": 1.0}]
    if isinstance(node, Addition):
        return [{"out": 1.0, "in1": -1.0, "in2": -1.0}]
    if isinstance(node, MatMul):
        return [{"out": 1.0, "in": ("-A", node.A)}]
    if isinstance(node, (Source, Observation)):
        return None
    raise NumericalError(
        f"node {node.name!r} ({node.kind}) does not describe its relations, so the engine cannot form "
        f"joints around it; give its class a relations() method or register a joint rule"
    )


class LocalSystem:
    """Variables, soft Gaussian terms and linear constraints of a region; solved per batch element."""

    def __init__(self):
        self.vars: dict[str, tuple[int, int]] = {}
        self.size = 0
        self.soft: list = []  # (var, Gaussian)
        self.cons: list = []  # list of dict var -> matrix (possibly batched)
        self.batch: tuple = ()

    def var(self, name: str, dim: int) -> None:
        if name not in self.vars:
            self.vars[name] = (self.size, dim)
            self.size += dim

    def add_soft(self, name: str, msg: Gaussian) -> None:
        if msg.form == "dual":
            msg = msg.to("canonical")
        self.soft.append((name, msg))
        self.batch = np.broadcast_shapes(self.batch, msg.batch_shape)

    def add_relation(self, terms: dict) -> None:
        for M in terms.values():
            if np.ndim(M) > 2:
                self.batch = np.broadcast_shapes(self.batch, np.shape(M)[:-2])
        self.cons.append(terms)

    def add_node(self, node, wiring: dict, prefix: str = "") -> None:
        """Add a node whose interfaces map to region variables ``wiring[iface]``."""
        if isinstance(node, Composite):
            inner = node.inside()
            for e in inner.edges.values():
                name = wiring[e.name] if e.name in node.interfaces else prefix + e.name
                self.var(name, e.dim)
            for nname, n in inner.nodes.items():
                w = {i: (wiring[e] if e in node.interfaces else prefix + e) for i, e in inner.conn[nname].items()}
                self.add_node(n, w, prefix + nname + "/")
            return
        rel = node_relations(node)
        if rel is None:
            (iface,) = node.interfaces
            self.add_soft(wiring[iface], node.message)
            return
        for r in rel:
            if isinstance(r, tuple):  # equality x1 = xj
                _, _, j = r
                n = self.vars[wiring["x1"]][1]
                self.add_relation({wiring["x1"]: np.eye(n), wiring[j]: -np.eye(n)})
                continue
            terms = {}
            for iface, coef in r.items():
                name = wiring[iface]
                n = self.vars[name][1]
                if isinstance(coef, tuple):
                    terms[name] = -np.asarray(coef[1])
                else:
                    terms[name] = coef * np.eye(n)
            self.add_relation(terms)

    # ------------------------------------------------------------------ solving
    def _assemble(self, idx, given: set):
        N = self.size
        J = np.zeros((N, N))
        h = np.zeros(N)
        rows, rhs = [], []
        for name, msg in self.soft:
            if name in given:
                continue
            o, d = self.vars[name]
            sl = slice(o, o + d)
            a, b = (np.broadcast_to(x, self.batch + x.shape[x.ndim - (1 if k == 0 else 2):])[idx]
                    for k, x in enumerate(msg.native()))
            if msg.form == "canonical":
                J[sl, sl] += b
                h[sl] += a
                continue
            w, U = np.linalg.eigh(0.5 * (b + b.T))
            top = max(float(np.max(np.abs(w))), 0.0)
            keep = w > _EIG_RTOL * max(top, 1e-300) * d if top > 0 else np.zeros(d, bool)
            U1, U0 = U[:, keep], U[:, ~keep]
            if U1.shape[1]:
                P = (U1 / w[keep]) @ U1.T
                J[sl, sl] += P
                h[sl] += P @ a
            if U0.shape[1]:
                row = np.zeros((U0.shape[1], N))
                row[:, sl] = U0.T
                rows.append(row)
                rhs.append(U0.T @ a)
        for terms in self.cons:
            if all(name in given for name in terms):
                continue
            m = next(iter(terms.values()))
            m = np.asarray(m)
            r = m.shape[-2]
            row = np.zeros((r, N))
            for name, M in terms.items():
                o, d = self.vars[name]
                M = np.asarray(M)
                M = np.broadcast_to(M, self.batch + M.shape[-2:])[idx] if M.ndim > 2 or self.batch else M
                row[:, o:o + d] = M
            rows.append(row)
            rhs.append(np.zeros(r))
        H = np.vstack(rows) if rows else np.zeros((0, N))
        c = np.concatenate(rhs) if rhs else np.zeros(0)
        return J, h, H, c

    def _solve_one(self, idx, targets, given):
        gset = set(given)
        J, h, H, c = self._assemble(idx, gset)
        gidx = np.concatenate([np.arange(o, o + d) for o, d in (self.vars[g] for g in given)]) if given \
            else np.zeros(0, int)
        ridx = np.setdiff1d(np.arange(self.size), gidx)
        Hr, Hg = H[:, ridx], H[:, gidx]
        if Hr.shape[0]:
            Nb = sla.null_space(Hr)
            # particular solution r = r0 + R g (least squares on the constraint rows)
            sol = np.linalg.lstsq(Hr, np.column_stack([c, -Hg]), rcond=None)[0]
        else:
            Nb = np.eye(len(ridx))
            sol = np.zeros((len(ridx), 1 + len(gidx)))
        r0, R = sol[:, 0], sol[:, 1:]
        Jrr = J[np.ix_(ridx, ridx)]
        Jrg = J[np.ix_(ridx, gidx)]
        Lam = Nb.T @ Jrr @ Nb
        if Nb.shape[1]:
            try:
                Lc = np.linalg.cholesky(0.5 * (Lam + Lam.T))
            except np.linalg.LinAlgError:
                raise NumericalError("the joint is improper: the messages around the region leave some "
                                     "direction without information") from None
            def lam_solve(B):
                return sla.cho_solve((Lc, True), B)
            proj = Nb @ lam_solve(Nb.T)
        else:
            proj = np.zeros((len(ridx), len(ridx)))
        mean = r0 + proj @ (h[ridx] - Jrr @ r0)
        K = R - proj @ (Jrr @ R + Jrg) if len(gidx) else np.zeros((len(ridx), 0))
        cov = 0.5 * (proj + proj.T)
        pos = {int(v): k for k, v in enumerate(ridx)}
        tidx = [pos[v] for name in targets for v in range(self.vars[name][0], self.vars[name][0] + self.vars[name][1])]
        return mean[tidx], K[tidx], cov[np.ix_(tidx, tidx)]

    def solve(self, targets, given=()):
        """Posterior of ``targets`` (given ``given``): ``(mean, K, cov)`` with the conditional mean
        ``mean + K g``; shapes ``batch + (n,)``, ``batch + (n, n_g)``, ``batch + (n, n)``."""
        outs = []
        for idx in np.ndindex(*self.batch) if self.batch else [()]:
            outs.append(self._solve_one(idx, list(targets), list(given)))
        if not self.batch:
            return outs[0]
        mean = np.stack([o[0] for o in outs]).reshape(self.batch + outs[0][0].shape)
        K = np.stack([o[1] for o in outs]).reshape(self.batch + outs[0][1].shape)
        cov = np.stack([o[2] for o in outs]).reshape(self.batch + outs[0][2].shape)
        return mean, K, cov
