"""Factor node types of a Forney-style factor graph.

Each node type declares its interfaces in one line (an ordered tuple with ``out`` first where the node has a
direction), a short label for drawings, its array parameters (:attr:`Node.params`) and its node function as
data (:meth:`Node.factor`, a :class:`~fgraph.model.factor.Factor`). Nodes hold parameters and nothing else:
the message-update rules live in :mod:`fgraph.rules`, one module per node type.

Interfaces listed in ``outputs`` point away from the node: an edge on such an interface is drawn, and its
*forward* message runs, from this node to the other end.

Elementary nodes: :class:`Equality`, :class:`Addition`, :class:`Subtraction`, :class:`MatMul`, :class:`Source`,
:class:`Observation`. Composite nodes are in :mod:`fgraph.model.composites`.
"""

from __future__ import annotations

import numpy as np

from fgraph import linalg as la
from fgraph.model.copies import shallow_copy
from fgraph.validate import _eigen_checked, check_batch, check_matrix, check_vector, definite_factor, real_array, symmetric
from fgraph.exceptions import DimensionError, GraphError, ParameterError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.factor import Factor
from fgraph.model.inputs import as_matrix, as_square, observed_components

__all__ = [
    "PerStep",
    "per_step",
    "Node",
    "Equality",
    "Addition",
    "Subtraction",
    "MatMul",
    "Source",
    "Observation",
    "matrix_status",
    "covariance_status",
]


class PerStep(np.ndarray):
    """A parameter array whose leading axis runs over the sections of a chain (see :class:`fgraph.Chain`).

    ``per_step(A_t)`` with ``A_t`` of shape ``(T, n, n)`` gives section ``t`` the matrix ``A_t[t]``; further
    leading axes after the first are batch dimensions as usual.
    """

    def __new__(cls, value):
        # (NaN stays: missing entries of per-step observations; the parameter's own check reads the rest)
        return real_array(value, "per_step value", allow_nan=True).view(cls)


def per_step(value) -> PerStep:
    """Mark ``value`` (leading axis = section index) as a per-section parameter of a chain.

    Parameters
    ----------
    value : array_like, shape (T, ...)
        Row ``t`` is section ``t``'s value; what follows the first axis is read as the parameter would be
        (e.g. ``(T, n, n)`` matrices, ``(T,)`` scalars of a covariance ``s_t I``).

    Returns
    -------
    PerStep
    """
    return PerStep(value)


def _length(x) -> int:
    """The trailing length of a vector parameter (1 for a scalar or None); its own check refuses junk."""
    try:
        shape = np.shape(x)
    except ValueError:  # ragged
        return 1
    return shape[-1] if shape else 1


def _steps(**values) -> frozenset:
    """Names of the given values that are per-section arrays."""
    return frozenset(k for k, v in values.items() if isinstance(v, PerStep))


def covariance_status(mat: np.ndarray) -> str:
    """``"zero"``, ``"singular"`` or ``"definite"`` for a (batch of) PSD matrices."""
    if not mat.any():
        return "zero"
    if mat.shape[-1] == 0:
        return "definite"
    if definite_factor(mat) is not None:  # healthy pivots settle it at a fraction of an eigendecomposition
        return "definite"
    if mat.ndim > 2 and not mat.any(axis=(-2, -1)).all():  # a zero matrix among nonzero ones (a clamped start)
        return "singular"
    return "definite" if _eigen_definite(np.linalg.eigvalsh(mat)) else "singular"


def _eigen_definite(w: np.ndarray) -> bool:
    """Whether eigenvalues ``w (..., n)`` of a (batch of) PSD matrices are all clearly positive, relative to
    the largest: the eigenvalue test of :func:`covariance_status`."""
    return bool(w.min() > 1e-12 * np.abs(w).max() * w.shape[-1])


