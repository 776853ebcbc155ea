"""A graph's node functions as stacked arrays: the terms of the exact method, read group by group.

Every node contributes the function it declares (:meth:`fgraph.Node.factor`; a generic composite its
inside graph). Nodes of one type with the same interfaces, edge dimensions and parameter shapes form a
group, and the group's function is read from one call of ``factor`` on a copy of its first node whose
declared parameters (:attr:`fgraph.Node.params`) are the group's, stacked along a new leading axis: a
node's function depends on its declared parameters and broadcasts over their leading (batch) axes, the
contract chains rely on too. The stacked answer is checked against the first and the last node's own
``factor``; a group where the stacked call fails or disagrees is read node by node.

Relations that make two edges equal (``x_a - x_b = 0``: an equality node, a measurement block's
``out = in``) are resolved here: the edges they join become one block of the unknown vector ``z``
(connected components of those relations) and the relations are dropped, which integrates each delta
with unit Jacobian, as the coarea formula does, and leaves a smaller system.
"""

from __future__ import annotations

import copy
import itertools
import operator
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from fgraph.exceptions import DimensionError, FGraphError, ScheduleError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.factor import checked_factor
from fgraph.model.graph import Graph, inside

__all__ = ["Relations", "Terms", "collect", "unit_signs"]


@dataclass(frozen=True, eq=False)
class Relations:
    """``k`` relation blocks of one shape: ``sum_q M_q[j] z(edges[j, q]) = 0`` for each ``j``.

    Attributes
    ----------
    edges : ndarray of int, shape (k, q)
        The edge (index into :attr:`Terms.names`) on each interface of each block.
    coeffs : tuple of ndarray
        ``q`` arrays of shape ``(k or 1, *batch, r, n_q)`` (a leading 1: the same for every block).
    """

    edges: np.ndarray
    coeffs: tuple


@dataclass(frozen=True, eq=False)
class Terms:
    """Every node's relations and Gaussian terms, with the blocks of ``z`` the edges are merged into.

    Attributes
    ----------
    names : tuple of str
        Every edge, inside composites too (named ``"<composite>/<edge>"``).
    block : ndarray of int, shape (E,)
        The block of ``z`` each edge is (edges made equal by a relation share one).
    offsets, bdims : ndarray of int, shape (B,)
        Offset in ``z`` and dimension of each block.
    relations : tuple of Relations
        The relations left after merging equal edges.
    gaussians : tuple of (ndarray, Gaussian)
        Groups of Gaussian terms: the edges ``(k,)`` they sit on and the terms, batch shape ``(k, *batch)``.
    batch_shape : tuple of int
        The nodes' batch axes, broadcast.
    index : dict of str to int
        The position of each edge in :attr:`names`.
    """

    names: tuple
    block: np.ndarray
    offsets: np.ndarray
    bdims: np.ndarray
    relations: tuple
    gaussians: tuple
    batch_shape: tuple
    index: dict

    @property
    def size(self) -> int:
        """The length ``N`` of ``z``."""
        return int(self.bdims.sum())

    def edge_offsets(self) -> dict:
        """``{edge: (offset, dim)}`` of every edge in ``z``."""
        o, n = self.offsets[self.block].tolist(), self.bdims[self.block].tolist()
        return dict(zip(self.names, zip(o, n)))

    def as_list(self) -> list:
        """The terms one by one: ``("rel", {edge: M})``, ``("can", edge, Gaussian)``, ``("mom", edge,
        Gaussian)`` (each with the node's own batch axes), for the saddle-point system."""
        out = []
        names = self.names
        for rel in self.relations:
            for j, row in enumerate(rel.edges.tolist()):
                out.append(("rel", {names[e]: M[j if len(M) > 1 else 0] for e, M in zip(row, rel.coeffs)}))
        for edges, msg in self.gaussians:
            a, B = msg.native()
            kind = "can" if msg.form == "canonical" else "mom"
            ls = msg.log_scale
            for j, e in enumerate(edges.tolist()):
                out.append((kind, names[e], Gaussian(msg.form, a[j], B[j], None if ls is None else ls[j])))
        return out


