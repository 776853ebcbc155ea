"""The model front end: :class:`Model`, a factor graph written as Python expressions on handles.

The model records, for every call, the node it adds (built and checked at once, so that a bad parameter is
refused at the line that gave it) and the handles it connects; :meth:`Model.build` wires them into a
:class:`~fgraph.Graph` with the builder (a variable in three or more factors gets its equality node there),
or, for a model with a chain, into a :class:`~fgraph.Chain` (:mod:`fgraph.frontend.build`).
:meth:`Model.infer` schedules and runs it and returns a :class:`~fgraph.frontend.posterior.ModelPosterior`
read by handles.

Names
    A user's name is a Python identifier (``"w"``, ``"x0"``, ``"u_t"``); every generated name holds a
    ``:`` (``"normal:1"``, ``"matmul:3"``, ``"observe:2"``), and the builder's own (``w.=``, ``w#2``) a
    ``.`` or ``#``, so that no generated name can be a user's. Variables and factors share one namespace.
"""

from __future__ import annotations

import contextlib
import difflib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np
from numpy.typing import ArrayLike

from fgraph.exceptions import DimensionError, GraphError, HandleError, ParameterError, ScheduleError
from fgraph.api import infer
from fgraph.frontend.build import build_model
from fgraph.frontend.handles import Steps, Variable
from fgraph.frontend.posterior import ModelPosterior
from fgraph.model import display
from fgraph.model.composites import Stack
from fgraph.model.graph import Graph
from fgraph.model.nodes import Addition, MatMul, Node, Observation, PerStep, Source, Subtraction

if TYPE_CHECKING:  # (an annotation only)
    from fgraph.chain import Chain

__all__ = ["Model"]


@dataclass
class _Op:
    """One recorded node: its name, the node (a prototype, copied into each graph built) and its wiring
    ``((interface, Variable), ...)`` in interface order."""

    name: str
    node: Node
    wiring: tuple


class _Scope:
    """Where recorded nodes go: the model itself, or the one step of its chain."""

    def __init__(self, kind: str):
        self.kind, self.ops = kind, []


@dataclass
class _ChainSpec:
    """The chain of a model: the step's scope, its carry handles inside the step (``x_in``, ``x_out``), the
    model's handles of ``x[0]`` and ``x[T]``, the length and the chain's name."""

    scope: _Scope
    init: Variable
    x_in: Variable
    x_out: Variable
    last: Variable
    length: int
    name: str
    steps: Steps


