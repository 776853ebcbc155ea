"""The answers of :meth:`fgraph.Model.infer`, read by handle: :class:`ModelPosterior`."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from fgraph import linalg as la
from fgraph.exceptions import GraphError, HandleError
from fgraph.frontend.handles import Steps, Variable
from fgraph.inference.engine import LinearGaussian, Posterior, infer as _infer_graph
from fgraph.messages.gaussian import Gaussian
from fgraph.messages.html import posterior_html
from fgraph.model.composites import Stack
from fgraph.model.nodes import Addition, MatMul, Source, Subtraction

__all__ = ["ModelPosterior"]


class ModelPosterior:
    """The posterior of a :class:`~fgraph.Model`, read by its handles (or their names).

    For a model with a chain, a handle made in the chain's step has one marginal per step (a leading axis
    of ``T``), the carry :class:`~fgraph.frontend.handles.Steps` ``T + 1`` (``x[0..T]``); the model's
    other handles (the head on ``x[0]``, the tail on ``x[T]``) one.

    Parameters
    ----------
    model : Model
    built : fgraph.frontend.build.Built
        The graph or chain the model was wired into, with where each variable is.
    posterior : Posterior, ExactPosterior or ChainPosterior
        The engine's answer.
    method : str
        How it was computed: ``"messages"`` or ``"exact"`` for a graph, the plan's strategy for a chain.
    reason : str
        Why that method.

    Attributes
    ----------
    model : Model
    posterior : Posterior, ExactPosterior or ChainPosterior
        The engine's posterior, for reads by edge name (messages, schedules, plans).
    method, reason : str

    Examples
    --------
    >>> import numpy as np, fgraph as fg
    >>> m = fg.Model("fusion")
    >>> x = m.normal(mean=[0.0, 0.0], cov=1.0, name="x")
    >>> _ = m.observe(x, [1.0, 0.5], cov=0.1)
    >>> d = x[0] - x[1]                  # x is used twice: a cycle, solved exactly
    >>> _ = m.observe(d, 0.0, cov=0.2)
    >>> post = m.infer()
    >>> post[x].mean.round(4), post["x"].cov.shape, post[d].mean.round(4)
    (array([0.8009, 0.5628]), (2, 2), array([0.2381]))
    """

    def __init__(self, model, built, posterior, method: str = "messages", reason: str = ""):
        for attr, value in (("model", model), ("_built", built), ("posterior", posterior), ("method", method),
                            ("reason", reason), ("_parts", {})):
            object.__setattr__(self, attr, value)

    def __setattr__(self, attr, value):
        raise AttributeError(f"a ModelPosterior is immutable: cannot set {attr!r}")

    # ------------------------------------------------------------------ marginals
    def __getitem__(self, h) -> Gaussian:
        """The marginal of a handle, in moment form.

        Parameters
        ----------
        h : Variable, Steps or str
            A handle of the model, or the name of one; a handle made after the inference as an expression
            of handles the posterior knows (``post[x[0]]``, ``post[A @ x - b]``) is read as that linear
            map of their joint.

        Returns
        -------
        Gaussian
            Shape ``(n,)``; ``(T, n)`` for a handle of a chain's step, ``(T + 1, n)`` for the carry.

        Raises
        ------
        HandleError
            For a handle of another model, or a name the model does not have.
        """
        if isinstance(h, Steps):
            self._check(h)
            return self.posterior.marginal()
        h = self._handle(h)
        spec = self.model._chain
        if spec is not None and h in (spec.init, spec.last):
            return self.posterior.marginal(t=0 if h is spec.init else spec.length)
        if h not in self._built.where:
            return self._derived(h)
        part, edge = self._locate(h)
        return self._part(part).marginal(edge)

    def _derived(self, h: Variable) -> Gaussian:
        """The marginal of a handle made after the inference as an expression of handles the posterior
        knows (``post[x[0]]``, ``post[A @ x + b]``): the linear map ``M z + c`` of their joint."""
        terms, c = self._linear(h)
        vs = list(terms)
        if not vs:  # a constant
            return Gaussian("moments", c, np.zeros((h.dim, h.dim)), None)
        J = self.joint(*vs) if len(vs) > 1 else self[vs[0]]
        M = np.concatenate([terms[v] for v in vs], axis=-1)
        return Gaussian("moments", la.mv(M, J.mean) + c, la.sym(M @ J.cov @ la.T(M)), None)

    def _linear(self, h: Variable) -> tuple:
        """``({v: M_v}, c)`` with ``h = sum_v M_v v + c`` over handles ``v`` the posterior knows."""
        spec = self.model._chain
        if h in self._built.where or (spec is not None and h in (spec.init, spec.last)):
            return {h: np.eye(h.dim)}, np.zeros(h.dim)
        op = next((op for op in reversed(self.model._main.ops) if op.wiring[0] == ("out", h)), None)
        node = None if op is None else op.node
        if isinstance(node, Source) and node.message.form == "moments" and not node.message.cov.any():
            return {}, node.message.mean  # a constant
        if isinstance(node, (MatMul, Addition, Stack)):
            parts = [self._linear(v) for _, v in op.wiring[1:]]
            if isinstance(node, MatMul):
                maps = [node.A]
            elif isinstance(node, Stack):
                maps = [node.S1, node.S2]
            else:
                maps = [np.eye(h.dim), (-1.0 if isinstance(node, Subtraction) else 1.0) * np.eye(h.dim)]
            terms, c = {}, np.zeros(h.dim)
            for A, (sub, d) in zip(maps, parts):
                for v, M in sub.items():
                    terms[v] = terms[v] + A @ M if v in terms else A @ M
                c = c + la.mv(A, d)
            return terms, c
        raise HandleError(f"the handle {h.name!r} of model {self.model.name!r} was made after the model was "
                          f"inferred and is not an expression of the handles it knows (infer again)")

    @property
    def log_evidence(self) -> float | np.ndarray:
        """Log evidence of the model, ``log`` of the integral of the product of all its factors."""
        return self.posterior.log_evidence

    def joint(self, *handles) -> Gaussian:
        """The joint marginal of several handles (their concatenation, in the order given).

        Parameters
        ----------
        *handles : Variable or str
            Handles of one part of the model (all in a chain's step, or all outside it).

        Returns
        -------
        Gaussian
            Moment form of dimension ``sum of dims``.
        """
        part, edges = self._same_part(handles)
        return self._part(part).joint(edges=edges)

    def conditional(self, target: Variable | Steps | str | Sequence, given: Variable | Steps | str | Sequence
                    ) -> LinearGaussian:
        """The posterior conditional ``p(target | given) = N(K given + k, cov)``.

        Read around a node that holds them all where there is one (exact also where ``given`` is known
        exactly, e.g. ``p(u | x)`` at the stack node of ``[x; u]``); otherwise conditioned from their joint
        by a solve with the covariance of ``given``.

        Parameters
        ----------
        target, given : Variable, Steps, str, or sequence of them
            Handles of one part of the model; the carry :class:`~fgraph.frontend.handles.Steps` of a chain
            stands for ``x[t]`` among the handles of the step (``post.conditional(u, xs)`` is the
            controller ``p(u[t] | x[t])`` of every step).

        Returns
        -------
        LinearGaussian
            ``K`` of shape ``(..., n_target, n_given)``, ``k``, ``cov``.
        """
        target = list(target) if isinstance(target, (list, tuple)) else [target]
        given = list(given) if isinstance(given, (list, tuple)) else [given]
        part, edges = self._same_part(target + given)
        post = self._part(part)
        found = None
        if isinstance(post, Posterior):  # (an exact posterior has the joint alone)
            found = self._common_node(part, [self._locate(h) for h in target + given])
        if found is not None:
            node, ifaces = found
            return post.conditional(node, ifaces[:len(target)], ifaces[len(target):])
        J = post.joint(edges=edges)
        nt = sum(self._handle(h).dim for h in target)
        mean, cov = J.mean, J.cov
        Stt, Stg, Sgg = cov[..., :nt, :nt], cov[..., :nt, nt:], cov[..., nt:, nt:]
        K = la.T(la.solve(Sgg, la.T(Stg), "covariance of the given variables"))
        k = mean[..., :nt] - la.mv(K, mean[..., nt:])
        return LinearGaussian(K, k, la.sym(Stt - K @ la.T(Stg)))

    # ------------------------------------------------------------------ notebook
    def _repr_html_(self) -> str:
        """Notebook display: the named variables' marginals (the first twelve) and the log evidence."""
        return posterior_html(f"posterior of model {self.model.name!r}", list(self.model.variables), self.__getitem__,
                              lambda: self.log_evidence, facts=[("method", f"{self.method} ({self.reason})")])

    def __repr__(self) -> str:
        return f"<ModelPosterior of model {self.model.name!r}>"

    # ------------------------------------------------------------------ helpers
    def _handle(self, h) -> Variable:
        if isinstance(h, str):
            return self.model[h]
        self._check(h)
        if isinstance(h, Steps):  # in a joint or a conditional with the step's handles: x[t] of step t
            return self.model._chain.x_in
        return h

    def _check(self, h) -> None:
        if not isinstance(h, (Variable, Steps)):
            raise GraphError(f"expected a handle of model {self.model.name!r} or its name, got {type(h).__name__}")
        if h.model is not self.model:
            raise HandleError(f"the handle {h.name!r} belongs to model {h.model.name!r}, not to "
                              f"{self.model.name!r}")

    def _locate(self, h) -> tuple:
        h = self._handle(h)
        got = self._built.where.get(h)
        if got is None:
            raise HandleError(f"the handle {h.name!r} of model {self.model.name!r} was made after the model was "
                              f"inferred (infer again), or in a failed step")
        return got

    def _same_part(self, handles) -> tuple:
        if not handles:
            raise GraphError("give at least one handle")
        places = [self._locate(h) for h in handles]
        parts = {p for p, _ in places}
        if len(parts) > 1:
            raise GraphError(f"these handles lie in different parts of the chain model ({sorted(parts)}); a joint "
                             f"or a conditional is read within the step, or within the head or the tail")
        return parts.pop(), [e for _, e in places]

    def _part(self, part: str) -> Posterior:
        """The posterior of one part: the graph's, the step's for every step at once (batched over ``t``), or
        the head's or tail's with the chain's message on the carry edge."""
        if part == "graph":
            return self.posterior
        if part not in self._parts:
            post, ch = self.posterior, self.posterior.chain
            if part == "section":
                got = post.sections()
            else:
                cin, cout = ch.carry
                edge, msg = (cin, post.backward(0)) if part == "head" else (cout, post.forward(ch.length))
                if msg.form == "dual":
                    msg = msg.to("canonical")
                got = _infer_graph(self._built.parts[part], boundary={edge: msg})
            self._parts[part] = got
        return self._parts[part]

    def _common_node(self, part: str, places: list):
        """A node (not an equality node) with an interface on each place's variable, and those interfaces."""
        g = self._built.parts[part]
        aliases = self._built.aliases
        wanted = [aliases[(part, e)] for _, e in places]
        for name, node in g.nodes.items():
            if node.kind == "equality":
                continue
            on = {}
            for iface, edge in g.conn[name].items():
                on.setdefault(aliases.get((part, edge)), iface)
            if all(v in on for v in wanted) and len(set(map(id, wanted))) == len(wanted):
                return name, [on[v] for v in wanted]
        return None
