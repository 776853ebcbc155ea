"""The answers of a chain run: :class:`ChainPosterior` holds the messages on the carry edges (forward,
backward, or the marginals a smoother scan produced directly) and reads from them the marginals, the
section posteriors (one section, or all at once batched over ``t``), the filtered densities, the
cross-covariances, posterior samples and the evidence."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from fgraph import linalg as la
from fgraph.inference.engine import Posterior
from fgraph.exceptions import FGraphError, GraphError, NumericalError, ScheduleError
from fgraph.messages.gaussian import Gaussian
from fgraph.messages.html import posterior_html
from fgraph.model.graph import Graph
from fgraph.messages.products import log_integral, marginal, product
from fgraph.inference.schedule import Schedule, schedule as _schedule

from fgraph.scan.carry import suffix_to
from fgraph.scan.elements import sink_element
from .guard import scan_inaccuracy
from .model import _open_end
from .schedule import _run_section, _sig, _tail_message
from .sections import filtered, rts_gains, section_elements


@dataclasses.dataclass(frozen=True)
class ChainMessages:
    """What a run of a chain computed, from which its :class:`ChainPosterior` is built.

    Attributes
    ----------
    forward, backward : list of Gaussian, Gaussian, callable or None
        The messages on the carry edges ``x[0..T]``: a list (the sequential sweep), stacked Gaussians with a
        leading axis of ``T + 1`` (the scans), a function that builds them on first use, or None where the
        run did not compute them.
    tail : Gaussian or None
        The tail's message onto ``x[T]``.
    marginals : Gaussian or None
        The marginals of the carry edges where a smoother produced them directly (the backward messages
        are then read from them).
    elements : Elements or None
        The sections as scan elements, where the run built them.
    gains : tuple, callable or None
        The sections' RTS elements ``(E, g, L)``, or a function that computes them.
    filtered : callable or None
        A function that returns the filtered carry messages ``x[0..T-1]``.
    end : Gaussian or None
        The forward message on ``x[T]`` times the tail's, in moment form with its scale.
    backward_status : str, callable or None
        The status of the backward carry messages ``x[1..T]`` where the run can vouch for it (a function
        asked on first read).
    kept : dict or None
        Section messages the run kept as it computed them (``run_chain(..., keep=)``):
        ``{(node, interface): messages of the sections 0..T-1}``, a list (the sequential sweep) or stacked
        (the check of a backward-only scan).
    """

    forward: object = None
    backward: object = None
    tail: Gaussian | None = None
    marginals: Gaussian | None = None
    elements: object = None
    gains: object = None
    filtered: object = None
    end: Gaussian | None = None
    backward_status: object = None
    kept: dict | None = None


class ChainPosterior:
    """Messages of a chain run, and the answers read from them.

    Parameters
    ----------
    chain : Chain
    schedule : ChainSchedule
    messages : ChainMessages
        What the run computed.
    plan : ChainPlan
        How it ran.

    Attributes
    ----------
    chain : Chain
    schedule : ChainSchedule
    plan : ChainPlan
        The strategy that ran, why, and the fallback taken if any (:mod:`fgraph.chain.plan`).
    """

    def __init__(self, chain, schedule, messages: ChainMessages, plan):
        self.chain, self.schedule, self.plan = chain, schedule, plan
        self._fwd_src, self._bwd = messages.forward, messages.backward
        self._tail = messages.tail
        self._sections = None
        self._filtered = messages.filtered
        self._marg = messages.marginals
        self._end = messages.end
        self._elements = messages.elements
        self._gains = messages.gains
        self._bwd_status = messages.backward_status
        self._kept = messages.kept or {}

    def _repr_html_(self) -> str:
        """Notebook display: the plan, the marginals of ``x[0]`` and ``x[T]``, and the log evidence."""
        cin, T = self.chain.carry[0], self.chain.length
        names = [f"{cin}[0]", f"{cin}[{T}]"]
        return posterior_html(f"posterior of chain {self.chain.name!r}", names,
                              lambda e: self.marginal(t=0 if e == names[0] else T), lambda: self.log_evidence,
                              facts=[("sections", T), ("plan", self.plan)])

    @property
    def method(self) -> str:
        """``"sequential"`` or ``"parallel"``: whether the run swept the chain or ran in parallel over time."""
        return self.plan.method

    @property
    def fallback(self) -> str | None:
        """Why the run took another strategy than the one planned, else None (``plan.fallback``)."""
        return self.plan.fallback

    @property
    def _fwd(self):
        if self._fwd_src is None:
            raise ScheduleError(f"this run of chain {self.chain.name!r} computed the backward messages only "
                                "(forward=False): forward messages, marginals and the evidence need a run with "
                                "forward=True")
        if callable(self._fwd_src):
            self._fwd_src = self._fwd_src()
        return self._fwd_src

    @property
    def tail_message(self) -> Gaussian:
        """The message the tail sends onto the last carry edge ``x[T]`` (vague without a tail)."""
        if self._tail is None:
            self._tail = _tail_message(self.chain, self.schedule)
        return self._tail

    def forward(self, t: int | None = None) -> Gaussian:
        """The forward message on the carry edge ``x[t]`` (all ``t = 0..T`` stacked by default)."""
        return _pick(self._fwd, t)

    def backward(self, t: int | None = None) -> Gaussian:
        """The backward message on the carry edge ``x[t]`` (all ``t = 0..T`` stacked by default).

        After a smoother scan that produced the marginals directly, the backward messages are the dual
        pairs ``W_tilde = V_f^-1 (V_f - V) V_f^-1``, ``xi_tilde = V_f^-1 (m_f - m)``.
        """
        if self._bwd is None:
            if self._marg is None:
                raise ScheduleError("this chain run computed forward messages only (smooth=False)")
            try:
                self._bwd = _dual_from_marginals(self._fwd, self._marg)
            except NumericalError:
                try:  # a point-mass start: x[0]'s backward message from section 0 itself
                    later = _dual_from_marginals(self._fwd[1:], self._marg[1:])
                except NumericalError:  # singular forward covariances later on
                    self._bwd = _backward_by_suffix(self)
                else:
                    cin, cout = self.chain.carry
                    f0, b1 = self.forward(0), later[0]
                    sched = self.schedule.full_schedule(_sig(f0), _sig(b1))
                    nodes = {n: node.at(0) for n, node in self.chain.section.nodes.items()}
                    b0 = _run_section(sched, nodes, {cin: f0, cout: b1})[_open_end(self.chain.section, cin)]
                    self._bwd = [b0] + [later[t] for t in range(self.chain.length)]
        return _pick(self._bwd, t)

    def marginal(self, edge: str | None = None, t: int | None = None) -> Gaussian:
        """Marginal of ``edge`` in section ``t`` (all sections, batched over ``t``, by default).

        The carry edge (``chain.carry[0]``) has ``T + 1`` marginals, ``x[0..T]``; other section edges ``T``.
        Edges an equality node ties to a carry edge (:meth:`Chain.carry_ties`) are read from the carry's
        marginals, without the section posterior.
        """
        cin, cout = self.chain.carry
        edge = cin if edge is None else edge
        if edge == cin:
            if self._marg is None:
                if isinstance(self._fwd, list):
                    self._marg = _marginals_of_lists(self._fwd, self._bwd, cin)
                else:
                    self._marg = _marginal(self._fwd, self._bwd, cin)
            return self._marg if t is None else self._marg[t]
        side = self.chain.carry_ties().get(edge)
        if side is not None:  # the carry's variable: x[t] for the carry-in's, x[t + 1] for the carry-out's
            m = self.marginal(cin)
            if t is None:
                return m[:self.chain.length] if side == 0 else m[1:]
            return m[t + side]
        post = self.sections()
        if edge not in post.graph.edges:
            raise GraphError(f"no edge {edge!r} in the section of chain {self.chain.name!r}")
        m = post.marginal(edge)
        return m if t is None else m[t]

    def forward_message(self, edge: str) -> Gaussian:
        """The forward message on a section edge, for every section at once (batched over ``t``); needs
        only the forward messages on the carry edges (also after ``smooth=False``)."""
        ch = self.chain
        sec = ch.section
        if edge not in sec.edges:
            raise GraphError(f"no edge {edge!r} in the section of chain {ch.name!r}")
        end = sec.edges[edge].tail_end()
        if end is None:
            raise GraphError(f"edge {edge!r} enters the section from outside: it has no forward message here")
        cin = ch.carry[0]
        T = ch.length
        fwd = _stack_gaussians(self._fwd[:-1]) if isinstance(self._fwd, list) else self._fwd[:T]
        key = ("forward", edge, _sig(fwd))
        sched = self.schedule.extract.get(key)
        if sched is None:
            sched = _schedule(sec, messages=[end], boundary={cin: _sig(fwd)}, prefer=self.schedule.prefer)
            self.schedule.extract[key] = sched
        return _run_section(sched, dict(sec.nodes), {cin: fwd})[end]

    def section_messages(self, ends) -> dict:
        """Chosen messages of the section, for every section at once (batched over ``t``).

        Parameters
        ----------
        ends : iterable of (node, interface)
            The message out of ``node`` through ``interface`` is wanted.

        Returns
        -------
        dict
            ``{(node, interface): Gaussian}`` with a leading axis over the ``T`` sections. Only the messages
            these need are computed (a schedule derived once per request and cached), not the whole
            section posterior of :meth:`sections`, which is used instead when it already exists; those the
            sequential sweep kept (``run_chain(..., keep=)``) are stacked, not computed again.
        """
        ends = [tuple(e) for e in ends]
        sec = self.chain.section
        for node, iface in ends:
            if node not in sec.nodes or iface not in sec.conn[node]:
                raise GraphError(f"no interface {iface!r} of a node {node!r} in the section of chain "
                                 f"{self.chain.name!r}")
        if self._sections is not None:
            return {e: self._sections.message(*e) for e in ends}
        if all(e in self._kept for e in ends):  # kept by the run that computed them, not computed again
            return {e: _pick(self._kept[e], None) for e in ends}
        cin, cout = self.chain.carry
        if self._fwd_src is None:  # a backward-only run: the messages that need no forward message
            bwd = _stack_gaussians(self._bwd[1:]) if isinstance(self._bwd, list) else self._bwd[1:]
            boundary = {cout: bwd}
        else:
            fwd, bwd = _section_boundaries(self)
            boundary = {cin: fwd, cout: bwd}
        if callable(self._bwd_status):
            self._bwd_status = self._bwd_status()
        sigs = {edge: _sig(msg, self._bwd_status if edge == cout else None) for edge, msg in boundary.items()}
        key = ("messages", tuple(ends), sigs.get(cin), sigs[cout])
        sched = self.schedule.extract.get(key)
        if sched is None:
            sched = _schedule(sec, messages=ends, boundary=sigs, prefer=self.schedule.prefer)
            if cin not in boundary:
                _check_no_forward(sched, sec, cin, self.chain.name)
            self.schedule.extract[key] = sched
        msgs = _run_section(sched, dict(sec.nodes), boundary)
        return {e: msgs[e] for e in ends}

    def sections(self) -> Posterior:
        """The posterior of every section at once: a :class:`~fgraph.Posterior` of the section graph whose
        nodes and messages carry a leading batch axis over the ``T`` sections."""
        if self._sections is None:
            self._sections = _batched_sections(self)
        return self._sections

    def section(self, t: int) -> Posterior:
        """The posterior of section ``t`` (a :class:`~fgraph.Posterior` of the section graph)."""
        ch = self.chain
        if not 0 <= t < ch.length:
            raise GraphError(f"section {t} is outside the chain of {ch.length} sections")
        cin, cout = ch.carry
        f, b = self.forward(t), self.backward(t + 1)
        sched = self.schedule.full_schedule(_sig(f), _sig(b))
        nodes = {n: node.at(t) for n, node in ch.section.nodes.items()}
        msgs = _run_section(sched, nodes, {cin: f, cout: b})
        g = _section_copy(ch.section, nodes)
        return Posterior(graph=g, schedule=_rebind(sched, g), messages=msgs, boundary={cin: f, cout: b})

    def elements(self):
        """The sections as elements of the scan operator (see :mod:`fgraph.scan.elements`), computed once."""
        if self._elements is None:
            self._elements = section_elements(self.chain, self.schedule)
        return self._elements

    def _rts(self):
        """The sections' RTS elements ``(E, g, L)`` (kept from the smoother when it computed them)."""
        if self._gains is None:
            self._gains = rts_gains(self.elements(), self.forward())
        elif callable(self._gains):
            self._gains = self._gains()
        return self._gains

    def filtered(self) -> Gaussian:
        """Each carry edge after the evidence of its own section, for ``t = 0..T`` (the last one with the
        tail's evidence): ``p(x[t] | head, sections 0..t)``, for a Kalman chain the filtered densities."""
        T = self.chain.length
        inner = self._filtered() if callable(self._filtered) else filtered(self.elements(), self.forward())
        try:
            end = self._end_product()
        except NumericalError:
            raise NumericalError("the marginal on edge 'last carry edge' is improper: the messages carry no "
                                 "information about some direction (precision of the product is singular)") from None
        last = Gaussian("moments", end.mean, end.cov, None)
        return _stack_gaussians([inner[t] for t in range(T)] + [last]) if T < 2 else _concat(inner, last)

    def _end_product(self) -> Gaussian:
        """The forward message on ``x[T]`` times the tail's, in moment form with its scale: the last filtered
        (and smoothed) marginal and, by its scale, the evidence. Computed once (a smoother scan hands it over)."""
        if self._end is None:
            self._end = product(self.forward(self.chain.length), self.tail_message).to("moments")
        return self._end

    def cross_cov(self) -> np.ndarray:
        """``Cov(x[t], x[t+1])`` of the posterior for ``t = 0..T-1``, shape ``(T, ..., n, n)``.

        From the RTS gains ``E_t`` of the sections: ``Cov(x[t], x[t+1]) = E_t V[t+1]``; where a predicted
        covariance is singular or the sections have no element form, from the joints of the sections'
        posteriors.
        """
        marg = self.marginal()
        try:
            gains = self._rts()
        except FGraphError:  # the sections have no element form (a message they need is degenerate)
            gains = None
        if gains is not None:
            return gains[0] @ marg.cov[1:]
        cin, cout = self.chain.carry
        n = self.chain.dim
        try:  # every section's joint at once
            return self.sections().joint(edges=[cin, cout]).cov[..., :n, n:]
        except FGraphError:
            pass
        out = []
        for t in range(self.chain.length):
            J = self.section(t).joint(edges=[cin, cout]).cov
            out.append(J[..., :n, n:])
        return np.stack(out)

    def sample(self, size: int, seed=None) -> np.ndarray:
        """Draw ``size`` joint samples of the carry edges ``x[0..T]`` from the posterior.

        Backward sampling: ``x[T]`` from its marginal, then ``x[t] | x[t+1] ~ N(E_t x[t+1] + g_t, L_t)`` with
        the sections' RTS elements. Returns an array of shape ``(size, T + 1, ..., n)``.
        """
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        gains = self._rts()
        if gains is None:
            raise NumericalError("posterior sampling along the chain needs definite predicted covariances")
        E, g, L = gains
        marg = self.marginal()
        T = self.chain.length
        x = marg[T].sample(rng, (size,))
        out = [x]
        for t in range(T - 1, -1, -1):
            cond = Gaussian("moments", np.einsum("...ij,...j->...i", E[t], x) + g[t], L[t], None)
            x = cond.sample(rng)
            out.append(x)
        return np.stack(out[::-1], axis=1)

    @property
    def log_evidence(self):
        """Log evidence of the whole chain, head and tail included."""
        T = self.chain.length
        f, tail = self.forward(T), self.tail_message
        if f.log_scale is None or tail.log_scale is None:
            return log_integral(f, tail, "last carry edge")  # raises: no scale to read
        try:
            return self._end_product().log_scale
        except NumericalError:
            raise NumericalError("the evidence is not finite: the product on edge 'last carry edge' is "
                                 "improper") from None


