"""Handles: the variables of a :class:`~fgraph.Model` and the expressions on them.

A :class:`Variable` stands for one edge of the model's factor graph. Arithmetic on handles adds the nodes
that compute the result and returns the handle of their output:

=====================  =========================================================================
``A @ h``              matrix node ``out = A h`` (``A`` of shape ``(m, n)``, a 1-D row is ``1 x n``)
``c * h``, ``h / c``   matrix node ``c I`` (``c`` a scalar, or a :func:`~fgraph.per_step` scalar)
``-h``                 matrix node ``-I``
``h1 + h2``            addition node; ``h + b`` with a constant vector ``b`` adds a point-mass source
``h1 - h2``            subtraction node (``h - b`` and ``b - h`` likewise)
``h[i]``, ``h[a:b]``   matrix node with a selection matrix (any numpy index of a vector: an int, a
                       slice, a list of ints, a boolean mask)
``fgraph.stack(hs)``   stack nodes ``out = [h1; h2; ...]``
=====================  =========================================================================

A :class:`Steps` handle stands for the carry edges ``x[0..T]`` of a chain (:meth:`fgraph.Model.chain`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

from fgraph.exceptions import GraphError

if TYPE_CHECKING:  # (the model imports this module)
    from fgraph.frontend.model import Model

__all__ = ["Variable", "Steps", "stack"]


class Variable:
    """A variable of a :class:`~fgraph.Model`: a handle on one edge of its factor graph.

    Handles are made by the model (:meth:`~fgraph.Model.normal`, :meth:`~fgraph.Model.vague`) and by
    arithmetic on handles (see :mod:`fgraph.frontend.handles`); they are not constructed directly.

    Attributes
    ----------
    model : Model
        The model the variable belongs to.
    name : str
        The edge's name: the user's name, or a generated one such as ``"matmul:3"`` (generated names
        hold a ``:``, which user names cannot, so the two never clash).
    dim : int
        Dimension ``n`` of the variable.
    """

    __array_ufunc__ = None  # numpy defers A @ h, c * h, b + h to the handle's reflected operators
    __iter__ = None  # not a sequence (indexing selects components, it does not iterate)

    def __init__(self, model: "Model", name: str, dim: int, scope):
        self.model, self.name, self.dim, self._scope = model, name, int(dim), scope

    # ------------------------------------------------------------------ expressions
    def __rmatmul__(self, A) -> "Variable":
        return self.model._matmul(A, self)

    def __matmul__(self, other):
        return NotImplemented  # a handle is a column vector: write A @ h

    def __add__(self, other) -> "Variable":
        return self.model._combine(self, other, "+")

    def __radd__(self, other) -> "Variable":
        return self.model._combine(other, self, "+")

    def __sub__(self, other) -> "Variable":
        return self.model._combine(self, other, "-")

    def __rsub__(self, other) -> "Variable":
        return self.model._combine(other, self, "-")

    def __mul__(self, c) -> "Variable":
        return self.model._scale(c, self)

    def __rmul__(self, c) -> "Variable":
        return self.model._scale(c, self)

    def __truediv__(self, c) -> "Variable":
        return self.model._scale(c, self, divide=True)

    def __neg__(self) -> "Variable":
        return self.model._scale(-1.0, self)

    def __pos__(self) -> "Variable":
        return self

    def __getitem__(self, index) -> "Variable":
        return self.model._select(self, index)

    def __repr__(self) -> str:
        where = "" if self._scope.kind == "model" else " (in a chain's step)"
        return f"<Variable {self.name!r} of dimension {self.dim}{where}, model {self.model.name!r}>"


class Steps:
    """The carry variable ``x[0..T]`` of a chain (:meth:`fgraph.Model.chain`).

    Its posterior (``post[steps]``) is the marginals of ``x[0..T]``, batched over ``t`` (a leading axis of
    ``T + 1``). It is not itself used in expressions: :attr:`first` is ``x[0]`` (the handle the chain
    started from) and :attr:`last` is ``x[T]``, on which the factors after the chain (a terminal cost, a
    final observation) are put.

    Attributes
    ----------
    model : Model
    name : str
        The carry edge's name (that of :attr:`first`).
    dim : int
    length : int
        Number of steps ``T``.
    first, last : Variable
        ``x[0]`` and ``x[T]``.
    """

    __array_ufunc__ = None
    __iter__ = None

    def __init__(self, model: "Model", first: Variable, last: Variable, length: int):
        self.model, self.first, self.last, self.length = model, first, last, int(length)
        self.name, self.dim = first.name, first.dim

    def _not_in_expressions(self, *_):
        return self.model._own(self, "an expression")  # raises, pointing to .first and .last

    __rmatmul__ = __add__ = __radd__ = __sub__ = __rsub__ = __mul__ = __rmul__ = __getitem__ = _not_in_expressions

    def __repr__(self) -> str:
        return (f"<Steps {self.name!r}[0..{self.length}] of dimension {self.dim}, model {self.model.name!r}>")


def stack(handles: Sequence[Variable]) -> Variable:
    """The concatenation ``[h1; h2; ...]`` of handles of one model (stack nodes).

    Parameters
    ----------
    handles : sequence of Variable
        At least two handles of the same model; dimensions ``n1, n2, ...``.

    Returns
    -------
    Variable
        Of dimension ``n1 + n2 + ...``.

    Raises
    ------
    HandleError
        When the handles belong to different models.

    Examples
    --------
    >>> import numpy as np, fgraph as fg
    >>> m = fg.Model("pair")
    >>> x, u = m.normal(np.zeros(2), 1.0, name="x"), m.normal(0.0, 1.0, name="u")
    >>> fg.stack([x, u]).dim
    3
    """
    handles = list(handles)
    if len(handles) < 2 or not isinstance(handles[0], Variable):
        raise GraphError(f"stack() takes a sequence of at least two handles, got {handles!r}")
    return handles[0].model._stack(handles)