def _psd_status(x, what: str, dim: int | None = None, *, vectors: bool = False) -> tuple:
    """:func:`~fgraph.validate.check_psd` and :func:`covariance_status` of its result at the cost of one
    factorisation where it settles the status: a Cholesky factor with healthy pivots (``"definite"``; with
    ``vectors``, clearly well conditioned ones), else an eigendecomposition (``"zero"``, or clearly
    ``"definite"``). With ``vectors`` also that factorisation for :func:`_canonical_log_scale`: the Cholesky
    factor ``L``, the eigendecomposition ``(w, U)`` or None (a zero matrix)."""
    arr, scale = symmetric(x, what, dim)
    # the log-scale takes a full determinant from L: only where no eigenvalue is near the pseudo-determinant's
    # cut (1e-12 of the largest), which pivots above 1e-6 of the largest diagonal entry keep well clear of
    L = definite_factor(arr, 1e-6 if vectors else 0.0) if scale > 0.0 else None
    if L is not None:
        return (arr, "definite", L) if vectors else (arr, "definite")
    arr, w, U = _eigen_checked(arr, scale, what, False, vectors)
    if w is None:
        status = "zero"
    elif _eigen_definite(w):
        status = "definite"
    else:
        status = covariance_status(arr)
    return (arr, status, None if w is None else (w, U)) if vectors else (arr, status)


def matrix_status(A: np.ndarray) -> dict:
    """Rank facts about a (batch of) matrices ``A``: full row rank, full column rank, invertible, zero.

    A Cholesky factor of the smaller Gram matrix (``A A'`` or ``A' A``) whose squared pivots all exceed
    ``1e-10`` of its largest diagonal entry settles full rank without a singular value decomposition (such
    a Gram matrix is far better conditioned than :func:`numpy.linalg.matrix_rank`'s tolerance allows); the
    SVD decides the others.
    """
    m, n = A.shape[-2:]
    k = min(m, n)
    zero = not np.any(A)
    if zero or not A.size:
        low = 0
    elif definite_factor(A @ la.T(A) if m <= n else la.T(A) @ A, 1e-10) is not None:
        low = k
    else:
        low = int(np.min(np.linalg.matrix_rank(A)))
    return {
        "full_row_rank": low == m,
        "full_col_rank": low == n,
        "invertible": m == n and low == n,
        "zero": zero,
    }