def collect(graph: Graph) -> Terms:
    """The terms of every node of ``graph`` (composites expanded from their inside graphs), grouped.

    Raises
    ------
    ScheduleError
        For an edge without a dimension, or nodes whose batch shapes do not broadcast.
    GraphError, DimensionError
        From a node's ``factor`` (:func:`fgraph.model.factor.checked_factor`).
    """
    names: list = []
    dims: list = []
    index: dict = {}
    rels: list = []
    gauss: list = []
    # the graphs whose nodes are read next, all at once: (graph, path prefix, {inside edge: outer name});
    # the inside graphs of a level's composites form the next level, so like composites share their groups
    level = [(graph, "", {})]
    while level:
        groups: dict = {}  # (type, interfaces[, node]) -> (nodes, their edges (k, q) in chunks, their paths)
        for g, prefix, rename in level:
            tables = g.wiring().live()
            local = _add_edges(g, prefix, rename, names, dims, index)
            for t in tables:
                sub_names, sub_nodes, wires = t.read()
                key = (t.cls, t.interfaces, id(sub_nodes[0])) if sub_nodes[0].per_step else (t.cls, t.interfaces)
                grp = groups.get(key)
                if grp is None:
                    grp = groups[key] = ([], [], [], [])
                grp[0].extend(sub_nodes)
                grp[1].append(wires if local is None else local[wires])
                grp[2].append((prefix, sub_names))
                grp[3].append(t)
        level = []
        edge_dims = np.concatenate(dims) if len(dims) > 1 else dims[0]
        for key, (nodes, chunks, named, tables) in groups.items():
            ifaces = key[1]
            wires = chunks[0] if len(chunks) == 1 else np.concatenate(chunks)
            paths = _Paths(named)
            for sel in _same_rows(edge_dims[wires]):
                part_nodes = nodes if len(sel) == len(nodes) else [nodes[j] for j in sel.tolist()]
                part_wires = wires[sel]
                gdims = dict(zip(ifaces, edge_dims[part_wires[0]].tolist()))
                # (the parameters stacked in the table, where the group is one table's)
                cols = tables[0].columns if len(tables) == 1 else None
                fac = _group_factor(part_nodes, gdims, cols and (
                    lambda attr, c=cols, s=sel, ns=part_nodes: c[attr].take(s, [getattr(n, attr, None) for n in ns])))
                if fac is None:  # composites meaning their inside graphs
                    for j, node in zip(sel.tolist(), part_nodes):
                        level.append((inside(node), paths[j] + "/",
                                      {i: names[w] for i, w in zip(ifaces, wires[j].tolist())}))
                    continue
                col = {i: q for q, i in enumerate(ifaces)}
                for part, sub in fac:
                    w = part_wires if len(sub) == len(part_wires) else part_wires[np.asarray(sub, dtype=np.intp)]
                    for block in part.relations:
                        rels.append(Relations(w[:, [col[i] for i in block]], tuple(block.values())))
                    for iface, msg in part.gaussians.items():
                        gauss.append((w[:, col[iface]], msg))
    return _merge(tuple(names), np.concatenate(dims) if len(dims) > 1 else dims[0], rels, gauss, index)


class _Paths:
    """The paths (``prefix + name``) of a group's nodes, from its chunks ``[(prefix, names)]``, made when read."""

    __slots__ = ("named", "_flat")

    def __init__(self, named: list):
        self.named, self._flat = named, None

    def __getitem__(self, j: int) -> str:
        if self._flat is None:
            self._flat = [p + n if p else n for p, names in self.named for n in names]
        return self._flat[j]


def _add_edges(g: Graph, prefix: str, rename: dict, names: list, dims: list, index: dict):
    """Number the edges of ``g`` not numbered yet (an inside graph's terminal edges are its composite's).

    Returns
    -------
    ndarray of int, shape (E_g,), or None
        The number (in ``names``) of each of ``g``'s edges by its own number in ``g.wiring()``; None where
        the two agree (the outer graph).
    """
    try:
        edge_dims = np.fromiter(map(_DIM, g.edges.values()), dtype=np.intp, count=len(g.edges))
    except TypeError:  # (None: an edge without a dimension, -1 here)
        edge_dims = np.array([-1 if d is None else d for d in map(_DIM, g.edges.values())], dtype=np.intp)
    outer = not index and not prefix  # (the outer graph: numbered as its wiring numbers them)
    keys = list(g.edges) if outer or not prefix else [rename.get(e, prefix + e) for e in g.edges]
    if outer or not index:
        fresh, new_dims = keys, edge_dims
    else:
        known = list(map(index.__contains__, keys))
        fresh = [k for k, old in zip(keys, known) if not old]
        new_dims = edge_dims[~np.array(known, dtype=bool)]
    if len(new_dims) and new_dims.min() < 0:
        raise ScheduleError(f"edge {fresh[int(np.argmin(new_dims))]!r} has no dimension: connect a node that "
                            f"fixes it")
    if outer:
        names.extend(keys)
        dims.append(edge_dims)
        index.update(g.wiring().index)
        return None
    start = len(names)
    names.extend(fresh)
    dims.append(new_dims)
    index.update(zip(fresh, range(start, start + len(fresh))))
    return np.array(list(map(index.__getitem__, keys)), dtype=np.intp)