def _concat(stack: Gaussian, last: Gaussian) -> Gaussian:
    """Append one moment-form message to a stack along the leading axis (means and covariances keep their
    own batch shapes: a batch of sequences through one model shares its covariances)."""

    def cat(a, b, core):
        inner = np.broadcast_shapes(a.shape[1:-core], b.shape[:-core])
        return np.concatenate([np.broadcast_to(a, a.shape[:1] + inner + a.shape[-core:]),
                               np.broadcast_to(b, inner + b.shape[-core:])[None]])

    return Gaussian("moments", cat(stack.mean, last.mean, 1), cat(stack.cov, last.cov, 2), None)


#: The largest condition number of a forward covariance the dual pairs are read from the marginals with.
_DUAL_CONDITION = 1e6


def _dual_from_marginals(fwd: Gaussian, marg: Gaussian) -> Gaussian:
    """The dual backward pairs ``W_tilde = V_f^-1 (V_f - V) V_f^-1``, ``xi_tilde = V_f^-1 (m_f - m)`` of
    marginals ``marg`` and forward messages ``fwd``; NumericalError where a forward covariance is singular
    or so ill-conditioned (condition number above :data:`_DUAL_CONDITION`) that the two solves by it would
    lose the pair's accuracy; the marginals then do not determine it."""
    Vf = fwd.cov
    w = np.linalg.eigvalsh(Vf)
    if not np.all(w[..., 0] > w[..., -1] / _DUAL_CONDITION):
        raise NumericalError("a forward covariance is singular or ill-conditioned: the marginals do not "
                             "determine the dual pairs")
    xt = la.solve_vec(Vf, fwd.mean - marg.mean, "forward covariance")
    X = la.solve(Vf, Vf - marg.cov, "forward covariance")  # V_f^-1 (V_f - V)
    Wt = la.sym(la.T(la.solve(Vf, la.T(X), "forward covariance")))
    return Gaussian.dual(xt, Wt, fwd, check=False)