class Node:
    """Base class of factor nodes.

    Attributes
    ----------
    interfaces : tuple of str
        Ordered interface names (``out`` first where the node has a direction).
    outputs : tuple of str
        Interfaces whose edges leave this node (forward direction).
    kind : str
        Registry key of the node type (rules are looked up by it).
    label : str
        Short text for drawings.
    name : str or None
        Set when the node is added to a graph.
    params : tuple of (str, int)
        Class attribute: the node's array parameters as ``(attribute, core rank)``, the core rank being the
        number of trailing axes that are not batch (or per-section) axes: 2 for a matrix, 1 for a Gaussian
        (its vector axis), 0 for a scalar. Chains read it to line up batch axes.
    per_step : frozenset of str
        The parameters given per section of a chain (:func:`per_step`). Assigning a :class:`PerStep` value
        to an attribute declared in ``params`` marks it.

    The node's meaning is :meth:`factor`; a node type without it can still carry rules, but joints,
    conditionals and the numeric fallback rules around it need it.
    """

    interfaces: tuple = ()
    outputs: tuple = ()
    kind: str = "node"
    label: str = "?"
    params: tuple = ()
    per_step: frozenset = frozenset()

    def __init__(self):
        self.name = None

    def __setattr__(self, attr, value):
        # a per-section value of a declared parameter marks it, so a node type needs no marking code of its own
        if attr != "name" and isinstance(value, PerStep) and any(attr == a for a, _ in type(self).params):
            object.__setattr__(self, "per_step", self.per_step | {attr})
        object.__setattr__(self, attr, value)

    def factor(self, dims: dict) -> "Factor | None":
        """The node function as data: its linear relations and Gaussian terms.

        Parameters
        ----------
        dims : dict of str to int
            Dimension of every interface's edge.

        Returns
        -------
        Factor or None
            ``Factor(relations, gaussians)``: ``relations`` a sequence of ``{interface: M}`` with ``M`` of
            shape ``(..., r, n_interface)`` for the relations ``sum_i M_i x_i = 0``; ``gaussians``
            ``{interface: Gaussian}``. None (composites only): the node means its inside graph.

        Raises
        ------
        GraphError
            By default: the node type does not declare its function.
        """
        raise GraphError(
            f"node {self.name!r} ({self.kind}, class {type(self).__name__}) does not declare its node function, "
            f"so the engine cannot form joints, conditionals or fallback messages around it: give "
            f"{type(self).__name__} a factor(dims) method returning fgraph.model.Factor (see Node.factor)"
        )

    def at(self, t: "int | slice") -> "Node":
        """This node with its per-section parameters (``per_step``) taken at section ``t``, or for a slice
        ``t`` at those sections (still per section)."""
        if not self.per_step:
            return self
        new = shallow_copy(self)
        if type(new).__setattr__ is not Node.__setattr__:  # (a node type that checks its assignments)
            for attr in self.per_step:
                setattr(new, attr, getattr(self, attr)[t])
        else:  # (the slices are of declared parameters: nothing for __setattr__ to mark)
            own = new.__dict__
            for attr in self.per_step:
                own[attr] = getattr(self, attr)[t]
        if not isinstance(t, slice):
            new.per_step = frozenset()
        return new

    def steps(self) -> int | None:
        """Number of sections the per-section parameters cover (None without any)."""
        for attr in self.per_step:
            v = getattr(self, attr)
            return (v.batch_shape if isinstance(v, Gaussian) else v.shape)[0]
        return None

    def dims(self) -> dict:
        """Edge dimensions implied by the parameters, ``{interface: n}`` (missing where free)."""
        return {}

    def check_dims(self, dims: dict) -> dict:
        """Given the known dimensions of some interfaces, return those of all it implies (or raise)."""
        own = self.dims()
        for iface, n in own.items():
            if iface in dims and dims[iface] is not None and dims[iface] != n:
                raise DimensionError(
                    f"node {self.name!r} ({self.kind}): interface {iface!r} has dimension {n}, "
                    f"but its edge has dimension {dims[iface]}"
                )
        out = dict(dims)
        out.update(own)
        return out

    def signature(self) -> tuple:
        """Facts about the parameters that decide which rules apply (used to cache rule choices)."""
        return ()

    def without_offsets(self) -> "Node | None":
        """This node with its offsets (source means, observed values) set to zero, or None if unknown.

        Gaussian messages are affine in the offsets while covariances, precisions and gains do not depend on
        them, so the engine computes a section's linear part on the node without offsets, with no data axes
        (see :func:`fgraph.chain.sections.section_elements`). Nodes without offsets return themselves; the default,
        None, means "do not know" and keeps the general path. Used only in batched runs, never with
        :meth:`at`.
        """
        return None

    def meaning(self) -> str:
        """The node function in one line, for tooltips and legends.

        By default the first line of the node type's docstring (the first class below :class:`Node` and
        ``Composite`` that has one), which states the node function; node types whose parameters change
        what the node is (a clamp, a vague prior) say so themselves.
        """
        for cls in type(self).__mro__:
            if cls.__name__ in ("Node", "Composite") or not cls.__dict__.get("__doc__"):
                continue
            return cls.__doc__.strip().splitlines()[0].replace("``", "").rstrip(".")
        return self.kind

    def describe(self) -> str:
        """One line for printing and tooltips: kind, label and what the node means."""
        return f"{self.kind} {self.label}: {self.meaning()}"

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}>"


