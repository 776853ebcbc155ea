"""Dense reference inference for any factor graph: the joint Gaussian of all edges, conditioned directly.

Independent of the engine's message passing: every edge is a block of one big vector ``x``. Each node
contributes the function it declares (:meth:`fgraph.Node.factor`, read here directly, not through the
engine's elimination; a generic composite its inside graph): its Gaussian terms (sources, observations) give
a quadratic ``-x'Jx/2 + h'x + c``, its linear relations (equality, sum, matrix), clamps and the null
directions of singular covariances give linear constraints ``H x = d``. A term's scale enters ``c`` as the
message defines it (``exp(log_scale) N(mean, cov)``, ``exp(log_scale - x'Wx/2 + xi'x)``). The
posterior is the Gaussian restricted to the constraint set, solved from the KKT system

    [[J, H'], [H, 0]] [x; lam] = [h; d],

whose inverse's top-left block is the posterior covariance. The log evidence uses the same system:
``log Z = c + (N - r)/2 log 2 pi - log|det KKT|/2 - x*'Jx*/2 + h'x*`` (coarea formula for the deltas,
``det KKT = (-1)^r det(HH') det(N'JN)``).
"""

from __future__ import annotations

import numpy as np

import fgraph as fg

LOG2PI = np.log(2 * np.pi)