def _backward_by_suffix(post: ChainPosterior) -> Gaussian:
    """The backward messages on ``x[0..T]`` in canonical form by the suffix scan of the sections' elements
    from the tail, checked against the section's rules like every scan (NumericalError where they miss)."""
    ch = post.chain
    suf = suffix_to(post.elements(), sink_element(post.tail_message.to("canonical"), ch.dim))
    bwd = Gaussian("canonical", suf.eta, suf.J, suf.c)
    why = scan_inaccuracy(ch, post.schedule, bwd=bwd)
    if why is not None:
        raise NumericalError(f"chain {ch.name!r}: the backward messages of singular forward covariances: {why}")
    return bwd


def _pick(msgs, t):
    if isinstance(msgs, list):
        return _stack_gaussians(msgs) if t is None else msgs[t]
    return msgs if t is None else msgs[t]


def _marginal(f, b, edge):
    return marginal(f, b, edge)


def _marginals_of_lists(fwd: list, bwd: list, edge: str) -> Gaussian:
    """The marginals ``x[0..T]`` of a sequential sweep's message lists, stacked: the steps whose two
    messages share their forms and batch shapes in one batched product each (step by step where that
    group's product fails, so that the error names the step)."""
    groups: dict = {}
    for k, (f, b) in enumerate(zip(fwd, bwd)):
        groups.setdefault((f.form, b.form, f.batch_shape, b.batch_shape), []).append(k)
    out: list = [None] * len(fwd)
    for ks in groups.values():
        if len(ks) > 1:
            try:
                m = marginal(_stack_gaussians([fwd[k] for k in ks]), _stack_gaussians([bwd[k] for k in ks]), edge)
            except NumericalError:
                pass
            else:
                for j, k in enumerate(ks):
                    out[k] = m[j]
                continue
        for k in ks:
            out[k] = _marginal(fwd[k], bwd[k], f"{edge}[{k}]")
    return _stack_gaussians(out)