def _same_rows(a: np.ndarray) -> list:
    """The positions of equal rows of ``a (k, q)``, one index array per distinct row."""
    if len(a) <= 1 or not (a != a[0]).any():
        return [np.arange(len(a))]
    _, inv = np.unique(a, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    return [np.flatnonzero(inv == u) for u in range(int(inv.max()) + 1)]


def _param_key(node) -> object:
    """What a node's function shares with others of its type: the shapes of its declared parameters."""
    out = []
    for attr, _ in type(node).params:
        v = getattr(node, attr, None)
        if isinstance(v, Gaussian):
            out.append((v.form, v.batch_shape, v.dim, v.log_scale is None))
        else:
            out.append(np.shape(v))
    return tuple(out)


def _group_factor(nodes: list, dims: dict, take=None):
    """The function of ``k`` like nodes as ``[(Factor with leading axis over nodes, node positions)]``,
    or None for composites that mean their inside graphs; ``take(attr)``, where given, is the nodes'
    parameter ``attr`` stacked (:meth:`fgraph.model.columns.Column.take`) or None."""
    first = checked_factor(nodes[0], dims)
    if first is None:
        return None
    k = len(nodes)
    if k == 1:
        return [(_leading(first, 1), [0])]
    stacked = _stacked(nodes, take)
    if stacked is None:  # parameters of different shapes or forms: by their shapes
        by: dict = {}
        for j, n in enumerate(nodes):
            by.setdefault(_param_key(n), []).append(j)
        if len(by) > 1:
            out = []
            for pos in by.values():
                out += [(f, [pos[q] for q in sub]) for f, sub in _group_factor([nodes[j] for j in pos], dims)]
            return out
    else:
        try:
            fac = checked_factor(stacked, dims)
            if (fac is not None and _agrees(fac, first, 0, k)
                    and _agrees(fac, checked_factor(nodes[-1], dims), k - 1, k)):
                return [(_leading(fac, k), range(k))]
        except (FGraphError, ValueError, TypeError, IndexError):
            pass  # a node type whose function does not broadcast over stacked parameters: one by one
    return [(_leading(first, 1), [0])] + [(_leading(checked_factor(n, dims), 1), [j])
                                           for j, n in enumerate(nodes[1:], 1)]


_DIM = operator.attrgetter("dim")
_FORM, _LOG_SCALE = operator.attrgetter("form"), operator.attrgetter("log_scale")
#: The native parameters of each form that node parameters take (read without conversion).
_NATIVE = {"moments": (operator.attrgetter("mean"), operator.attrgetter("cov")),
           "canonical": (operator.attrgetter("xi"), operator.attrgetter("precision"))}


def _stacked(nodes: list, take=None):
    """A copy of the first node whose declared parameters are all nodes', stacked on a new leading axis, or
    None where they differ in shape or form; ``take`` as in :func:`_group_factor`."""
    rep = copy.copy(nodes[0])
    for attr, _ in type(rep).params:
        value = None if take is None else take(attr)
        if value is not None:
            object.__setattr__(rep, attr, value)
            continue
        vals = [getattr(n, attr) for n in nodes]
        try:
            if isinstance(vals[0], Gaussian):
                form, scaled = vals[0].form, vals[0].log_scale is not None
                scales = list(map(_LOG_SCALE, vals))
                unscaled = sum(map(operator.is_, scales, itertools.repeat(None)))  # (no == on arrays)
                if (set(map(type, vals)) != {Gaussian} or set(map(_FORM, vals)) != {form}
                        or unscaled != (0 if scaled else len(vals))):
                    return None
                first, second = _NATIVE.get(form, (None, None))
                if first is None:
                    return None
                a = np.array(list(map(first, vals)), dtype=float)
                B = np.array(list(map(second, vals)), dtype=float)
                value = Gaussian(form, a, B, np.array(scales, dtype=float) if scaled else None)
            else:
                value = np.array([np.asarray(v, float) for v in vals])
        except (ValueError, TypeError):  # (shapes that do not stack)
            return None
        object.__setattr__(rep, attr, value)
    return rep


def _element(x: np.ndarray, j: int, k: int, core: int) -> np.ndarray:
    """Node ``j``'s part of a stacked array (without a leading node axis: the same for every node)."""
    x = np.asarray(x)
    if x.ndim == core:
        return x
    if x.shape[0] != k:
        raise DimensionError(f"stacked factor array of shape {x.shape} has no leading axis of {k} nodes")
    return x[j]


def _agrees(stacked, own, j: int, k: int) -> bool:
    """Whether node ``j``'s part of the stacked function is its own function (same shapes, same values)."""
    if own is None or len(stacked.relations) != len(own.relations) or stacked.gaussians.keys() != own.gaussians.keys():
        return False
    for sb, ob in zip(stacked.relations, own.relations):
        if sb.keys() != ob.keys():
            return False
        for i, M in sb.items():
            if not _same(_element(M, j, k, 2), ob[i]):
                return False
    for i, msg in stacked.gaussians.items():
        o = own.gaussians[i]
        if msg.form != o.form or (msg.log_scale is None) != (o.log_scale is None):
            return False
        a, B = msg.native()
        oa, oB = o.native()
        if not (_same(_element(a, j, k, 1), oa) and _same(_element(B, j, k, 2), oB)):
            return False
        if o.log_scale is not None and not _same(_element(msg.log_scale, j, k, 0), o.log_scale):
            return False
    return True


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


class _Leading:
    """A node group's function with a leading node axis on every array (1 where shared)."""

    __slots__ = ("relations", "gaussians")

    def __init__(self, relations, gaussians):
        self.relations, self.gaussians = relations, gaussians


def _leading(fac, k: int) -> _Leading:
    rels = []
    for block in fac.relations:
        rels.append({i: _lead(M, k, 2) for i, M in block.items()})
    gs = {}
    for i, msg in fac.gaussians.items():
        a, B = msg.native()
        if k == 1 or len(msg.batch_shape) == 0 or msg.batch_shape[0] != k:
            a, B = _lead(a, 1, 1), _lead(B, 1, 2)
            ls = None if msg.log_scale is None else np.asarray(msg.log_scale, float)[None]
            if k > 1:  # (a term shared by every node of the group)
                a, B = np.repeat(a, k, axis=0), np.repeat(B, k, axis=0)
                ls = None if ls is None else np.repeat(ls, k, axis=0)
        else:
            ls = msg.log_scale
        gs[i] = Gaussian(msg.form, a, B, ls)
    return _Leading(rels, gs)


def _lead(x, k: int, core: int) -> np.ndarray:
    """``x`` with a leading node axis: its own when stacked over ``k > 1`` nodes, else a new one of 1."""
    x = np.asarray(x, float)
    if k > 1 and x.ndim > core:
        return x
    return x[None]


def unit_signs(M: np.ndarray) -> np.ndarray:
    """``1`` where ``M[j] (..., n, n)`` is ``I`` (over all its batch axes), ``-1`` where it is ``-I``, else ``0``;
    shape ``(k,)``."""
    k, n = M.shape[0], M.shape[-1]
    if M.shape[-2] != n:
        return np.zeros(k)
    flat = M.reshape(k, -1, n, n)
    s = flat[:, 0, 0, 0]
    ok = (np.abs(s) == 1.0) & np.all(flat == s[:, None, None, None] * np.eye(n), axis=(1, 2, 3))
    return np.where(ok, s, 0.0)


def _merge(names, dims, rels, gauss, index) -> Terms:
    """Edges made equal by a relation ``x_a - x_b = 0`` become one block; those relations are dropped."""
    E = len(names)
    pa, pb, kept = [], [], []
    for rel in rels:
        if rel.edges.shape[1] == 2 and all(M.shape[-2] == M.shape[-1] for M in rel.coeffs) \
                and rel.coeffs[0].shape[-1] == rel.coeffs[1].shape[-1]:
            sa, sb = unit_signs(rel.coeffs[0]), unit_signs(rel.coeffs[1])
            copy_ = np.broadcast_to((sa != 0) & (sb == -sa), (len(rel.edges),))
            if copy_.any():
                pa.append(rel.edges[copy_, 0])
                pb.append(rel.edges[copy_, 1])
                rest = ~copy_
                if rest.any():
                    kept.append(Relations(rel.edges[rest], tuple(M if len(M) == 1 else M[rest] for M in rel.coeffs)))
                continue
        kept.append(rel)
    if pa:
        a, b = np.concatenate(pa), np.concatenate(pb)
        adj = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(E, E))
        _, label = connected_components(adj, directed=False)
    else:
        label = np.arange(E)
    nb = int(label.max()) + 1 if E else 0
    bdims = np.zeros(nb, dtype=np.intp)
    bdims[label] = dims  # (edges of one block have one dimension: the relation's shape says so)
    offsets = np.concatenate([[0], np.cumsum(bdims)[:-1]]).astype(np.intp) if nb else np.zeros(0, np.intp)
    shapes = [M.shape[1:-2] for rel in kept for M in rel.coeffs] + [msg.batch_shape[1:] for _, msg in gauss]
    try:
        batch = tuple(np.broadcast_shapes(*shapes)) if shapes else ()
    except ValueError:
        raise ScheduleError(f"the nodes' batch shapes {sorted(set(shapes))} do not broadcast") from None
    return Terms(names=names, block=label.astype(np.intp), offsets=offsets, bdims=bdims, relations=tuple(kept),
                 gaussians=tuple(gauss), batch_shape=batch, index=index)