class DenseModel:
    """The dense joint of a graph; composites are expanded from their inside graphs."""

    def __init__(self, graph: fg.Graph, batch_index=(), nodes=None):
        self.idx = batch_index
        self.offsets: dict[str, tuple[int, int]] = {}
        self.N = 0
        self._terms = []
        self._collect(graph, prefix="", rename={}, only=None if nodes is None else set(nodes))
        N = self.N
        self.J = np.zeros((N, N))
        self.h = np.zeros(N)
        self.c = 0.0
        rows, rhs = [], []
        for kind, *data in self._terms:
            if kind == "soft":
                sl, J, h, c = data
                self.J[sl, sl] += J
                self.h[sl] += h
                self.c += c
            else:
                blocks, d = data
                r = next(iter(blocks.values())).shape[0]
                row = np.zeros((r, N))
                for name, M in blocks.items():
                    o, n = self.offsets[name]
                    row[:, o:o + n] += M
                rows.append(row)
                rhs.append(d)
        self.H = np.vstack(rows) if rows else np.zeros((0, N))
        self.d = np.concatenate(rhs) if rhs else np.zeros(0)

    # ------------------------------------------------------------------ assembly
    def _take(self, a, core):
        """One batch element of ``a`` (batch axes right-aligned with the index; size-1 axes broadcast)."""
        a = np.asarray(a, float)
        nb = a.ndim - core
        if not self.idx or nb <= 0:
            return a
        idx = self.idx[len(self.idx) - nb:]
        return a[tuple(0 if a.shape[k] == 1 else i for k, i in enumerate(idx))]

    def _b(self, a):
        return self._take(a, 2)

    def _bv(self, a):
        return self._take(a, 1)

    def _collect(self, g, prefix, rename, only=None):
        def en(e):
            return rename.get(e, prefix + e)

        for e in g.edges.values():
            if only is not None and not any(n in only for n, _ in e.ends):
                continue
            name = en(e.name)
            if name not in self.offsets:
                self.offsets[name] = (self.N, e.dim)
                self.N += e.dim
        for nname, node in g.nodes.items():
            if only is not None and nname not in only:
                continue
            w = {i: en(e) for i, e in g.conn[nname].items()}
            fac = node.factor({i: self.offsets[w[i]][1] for i in node.interfaces})
            if fac is None:  # a generic composite means its inside graph
                self._collect(fg.inside(node), prefix + nname + "/", {i: w[i] for i in node.interfaces})
                continue
            for block in fac.relations:
                mats = {w[i]: self._b(M) for i, M in block.items()}
                self._add_hard(mats, next(iter(mats.values())).shape[0])
            for iface, msg in fac.gaussians.items():
                self._add_gaussian(w[iface], msg)

    def _add_hard(self, blocks, r, d=None):
        # merge repeated variables (e.g. in1 and in2 on the same edge cannot happen in a valid graph)
        self._terms.append(("hard", blocks, np.zeros(r) if d is None else d))

    def _add_gaussian(self, name, msg: fg.Gaussian):
        o, n = self.offsets[name]
        sl = slice(o, o + n)
        ls = 0.0 if msg.log_scale is None else float(self._take(msg.log_scale, 0))
        if msg.form == "canonical":  # exp(ls - x'Wx/2 + xi'x)
            self._terms.append(("soft", sl, self._b(msg.precision), self._bv(msg.xi), ls))
            return
        m, V = self._bv(msg.mean), self._b(msg.cov)  # exp(ls) N(m, V): a density on the range of V
        w, U = np.linalg.eigh(V)
        top = np.max(np.abs(w)) if w.size else 0.0
        keep = w > 1e-12 * top if top > 0 else np.zeros(n, bool)
        U1, U0, w1 = U[:, keep], U[:, ~keep], w[keep]
        P = (U1 / w1) @ U1.T
        c = ls - 0.5 * (keep.sum() * LOG2PI + np.sum(np.log(w1)) + m @ P @ m)
        self._terms.append(("soft", sl, P, P @ m, c))
        if (~keep).any():
            self._terms.append(("hard", {name: U0.T}, U0.T @ m))

    # ------------------------------------------------------------------ solving
    def solve(self):
        """Posterior mean, covariance and log evidence; raises ValueError if improper or inconsistent."""
        N, r = self.N, self.H.shape[0]
        if r and np.linalg.matrix_rank(self.H) < r:
            raise ValueError("redundant or contradictory constraints")
        K = np.zeros((N + r, N + r))
        K[:N, :N] = self.J
        K[:N, N:] = self.H.T
        K[N:, :N] = self.H
        rhs = np.concatenate([self.h, self.d])
        # properness: J positive definite on the null space of H
        if r:
            _, s, vt = np.linalg.svd(self.H)
            Nb = vt[r:].T
        else:
            Nb = np.eye(N)
        if Nb.shape[1]:
            lam = np.linalg.eigvalsh(Nb.T @ self.J @ Nb)
            if lam.min() <= 1e-9 * max(1.0, lam.max()):
                raise ValueError("improper posterior")
        sol = np.linalg.solve(K, rhs)
        x = sol[:N]
        Kinv = np.linalg.solve(K, np.eye(N + r))
        cov = Kinv[:N, :N]
        cov = 0.5 * (cov + cov.T)
        sign, logdet = np.linalg.slogdet(K)
        logZ = self.c + 0.5 * (N - r) * LOG2PI - 0.5 * logdet - 0.5 * x @ self.J @ x + self.h @ x
        self.mean, self.cov, self.logZ = x, cov, logZ
        return x, cov, logZ

    def representable(self, edge) -> bool:
        """Whether the integral of these factors over everything but ``edge`` is a Gaussian message:
        a finite measure on ``edge`` (moment form) or a function of it without deltas (canonical form)."""
        N = self.N
        o, n = self.offsets[edge]
        own = np.arange(o, o + n)
        rest = np.setdiff1d(np.arange(N), own)

        def pd_on_null(H, J):
            if H.shape[0]:
                u, s, vt = np.linalg.svd(H)
                rank = int(np.sum(s > 1e-10 * max(1.0, s.max())))
                Nb = vt[rank:].T
            else:
                Nb = np.eye(J.shape[0])
            if not Nb.shape[1]:
                return True
            lam = np.linalg.eigvalsh(Nb.T @ J @ Nb)
            return lam.min() > 1e-9 * max(1.0, lam.max())

        if pd_on_null(self.H, self.J):  # a proper, finite measure on the edge
            return True
        Hr = self.H[:, rest]
        full = Hr.shape[0] == 0 or np.linalg.matrix_rank(Hr) == Hr.shape[0]
        return bool(full and pd_on_null(Hr, self.J[np.ix_(rest, rest)]))

    def marginal(self, edge):
        o, n = self.offsets[edge]
        return self.mean[o:o + n], self.cov[o:o + n, o:o + n]

    def joint(self, edges):
        idx = np.concatenate([np.arange(self.offsets[e][0], self.offsets[e][0] + self.offsets[e][1])
                              for e in edges])
        return self.mean[idx], self.cov[np.ix_(idx, idx)]


def dense_posterior(graph: fg.Graph, batch_index=()):
    """Solve the dense model of ``graph`` (one batch element); returns the model with results attached."""
    model = DenseModel(graph, batch_index)
    model.solve()
    return model