def _stack_gaussians(msgs: list) -> Gaussian:
    """Stack messages of one form along a new leading axis."""
    forms = {m.form for m in msgs}
    if len(forms) != 1:
        # one form for all: moments where every message has a covariance, else canonical (a backward
        # message without information in some direction has no covariance)
        try:
            msgs = [m.to("moments") for m in msgs]
        except NumericalError:
            msgs = [m.to("canonical") for m in msgs]
    form = msgs[0].form
    bs = np.broadcast_shapes(*[m.batch_shape for m in msgs])
    a = np.stack([np.broadcast_to(m.native()[0], bs + (m.dim,)) for m in msgs])
    b = np.stack([np.broadcast_to(m.native()[1], bs + (m.dim, m.dim)) for m in msgs])
    scales = [m.log_scale for m in msgs]
    ls = None if any(s is None for s in scales) else np.stack([np.broadcast_to(s, bs) for s in scales])
    if form == "dual":
        refs = _stack_gaussians([m.ref for m in msgs])
        return Gaussian("dual", a, b, None, refs)
    return Gaussian(form, a, b, ls)


def _section_copy(section: Graph, nodes: dict) -> Graph:
    """A shallow copy of the section graph whose nodes are replaced (per-step or batched views)."""
    g = copy.copy(section)
    g.nodes = dict(nodes)
    return g


