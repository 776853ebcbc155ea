"""Random cycle-free factor graphs with every node type, degenerate priors and clamps mixed in."""

from __future__ import annotations

import numpy as np

import fgraph as fg


class Noisy(fg.Composite):
    """A user composite without shortcut rules: ``out = M in + w``, ``w ~ N(0, Q)``."""

    interfaces, outputs, kind, label = ("out", "in"), ("out",), "noisy", "M+w"

    def __init__(self, M, Q):
        super().__init__()
        self.M = np.asarray(M, float)
        self.Q = np.asarray(Q, float)

    def build(self, g):
        g.matmul(self.M, "mx", "in", name="M", label="M")
        g.source("w", np.zeros(len(self.Q)), self.Q, name="w")
        g.addition("out", "mx", "w", name="plus")


def _spd(rng, n, scale=1.0):
    X = rng.standard_normal((n, n))
    return scale * (X @ X.T / n + 0.5 * np.eye(n))


def _psd_singular(rng, n):
    r = rng.integers(0, n)  # rank 0 .. n-1
    X = rng.standard_normal((n, r))
    return X @ X.T


def _matrix(rng, m, n):
    A = rng.standard_normal((m, n)) / np.sqrt(n)
    if m == n:
        A += 0.5 * np.eye(n)
    return A


def random_source_kwargs(rng, n, degenerate=True):
    """Keyword arguments of a Gaussian source in a random parametrisation (sometimes degenerate)."""
    mean = rng.standard_normal(n)
    kind = rng.choice(["cov", "cov", "cov", "prec", "prec", "prec", "point", "vague"]
                      if degenerate else ["cov", "prec"])
    if kind == "cov":
        return dict(mean=mean, cov=_spd(rng, n))
    if kind == "prec":
        W = _spd(rng, n)
        return dict(precision=W, xi=W @ mean)
    if kind == "point":
        return dict(mean=mean, cov=np.zeros((n, n)))
    if kind == "vague":
        return dict(precision=np.zeros((n, n)))
    if kind == "cov_singular":
        return dict(mean=mean, cov=_psd_singular(rng, n))
    W = _psd_singular(rng, n)
    return dict(precision=W, xi=W @ mean)


def random_tree(rng, n_factors: int, max_dim: int = 5, degenerate: bool = True, composites: bool = True):
    """A random cycle-free graph with about ``n_factors`` factors.

    Grows a tree from one node by attaching new nodes to open half edges; finally closes some open edges
    with sources or observations (some of them clamps) and observes some full edges a third time (automatic
    equality nodes).
    """
    g = fg.Graph("random tree")
    open_edges: list[str] = []
    counter = [0]

    def new_edge(dim):
        counter[0] += 1
        name = f"e{counter[0]}"
        g.variable(name, dim)
        open_edges.append(name)
        return name

    def dim_of(e):
        return g.edges[e].dim

    first = new_edge(int(rng.integers(1, max_dim + 1)))
    g.source(first, **random_source_kwargs(rng, dim_of(first), degenerate))
    kinds = ["matmul", "matmul", "addition", "subtraction", "equality", "observe", "source"]
    if composites:
        kinds += ["measurement", "input", "stack", "noisy"]
    while len(g.nodes) < n_factors:
        if not open_edges:
            e = new_edge(int(rng.integers(1, max_dim + 1)))
            g.source(e, **random_source_kwargs(rng, dim_of(e), degenerate))
            continue
        e = open_edges.pop(int(rng.integers(len(open_edges))))
        n = dim_of(e)
        kind = rng.choice(kinds)
        if kind == "matmul":
            m = int(rng.integers(1, max_dim + 1))
            if rng.random() < 0.5:
                g.matmul(_matrix(rng, m, n), new_edge(m), e)
            else:
                g.matmul(_matrix(rng, n, m), e, new_edge(m))
        elif kind in ("addition", "subtraction"):
            role = rng.integers(3)
            a, b = new_edge(n), new_edge(n)
            ends = [a, b]
            ends.insert(int(role), e)
            getattr(g, kind)(*ends)
        elif kind == "equality":
            k = int(rng.integers(2, 4))
            g.equality(e, *[new_edge(n) for _ in range(k)])
        elif kind == "observe":
            r = rng.random()
            if r < 0.15 and degenerate:
                g.clamp(e, rng.standard_normal(n))
            elif r < 0.3 and degenerate:
                g.observe(e, rng.standard_normal(n), precision=_spd(rng, n))
            else:
                g.observe(e, rng.standard_normal(n), _spd(rng, n))
        elif kind == "source":
            g.source(e, **random_source_kwargs(rng, n, degenerate))
        elif kind == "measurement":
            m = int(rng.integers(1, max_dim + 1))
            C = _matrix(rng, m, n)
            if rng.random() < 0.5:
                g.measurement(C, new_edge(n), e, new_edge(m))
            else:
                g.measurement(C, e, new_edge(n), new_edge(m))
        elif kind == "input":
            m = int(rng.integers(1, max_dim + 1))
            B = _matrix(rng, n, m)
            role = rng.integers(2)
            if role == 0:
                g.input_block(B, e, new_edge(n), new_edge(m))
            else:
                g.input_block(B, new_edge(n), e, new_edge(m))
        elif kind == "stack":
            n2 = int(rng.integers(1, max_dim + 1))
            if rng.random() < 0.5 and n >= 2:
                n1 = int(rng.integers(1, n))
                a, b = new_edge(n1), new_edge(n - n1)
                g.add(fg.Stack(n1, n - n1), e, a, b)
            else:
                b = new_edge(n2)
                g.add(fg.Stack(n, n2), new_edge(n + n2), e, b)
        elif kind == "noisy":
            m = int(rng.integers(1, max_dim + 1))
            g.add(Noisy(_matrix(rng, m, n), _spd(rng, m)), new_edge(m), e)
    # close most open edges with information, leave some open
    for e in list(open_edges):
        r = rng.random()
        n = dim_of(e)
        if r < 0.45:
            g.observe(e, rng.standard_normal(n), _spd(rng, n))
        elif r < 0.75:
            g.source(e, **random_source_kwargs(rng, n, degenerate))
        elif r < 0.82 and degenerate:
            g.clamp(e, rng.standard_normal(n))
    # a third connection on some full edges (automatic equality nodes)
    full = [e for e, ed in g.edges.items() if len(ed.ends) == 2]
    for e in rng.permutation(full)[: max(1, len(full) // 8)] if full else []:
        g.observe(str(e), rng.standard_normal(dim_of(str(e))), _spd(rng, dim_of(str(e))))
    return g


def random_loopy(rng, n_factors: int, loops: int = 3, max_dim: int = 4, degenerate: bool = True):
    """A random graph with cycles: :func:`random_tree` (every node type) with ``loops`` soft relations
    between random pairs of its edges, ``d = M a - b`` observed near zero (``M`` random, or the identity
    where the dimensions agree), each closing a cycle through the tree (edges met a third time get
    automatic equality nodes)."""
    g = random_tree(rng, n_factors, max_dim=max_dim, degenerate=degenerate)
    names = list(g.edges)
    for k in range(loops):
        if len(names) < 2:
            break
        a, b = (str(e) for e in rng.choice(names, size=2, replace=False))
        na, nb = g.edges[a].dim, g.edges[b].dim
        if na == nb and rng.random() < 0.5:
            u = a
        else:
            u = f"loop{k}_u"
            g.matmul(_matrix(rng, nb, na), u, a)
        d = f"loop{k}_d"
        g.subtraction(d, u, b)
        g.observe(d, np.zeros(nb), _spd(rng, nb))
    return g
