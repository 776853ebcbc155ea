"""The graph builder's convenience methods: one node of each type, connected by edge names.

:class:`GraphBuilders` is the part of :class:`~fgraph.Graph` that builds a node and adds it with
:meth:`~fgraph.Graph.add`; each method names the node's edges output first (``matmul(A, out, in_)`` is
``out = A in``) and returns the node's name. Their inputs follow the conventions of
:mod:`fgraph.model.inputs`: a scalar covariance or precision on an ``n``-dimensional edge is ``s I`` and a
1-D one a diagonal, NaN entries of an observed value are missing components, a 1-D matrix is a row.
Parameters may carry leading batch axes (and, in a chain's section, a :func:`~fgraph.per_step` axis first).
"""

from __future__ import annotations

import contextlib
import numbers

import numpy as np
from numpy.typing import ArrayLike

from fgraph.exceptions import DimensionError, ParameterError
from fgraph.model.composites import InputBlock, MeasurementBlock, Stack
from fgraph.model.nodes import Addition, Equality, MatMul, Observation, Source, Subtraction

__all__ = ["GraphBuilders"]


class GraphBuilders:
    """The convenience builders of :class:`~fgraph.Graph` (a mixin: they call ``self.add``)."""

    def source(self, out: str, mean: ArrayLike | None = None, cov: ArrayLike | None = None, *,
               precision: ArrayLike | None = None, xi: ArrayLike | None = None, name: str | None = None) -> str:
        """Add a Gaussian source (prior) ``N(mean, cov)`` on edge ``out``, or in canonical form.

        Parameters
        ----------
        out : str
            The edge (created if new).
        mean : float or array_like, shape (n,) or (..., n)
            Mean (with ``cov``, or with ``precision`` instead of ``xi``).
        cov : float or array_like, shape (), (n,) or (..., n, n)
            Covariance: a scalar ``s`` is ``s I``, a 1-D array a diagonal; zero for a point mass.
        precision : float or array_like, shape (), (n,) or (..., n, n), optional
            Precision instead of ``cov``; zero for a vague prior (see :meth:`vague`).
        xi : array_like, shape (..., n), optional
            Precision-weighted mean, with ``precision``.
        name : str, optional
            The node's name (default ``"source<k>"``).

        Returns
        -------
        str
            The node's name.

        Raises
        ------
        ParameterError
            For NaN/inf, an asymmetric or indefinite covariance, or a wrong combination of arguments,
            naming the node and the edge.
        DimensionError
            When the shapes do not fit each other or the edge.

        Examples
        --------
        >>> import fgraph as fg
        >>> g = fg.Graph()
        >>> g.source("x", mean=[0.0, 1.0], cov=2.0, name="prior")  # cov 2 I
        'prior'
        """
        with _about("source", name, out):
            node = Source(mean, cov, precision=precision, xi=xi)
        return self.add(node, out, name=name)

    def vague(self, out: str, dim: int, *, name: str | None = None) -> str:
        """Add a vague (zero-precision, improper flat) prior of dimension ``dim`` on edge ``out``.

        Parameters
        ----------
        out : str
            The edge.
        dim : int
            Its dimension ``n``.
        name : str, optional
            The node's name.

        Returns
        -------
        str
            The node's name.
        """
        return self.add(Source.vague(_checked_dim(out, dim)), out, name=name)

    def observe(self, edge: str, value: ArrayLike, cov: ArrayLike | None = None, *, precision: ArrayLike | None = None,
                name: str | None = None) -> str:
        """Observe ``edge`` as ``value`` with Gaussian noise, the factor ``N(value; edge, cov)``; without
        a noise, clamp it.

        Parameters
        ----------
        edge : str
            The observed edge.
        value : float or array_like, shape (n,) or (..., n)
            The observed value; NaN entries are missing (only the other components are observed, see
            :func:`fgraph.model.inputs.observed_components`; an all-NaN value observes nothing).
        cov : float or array_like, shape (), (n,) or (..., n, n), optional
            Noise covariance: a scalar ``s`` is ``s I``, a 1-D array a diagonal. Omitted with
            ``precision``: a clamp (see :meth:`clamp`).
        precision : float or array_like, shape (), (n,) or (..., n, n), optional
            Noise precision instead of ``cov`` (may be singular: a cost that ignores some directions).
        name : str, optional
            The node's name.

        Returns
        -------
        str
            The node's name.

        Raises
        ------
        ParameterError
            For inf, an asymmetric or indefinite noise, missing entries of a clamp, or a noise whose
            observed block is singular where entries are missing.
        DimensionError
            When the value and the noise do not fit each other or the edge.

        Examples
        --------
        >>> import numpy as np, fgraph as fg
        >>> g = fg.Graph()
        >>> _ = g.source("x", [0.0, 0.0], 1.0)
        >>> g.observe("x", [0.5, np.nan], cov=[0.1, 0.2], name="y")   # the second component is missing
        'y'
        """
        with _about("observation", name, edge):
            node = Observation(value, cov, precision=precision)
        return self.add(node, edge, name=name)

    def clamp(self, edge: str, value: ArrayLike, *, name: str | None = None) -> str:
        """Clamp ``edge`` to ``value``: the point-mass observation ``delta(edge - value)``.

        Parameters
        ----------
        edge : str
        value : float or array_like, shape (n,) or (..., n)
            No NaN (clamp an edge of the observed components instead).
        name : str, optional
            The node's name.

        Returns
        -------
        str
            The node's name.
        """
        with _about("clamp", name, edge):
            node = Observation(value)
        return self.add(node, edge, name=name)

    def matmul(self, A: ArrayLike, out: str, in_: str, *, name: str | None = None, label: str | None = None) -> str:
        """Add the matrix node ``out = A in`` (the output edge first).

        Parameters
        ----------
        A : array_like, shape (m, n) or (..., m, n); or (n,)
            Any shape (square, tall, wide, singular); a 1-D array is the ``1 x n`` row.
        out : str
            The output edge, of dimension ``m``.
        in_ : str
            The input edge, of dimension ``n``.
        name : str, optional
            The node's name.
        label : str, optional
            Shown in drawings (default the name, or ``"A"``).

        Returns
        -------
        str
            The node's name.

        Raises
        ------
        DimensionError
            When ``A``'s shape does not fit the edges' dimensions.

        Examples
        --------
        >>> import fgraph as fg
        >>> g = fg.Graph()
        >>> _ = g.source("x", [0.0, 0.0], 1.0)
        >>> _ = g.matmul([1.0, -1.0], "d", "x", name="D")    # d = x_1 - x_2
        >>> g.edges["d"].dim
        1
        """
        label = label or (name if name is not None else "A")
        with _about("matmul", name, out):
            node = MatMul(A, label=label)
        return self.add(node, out, in_, name=name)

    def addition(self, out: str, in1: str, in2: str, *, name: str | None = None) -> str:
        """Add the sum node ``out = in1 + in2`` (the output edge first; all of one dimension).

        Parameters
        ----------
        out, in1, in2 : str
            The edges.
        name : str, optional
            The node's name.

        Returns
        -------
        str
            The node's name.
        """
        return self.add(Addition(), out, in1, in2, name=name)

    def subtraction(self, out: str, in1: str, in2: str, *, name: str | None = None) -> str:
        """Add the difference node ``out = in1 - in2`` (the output edge first; all of one dimension).

        Parameters
        ----------
        out, in1, in2 : str
            The edges.
        name : str, optional
            The node's name.

        Returns
        -------
        str
            The node's name.
        """
        return self.add(Subtraction(), out, in1, in2, name=name)

    def equality(self, *edges: str, name: str | None = None) -> str:
        """Add an equality node joining ``edges`` (any number, at least two; all of one dimension).

        Parameters
        ----------
        *edges : str
            The edges, on the interfaces ``x1, x2, ...`` in order.
        name : str, optional
            The node's name.

        Returns
        -------
        str
            The node's name.
        """
        return self.add(Equality(len(edges)), *edges, name=name)

    def measurement(self, C: ArrayLike, out: str, in_: str, branch: str, *, name: str | None = None,
                    label: str = "C") -> str:
        """Add the measurement block (``=`` with a matrix branch): ``out = in`` and ``branch = C in``.

        Parameters
        ----------
        C : array_like, shape (m, n) or (..., m, n); or (n,)
            The branch's matrix; a 1-D array is the ``1 x n`` row.
        out, in_ : str
            The edges of the state passing through, dimension ``n``.
        branch : str
            The branch edge, dimension ``m`` (e.g. observed).
        name : str, optional
            The node's name.
        label : str
            Shown in drawings.

        Returns
        -------
        str
            The node's name.
        """
        with _about("measurement block", name, out):
            node = MeasurementBlock(C, label=label)
        return self.add(node, out, in_, branch, name=name)

    def input_block(self, B: ArrayLike, out: str, in1: str, in2: str, *, name: str | None = None,
                    label: str = "B") -> str:
        """Add the input block (``+`` with a matrix branch): ``out = in1 + B in2``.

        Parameters
        ----------
        B : array_like, shape (n, m) or (..., n, m)
            The input matrix (a matrix: a 1-D ``B`` would be ambiguous between a row and a column).
        out, in1 : str
            The state edges, dimension ``n``.
        in2 : str
            The input edge, dimension ``m``.
        name : str, optional
            The node's name.
        label : str
            Shown in drawings.

        Returns
        -------
        str
            The node's name.
        """
        with _about("input block", name, out):
            node = InputBlock(B, label=label)
        return self.add(node, out, in1, in2, name=name)

    def stack(self, out: str, in1: str, in2: str, *, name: str | None = None) -> str:
        """Add the concatenation ``out = [in1; in2]`` (dimensions from the edges, which must be known).

        Parameters
        ----------
        out : str
            The stacked edge, dimension ``n1 + n2``.
        in1, in2 : str
            Edges of known dimensions ``n1``, ``n2``.
        name : str, optional
            The node's name.

        Returns
        -------
        str
            The node's name.

        Raises
        ------
        DimensionError
            When the dimension of ``in1`` or ``in2`` is not known yet.
        """
        n1, n2 = self.edges.get(in1), self.edges.get(in2)
        if n1 is None or n2 is None or n1.dim is None or n2.dim is None:
            raise DimensionError(f"stack node: the dimensions of {in1!r} and {in2!r} must be known first")
        return self.add(Stack(n1.dim, n2.dim), out, in1, in2, name=name)


@contextlib.contextmanager
def _about(kind: str, name, edge: str):
    """Prefix the parameter errors of a node built by a convenience method with the node and its edge."""
    try:
        yield
    except (ParameterError, DimensionError) as exc:
        where = f"node {name!r} ({kind}) on edge {edge!r}" if name is not None else f"{kind} on edge {edge!r}"
        raise type(exc)(f"{where}: {exc}") from None


def _checked_dim(edge: str, dim) -> int:
    """``dim`` as a positive int, refusing bools, strings, non-integral and non-positive numbers."""
    if isinstance(dim, (bool, np.bool_)) or not isinstance(dim, (numbers.Integral, numbers.Real)):
        raise DimensionError(f"edge {edge!r}: a dimension must be a positive integer, got {dim!r}")
    if not isinstance(dim, numbers.Integral) and not float(dim).is_integer():
        raise DimensionError(f"edge {edge!r}: a dimension must be a positive integer, got {dim!r} (not integral)")
    if dim < 1:
        raise DimensionError(f"edge {edge!r}: a dimension must be a positive integer, got {dim!r}")
    return int(dim)