def _rebind(sched: Schedule, g: Graph) -> Schedule:
    return dataclasses.replace(sched, graph=g, source=g, version=g.version, source_version=g.version)


def _section_boundaries(post: ChainPosterior):
    """The carry messages into every section at once: forward on the carry-in, backward on the carry-out."""
    T = post.chain.length
    fwd = _stack_gaussians(post._fwd[:-1]) if isinstance(post._fwd, list) else post._fwd[:T]
    if post._bwd is None and post._marg is not None:  # the carry-out boundaries only: t = 1..T
        try:
            return fwd, _dual_from_marginals(post._fwd[1:], post._marg[1:])
        except NumericalError:  # singular forward covariances: the backward messages themselves
            post._bwd = _backward_by_suffix(post)
    post.backward()
    return fwd, _stack_gaussians(post._bwd[1:]) if isinstance(post._bwd, list) else post._bwd[1:]


def _check_no_forward(sched: Schedule, sec: Graph, cin: str, name: str) -> None:
    """Refuse a section schedule that reads the carry-in message, which a backward-only run does not have."""
    for e in sched.entries:
        for iface, _ in e.inputs:
            if sec.other_end(e.node, iface) is None and sec.conn[e.node][iface] == cin:
                raise ScheduleError(
                    f"chain {name!r}: the message out of node {e.node!r} through {e.interface!r} needs the forward "
                    f"message on the carry edge {cin!r}, which this run did not compute (forward=False)")


def _batched_sections(post: ChainPosterior) -> Posterior:
    ch = post.chain
    cin, cout = ch.carry
    fwd, bwd = _section_boundaries(post)
    sched = post.schedule.full_schedule(_sig(fwd), _sig(bwd))
    nodes = dict(ch.section.nodes)  # full per-step arrays: the leading batch axis runs over sections
    g = _section_copy(ch.section, nodes)
    msgs = _run_section(_rebind(sched, g), nodes, {cin: fwd, cout: bwd})
    return Posterior(graph=g, schedule=_rebind(sched, g), messages=msgs, boundary={cin: fwd, cout: bwd})
