"""Exact Gaussian inference on a small region of a graph, for joints and conditionals around nodes.

A region is a set of nodes; its variables are the edges touching it. Each node contributes its declared
function (:meth:`fgraph.model.nodes.Node.factor`; a generic composite its inside): its relations give linear
constraints, its Gaussian terms soft terms; sources, observations and the inbound messages from outside
the region give quadratic (soft) terms; a moment-form message with a singular covariance contributes soft
terms on the range of its covariance and constraints on the rest. The posterior of the region is the
Gaussian restricted to the constraint set, parametrised by an orthonormal basis ``N`` of the null space of
the constraints: ``v = v_0 + N s`` with ``s`` Gaussian of precision ``N' J N``.

This is the engine's slow, general path (used for any node or edge set without a faster registered rule).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from fgraph.exceptions import NumericalError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.factor import checked_factor
from fgraph.model.graph import inside, interface_dims

__all__ = ["LocalSystem", "local_message"]

_EIG_RTOL = 1e-12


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
        """Add a node's function (:meth:`~fgraph.model.nodes.Node.factor`) on the region variables
        ``wiring[iface]``; a composite that leaves its function to its inside adds the inside's nodes, with
        inner edges named ``prefix + edge``."""
        fac = checked_factor(node, {i: self.vars[wiring[i]][1] for i in node.interfaces})
        if fac is None:
            inner = inside(node)
            for e in inner.edges.values():
                name = wiring[e.name] if e.name in node.interfaces else prefix + e.name
                self.var(name, e.dim)
            for nname, n in inner.nodes.items():
                w = {i: (wiring[e] if e in node.interfaces else prefix + e) for i, e in inner.conn[nname].items()}
                self.add_node(n, w, prefix + nname + "/")
            return
        for iface, msg in fac.gaussians.items():
            self.add_soft(wiring[iface], msg)
        for block in fac.relations:
            self.add_relation({wiring[iface]: np.asarray(M, dtype=float) for iface, M in block.items()})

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


def _soft_constant(msg: Gaussian, idx, batch) -> tuple:
    """Soft terms ``(J, h, c)`` and constraint rows ``(G, g)`` of one message (one batch element)."""
    a, b = msg.native()
    a = np.broadcast_to(a, batch + a.shape[-1:])[idx] if batch else a
    b = np.broadcast_to(b, batch + b.shape[-2:])[idx] if batch else b
    ls = msg.log_scale
    ls = 0.0 if ls is None else float(np.broadcast_to(ls, batch)[idx] if batch else ls)
    n = a.shape[-1]
    if msg.form == "canonical":
        return b, a, ls, np.zeros((0, n)), np.zeros(0)
    w, U = np.linalg.eigh(0.5 * (b + b.T))
    top = float(np.max(np.abs(w))) if w.size else 0.0
    keep = w > _EIG_RTOL * max(top, 1e-300) * n if top > 0 else np.zeros(n, bool)
    U1, U0, w1 = U[:, keep], U[:, ~keep], w[keep]
    P = (U1 / w1) @ U1.T
    c = ls - 0.5 * (keep.sum() * np.log(2 * np.pi) + np.sum(np.log(w1)) + a @ P @ a)
    return P, P @ a, c, U0.T, U0.T @ a


def _require_definite(M, J, what):
    """Refuse matrices whose smallest eigenvalue is round-off relative to the information in ``J``."""
    w = np.linalg.eigvalsh(0.5 * (M + M.T))
    scale = max(float(np.max(np.abs(np.linalg.eigvalsh(0.5 * (J + J.T))))) if J.size else 0.0,
                float(np.max(np.abs(w))), 1e-300)
    if w.min() <= 1e-9 * scale:
        raise NumericalError(what)


def _nullspace(H, n):
    if H.shape[0] == 0:
        return np.eye(n), np.zeros(n), 0.0, True
    u, s, vt = np.linalg.svd(H)
    tol = 1e-10 * max(1.0, float(s.max()) if s.size else 1.0)
    rank = int(np.sum(s > tol))
    full = rank == H.shape[0]
    return vt[rank:].T, None, (2.0 * np.sum(np.log(s[:rank])) if full else None), full


def local_message(node, out: str, inbound: dict, form: str) -> Gaussian:
    """The message of ``node`` through ``out`` by local dense elimination, in ``form``.

    The message is ``integral f(x) prod_{i != out} mu_i(x_i)`` over every variable but ``x_out``. In moment
    form it must be a finite measure (mean, covariance and log mass); in canonical form a function of
    ``x_out`` without deltas. Raises NumericalError when the message has no such form. This is the engine's
    generic fallback for degenerate messages that no closed-form rule covers (slow: dense, per batch element).
    """
    sysm = LocalSystem()
    wiring = {i: i for i in node.interfaces}
    dims = interface_dims(node)
    for i in node.interfaces:
        d = dims.get(i) if i not in inbound else inbound[i].dim
        sysm.var(i, d if d is not None else inbound[next(iter(inbound))].dim)
    sysm.add_node(node, wiring, prefix="/")
    soft = list(sysm.soft) + [(i, m) for i, m in inbound.items() if i != out]
    for _, m in soft:
        sysm.batch = np.broadcast_shapes(sysm.batch, m.batch_shape)
    outs = []
    for idx in (np.ndindex(*sysm.batch) if sysm.batch else [()]):
        outs.append(_local_one(sysm, out, soft, idx, form))
    if not sysm.batch:
        a, b, c = outs[0]
    else:
        a = np.stack([o[0] for o in outs]).reshape(sysm.batch + outs[0][0].shape)
        b = np.stack([o[1] for o in outs]).reshape(sysm.batch + outs[0][1].shape)
        c = np.array([o[2] for o in outs]).reshape(sysm.batch)
    if any(m.log_scale is None for _, m in soft):
        c = None  # a dual message carries no scale, so neither does the result
    return Gaussian(form, a, b, c)


def _local_one(sysm, out, soft, idx, form):
    N = sysm.size
    J = np.zeros((N, N))
    h = np.zeros(N)
    c = 0.0
    rows, rhs = [], []
    for name, msg in soft:
        o, d = sysm.vars[name]
        Js, hs, cs, G, gv = _soft_constant(msg if msg.form != "dual" else msg.to("canonical"), idx, sysm.batch)
        J[o:o + d, o:o + d] += Js
        h[o:o + d] += hs
        c += cs
        if G.shape[0]:
            row = np.zeros((G.shape[0], N))
            row[:, o:o + d] = G
            rows.append(row)
            rhs.append(gv)
    for terms in sysm.cons:
        r = np.asarray(next(iter(terms.values()))).shape[-2]
        row = np.zeros((r, N))
        for name, M in terms.items():
            o, d = sysm.vars[name]
            M = np.asarray(M)
            row[:, o:o + d] = np.broadcast_to(M, sysm.batch + M.shape[-2:])[idx] if sysm.batch else M
        rows.append(row)
        rhs.append(np.zeros(r))
    H = np.vstack(rows) if rows else np.zeros((0, N))
    dvec = np.concatenate(rhs) if rhs else np.zeros(0)
    o, n = sysm.vars[out]
    own = np.arange(o, o + n)
    log2pi = np.log(2 * np.pi)
    if form == "moments":
        Nb, _, logdet_HH, full = _nullspace(H, N)
        if not full:
            raise NumericalError("the local message has redundant constraints (a delta of a delta)")
        v0 = np.linalg.lstsq(H, dvec, rcond=None)[0] if H.shape[0] else np.zeros(N)
        Lam = Nb.T @ J @ Nb
        b = Nb.T @ (h - J @ v0)
        k = Lam.shape[0]
        if k:
            _require_definite(Lam, J, "the local message is not a finite measure")
            L = np.linalg.cholesky(0.5 * (Lam + Lam.T))
            y = sla.cho_solve((L, True), b)
            mean = v0 + Nb @ y
            cov = Nb @ sla.cho_solve((L, True), Nb.T)
            logdet = 2.0 * np.sum(np.log(np.diag(L)))
        else:
            mean, cov, logdet, y = v0, np.zeros((N, N)), 0.0, np.zeros(0)
        logZ = c + 0.5 * k * log2pi - 0.5 * logdet + 0.5 * b @ y - 0.5 * v0 @ J @ v0 + h @ v0 - 0.5 * logdet_HH
        cov = 0.5 * (cov + cov.T)
        return mean[own], cov[np.ix_(own, own)], logZ
    rest = np.setdiff1d(np.arange(N), own)
    Hr, Ho = H[:, rest], H[:, own]
    Nb, _, logdet_HH, full = _nullspace(Hr, len(rest))
    if not full:
        raise NumericalError("the local message has deltas in the outgoing variable: no canonical form")
    if Hr.shape[0]:
        sol = np.linalg.lstsq(Hr, np.column_stack([dvec, -Ho]), rcond=None)[0]
    else:
        sol = np.zeros((len(rest), 1 + n))
    r0, R = sol[:, 0], sol[:, 1:]
    k = Nb.shape[1]
    T = np.zeros((N, n + k))
    T[own, :n] = np.eye(n)
    T[np.ix_(rest, np.arange(n))] = R
    T[np.ix_(rest, np.arange(n, n + k))] = Nb
    t0 = np.zeros(N)
    t0[rest] = r0
    Jw = T.T @ J @ T
    hw = T.T @ (h - J @ t0)
    q0 = -0.5 * t0 @ J @ t0 + h @ t0
    Woo, Wos, Wss = Jw[:n, :n], Jw[:n, n:], Jw[n:, n:]
    ho, hs = hw[:n], hw[n:]
    if k:
        _require_definite(Wss, J, "the local message is not finite along the eliminated variables")
        L = np.linalg.cholesky(0.5 * (Wss + Wss.T))
        X = sla.cho_solve((L, True), np.column_stack([Wos.T, hs]))
        W = Woo - Wos @ X[:, :n]
        xi = ho - Wos @ X[:, n]
        const = c + q0 + 0.5 * k * log2pi - np.sum(np.log(np.diag(L))) + 0.5 * hs @ X[:, n]
    else:
        W, xi, const = Woo, ho, c + q0
    return xi, 0.5 * (W + W.T), const - 0.5 * logdet_HH
