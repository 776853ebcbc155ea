"""A node table's declared parameters, stacked while the graph is built (see :mod:`fgraph.model.wiring`).

Each declared parameter (:attr:`fgraph.Node.params`) of a table's nodes is a :class:`Column`: the values
of one kind (a Gaussian of one form and shape, or an array of one shape) go into one buffer that grows by
doubling, so that reading a group of nodes' parameters stacked on a leading axis is one fancy index per
array instead of a walk over the nodes. Values of no stackable kind are marked and read node by node.

Each row also keeps the value object it stacked, and :meth:`Column.take` given the rows' nodes checks that
every node still holds that object: a parameter reassigned on a node after it joined the graph makes the
group's stacked values void (the caller reads the nodes one by one), never stale.

Examples
--------
>>> import numpy as np
>>> from fgraph.messages.gaussian import Gaussian
>>> col = Column()
>>> for m in (0.0, 1.0, 2.0):
...     col.append(Gaussian.moments([m], [[1.0]]))
>>> col.take(np.array([2, 0])).mean.tolist()
[[2.0], [0.0]]
"""

from __future__ import annotations

import array

import numpy as np

from fgraph.messages.gaussian import Gaussian

__all__ = ["Column"]

_FORMS = frozenset({"moments", "canonical"})


def _parts(value) -> tuple:
    """``(kind, arrays)`` of a parameter value, or ``(None, None)`` for one that does not stack."""
    if type(value) is Gaussian:
        if value.form not in _FORMS:
            return None, None
        a, B = value.native()  # (a message's own arrays; the buffers read them as floats)
        ls = value.log_scale
        if ls is None:
            return ("g", value.form, a.shape, B.shape, None), (a, B)
        return ("g", value.form, a.shape, B.shape, ls.shape), (a, B, ls)
    try:
        arr = np.asarray(value, float)
    except (TypeError, ValueError):
        return None, None
    return ("a", arr.shape), (arr,)


def _stacked(values: list):
    """``(kind, arrays stacked on a leading axis)`` of values all of one kind (as :func:`_parts` tells it),
    or None."""
    first = values[0]
    kind, parts = _parts(first)
    if kind is None:
        return None
    k = len(values)
    if all(v is first for v in values):
        return kind, tuple(np.broadcast_to(p, (k,) + np.shape(p)) for p in parts)
    if kind[0] == "a":
        try:
            arr = np.array(values, dtype=float)
        except (TypeError, ValueError):
            return None
        return (kind, (arr,)) if arr.shape == (k,) + kind[1] else None
    if any(type(v) is not Gaussian or v.form != kind[1] or (v.log_scale is None) != (kind[4] is None)
           for v in values):
        return None
    natives = [v.native() for v in values]
    arrays = [[a for a, _ in natives], [B for _, B in natives]]
    if kind[4] is not None:
        arrays.append([v.log_scale for v in values])
    try:
        stacked = tuple(np.array(a, dtype=float) for a in arrays)
    except (TypeError, ValueError):
        return None
    if any(s.shape != (k,) + shape for s, shape in zip(stacked, kind[2:])):
        return None
    return kind, stacked


class _Buffer:
    """Arrays of one kind of value, stacked on a leading axis with room to grow."""

    __slots__ = ("kind", "arrays", "n")

    def __init__(self, kind: tuple, parts: tuple):
        self.kind, self.n = kind, 0
        self.arrays = [np.empty((4,) + p.shape) for p in parts]

    def push(self, parts: tuple) -> int:
        n = self.n
        arrays = self.arrays
        if n == len(arrays[0]):
            grown = []
            for arr in arrays:
                new = np.empty((2 * n,) + arr.shape[1:])
                new[:n] = arr
                grown.append(new)
            arrays = self.arrays = grown
        for arr, p in zip(arrays, parts):
            arr[n] = p
        self.n = n + 1
        return n

    def push_many(self, parts: tuple) -> range:
        """Add the rows of ``parts`` (each stacked on a leading axis); returns their positions."""
        n, k = self.n, len(parts[0])
        arrays = self.arrays
        if n + k > len(arrays[0]):
            size = max(2 * len(arrays[0]), n + k)
            grown = []
            for arr in arrays:
                new = np.empty((size,) + arr.shape[1:])
                new[:n] = arr[:n]
                grown.append(new)
            arrays = self.arrays = grown
        for arr, p in zip(arrays, parts):
            arr[n:n + k] = p
        self.n = n + k
        return range(n, n + k)

    def copy(self) -> "_Buffer":
        new = _Buffer.__new__(_Buffer)
        new.kind, new.n, new.arrays = self.kind, self.n, [a.copy() for a in self.arrays]
        return new


