"""Composite nodes: sub-graphs with terminals that behave as one node.

The built-in ones (:class:`MeasurementBlock`, :class:`InputBlock`, :class:`Stack`) declare their relations
directly (:meth:`~fgraph.model.nodes.Node.factor`) and come with fused shortcut rules; any other composite
means its inside graph and is evaluated by message passing on it. The inside graph itself is built
by :func:`fgraph.model.graph.inside`, so that nodes hold parameters only.
"""

from __future__ import annotations

import numpy as np

from fgraph.model.factor import Factor
from fgraph.model.inputs import as_matrix
from fgraph.model.nodes import Node, _steps, matrix_status
from fgraph.validate import check_matrix

__all__ = ["Composite", "MeasurementBlock", "InputBlock", "Stack"]


class Composite(Node):
    """A sub-graph with terminals that behaves as one node.

    Subclasses declare ``interfaces`` and implement :meth:`build`, which adds the inside nodes to a graph
    whose terminal edges are named after the interfaces. Without registered shortcut rules, the engine
    computes a composite's messages by message passing on its inside; :func:`fgraph.schedule` with
    ``expand=True`` flattens composites into the graph instead.

    Examples
    --------
    >>> import numpy as np, fgraph as fg
    >>> class Noisy(fg.Composite):
    ...     '''out = in + w, w ~ N(0, Q).'''
    ...     interfaces, outputs, kind, label = ("out", "in"), ("out",), "noisy", "+w"
    ...     def __init__(self, Q):
    ...         super().__init__()
    ...         self.Q = np.atleast_2d(Q)
    ...     def build(self, g):
    ...         g.source("w", np.zeros(len(self.Q)), self.Q)
    ...         g.addition("out", "in", "w")
    >>> fg.inside(Noisy(1.0)).describe_edges()["w"]
    1
    """

    kind = "composite"
    label = "[]"

    def dims(self) -> dict:
        """Dimensions implied by the parameters; a generic composite's come from its inside
        (:func:`fgraph.model.graph.interface_dims`)."""
        return {}

    def factor(self, dims: dict) -> "Factor | None":
        """None: a generic composite's function is that of its inside graph (:func:`fgraph.inside`)."""
        return None

    def build(self, g) -> None:  # pragma: no cover - abstract
        """Add the inside nodes to ``g``; the terminal edges are named after :attr:`interfaces`."""
        raise NotImplementedError

    def signature(self) -> tuple:
        return (id(self),)  # rule choices of a generic composite depend on its own inside


class MeasurementBlock(Composite):
    """The Kalman measurement block, ``=`` with a matrix branch: ``delta(out - in) delta(branch - C in)``.

    Parameters
    ----------
    C : array_like, shape (..., m, n); or (n,)
        The branch's matrix; a 1-D array is the ``1 x n`` row.
    label : str
        Shown in drawings.
    """

    interfaces, outputs, kind, params = ("out", "in", "branch"), ("out", "branch"), "measurement", (("C", 2),)

    def without_offsets(self) -> "Node":
        return self  # no offsets

    def __init__(self, C, label: str = "C"):
        super().__init__()
        self.per_step = _steps(C=C)
        self.C = check_matrix(as_matrix(C, f"matrix {label!r}", steps=bool(self.per_step)),
                              f"matrix {label!r} of measurement block")
        self.label = f"=|{label}"
        self.matrix_label = label
        self.ranks = matrix_status(self.C)

    def meaning(self) -> str:
        """``=`` with a matrix branch, naming the branch's matrix."""
        C = self.matrix_label
        return f"measurement block (= with a matrix branch): out = in and branch = {C} in"

    def build(self, g) -> None:
        g.equality("in", "out", "c_in", name="eq")
        g.matmul(self.C, "branch", "c_in", name=self.matrix_label, label=self.matrix_label)

    def dims(self) -> dict:
        m, n = self.C.shape[-2:]
        return {"out": n, "in": n, "branch": m}

    def factor(self, dims: dict) -> Factor:
        """``out - in = 0`` and ``branch - C in = 0``."""
        m, n = self.C.shape[-2:]
        return Factor([{"out": np.eye(n), "in": -np.eye(n)}, {"branch": np.eye(m), "in": -self.C}])

    def signature(self) -> tuple:
        return tuple(sorted(self.ranks.items()))


class InputBlock(Composite):
    """The input block, ``+`` with a matrix branch: ``delta(out - in1 - B in2)``.

    Parameters
    ----------
    B : array_like, shape (..., n, m)
    label : str
        Shown in drawings.
    """

    interfaces, outputs, kind, params = ("out", "in1", "in2"), ("out",), "input", (("B", 2),)

    def without_offsets(self) -> "Node":
        return self  # no offsets

    def __init__(self, B, label: str = "B"):
        super().__init__()
        self.per_step = _steps(B=B)
        self.B = check_matrix(B, f"matrix {label!r} of input block")
        self.label = f"+|{label}"
        self.matrix_label = label
        self.ranks = matrix_status(self.B)

    def meaning(self) -> str:
        """``+`` with a matrix branch, naming the branch's matrix."""
        return f"input block (+ with a matrix branch): out = in1 + {self.matrix_label} in2"

    def build(self, g) -> None:
        g.matmul(self.B, "b_in2", "in2", name=self.matrix_label, label=self.matrix_label)
        g.addition("out", "in1", "b_in2", name="plus")

    def dims(self) -> dict:
        n, m = self.B.shape[-2:]
        return {"out": n, "in1": n, "in2": m}

    def factor(self, dims: dict) -> Factor:
        """``out - in1 - B in2 = 0``."""
        n = self.B.shape[-2]
        return Factor([{"out": np.eye(n), "in1": -np.eye(n), "in2": -self.B}])

    def signature(self) -> tuple:
        return tuple(sorted(self.ranks.items()))


class Stack(Composite):
    """Concatenation: ``delta(out - [in1; in2])``, e.g. the state-input pair ``s = [x; u]`` of LQR and I2C.

    Parameters
    ----------
    n1, n2 : int
        Dimensions of ``in1`` and ``in2``.
    """

    interfaces, outputs, kind, label = ("out", "in1", "in2"), ("out",), "stack", "[;]"

    def meaning(self) -> str:
        return "stack: out = [in1; in2], the two inputs one above the other"

    def without_offsets(self) -> "Node":
        return self  # no offsets

    def __init__(self, n1: int, n2: int):
        super().__init__()
        self.n1, self.n2 = int(n1), int(n2)
        n = self.n1 + self.n2
        self.S1 = np.eye(n)[:, : self.n1]
        self.S2 = np.eye(n)[:, self.n1 :]

    def build(self, g) -> None:
        g.matmul(self.S1, "s1", "in1", name="S1", label="S1")
        g.matmul(self.S2, "s2", "in2", name="S2", label="S2")
        g.addition("out", "s1", "s2", name="plus")

    def dims(self) -> dict:
        return {"out": self.n1 + self.n2, "in1": self.n1, "in2": self.n2}

    def factor(self, dims: dict) -> Factor:
        """``out - [in1; 0] - [0; in2] = 0``."""
        return Factor([{"out": np.eye(self.n1 + self.n2), "in1": -self.S1, "in2": -self.S2}])

    def signature(self) -> tuple:
        return (self.n1, self.n2)
