"""The nonlinear function node ``out = f(in)`` (or ``f(in1, ..., ink)``).

Its meaning is ``delta(out - f(in))``, which no Gaussian message passes exactly; the node carries an
*approximation* (:mod:`fgraph.messages.approximations`: linearisation, unscented, cubature, Gauss-Hermite) that
turns ``f`` into a linear-Gaussian factor about a Gaussian belief of its inputs,

    out = A [in1; ...; ink] + b + e,    e ~ N(0, Omega).

A node is in one of two states:

* **adaptive** (no linearisation yet): its rules linearise on the fly, the forward message about the inbound
  messages of the inputs (the extended / unscented Kalman filter), the backward messages about the same
  forward messages (the extended / unscented Rauch-Tung-Striebel smoother), so no Gaussian is ever divided;
* **linearised** (:meth:`Nonlinear.linearized`, or :func:`fgraph.linearize` about a posterior): an exact
  linear-Gaussian composite (matrices, a noise source and additions inside), which every linear method
  handles: schedules, joints and conditionals, chains (time-parallel too, with per-step ``A``, ``b``,
  ``Omega``) and the exact method. Iterated posterior linearisation relinearises about the marginals and runs
  again (:func:`fgraph.infer` with ``iterations``).
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import numpy as np

from fgraph.exceptions import DimensionError, GraphError, ParameterError
from fgraph.messages.approximations import Approximation, approximation as _approximation
from fgraph.model.composites import Composite
from fgraph.model.nodes import PerStep, _steps
from fgraph.validate import check_matrix, check_psd, check_vector

__all__ = ["Nonlinear"]


def _interfaces(k: int) -> tuple:
    return ("out", "in") if k == 1 else ("out",) + tuple(f"in{i}" for i in range(1, k + 1))


class Nonlinear(Composite):
    """A nonlinear function node ``delta(out - f(in1, ..., ink))`` with a Gaussian approximation.

    Parameters
    ----------
    f : callable
        ``f(x)`` (one input) or ``f(x1, ..., xk)``: arrays ``(..., n_i)`` to ``(..., m)``, broadcasting over
        leading axes (all sigma points, and in chains all steps, go in one call); with ``vectorized=False``
        a function of single vectors, called once per point.
    out_dim : int
        ``m``, the dimension of ``out``.
    in_dims : int or sequence of int, optional
        Dimensions of the inputs; their number ``k`` sets the interfaces: ``("out", "in")`` for one input,
        ``("out", "in1", ..., "ink")`` for several. Default: one input whose dimension comes from its edge.
    approximation : Approximation or str
        ``"unscented"`` (default; :class:`~fgraph.messages.approximations.Unscented` with positive weights),
        ``"cubature"``, ``"gauss-hermite"``, ``"linearization"`` or an instance with its parameters.
    vectorized : bool
        Whether ``f`` broadcasts over leading axes.
    backward : {"linearized", "divide"}
        How an adaptive node sends messages back to its inputs: through its linearisation about their
        forward messages (default; no Gaussian is divided), or as ForneyLab's joint -> marginalise -> divide
        (the joint of inputs and output under that linearisation, conditioned on the message on ``out``,
        marginalised onto the input and divided by its forward message), which needs definite forward
        messages and refuses a backward message that comes out not positive semidefinite.
    label : str
        Text in drawings.

    Attributes
    ----------
    A : ndarray, shape (..., m, n) or None
        The linearisation (``n`` the total input dimension), once linearised.
    b : ndarray, shape (..., m) or None
    Omega : ndarray, shape (..., m, m) or None

    Examples
    --------
    >>> import numpy as np, fgraph as fg
    >>> g = fg.Graph("range")
    >>> _ = g.source("x", mean=[1.0, 1.0], cov=0.01 * np.eye(2))
    >>> _ = g.add(fg.Nonlinear(lambda x: np.linalg.norm(x, axis=-1, keepdims=True), 1), "r", "x", name="h")
    >>> _ = g.observe("r", [1.5], cov=[[0.01]])
    >>> post = fg.infer(g)          # the node linearised about its input's prior (an unscented update)
    >>> post.marginal("x").mean.round(3)
    array([1.029, 1.029])
    """

    kind = "nonlinear"
    outputs = ("out",)
    params = (("A", 2), ("b", 1), ("Omega", 2))

    def __init__(self, f: Callable, out_dim: int, in_dims=None, *, approximation="unscented",
                 vectorized: bool = True, backward: str = "linearized", label: str = "f"):
        super().__init__()
        if not callable(f):
            raise ParameterError(f"nonlinear node: f must be callable, got {f!r}")
        if isinstance(out_dim, bool) or not isinstance(out_dim, (int, np.integer)) or out_dim < 1:
            raise ParameterError(f"nonlinear node: out_dim must be a positive integer, got {out_dim!r}")
        if in_dims is None or isinstance(in_dims, (int, np.integer)):
            dims = (None if in_dims is None else int(in_dims),)
        else:
            dims = tuple(int(d) for d in in_dims)
            if not dims:
                raise ParameterError("nonlinear node: in_dims must name at least one input")
        if any(d is not None and d < 1 for d in dims):
            raise ParameterError(f"nonlinear node: input dimensions must be positive, got {in_dims!r}")
        self.f = f
        self.out_dim = int(out_dim)
        self.in_dims = dims
        self.approximation: Approximation = _approximation(approximation)
        self.vectorized = bool(vectorized)
        if backward not in ("linearized", "divide"):
            raise ParameterError(f"nonlinear node: backward must be 'linearized' or 'divide', got {backward!r}")
        self.backward = backward
        self.label = label
        self.interfaces = _interfaces(len(dims))
        self.A = self.b = self.Omega = None

    # ------------------------------------------------------------------ the function on stacked inputs
    @property
    def inputs(self) -> tuple:
        """The input interfaces, in the order of ``f``'s arguments."""
        return self.interfaces[1:]

    def stacked(self, dims: tuple) -> Callable:
        """``f`` as a function of the stacked inputs ``z = [x1; ...; xk]`` of dimensions ``dims``."""
        f, cuts = self.f, np.cumsum((0,) + tuple(dims))
        if not self.vectorized:
            one = f

            def f(*xs):
                flat = [x.reshape(-1, x.shape[-1]) for x in xs]
                rows = [np.atleast_1d(np.asarray(one(*(v[i] for v in flat)))) for i in range(flat[0].shape[0])]
                return np.stack(rows).reshape(xs[0].shape[:-1] + rows[0].shape[-1:])

        if len(dims) == 1:
            return f
        return lambda z: f(*(z[..., cuts[i]:cuts[i + 1]] for i in range(len(dims))))

    # ------------------------------------------------------------------ linearisation
    @property
    def is_linearized(self) -> bool:
        """Whether the node holds a linearisation (and so is an exact linear-Gaussian factor)."""
        return self.A is not None

    def regression(self, mean, cov, dims: tuple) -> tuple:
        """The approximation's linearisation ``(A, b, Omega)`` of ``f`` about ``N(mean, cov)``.

        Parameters
        ----------
        mean : array_like, shape (..., n)
            Of the stacked inputs.
        cov : array_like, shape (..., n, n)
        dims : tuple of int
            The inputs' dimensions (summing to ``n``).
        """
        return self.approximation.slr(self.stacked(dims), mean, cov, out_dim=self.out_dim,
                                      what=f"nonlinear node {self.name!r}")

    def linearized(self, A, b, Omega, *, in_dims=None, check: bool = True) -> "Nonlinear":
        """A copy of this node (not in any graph) holding the linearisation ``out = A in + b + e``.

        Parameters
        ----------
        A : array_like, shape (..., m, n)
            ``n`` the total input dimension (inputs stacked in interface order).
        b : array_like, shape (..., m)
        Omega : array_like, shape (..., m, m)
            Positive semidefinite. Per-step values (:func:`fgraph.per_step`) give a chain section a
            linearisation per step.
        in_dims : sequence of int, optional
            The inputs' dimensions, where the node does not know them yet.
        check : bool
            Validate ``A``, ``b`` and ``Omega`` (shapes, finiteness, ``Omega`` positive semidefinite). False
            only for arrays that :meth:`regression` returned, which hold all of it by construction (the
            engine's linearisation passes skip the eigen-decomposition the check costs on every step).
        """
        new = copy.copy(self)
        new.name = None
        new.per_step = _steps(A=A, b=b, Omega=Omega)
        if in_dims is not None:
            new.in_dims = tuple(int(d) for d in in_dims)
        what = f"linearisation of nonlinear node {self.name!r}"
        A_ = check_matrix(A, f"{what}: A", rows=self.out_dim) if check else np.asarray(A)
        known = [d for d in new.in_dims if d is not None]
        if len(known) == len(new.in_dims) and A_.shape[-1] != sum(known):
            raise DimensionError(f"{what}: A has {A_.shape[-1]} columns, the inputs have {sum(known)} dimensions")
        if len(new.in_dims) == 1 and new.in_dims[0] is None:
            new.in_dims = (A_.shape[-1],)
        elif None in new.in_dims:
            raise DimensionError(f"{what}: with several inputs their dimensions (in_dims) must be given")
        given = {"A": A, "b": b, "Omega": Omega}
        if check:
            checked = {"A": A_, "b": check_vector(b, f"{what}: b", self.out_dim),
                       "Omega": check_psd(Omega, f"{what}: Omega", self.out_dim)}
        else:
            checked = {"A": A_, "b": np.asarray(b), "Omega": np.asarray(Omega)}
        for attr, val in checked.items():
            setattr(new, attr, PerStep(val) if isinstance(given[attr], PerStep) else val)
        return new

    def adaptive(self) -> "Nonlinear":
        """A copy without a linearisation (its rules linearise about their inbound messages)."""
        new = copy.copy(self)
        new.name = None
        new.per_step = frozenset()
        new.A = new.b = new.Omega = None
        return new

    # ------------------------------------------------------------------ the composite
    def dims(self) -> dict:
        out = {"out": self.out_dim}
        for iface, d in zip(self.inputs, self.in_dims):
            if d is not None:
                out[iface] = d
        return out

    def build(self, g) -> None:
        """The inside of a linearised node: ``A_i in_i`` summed, plus the noise ``N(b, Omega)``."""
        if not self.is_linearized:
            raise GraphError(
                f"nonlinear node {self.name!r} has no linearisation yet, so it has no linear-Gaussian inside: "
                f"its own rules linearise it during a run (fgraph.infer), or give it one with "
                f"fgraph.linearize(graph, about) or node.linearized(A, b, Omega)")
        cuts = np.cumsum((0,) + self.in_dims)
        terms = []
        for i, iface in enumerate(self.inputs):
            g.matmul(self.A[..., :, cuts[i]:cuts[i + 1]], f"a{i + 1}", iface, name=f"A{i + 1}", label="A")
            terms.append(f"a{i + 1}")
        g.source("e", self.b, self.Omega, name="e")
        acc = "e"
        for j, t in enumerate(terms):
            dest = "out" if j == len(terms) - 1 else f"s{j + 1}"
            g.addition(dest, acc, t, name=f"plus{j + 1}")
            acc = dest

    def factor(self, dims: dict):
        """None once linearised (the node means its inside); before, it has no linear meaning."""
        if not self.is_linearized:
            self.build(None)  # raises the error that explains how to linearise
        return None

    def without_offsets(self):
        if not self.is_linearized:
            return None
        new = copy.copy(self)
        object.__setattr__(new, "b", np.zeros(np.shape(self.b)))
        new.per_step = self.per_step - {"b"}
        return new

    def signature(self) -> tuple:
        return ("linearized" if self.is_linearized else "adaptive", id(self))

    def describe(self) -> str:
        state = "linearised" if self.is_linearized else str(self.approximation)
        return f"nonlinear {self.label} ({state})"

    def meaning(self) -> str:
        """``out = f(in1, ..., ink)`` with the label as ``f`` and how it is approximated."""
        state = "linearised" if self.is_linearized else str(self.approximation)
        ins = ", ".join(self.interfaces[1:])
        return f"nonlinear function out = {self.label}({ins}), Gaussian approximation: {state}"