class Equality(Node):
    """Equality constraint of any degree: ``f(x1, ..., xk) = prod_{i > 1} delta(x1 - xi)``.

    Parameters
    ----------
    degree : int
        Number of interfaces ``k`` (at least 2): ``x1, ..., xk``.
    """

    kind, label = "equality", "="

    def without_offsets(self) -> "Node":
        return self  # no offsets

    def __init__(self, degree: int = 3):
        super().__init__()
        if degree < 2:
            raise GraphError(f"an equality node needs at least 2 interfaces, got {degree}")
        self.interfaces = tuple(f"x{i}" for i in range(1, int(degree) + 1))

    @property
    def interfaces(self) -> tuple:
        """``("x1", ..., "xk")`` for degree ``k``; the graph builder grows a node by its ``degree`` alone
        (an equality node joining ``k`` interfaces grows ``k`` times), so the names are made when read."""
        got = self.__dict__.get("_interfaces", ())
        if len(got) != self.degree:
            got = got[: self.degree] + tuple(f"x{i}" for i in range(len(got) + 1, self.degree + 1))
            object.__setattr__(self, "_interfaces", got)
        return got

    @interfaces.setter
    def interfaces(self, value) -> None:
        value = tuple(value)
        object.__setattr__(self, "_interfaces", value)
        object.__setattr__(self, "degree", len(value))

    def factor(self, dims: dict) -> Factor:
        """``x1 - xj = 0`` for every ``j > 1``."""
        eye = np.eye(dims["x1"])
        return Factor([{"x1": eye, j: -eye} for j in self.interfaces[1:]])

    def check_dims(self, dims: dict) -> dict:
        known = {n for n in dims.values() if n is not None}
        if len(known) > 1:
            raise DimensionError(f"equality node {self.name!r}: its edges have different dimensions {dims}")
        n = known.pop() if known else None
        return {i: n for i in self.interfaces} if n is not None else dict(dims)


class Addition(Node):
    """Sum constraint: ``f(out, in1, in2) = delta(out - in1 - in2)``."""

    interfaces, outputs, kind, label = ("out", "in1", "in2"), ("out",), "addition", "+"

    def without_offsets(self) -> "Node":
        return self  # no offsets

    def check_dims(self, dims: dict) -> dict:
        known = {n for n in dims.values() if n is not None}
        if len(known) > 1:
            raise DimensionError(f"addition node {self.name!r}: its edges have different dimensions {dims}")
        n = known.pop() if known else None
        return {i: n for i in self.interfaces} if n is not None else dict(dims)

    def factor(self, dims: dict) -> Factor:
        """``out - in1 - in2 = 0``."""
        eye = np.eye(dims["out"])
        return Factor([{"out": eye, "in1": -eye, "in2": -eye}])


class Subtraction(Addition):
    """Difference constraint: ``f(out, in1, in2) = delta(out - in1 + in2)``."""

    kind, label = "subtraction", "\u2212"

    def factor(self, dims: dict) -> Factor:
        """``out - in1 + in2 = 0``."""
        eye = np.eye(dims["out"])
        return Factor([{"out": eye, "in1": -eye, "in2": eye}])


class MatMul(Node):
    """Matrix multiplication: ``f(out, in) = delta(out - A in)``; ``A`` square, tall, wide or singular.

    Parameters
    ----------
    A : array_like, shape (..., m, n)
        The matrix; leading dimensions are batch dimensions.
    label : str, optional
        Name shown in drawings (default ``"A"``).
    """

    interfaces, outputs, kind, params = ("out", "in"), ("out",), "matmul", (("A", 2),)

    def without_offsets(self) -> "Node":
        return self  # no offsets

    def __init__(self, A, label: str = "A"):
        super().__init__()
        self.per_step = _steps(A=A)
        self.A = check_matrix(as_matrix(A, f"matrix {label!r}", steps=bool(self.per_step)), f"matrix {label!r}")
        self.label = label
        self.ranks = matrix_status(self.A)

    def dims(self) -> dict:
        return {"out": self.A.shape[-2], "in": self.A.shape[-1]}

    def meaning(self) -> str:
        """``out = <label> in`` with the matrix's shape."""
        m, n = self.A.shape[-2:]
        return f"matrix multiplication out = {self.label} in ({self.label} is {m}x{n})"

    def factor(self, dims: dict) -> Factor:
        """``out - A in = 0``."""
        return Factor([{"out": np.eye(self.A.shape[-2]), "in": -self.A}])

    def signature(self) -> tuple:
        return tuple(sorted(self.ranks.items()))


