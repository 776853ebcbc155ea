"""Messages as arrays, and their statuses from their values.

A :class:`MessageStore` holds many messages in one pair of arrays per edge dimension (vectors ``(M, d)``
and matrices ``(M, d, d)`` of each message in its own form), with a form-and-status code per message and
the time it last changed, so that gathering stacked inputs and scattering stacked outputs are array
indexing. :func:`statuses` classifies stacked matrices from their values. Used by the compiled update
sequences of :mod:`fgraph.inference.batched` (loopy belief propagation) and by the batched plan of a
schedule (:mod:`fgraph.inference.plan`), whose store also keeps each message's log scale.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping

import numpy as np

from fgraph.messages.gaussian import Gaussian

__all__ = ["FORMS", "STATUSES", "VAGUE", "WELL_CONDITIONED", "code_of", "statuses", "MessageStore",
           "StoreView"]

FORMS = ("moments", "canonical")
STATUSES = ("definite", "singular", "zero")
VAGUE = 3 * FORMS.index("canonical") + STATUSES.index("zero")  # the code of a vague message


def code_of(form: str, status: str) -> int:
    """The store's code of a message's form and status."""
    return 3 * FORMS.index(form) + STATUSES.index(status)


#: A matrix counts as definite when, scaled to a unit diagonal, its smallest eigenvalue exceeds this: positive
#: definite and well conditioned, so that converting it loses few digits.
WELL_CONDITIONED = 1e-4


def statuses(mat: np.ndarray) -> np.ndarray:
    """Codes ``(k,)`` of the statuses of ``k`` stacked matrices ``(k, ..., d, d)`` from their values: zero,
    definite (positive definite and well conditioned: :data:`WELL_CONDITIONED`) or else singular; over
    their own batch axes, if any, the least definite."""
    k = mat.shape[0]
    out = np.full(k, STATUSES.index("singular"), dtype=np.int8)
    flat = mat.reshape(k, -1)
    nonzero = flat.any(axis=1)
    out[~nonzero] = STATUSES.index("zero")
    if mat.shape[-1] == 1:  # 1 x 1: definite when positive
        out[nonzero & (flat > 0).all(axis=1)] = STATUSES.index("definite")
        return out
    rest = np.flatnonzero(nonzero)
    if rest.size:
        sub = mat[rest] if rest.size < k else mat
        diag = np.diagonal(sub, axis1=-2, axis2=-1)
        positive = diag > 0
        s = 1.0 / np.sqrt(np.where(positive, diag, 1.0))
        w = np.linalg.eigvalsh(sub * s[..., :, None] * s[..., None, :])[..., 0]
        well = (positive.all(axis=-1) & (w > WELL_CONDITIONED)).reshape(len(rest), -1).all(axis=1)
        out[rest[well]] = STATUSES.index("definite")
    return out


class MessageStore:
    """Messages as arrays: slot ``s`` holds a vector and a matrix in its form, and a form-and-status code.

    Parameters
    ----------
    dims : sequence of int
        The dimension of each slot's edge. Every slot starts vague.
    scales : bool
        Keep each message's log scale (None where a message has none); without, messages come back
        without scale factors.
    """

    def __init__(self, dims, *, scales: bool = False):
        self.dims = np.asarray(dims, dtype=np.intp)
        self.scales = scales
        self.log_scale = np.zeros(len(self.dims))
        self.scaled = np.zeros(len(self.dims), dtype=bool)  # whether the slot's message has a log scale
        self.code = np.full(len(self.dims), VAGUE, dtype=np.int8)
        self.stamp = np.zeros(len(self.dims), dtype=np.int64)  # when each message last changed
        self.index = np.zeros(len(self.dims), dtype=np.intp)
        self.batch_shape: tuple = ()
        self.vec: dict = {}
        self.mat: dict = {}
        for d in np.unique(self.dims).tolist():
            sel = np.flatnonzero(self.dims == d)
            self.index[sel] = np.arange(sel.size)
            self.vec[d] = np.zeros((sel.size, d))
            self.mat[d] = np.zeros((sel.size, d, d))

    def copy(self) -> "MessageStore":
        new = copy.copy(self)
        new.code = self.code.copy()
        new.stamp = self.stamp.copy()
        new.log_scale = self.log_scale.copy()
        new.scaled = self.scaled.copy()
        new.vec = {d: v.copy() for d, v in self.vec.items()}
        new.mat = {d: m.copy() for d, m in self.mat.items()}
        return new

    def form(self, slot: int) -> str:
        return FORMS[self.code[slot] // 3]

    def message(self, slot: int) -> Gaussian:
        """The message in ``slot`` (views of the store's arrays)."""
        d, j = int(self.dims[slot]), self.index[slot]
        ls = self.log_scale[slot] if self.scaled[slot] else None
        return Gaussian(self.form(slot), self.vec[d][j], self.mat[d][j], ls)

    def arrays(self, slots: np.ndarray) -> tuple:
        """``(forms, vectors, matrices)`` of the messages in ``slots`` (of one dimension); forms index
        :data:`FORMS`."""
        d, j = int(self.dims[slots[0]]), self.index[slots]
        return self.code[slots] // 3, self.vec[d][j], self.mat[d][j]

    def largest_change(self, before: "MessageStore") -> float:
        """The largest change of a message since the copy ``before``: of its vector and of its matrix, each
        relative to ``1 + max |value|``; infinite where a message changed form (or the batch shape grew)."""
        if self.batch_shape != before.batch_shape or ((self.code // 3) != (before.code // 3)).any():
            return np.inf
        r = 0.0
        for d in self.vec:
            for new, old in ((self.vec[d], before.vec[d]), (self.mat[d], before.mat[d])):
                if new.size:
                    k = new.shape[0]
                    change = np.abs(new - old).reshape(k, -1).max(axis=1)
                    r = max(r, float((change / (1.0 + np.abs(new).reshape(k, -1).max(axis=1))).max()))
        return r

    def gather(self, slots: np.ndarray) -> Gaussian:
        """The messages in ``slots`` (of one dimension and one form) stacked along a leading axis (with
        their log scales where all of them have one)."""
        d, j = int(self.dims[slots[0]]), self.index[slots]
        ls = self.log_scale[slots] if self.scaled[slots].all() else None
        return Gaussian(self.form(slots[0]), self.vec[d][j], self.mat[d][j], ls)

    def put(self, slots: np.ndarray, msg: Gaussian, time: int = 0, *, proved: str | None = None,
            zero=None, classify: bool = True) -> None:
        """Store the stacked messages ``msg`` (leading axis over ``slots``, all of one dimension); those that
        differ from the stored ones get the stamp ``time``.

        Their statuses come from their values (:func:`statuses`) and what the rule that computed them proves
        from its inputs' statuses (``proved``, its check's status; None or ``"?..."``: nothing), the more
        degenerate of the two: round-off hides degeneracy (a cancelled covariance of 1e-16 looks definite),
        and a proved zero is stored as an exact zero, as are the matrices ``zero`` (a mask) marks. With
        ``classify=False`` (a run whose rules a schedule fixed) the values are not classified: the status is
        recorded as singular, which proves nothing, and no change is stamped."""
        a, B = msg.native()
        if a.shape[1:-1] != self.batch_shape or B.shape[1:-2] != self.batch_shape:
            self.widen(np.broadcast_shapes(a.shape[1:-1], B.shape[1:-2]))
            a, B = (_broadcast_after_first(x, self.batch_shape, core) for x, core in ((a, 1), (B, 2)))
        k = len(slots)
        if self.scales:
            self.scaled[slots] = msg.log_scale is not None
            if msg.log_scale is not None:
                self.log_scale[slots] = msg.log_scale
        if not classify:
            d, j = int(self.dims[slots[0]]), self.index[slots]
            self.vec[d][j] = a
            self.mat[d][j] = B
            self.code[slots] = 3 * FORMS.index(msg.form) + STATUSES.index("singular")
            return
        if proved == "zero":
            B = np.zeros(B.shape)
        elif zero is not None and zero.any():
            B = np.array(B)
            B[zero] = 0.0
        status = statuses(np.asarray(B))
        if proved == "singular":
            status = np.maximum(status, STATUSES.index("singular"))  # (zero stays zero)
        code = 3 * FORMS.index(msg.form) + status
        d, j = int(self.dims[slots[0]]), self.index[slots]
        changed = ((self.code[slots] != code) | (self.vec[d][j] != a).reshape(k, -1).any(axis=1)
                   | (self.mat[d][j] != B).reshape(k, -1).any(axis=1))
        self.vec[d][j] = a
        self.mat[d][j] = B
        self.code[slots] = code
        self.stamp[slots[changed]] = time

    def widen(self, batch_shape: tuple) -> None:
        """Give every message the batch shape broadcast from the current one and ``batch_shape``."""
        new = np.broadcast_shapes(self.batch_shape, tuple(batch_shape))
        if new != self.batch_shape:
            for store, core in ((self.vec, 1), (self.mat, 2)):
                for d, x in store.items():
                    store[d] = np.array(_broadcast_after_first(x, new, core))
            self.batch_shape = new


def _broadcast_after_first(x: np.ndarray, batch_shape: tuple, core: int) -> np.ndarray:
    """``x (k, ..., *core axes)`` broadcast to ``(k, *batch_shape, *core axes)``."""
    have = x.ndim - 1 - core
    x = x.reshape(x.shape[:1] + (1,) * (len(batch_shape) - have) + x.shape[1:])
    return np.broadcast_to(x, x.shape[:1] + tuple(batch_shape) + x.shape[x.ndim - core:])


class StoreView(Mapping):
    """The messages of a store as a read-only mapping ``(node, interface) -> Gaussian`` (built on access)."""

    __slots__ = ("store", "slot_of")

    def __init__(self, store: MessageStore, slot_of: dict):
        self.store, self.slot_of = store, slot_of

    def __getitem__(self, key) -> Gaussian:
        return self.store.message(self.slot_of[key])

    def __iter__(self):
        return iter(self.slot_of)

    def __len__(self) -> int:
        return len(self.slot_of)