class Column:
    """One declared parameter of a node table's rows, stacked by kind.

    Attributes
    ----------
    kind : array.array of int64
        Per row: its buffer, ``-1`` for a value that does not stack.
    pos : array.array of int64
        Per row: its position in that buffer.
    """

    __slots__ = ("kinds", "bufs", "kind", "pos", "refs")

    def __init__(self):
        self.kinds: dict = {}
        self.bufs: list = []
        self.kind = array.array("q")
        self.pos = array.array("q")
        self.refs: list = []  # per row, the value object stacked

    def append(self, value) -> None:
        """Add a row holding ``value``."""
        self.refs.append(value)
        kind, parts = _parts(value)
        if kind is None:
            self.kind.append(-1)
            self.pos.append(-1)
            return
        k = self.kinds.get(kind)
        if k is None:
            k = self.kinds[kind] = len(self.bufs)
            self.bufs.append(_Buffer(kind, parts))
        self.kind.append(k)
        self.pos.append(self.bufs[k].push(parts))

    def extend(self, values: list) -> None:
        """Add a row for each of ``values``: one stacked copy where they are all of one kind (one object
        repeated, or arrays, or Gaussians of one form and shapes), else row by row."""
        stacked = _stacked(values)
        if stacked is None:
            for v in values:
                self.append(v)
            return
        kind, parts = stacked
        k = self.kinds.get(kind)
        if k is None:
            k = self.kinds[kind] = len(self.bufs)
            self.bufs.append(_Buffer(kind, tuple(p[0] for p in parts)))
        pos = self.bufs[k].push_many(parts)
        self.refs.extend(values)
        self.kind.extend([k] * len(values))
        self.pos.extend(pos)

    def keep(self, rows: list) -> None:
        """Keep only ``rows`` (the live rows of a compacted table)."""
        self.kind = array.array("q", np.frombuffer(self.kind, dtype=np.int64)[rows].tobytes())
        self.pos = array.array("q", np.frombuffer(self.pos, dtype=np.int64)[rows].tobytes())
        self.refs = [self.refs[r] for r in rows]

    def copy(self) -> "Column":
        new = Column()
        new.kinds, new.bufs = dict(self.kinds), [b.copy() for b in self.bufs]
        new.kind, new.pos = array.array("q", self.kind), array.array("q", self.pos)
        new.refs = list(self.refs)
        return new

    def take(self, rows: np.ndarray, current=None):
        """The values of ``rows (k,)`` stacked on a new leading axis (a Gaussian or an array), or None
        where they are not all of one stackable kind, or where ``current`` (the rows' values now, in the
        order of ``rows``) holds another object than the one stacked for a row."""
        kinds = np.frombuffer(self.kind, dtype=np.int64)[rows]
        if not len(kinds):
            return None
        if current is not None:
            refs = self.refs
            if any(v is not refs[r] for v, r in zip(current, rows.tolist())):
                return None
        k = int(kinds[0])
        if k < 0 or (kinds != k).any():
            return None
        pos = np.frombuffer(self.pos, dtype=np.int64)[rows]
        buf = self.bufs[k]
        arrays = [arr[pos] for arr in buf.arrays]
        if buf.kind[0] == "a":
            return arrays[0]
        return Gaussian(buf.kind[1], arrays[0], arrays[1], arrays[2] if len(arrays) == 3 else None)