class Source(Node):
    """Gaussian source (prior): ``f(out) = N(out; mean, cov)``, in any parametrisation.

    Give ``cov`` (moment form; zero for a point mass) or ``precision`` (canonical form; zero for a vague
    prior), with ``mean`` or ``xi``. Leading dimensions are batch dimensions.

    Parameters
    ----------
    mean : array_like, shape (..., n), optional
    cov : array_like, shape (..., n, n), optional
    precision : array_like, shape (..., n, n), optional
    xi : array_like, shape (..., n), optional
        Precision-weighted mean (with ``precision``).
    """

    interfaces, outputs, kind, label, params = ("out",), ("out",), "source", "N", (("message", 1),)

    def __init__(self, mean=None, cov=None, *, precision=None, xi=None):
        super().__init__()
        if _steps(mean=mean, cov=cov, precision=precision, xi=xi):
            self.per_step = frozenset({"message"})
        if (cov is None) == (precision is None):
            raise ParameterError("a Source needs exactly one of cov= or precision=")
        n = _length(mean if xi is None else xi)  # a scalar or 1-D noise: sigma^2 I, a diagonal
        cov, precision = (as_square(v, n, f"{w} of source", steps=isinstance(v, PerStep))
                          for v, w in ((cov, "cov"), (precision, "precision")))
        if cov is not None:
            if xi is not None:
                raise ParameterError("a Source with cov= takes mean=, not xi=")
            if mean is None:
                raise ParameterError("a Source with cov= needs mean=")
            mean = check_vector(mean, "mean of source")
            cov, self.status = _psd_status(cov, "cov of source", mean.shape[-1])
            check_batch("the source", mean=mean.shape[:-1], cov=cov.shape[:-2])
            self.message = Gaussian.moments(mean, cov, check=False)
        else:
            precision, self.status, eig = _psd_status(precision, "precision of source", vectors=True)
            n = precision.shape[-1]
            if xi is None:
                mean, xi = (None, np.zeros(precision.shape[:-1])) if mean is None else _mean_to_xi(mean, precision)
            elif mean is not None:
                raise ParameterError("a Source takes mean= or xi= with precision=, not both")
            xi = check_vector(xi, "xi of source", n)
            check_batch("the source", xi=xi.shape[:-1], precision=precision.shape[:-2])
            self.message = Gaussian.canonical(xi, precision, _canonical_log_scale(xi, precision, eig, mean),
                                              check=False)

    @classmethod
    def vague(cls, dim: int) -> "Source":
        """A vague (zero-precision, improper uniform) prior of dimension ``dim``.

        Parameters
        ----------
        dim : int
        """
        return cls(precision=np.zeros((dim, dim)))

    @property
    def is_vague(self) -> bool:
        """True for a vague prior: zero precision, a flat (improper) density."""
        return self.status == "zero" and self.message.form == "canonical"

    def meaning(self) -> str:
        if self.is_vague:
            return "vague prior on out: zero precision, a flat (improper) density"
        return "Gaussian source (prior): out ~ N(mean, cov)"

    def dims(self) -> dict:
        return {"out": self.message.dim}

    def factor(self, dims: dict) -> Factor:
        """The density ``N(out; mean, cov)`` as the Gaussian term on ``out``."""
        return Factor(gaussians={"out": self.message})

    def signature(self) -> tuple:
        return (self.message.form, self.status)

    def without_offsets(self) -> "Source":
        return _zero_offset_copy(self)


def _mean_to_xi(mean, precision) -> tuple:
    """The checked ``mean`` and ``xi = W mean``."""
    mean = check_vector(mean, "mean of source", precision.shape[-1])
    check_batch("the source", mean=mean.shape[:-1], precision=precision.shape[:-2])
    return mean, (precision @ mean[..., None])[..., 0]