class Model:
    """A factor graph written as Python expressions on handles.

    Variables are :class:`~fgraph.frontend.handles.Variable` handles; ``A @ h``, ``h1 + h2``, ``h1 - h2``,
    ``c * h``, ``h[i]`` and :func:`fgraph.stack` add the nodes that compute them; :meth:`observe` and
    :meth:`clamp` put data on any handle. :meth:`chain` turns one step, written once as a Python function
    of handles, into a :class:`~fgraph.Chain`, which the engine runs time-parallel.

    Parameters
    ----------
    name : str
        Shown in drawings, warnings and error messages.

    Examples
    --------
    Bayesian linear regression, ``y_i = x_i' w + noise``:

    >>> import numpy as np, fgraph as fg
    >>> X = np.array([[1.0, 0.0], [1.0, 1.0], [1.0, 2.0]])
    >>> y = np.array([0.1, 1.1, 1.9])
    >>> m = fg.Model("regression")
    >>> w = m.normal(mean=np.zeros(2), cov=np.eye(2), name="w")
    >>> for x_i, y_i in zip(X, y):
    ...     _ = m.observe(x_i @ w, y_i, cov=0.1)
    >>> post = m.infer()
    >>> post[w].mean.round(3), round(float(post.log_evidence), 3)
    (array([0.163, 0.865]), -2.998)
    """

    def __init__(self, name: str = "model"):
        if not isinstance(name, str) or not name:
            raise GraphError(f"a model's name must be a non-empty string, got {name!r}")
        self.name = name
        self._main = _Scope("model")
        self._scope = self._main
        self._names: dict = {}  # user names: Variable, or the name of a factor
        self._counts: dict = {}
        self._chain: _ChainSpec | None = None
        self.version = 0
        self._built = None

    # ------------------------------------------------------------------ variables
    def normal(self, mean: ArrayLike | None = None, cov: ArrayLike | None = None, *, precision: ArrayLike | None = None,
               xi: ArrayLike | None = None, name: str | None = None) -> Variable:
        """A Gaussian variable ``N(mean, cov)`` (a source node), or in canonical form ``(xi, precision)``.

        Parameters
        ----------
        mean : array_like, shape (n,) or (..., n); or float
            The mean (with ``cov``, or with ``precision``); a scalar is a 1-vector.
        cov : float or array_like, shape (), (n,) or (..., n, n)
            Covariance: a scalar ``s`` is ``s I``, a 1-D array a diagonal; zero for a point mass.
        precision : float or array_like, shape (), (n,) or (..., n, n), optional
            Precision instead of ``cov`` (zero for a vague variable; see :meth:`vague`).
        xi : array_like, shape (..., n), optional
            Precision-weighted mean, with ``precision`` instead of ``mean``.
        name : str, optional
            A Python identifier naming the variable (generated when omitted).

        Returns
        -------
        Variable

        Raises
        ------
        ParameterError, DimensionError
            For a bad mean or covariance, naming the variable.
        """
        with self._about("normal", name):
            node = Source(mean, cov, precision=precision, xi=xi)
        return self._new("normal", node, (), name)

    def vague(self, dim: int, *, name: str | None = None) -> Variable:
        """A variable with a vague (zero-precision, improper flat) prior.

        Parameters
        ----------
        dim : int
            Dimension ``n`` of the variable.
        name : str, optional
            A Python identifier naming the variable.

        Returns
        -------
        Variable
        """
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
            raise DimensionError(f"model {self.name!r}: vague() needs a positive integer dimension, got {dim!r}")
        return self._new("vague", Source.vague(int(dim)), (), name)

    # ------------------------------------------------------------------ factors
    def observe(self, h: Variable, value: ArrayLike, cov: ArrayLike | None = None, *,
                precision: ArrayLike | None = None, name: str | None = None) -> str:
        """Observe ``h`` as ``value`` with Gaussian noise: the factor ``N(value; h, cov)``.

        Parameters
        ----------
        h : Variable
            Any handle of this model, e.g. an expression ``C @ x``.
        value : float or array_like, shape (n,) or (..., n)
            The observed value (a scalar for a 1-dimensional ``h``); NaN entries are missing (only the
            other components are observed; an all-NaN value observes nothing). A :func:`fgraph.per_step`
            value inside a chain's step gives each step its own.
        cov : float or array_like, shape (), (n,) or (..., n, n)
            Noise covariance: a scalar ``s`` is ``s I``, a 1-D array a diagonal.
        precision : float or array_like, shape (), (n,) or (..., n, n), optional
            Noise precision instead of ``cov`` (may be singular: a cost that ignores some directions).
        name : str, optional
            A Python identifier naming the factor.

        Returns
        -------
        str
            The factor's name.

        Raises
        ------
        HandleError
            When ``h`` belongs to another model (or to a chain's step, used outside it).
        ParameterError
            Without a noise (use :meth:`clamp`), or for a bad value or noise.
        DimensionError
            When the value's length is not ``h.dim``.
        """
        h = self._own(h, "observe()")
        if cov is None and precision is None:
            raise ParameterError(f"model {self.name!r}: observe({h.name!r}, ...) needs cov= or precision=; "
                                 f"an exact observation is clamp({h.name!r}, value)")
        with self._about("observe", name, h):
            node = Observation(value, cov, precision=precision)
            _same_dim(node.dims()["in"], h, "observed value")
        return self._factor("observe", node, h, name)

    def clamp(self, h: Variable, value: ArrayLike, *, name: str | None = None) -> str:
        """Clamp ``h`` to ``value``: the exact observation ``delta(h - value)``.

        Parameters
        ----------
        h : Variable
            Any handle of this model.
        value : float or array_like, shape (n,) or (..., n)
            The value (no NaN: clamp a slice ``h[idx]`` to clamp some components only).
        name : str, optional
            A Python identifier naming the factor.

        Returns
        -------
        str
            The factor's name.
        """
        h = self._own(h, "clamp()")
        with self._about("clamp", name, h):
            node = Observation(value)
            _same_dim(node.dims()["in"], h, "clamped value")
        return self._factor("clamp", node, h, name)

    # ------------------------------------------------------------------ chains
    def chain(self, step: Callable, init: Variable, *data, length: int | None = None,
              name: str | None = None) -> "Steps | tuple":
        """A chain of ``T`` steps, one step written once as a Python function of handles.

        ``step(x, *data)`` is called once, with ``x`` the handle of the state ``x[t]`` and the ``data`` as
        given; it builds the step's factors on this model (``m.normal``, ``m.observe``, expressions) and
        returns the handle of ``x[t + 1]``, optionally followed by other handles of the step to read
        later. :func:`fgraph.per_step` arrays in ``data`` (or anywhere in the step) give each step its own
        value along their leading axis. The model becomes a :class:`~fgraph.Chain` whose head is the part
        of the model on ``init`` (``x[0]``) and whose tail is the part on the returned ``steps.last``
        (``x[T]``). The same ``step`` called in a plain loop, ``x = step(x, y[t])``, unrolls instead.

        Inside the step a per-step argument is the whole array (steps first), so numpy on it acts on every
        step at once; a known input enters as a handle, ``B @ m.normal(u_t, 0.0)``, not as ``B @ u_t``.

        Parameters
        ----------
        step : callable
            ``step(x, *data) -> Variable`` or ``-> (Variable, Variable, ...)``.
        init : Variable
            ``x[0]``, a handle of this model.
        *data
            Passed to ``step`` as they are; :func:`fgraph.per_step` arrays have ``T`` rows.
        length : int, optional
            Number of steps ``T``; by default the number of rows of the per-step ``data``.
        name : str, optional
            The chain's name (default ``"<model> chain"``).

        Returns
        -------
        Steps, or tuple
            The carry ``x[0..T]`` (:class:`~fgraph.frontend.handles.Steps`), followed by the other handles
            the step returned (their posterior is batched over the ``T`` steps).

        Raises
        ------
        GraphError
            For a second chain, a step that returns no new handle of the state's dimension, or a length
            that the per-step data contradict.
        HandleError
            When the step uses a handle of the model from outside the step (it would join all steps).
        """
        if self._chain is not None:
            raise GraphError(f"model {self.name!r} already has a chain ({self._chain.name!r}); a model holds one")
        if self._scope is not self._main:
            raise GraphError(f"model {self.name!r}: chain() inside a chain's step")
        init = self._own(init, "chain()")
        T = _chain_length(self.name, data, length)
        scope = _Scope("step")
        x_in = Variable(self, init.name, init.dim, scope)
        names, counts = dict(self._names), dict(self._counts)
        self._scope = scope
        try:
            out = step(x_in, *data)
        except BaseException:
            self._names, self._counts = names, counts
            raise
        finally:
            self._scope = self._main
        extra = ()
        if isinstance(out, tuple):
            out, *extra = out
        if not isinstance(out, Variable) or out.model is not self or out._scope is not scope or out is x_in:
            self._names, self._counts = names, counts
            raise GraphError(f"model {self.name!r}: the step of a chain must return the handle of the next state "
                             f"x[t + 1], a new handle made in the step; it returned {out!r}")
        if out.dim != init.dim:
            self._names, self._counts = names, counts
            raise DimensionError(f"model {self.name!r}: the step returned a state of dimension {out.dim}, but "
                                 f"x[0] ({init.name!r}) has dimension {init.dim}")
        last = Variable(self, f"{init.name}:next", init.dim, self._main)
        steps = Steps(self, init, last, T)
        self._chain = _ChainSpec(scope, init, x_in, out, last, T, name or f"{self.name} chain", steps)
        self._changed()
        return (steps, *extra) if extra else steps

    # ------------------------------------------------------------------ reading
    def __getitem__(self, name: str) -> Variable:
        """The variable called ``name``.

        Parameters
        ----------
        name : str

        Raises
        ------
        HandleError
            When the model has no such variable, naming the closest names it has.
        """
        got = self._names.get(name)
        if not isinstance(got, Variable):
            raise HandleError(self._unknown(name))
        return got

    @property
    def variables(self) -> dict:
        """``{name: Variable}`` of the named variables, in the order they were made."""
        return {k: v for k, v in self._names.items() if isinstance(v, Variable)}

    def build(self) -> "Graph | Chain":
        """The model as a graph, or as a chain when it has one (built once per version of the model).

        Returns
        -------
        Graph or Chain

        Warns
        -----
        DisconnectedModelWarning
            When the model falls into several components.
        SingleFactorWarning
            When a variable is in a single factor.
        """
        if self._built is None or self._built[0] != self.version:
            self._built = (self.version, build_model(self))
        return self._built[1].model

    def infer(self, method: str = "auto", **options) -> "ModelPosterior":
        """Schedule and run the model (:func:`fgraph.infer` of :meth:`build`).

        With ``method="auto"`` a model without a chain runs by message passing where the scheduler finds
        rules, and is solved exactly otherwise (:func:`fgraph.infer_exact`): when an expression that
        uses a handle twice (``x[0] - x[1]``, ``fg.stack([x, A @ x])``) closes a cycle, or a message
        cannot be formed (a clamp seen through a wide matrix, a vague variable through a tall one). The
        posterior's :attr:`~fgraph.frontend.posterior.ModelPosterior.method` says which ran and why.

        Parameters
        ----------
        method : {"auto", "messages", "exact"} or str
            For a graph: ``"messages"`` (message passing only), ``"exact"`` or ``"auto"``. For a chain:
            the strategy of :func:`fgraph.chain.plan_chain` (``"auto"``, ``"sequential"``,
            ``"parallel"``, ...).
        **options
            Passed to :func:`fgraph.infer` (schedule options for a graph, run options for a chain).

        Returns
        -------
        ModelPosterior
            Read by handles: ``post[h]``, ``post.joint(h1, h2)``, ``post.conditional(u, x)``,
            ``post.log_evidence``.

        Raises
        ------
        ScheduleError
            With ``method="messages"``, when no schedule exists (the error names the message).
        """
        self.build()
        built = self._built[1]
        g = built.model
        if not isinstance(g, Graph):
            post = infer(g, method=method, **options)
            return ModelPosterior(self, built, post, post.plan.method, post.plan.reason)
        if method not in ("auto", "messages", "exact"):
            raise ParameterError(f"model {self.name!r}: method must be 'auto', 'messages' or 'exact', got {method!r}")
        reason = "asked for"
        if method == "auto" and g.has_cycle:
            method, reason = "exact", f"the graph has a cycle ({' - '.join(g.find_cycle())})"
        if method != "exact":
            try:
                post = infer(g, **options)
            except ScheduleError as exc:
                if method == "messages":
                    raise
                reason = f"message passing has no schedule: {str(exc).splitlines()[0]}"
            else:
                fell_back = getattr(post, "reason", None)  # fgraph.infer solved it exactly, and says why
                if fell_back is None:
                    return ModelPosterior(self, built, post, "messages", "a schedule exists")
                if method == "messages":
                    raise ScheduleError(f"model {self.name!r}: message passing has no schedule: {fell_back}")
                return ModelPosterior(self, built, post, "exact", f"message passing has no schedule: {fell_back}")
        if options:
            raise ParameterError(f"model {self.name!r}: exact inference takes no options, got {sorted(options)}")
        return ModelPosterior(self, built, infer(g, method="exact"), "exact", reason)

    def _repr_svg_(self) -> str:
        """Notebook display: the model's graph (a chain's step for a chain) drawn by :mod:`fgraph.view`."""
        built = self.build()
        return display.svg(built.section if self._chain is not None else built)

    def __repr__(self) -> str:
        n = len(self._main.ops) + (len(self._chain.scope.ops) if self._chain else 0)
        extra = f", a chain of {self._chain.length} steps" if self._chain else ""
        return f"<Model {self.name!r}: {n} factors{extra}>"

    # ------------------------------------------------------------------ expressions (called by handles)
    def _matmul(self, A, h: Variable, *, kind: str = "matmul", label: str = "A") -> Variable:
        h = self._own(h, f"{kind} ({label} @ ...)")
        with self._about(kind, None, h):
            node = MatMul(A, label=label)
            _same_dim(node.dims()["in"], h, f"the columns of matrix {label!r} (shape {node.A.shape})")
        return self._new(kind, node, (("in", h),), None)

    def _scale(self, c, h: Variable, *, divide: bool = False) -> Variable:
        h = self._own(h, "scaling")
        steps = isinstance(c, PerStep)
        try:
            c = np.asarray(c, dtype=float)
        except (TypeError, ValueError):
            return NotImplemented
        if c.ndim != (1 if steps else 0):
            raise DimensionError(f"model {self.name!r}: c * {h.name!r} takes a scalar c (or a per-step scalar), "
                                 f"got shape {c.shape}; write A @ {h.name} for a matrix, np.diag(d) @ "
                                 f"{h.name} for elementwise scaling")
        if divide:
            c = 1.0 / c
        A = c[..., None, None] * np.eye(h.dim)
        return self._matmul(PerStep(A) if steps else A, h, kind="scale", label="c")

    def _select(self, h: Variable, index) -> Variable:
        h = self._own(h, "indexing")
        try:
            S = np.eye(h.dim)[index]
        except (IndexError, TypeError, ValueError) as exc:
            raise DimensionError(f"model {self.name!r}: {h.name!r} (dimension {h.dim}) cannot be indexed with "
                                 f"{index!r}: {exc}") from None
        S = S.reshape(-1, h.dim)
        if not S.shape[0]:
            raise DimensionError(f"model {self.name!r}: {h.name!r}[{index!r}] selects no component")
        return self._matmul(S, h, kind="select", label=f"[{_index_text(index)}]")

    def _combine(self, a, b, op: str) -> Variable:
        a, b = self._operand(a, b), self._operand(b, a)
        if a is NotImplemented or b is NotImplemented:
            return NotImplemented
        if a.dim != b.dim:
            raise DimensionError(f"model {self.name!r}: {a.name!r} {op} {b.name!r}: dimensions {a.dim} and "
                                 f"{b.dim} differ")
        kind, node = ("sum", Addition()) if op == "+" else ("difference", Subtraction())
        return self._new(kind, node, (("in1", a), ("in2", b)), None, dim=a.dim)

    def _operand(self, v, other):
        """A handle, or a constant vector as a point-mass source of the other operand's dimension."""
        if isinstance(v, (Variable, Steps)):
            return self._own(v, "an expression")
        try:
            b = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            return NotImplemented
        n = other.dim if isinstance(other, Variable) else b.shape[-1]
        b = np.broadcast_to(b, b.shape[:-1] + (n,)) if b.ndim else np.full(n, float(b))
        with self._about("constant", None):
            node = Source(PerStep(b) if isinstance(v, PerStep) else b, 0.0)
        return self._new("constant", node, (), None)

    def _stack(self, handles: list) -> Variable:
        hs = [self._own(h, "stack()") for h in handles]
        out = hs[0]
        for h in hs[1:]:
            out = self._new("stack", Stack(out.dim, h.dim), (("in1", out), ("in2", h)), None)
        return out

    # ------------------------------------------------------------------ recording
    def _own(self, h, what: str) -> Variable:
        """``h`` checked to be a handle of this model usable here."""
        if isinstance(h, Steps):
            if h.model is not self:
                raise HandleError(f"model {self.name!r}: {what} got {h!r}, which belongs to model {h.model.name!r}")
            raise HandleError(f"model {self.name!r}: {what} got the chain's carry {h.name!r}[0..{h.length}]; use "
                              f"its .last for x[T] (or .first for x[0])")
        if not isinstance(h, Variable):
            raise GraphError(f"model {self.name!r}: {what} expected a handle (a Variable of this model), got "
                             f"{type(h).__name__}")
        if h.model is not self:
            raise HandleError(f"model {self.name!r}: {what} got the handle {h.name!r} of another model, "
                              f"{h.model.name!r}")
        if h._scope is not self._scope:
            if self._scope is self._main:
                raise HandleError(f"model {self.name!r}: {what} got {h.name!r}, a handle made in the step of a "
                                  f"chain: it stands for every step, so it can only be used inside the step (and "
                                  f"read from the posterior)")
            raise HandleError(f"model {self.name!r}: the chain's step uses {h.name!r}, a handle of the model "
                              f"outside the step, which would join every step to it (a loop); a step can use "
                              f"its state, its data and the handles it makes")
        return h

    def _new(self, kind: str, node: Node, inputs: tuple, name, *, dim: int | None = None) -> Variable:
        """Record ``node`` with its output on a new variable (named ``name`` or generated) and ``inputs``."""
        if name is None:
            var = node_name = self._generated(kind)
        else:
            var = self._user_name(name)
            node_name = f"{kind}:{var}"
        if dim is None:
            dim = node.dims()["out"]
        h = Variable(self, var, dim, self._scope)
        self._scope.ops.append(_Op(node_name, node, (("out", h),) + tuple(inputs)))
        if name is not None:
            self._names[var] = h
        self._changed()
        return h

    def _factor(self, kind: str, node: Node, h: Variable, name) -> str:
        node_name = self._generated(kind) if name is None else self._user_name(name)
        self._scope.ops.append(_Op(node_name, node, (("in", h),)))
        if name is not None:
            self._names[node_name] = node_name
        self._changed()
        return node_name

    def _generated(self, kind: str) -> str:
        k = self._counts.get(kind, 0) + 1
        self._counts[kind] = k
        return f"{kind}:{k}"

    def _user_name(self, name) -> str:
        if not isinstance(name, str) or not name.isidentifier():
            raise GraphError(f"model {self.name!r}: a name must be a Python identifier (letters, digits, _), got "
                             f"{name!r}; generated names hold ':' so that they cannot clash with these")
        if name in self._names:
            raise GraphError(f"model {self.name!r} already has a variable or factor named {name!r}")
        return name

    def _unknown(self, name) -> str:
        close = difflib.get_close_matches(str(name), [k for k, v in self._names.items() if isinstance(v, Variable)])
        hint = f"; did you mean {close[0]!r}?" if close else ""
        return f"model {self.name!r} has no variable named {name!r}{hint} (it has {sorted(self.variables)})"

    def _changed(self) -> None:
        self.version += 1

    @contextlib.contextmanager
    def _about(self, kind: str, name, h: Variable | None = None):
        """Prefix the errors of a node's parameters with the model, the factor and the variable."""
        try:
            yield
        except (ParameterError, DimensionError) as exc:
            what = f"{kind} {name!r}" if name is not None else kind
            on = f" on {h.name!r}" if h is not None else ""
            raise type(exc)(f"model {self.name!r}, {what}{on}: {exc}") from None


def _same_dim(n: int, h: Variable, what: str) -> None:
    if n != h.dim:
        raise DimensionError(f"{what} has {n} components, but {h.name!r} has dimension {h.dim}")


def _index_text(index) -> str:
    if isinstance(index, slice):
        return ":".join("" if v is None else str(v) for v in (index.start, index.stop)) + \
            ("" if index.step is None else f":{index.step}")
    return str(index)


def _chain_length(model: str, data: tuple, length) -> int:
    rows = {np.shape(d)[0] for d in data if isinstance(d, PerStep)}
    if length is not None:
        if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or length < 1:
            raise GraphError(f"model {model!r}: a chain's length must be a positive integer, got {length!r}")
        rows.add(int(length))
    if not rows:
        raise GraphError(f"model {model!r}: chain() needs length= (or fgraph.per_step data, whose rows are the steps)")
    if len(rows) > 1:
        raise GraphError(f"model {model!r}: chain() got per-step data and length= for different numbers of steps "
                         f"{sorted(rows)}")
    return rows.pop()