def _canonical_log_scale(xi, W, fact, value=None):
    """Scale that makes ``exp(-x'Wx/2 + xi'x + c)`` a normalised density where ``W`` is definite.

    For a singular ``W`` (a partially vague prior) the density is improper; the constant is taken over the
    range of ``W`` (pseudo-determinant), which is the convention of an improper flat prior on the rest.
    ``fact``: the factorisation of ``W`` from its validation (:func:`_psd_status`): a Cholesky factor ``L``
    (``W`` definite), the eigendecomposition ``(w, U)``, or None for a zero ``W``. ``value``: the mean when
    ``xi = W value`` (then ``xi' W^-1 xi = value' xi`` needs no solve).
    """
    if fact is None:  # nothing in range: no determinant, no quadratic term
        return np.zeros(np.broadcast_shapes(W.shape[:-2], xi.shape[:-1]))
    if isinstance(fact, np.ndarray):  # W definite, fact = chol(W)
        n = W.shape[-1]
        logdet = la.logdet_chol(fact)
        quad = la.dot(value, xi) if value is not None else la.dot(xi, la.solve_vec(W, xi))
        return 0.5 * (logdet - n * la.LOG2PI - quad)
    w, U = fact
    top = np.abs(w).max(axis=-1, keepdims=True) if w.size else w
    keep = w > 1e-12 * np.maximum(top, 1e-300)
    logpdet = np.where(keep, np.log(np.where(keep, w, 1.0)), 0.0).sum(axis=-1)
    rank = keep.sum(axis=-1)
    proj = np.einsum("...ji,...j->...i", U, xi)
    quad = np.where(keep, proj**2 / np.where(keep, w, 1.0), 0.0).sum(axis=-1)
    return 0.5 * (logpdet - rank * np.log(2 * np.pi) - quad)


class Observation(Node):
    """Observation of an edge: ``f(in) = N(value; in, cov)``, or the clamp ``delta(in - value)``.

    Parameters
    ----------
    value : array_like, shape (..., n)
        The observed value.
    cov : array_like, shape (..., n, n), optional
        Observation noise covariance; omitted (with ``precision``) for an exact clamp.
    precision : array_like, shape (..., n, n), optional
        Observation noise precision (may be singular: a cost that ignores some directions).
    """

    interfaces, kind, label, params = ("in",), "observation", "\u25a0", (("message", 1),)

    def __init__(self, value, cov=None, *, precision=None):
        super().__init__()
        if _steps(value=value, cov=cov, precision=precision):
            self.per_step = frozenset({"message"})
        n = _length(value)  # a scalar or 1-D noise: sigma^2 I, a diagonal
        cov, precision = (as_square(v, n, f"{w} of observation", steps=isinstance(v, PerStep))
                          for v, w in ((cov, "cov"), (precision, "precision")))
        if cov is not None and precision is not None:
            raise ParameterError("an Observation takes cov= or precision=, not both")
        value, cov, precision = observed_components(value, cov, precision, "observed value")  # NaN: missing
        value = check_vector(value, "observed value")
        if precision is not None:
            precision, self.status, eig = _psd_status(precision, "precision of observation", n, vectors=True)
            check_batch("the observation", value=value.shape[:-1], precision=precision.shape[:-2])
            xi = (precision @ value[..., None])[..., 0]
            self.message = Gaussian.canonical(xi, precision, _canonical_log_scale(xi, precision, eig, value),
                                              check=False)
        else:
            if cov is None:
                cov, self.status = np.zeros(value.shape + (n,)), "zero"
            else:
                cov, self.status = _psd_status(cov, "cov of observation", n)
                check_batch("the observation", value=value.shape[:-1], cov=cov.shape[:-2])
            self.message = Gaussian.moments(value, cov, check=False)
        self.clamped = self.message.form == "moments" and self.status == "zero"

    def meaning(self) -> str:
        if self.clamped:
            return "clamp: in fixed exactly at the value, delta(in - value)"
        return "observation of in with Gaussian noise, N(value; in, cov)"

    def dims(self) -> dict:
        return {"in": self.message.dim}

    def factor(self, dims: dict) -> Factor:
        """The likelihood ``N(value; in, cov)`` (a point mass for a clamp) as the Gaussian term on ``in``."""
        return Factor(gaussians={"in": self.message})

    def signature(self) -> tuple:
        return (self.message.form, self.status)

    def without_offsets(self) -> "Observation":
        return _zero_offset_copy(self)


def _zero_offset_copy(node):
    """A copy of a source or observation whose message has a zero mean (or ``xi``) and no log scale."""
    import copy

    msg = node.message
    a, B = msg.native()
    new = copy.copy(node)
    new.message = Gaussian(msg.form, np.zeros(B.shape[:-1]), B, None)
    return new
