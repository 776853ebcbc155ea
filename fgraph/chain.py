"""Chains: a section graph repeated ``T`` times, scheduled once and run without unrolling.

A :class:`Chain` is the graph ``head - section[0] - section[1] - ... - section[T-1] - tail``: the section's
carry-out edge of step ``t`` is the carry-in edge of step ``t + 1``. Parameters that change along the chain
are given to the section's nodes as :func:`fgraph.per_step` arrays (leading axis of length ``T``); all
others are shared. :meth:`Chain.unroll` builds the equivalent ordinary :class:`~fgraph.Graph` (edges named
``edge[t]``, the carry edge ``x[t]`` for ``t = 0..T``), which is what every chain result is tested against.

Scheduling a chain (:func:`fgraph.schedule` of a chain) derives a handful of small schedules on one section,
so the plan's size does not depend on ``T``:

* the forward schedule: the message out of a section through its carry-out edge, given the forward message
  on its carry-in edge;
* the full schedule: every message of a section, given the forward message on the carry-in edge and the
  backward message on the carry-out edge (this is the backward sweep, and the section's posterior).

:func:`fgraph.run` of a chain then runs them, either **sequentially** (a forward sweep then a backward sweep
over ``t``, with every rule bound once and the per-step nodes prepared once) or **in parallel over time**
(:mod:`fgraph.scan`: the sections become elements of an associative operator that a parallel-prefix scan
combines, vectorised over ``t``; Särkkä and García-Fernández 2021). Both give the messages on every carry edge;
the posterior of any section, or of all sections at once (batched over ``t``), comes from the full schedule.
``smooth=False`` runs the forward pass alone (filtering); ``forward=False`` the backward pass alone (a control
problem's value functions), with the backward schedule: the message out through the carry-in edge given the
backward message on the carry-out edge only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fgraph.inference.compute import compute_entry, vague_for as _vague_for
from fgraph.inference.engine import Posterior
from fgraph.exceptions import DimensionError, GraphError, NumericalError, ScheduleError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.graph import Graph
from fgraph.inference.schedule import Inbound, Schedule, _inbound_of_message, schedule as _schedule

__all__ = ["Chain", "ChainSchedule", "ChainPosterior"]


class Chain:
    """A section graph repeated ``length`` times along a carry edge.

    Parameters
    ----------
    section : Graph
        One section. Its carry-in and carry-out edges are half edges (their open sides face the previous and
        the next section). Node parameters given as :func:`fgraph.per_step` arrays vary along the chain.
    length : int
        Number of sections ``T`` (at least 1).
    carry : (str, str)
        Names of the carry-in and carry-out edges of the section.
    head : Graph, optional
        Factors on the first carry edge ``x[0]`` (e.g. the prior); it contains the carry-in edge name as a
        half edge. Without a head the chain starts from a vague message.
    tail : Graph, optional
        Factors on the last carry edge ``x[T]`` (e.g. a terminal cost); it contains the carry-out edge name as
        a half edge.
    name : str, optional

    Examples
    --------
    >>> import numpy as np, fgraph as fg
    >>> sec = fg.Graph("walk section")
    >>> _ = sec.measurement([[1.0]], "xf", "x", "yb", name="meas")
    >>> _ = sec.observe("yb", fg.per_step([[0.1], [0.4], [0.2]]), [[1.0]], name="y")
    >>> _ = sec.source("w", [0.0], [[0.5]], name="w")
    >>> _ = sec.addition("x_next", "xf", "w", name="plus")
    >>> head = fg.Graph("prior")
    >>> _ = head.source("x", [0.0], [[1.0]], name="prior")
    >>> chain = fg.Chain(sec, 3, carry=("x", "x_next"), head=head)
    >>> post = fg.run(chain)
    >>> post.marginal("x").mean.shape
    (4, 1)
    """

    def __init__(self, section: Graph, length: int, carry=("x", "x_next"), *, head: Graph | None = None,
                 tail: Graph | None = None, name: str | None = None):
        if not isinstance(section, Graph):
            raise GraphError(f"a Chain needs a section Graph, got {type(section).__name__}")
        if int(length) != length or length < 1:
            raise GraphError(f"a chain needs at least one section, got length {length!r}")
        self.section, self.length = section, int(length)
        self.carry = tuple(carry)
        self.head, self.tail = head, tail
        self.name = name or f"chain of {self.length} x {section.name!r}"
        self.version = 0
        self._check()
        self._align_batches()

    def _check(self):
        cin, cout = self.carry
        sec = self.section
        for e in (cin, cout):
            if e not in sec.edges:
                raise GraphError(f"chain: the section has no carry edge {e!r}")
            if not sec.edges[e].is_half:
                raise GraphError(
                    f"chain: the carry edge {e!r} must be a half edge of the section (its other side is the "
                    f"neighbouring section); it is connected to {len(sec.edges[e].ends)} interfaces here. Join "
                    f"the factors on it with an equality node: g.equality({e!r}, '{e}_a', '{e}_b'), or use a "
                    f"measurement block"
                )
        if sec.edges[cin].dim != sec.edges[cout].dim:
            raise DimensionError(f"chain: carry-in {cin!r} has dimension {sec.edges[cin].dim}, carry-out "
                                 f"{cout!r} has {sec.edges[cout].dim}")
        sec.check_complete()
        sec.check_acyclic()
        for name, node in sec.nodes.items():
            steps = node.steps()
            if steps is not None and steps != self.length:
                raise DimensionError(f"chain: node {name!r} has per-step parameters for {steps} sections, "
                                     f"the chain has {self.length}")
        for g, e in ((self.head, cin), (self.tail, cout)):
            if g is not None:
                if e not in g.edges or not g.edges[e].is_half:
                    raise GraphError(f"chain: {g.name!r} must hold the carry edge {e!r} as a half edge")
                if g.edges[e].dim != sec.edges[e].dim:
                    raise DimensionError(f"chain: edge {e!r} has dimension {g.edges[e].dim} in {g.name!r} "
                                         f"but {sec.edges[e].dim} in the section")
                g.check_complete()
                g.check_acyclic()

    def _align_batches(self):
        """Give every per-step parameter the chain's number of batch axes (singleton axes after the step
        axis), so that broadcasting lines the step axis up with the step axis."""
        nodes = list(self.section.nodes.values())
        extra = [g.nodes.values() for g in (self.head, self.tail) if g is not None]
        depth = 0
        for node in nodes + [n for part in extra for n in part]:
            for attr, core in _param_cores(node):
                shape = _shape_of(getattr(node, attr))
                depth = max(depth, len(shape) - core - (1 if attr in node.per_step else 0))
        self.batch_ndim = depth
        for node in nodes:
            for attr in node.per_step:
                value = getattr(node, attr)
                core = dict(_param_cores(node))[attr]
                have = len(_shape_of(value)) - core - 1
                if have < depth:
                    setattr(node, attr, _insert_axes(value, depth - have))

    @property
    def dim(self) -> int:
        """Dimension of the carry edge."""
        return self.section.edges[self.carry[0]].dim

    def unroll(self) -> Graph:
        """The equivalent ordinary graph (nodes ``node[t]``, edges ``edge[t]``, carry edges ``x[0..T]``)."""
        cin, cout = self.carry
        g = Graph(self.name)

        def copy_graph(src, rename, suffix, t=None):
            for e in src.edges.values():
                g.variable(rename.get(e.name, e.name + suffix), e.dim)
            for n, node in src.nodes.items():
                clone = node.at(t) if t is not None else _clone(node)
                if clone is node:
                    clone = _clone(node)
                clone.name = None
                wiring = {i: rename.get(e, e + suffix) for i, e in src.conn[n].items()}
                g.add(clone, name=n + suffix, **wiring)

        if self.head is not None:
            copy_graph(self.head, {cin: f"{cin}[0]"}, "")
        for t in range(self.length):
            copy_graph(self.section, {cin: f"{cin}[{t}]", cout: f"{cin}[{t + 1}]"}, f"[{t}]", t)
        if self.tail is not None:
            copy_graph(self.tail, {cout: f"{cin}[{self.length}]"}, "")
        return g

    def __repr__(self) -> str:
        return f"<Chain {self.name!r}: {self.length} sections of {len(self.section.nodes)} nodes>"


def _param_cores(node):
    """``(attribute, number of core axes)`` of a node's array parameters (the rest are batch axes)."""
    out = []
    for attr, core in (("A", 2), ("C", 2), ("B", 2), ("message", 1)):
        if hasattr(node, attr) and getattr(node, attr) is not None:
            out.append((attr, core))
    return out


def _shape_of(value):
    return value.batch_shape + (value.dim,) if isinstance(value, Gaussian) else np.shape(value)


def _insert_axes(value, k):
    if isinstance(value, Gaussian):
        a, b = value.native()
        T = value.batch_shape[0]
        grow = (T,) + (1,) * k
        ls = None if value.log_scale is None else np.asarray(value.log_scale).reshape(
            grow + np.shape(value.log_scale)[1:])
        return Gaussian(value.form, a.reshape(grow + a.shape[1:]), b.reshape(grow + b.shape[1:]), ls)
    value = np.asarray(value)
    return value.reshape((value.shape[0],) + (1,) * k + value.shape[1:])


def _clone(node):
    import copy

    new = copy.copy(node)
    new.name = None
    return new


# --------------------------------------------------------------------------- schedules
def _open_end(g: Graph, edge: str):
    (end,) = g.edges[edge].ends
    return end


@dataclass
class ChainSchedule:
    """The schedules of a chain, derived on one section (independent of the chain's length).

    Attributes
    ----------
    chain : Chain
    backward : str
        Form of backward messages, as in :func:`fgraph.schedule`.
    forward : dict
        Section forward schedules keyed by the (form, status) of the carry-in message.
    full : dict
        Section full schedules keyed by the carry-in and carry-out message signatures.
    head, tail : Schedule or None
        Schedules of the head (its message onto ``x[0]``) and tail (its message onto ``x[T]``).
    """

    chain: Chain
    backward: str = "canonical"
    prefer: str | None = None
    forward: dict = field(default_factory=dict)
    full: dict = field(default_factory=dict)
    head_forward: Schedule | None = None
    tail_backward: Schedule | None = None
    head_full: dict = field(default_factory=dict)
    tail_full: dict = field(default_factory=dict)
    extract: dict = field(default_factory=dict)

    def _opts(self):
        return dict(backward=self.backward, prefer=self.prefer)

    def forward_schedule(self, inbound: Inbound) -> Schedule:
        """The section schedule of the message out through the carry-out from the carry-in message."""
        cin, cout = self.chain.carry
        return self._one_way(self.forward, inbound, cout, cin, inbound)

    def backward_schedule(self, inbound: Inbound) -> Schedule:
        """The section schedule of the message out through the carry-in from the carry-out message alone
        (a backward-only run)."""
        cin, cout = self.chain.carry
        return self._one_way(self.extract, ("backward", inbound), cin, cout, inbound)

    def _one_way(self, cache: dict, key, out_edge: str, in_edge: str, inbound: Inbound) -> Schedule:
        sched = cache.get(key)
        if sched is None:
            sec = self.chain.section
            sched = _schedule(sec, messages=[_open_end(sec, out_edge)], boundary={in_edge: inbound}, **self._opts())
            cache[key] = sched
        return sched

    def full_schedule(self, fwd: Inbound, bwd: Inbound) -> Schedule:
        key = (fwd, bwd)
        sched = self.full.get(key)
        if sched is None:
            sec = self.chain.section
            cin, cout = self.chain.carry
            sched = _schedule(sec, boundary={cin: fwd, cout: bwd}, **self._opts())
            self.full[key] = sched
        return sched

    def __str__(self) -> str:
        parts = [f"Chain schedule for {self.chain.name!r} ({self.chain.length} sections), backward "
                 f"messages {self.backward}"]
        for k, s in self.forward.items():
            parts.append(f"-- section forward schedule (carry-in {k.form}, {k.status}):")
            parts.append("\n".join(str(e) for e in s))
        for (a, b), s in self.full.items():
            parts.append(f"-- section full schedule (carry-in {a.form}, carry-out {b.form}):")
            parts.append("\n".join(str(e) for e in s))
        return "\n".join(parts)

    def __len__(self) -> int:
        return sum(len(s) for s in self.forward.values()) + sum(len(s) for s in self.full.values())


_SCHEDULE_CACHE: dict = {}


def _structure(g: Graph | None) -> tuple | None:
    """What a schedule depends on: node types, parameter facts, wiring, dimensions (not the values)."""
    if g is None:
        return None
    nodes = tuple((n, type(node), node.kind, node.signature(), node.interfaces, tuple(sorted(g.conn[n].items())))
                  for n, node in g.nodes.items())
    edges = tuple((e.name, e.dim, tuple(e.ends), e.tail) for e in g.edges.values())
    return nodes, edges


def schedule_chain(chain: Chain, *, backward: str = "canonical", prefer: str | None = None) -> ChainSchedule:
    """Derive the schedules of a chain on one section (see the module docstring).

    Chains with the same structure (node types, parameter facts, wiring) share their schedules: derived once,
    they are looked up afterwards (repeated smoothing, EM iterations, I2C iterations)."""
    key = (_structure(chain.section), _structure(chain.head), _structure(chain.tail), chain.carry,
           chain.batch_ndim, backward, prefer)
    try:
        hash(key)
    except TypeError:
        key = None
    cached = _SCHEDULE_CACHE.get(key) if key is not None else None
    if cached is not None:
        import copy

        cs = copy.copy(cached)
        cs.chain = chain
        return cs
    cs = _derive_chain_schedules(chain, backward, prefer)
    if key is not None:
        if len(_SCHEDULE_CACHE) > 256:
            _SCHEDULE_CACHE.clear()
        _SCHEDULE_CACHE[key] = cs
    return cs


def _derive_chain_schedules(chain: Chain, backward: str, prefer) -> ChainSchedule:
    cs = ChainSchedule(chain, backward=backward, prefer=prefer)
    cin, cout = chain.carry
    if chain.head is not None:
        cs.head_forward = _schedule(chain.head, messages=[_open_end(chain.head, cin)], prefer=prefer)
    if chain.tail is not None:
        cs.tail_backward = _schedule(chain.tail, messages=[_open_end(chain.tail, cout)], prefer=prefer)
    # the steady-state section schedules, planned from the structural statuses of the carry messages
    fwd = _head_inbound(cs)
    for _ in range(3):  # the carry message's form settles after a step or two
        s = cs.forward_schedule(fwd)
        last = s.entries[-1]
        nxt = Inbound(last.form, last.status, False)
        if nxt == fwd:
            break
        fwd = nxt
    return cs


def _head_inbound(cs: ChainSchedule) -> Inbound:
    if cs.head_forward is None:
        return Inbound("canonical", "zero", False)
    last = cs.head_forward.entries[-1]
    return Inbound(last.form, last.status, False)


# --------------------------------------------------------------------------- running
def _run_section(sched: Schedule, nodes: dict, boundary: dict) -> dict:
    """Run a section schedule with the given (per-step) nodes and boundary messages."""
    g = sched.graph
    msgs: dict = {}
    for entry, rule in zip(sched.entries, sched.rules):
        msgs[entry.message] = _compute(g, nodes, entry, rule, msgs, boundary)
    return msgs


def _compute(g, nodes, entry, rule, msgs, boundary):
    return compute_entry(g, entry, rule, msgs, boundary, node=nodes[entry.node])


def _sig(msg: Gaussian, status: str | None = None) -> Inbound:
    """The schedule's view of a boundary message; ``status`` where the run already knows it."""
    return Inbound(msg.form, status, False) if status else _inbound_of_message(msg)


class ChainPosterior:
    """Messages of a chain run, and the answers read from them.

    Attributes
    ----------
    chain : Chain
    schedule : ChainSchedule
    method : str
        ``"sequential"`` or ``"parallel"``.
    fallback : str or None
        Why a parallel run fell back to the sequential sweep (element products of unstable transitions
        that grow past what the scan resolves to the sequential schedule's accuracy), else None.
    """

    def __init__(self, chain, schedule, forward, backward, method, tail=None, marginals=None):
        self.fallback = None
        self.chain, self.schedule = chain, schedule
        # lists (sequential), stacked Gaussians (parallel), or a function that builds them on first use
        self._fwd_src, self._bwd = forward, backward
        self.method = method
        self._tail = tail
        self._sections = None
        self._filtered = None  # a function that builds the filtered carry messages, where a run has one
        self._marg = marginals
        self._end = None  # forward x[T] times the tail's message, moment form with its scale (_end_product)
        # the status of the backward carry messages x[1..T] where the run can vouch for it: a function the
        # first read asks (so that a run whose messages no schedule reads does not pay for it), then its answer
        self._bwd_status = None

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
            except NumericalError:  # a point-mass start: x[0]'s backward message from section 0 itself
                later = _dual_from_marginals(self._fwd[1:], self._marg[1:])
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
        """
        cin, cout = self.chain.carry
        edge = cin if edge is None else edge
        if edge == cin:
            if self._marg is None:
                if isinstance(self._fwd, list):
                    self._marg = _stack_gaussians([_marginal(f, b, f"{cin}[{k}]")
                                                   for k, (f, b) in enumerate(zip(self._fwd, self._bwd))])
                else:
                    self._marg = _marginal(self._fwd, self._bwd, cin)
            return self._marg if t is None else self._marg[t]
        if edge == cout:
            m = self.marginal(cin)
            return m[1:] if t is None else m[t + 1]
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
            section posterior of :meth:`sections`, which is used instead when it already exists.
        """
        ends = [tuple(e) for e in ends]
        sec = self.chain.section
        for node, iface in ends:
            if node not in sec.nodes or iface not in sec.conn[node]:
                raise GraphError(f"no interface {iface!r} of a node {node!r} in the section of chain "
                                 f"{self.chain.name!r}")
        if self._sections is not None:
            return {e: self._sections.message(*e) for e in ends}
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
        """The sections as elements of the scan operator (see :mod:`fgraph.scan`), computed once."""
        if getattr(self, "_elements", None) is None:
            from fgraph.scan import section_elements

            self._elements = section_elements(self.chain, self.schedule)
        return self._elements

    def _rts(self):
        """The sections' RTS elements ``(E, g, L)`` (kept from the smoother when it computed them)."""
        from fgraph.scan import rts_gains

        if getattr(self, "_gains", None) is None:
            self._gains = rts_gains(self.elements(), self.forward())
        elif callable(self._gains):
            self._gains = self._gains()
        return self._gains

    def filtered(self) -> Gaussian:
        """Each carry edge after the evidence of its own section, for ``t = 0..T`` (the last one with the
        tail's evidence): ``p(x[t] | head, sections 0..t)``, for a Kalman chain the filtered densities."""
        from fgraph.scan import filtered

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
            from fgraph.messages.products import product

            self._end = product(self.forward(self.chain.length), self.tail_message).to("moments")
        return self._end

    def cross_cov(self) -> np.ndarray:
        """``Cov(x[t], x[t+1])`` of the posterior for ``t = 0..T-1``, shape ``(T, ..., n, n)``.

        From the RTS gains ``E_t`` of the sections: ``Cov(x[t], x[t+1]) = E_t V[t+1]``; where a predicted
        covariance is singular, from the joint of each section's posterior.
        """
        marg = self.marginal()
        gains = self._rts()
        if gains is not None:
            return gains[0] @ marg.cov[1:]
        cin, cout = self.chain.carry
        n = self.chain.dim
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
        from fgraph.messages.products import log_integral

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


def _dual_from_marginals(fwd: Gaussian, marg: Gaussian) -> Gaussian:
    from fgraph import linalg as la

    Vf = fwd.cov
    xt = la.solve_vec(Vf, fwd.mean - marg.mean, "forward covariance")
    X = la.solve(Vf, Vf - marg.cov, "forward covariance")  # V_f^-1 (V_f - V)
    Wt = la.sym(la.T(la.solve(Vf, la.T(X), "forward covariance")))
    return Gaussian.dual(xt, Wt, fwd)


def _pick(msgs, t):
    if isinstance(msgs, list):
        return _stack_gaussians(msgs) if t is None else msgs[t]
    return msgs if t is None else msgs[t]


def _marginal(f, b, edge):
    from fgraph.messages.products import marginal

    return marginal(f, b, edge)


def _stack_gaussians(msgs: list) -> Gaussian:
    """Stack messages of one form along a new leading axis."""
    forms = {m.form for m in msgs}
    if len(forms) != 1:
        msgs = [m.to("moments") for m in msgs]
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
    import copy

    g = copy.copy(section)
    g.nodes = dict(nodes)
    return g


def _rebind(sched: Schedule, g: Graph) -> Schedule:
    import dataclasses

    return dataclasses.replace(sched, graph=g, source=g, version=g.version, source_version=g.version)


def _section_boundaries(post: ChainPosterior):
    """The carry messages into every section at once: forward on the carry-in, backward on the carry-out."""
    T = post.chain.length
    fwd = _stack_gaussians(post._fwd[:-1]) if isinstance(post._fwd, list) else post._fwd[:T]
    if post._bwd is None and post._marg is not None:  # the carry-out boundaries only: t = 1..T
        bwd = _dual_from_marginals(post._fwd[1:], post._marg[1:])
    else:
        post.backward()
        bwd = _stack_gaussians(post._bwd[1:]) if isinstance(post._bwd, list) else post._bwd[1:]
    return fwd, bwd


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


def run_chain(chain: Chain, sched: ChainSchedule | None = None, *, method: str = "auto",
              backward: str = "canonical", prefer: str | None = None, smooth: bool = True,
              forward: bool = True, scales: bool = True) -> ChainPosterior:
    """Run a chain (see the module docstring).

    Parameters
    ----------
    chain : Chain
    sched : ChainSchedule, optional
    method : {"auto", "sequential", "parallel"}
        ``"auto"`` runs in parallel over time when the sections fit the scan and the chain is long enough.
    backward, prefer : str
        As in :func:`fgraph.schedule` (used when ``sched`` is derived here).
    smooth : bool
        Compute the backward messages too (False: the forward messages only, i.e. filtering).
    forward : bool
        Compute the forward messages (False: the backward messages only, e.g. the value functions of a
        control problem; needs ``smooth`` and canonical backward messages). Reads that need forward
        messages (marginals, the evidence) then raise :class:`~fgraph.ScheduleError`.
    scales : bool
        With ``forward=False``: False lets the run skip the backward messages' log-scales (a determinant
        per combine of the time-parallel scan, about a fifth of an LQR's backward pass), which are then None;
        the sequential sweep computes them anyway.
    """
    if sched is None:
        sched = schedule_chain(chain, backward=backward, prefer=prefer)
    if not forward:
        if not smooth:
            raise ScheduleError("forward=False and smooth=False leave nothing to compute")
        if sched.backward != "canonical":
            raise ScheduleError(f"a backward-only run needs canonical backward messages; the {sched.backward} "
                                "form is defined against the forward messages")
    elif not scales:
        raise ScheduleError("scales=False is for backward-only runs (forward=False): a full run's scales are "
                            "its evidence")
    if method not in ("auto", "sequential", "parallel"):
        raise ScheduleError(f"method must be 'auto', 'sequential' or 'parallel', got {method!r}")
    if method == "auto":
        method = "parallel" if _parallel_pays(chain, sched) else "sequential"
    if method == "parallel":
        from fgraph.scan import run_parallel

        return run_parallel(chain, sched, smooth=smooth, forward=forward, scales=scales)
    return _run_sequential(chain, sched, smooth=smooth, forward=forward)


def _parallel_pays(chain: Chain, sched: ChainSchedule) -> bool:
    from fgraph.scan import supports_parallel

    return chain.length >= 4 and sched.backward == "canonical" and supports_parallel(chain, sched)


def _end_message(chain: Chain, part: Graph | None, plan, edge: str) -> Gaussian:
    """The message the head (or the tail) sends onto its carry ``edge``: vague where the chain has none."""
    if part is None:
        return _vague_for(chain.section, edge)
    return _run_section(plan, dict(part.nodes), {})[plan.entries[-1].message]


def _head_message(chain: Chain, sched: ChainSchedule) -> Gaussian:
    return _end_message(chain, chain.head, sched.head_forward, chain.carry[0])


def _tail_message(chain: Chain, sched: ChainSchedule) -> Gaussian:
    return _end_message(chain, chain.tail, sched.tail_backward, chain.carry[1])


def _run_sequential(chain: Chain, sched: ChainSchedule, smooth: bool = True, forward: bool = True) -> ChainPosterior:
    T = chain.length
    cin, cout = chain.carry
    sec = chain.section
    nodes_t = [{n: node.at(t) for n, node in sec.nodes.items()} for t in range(T)]
    if not forward:  # the backward sweep alone
        bwd = [None] * (T + 1)
        tail = bwd[T] = _tail_message(chain, sched)
        inner_end = _open_end(sec, cin)
        for t in range(T - 1, -1, -1):
            s = sched.backward_schedule(_sig(bwd[t + 1]))
            bwd[t] = _run_section(s, nodes_t[t], {cout: bwd[t + 1]})[inner_end]
        return ChainPosterior(chain, sched, None, bwd, "sequential", tail=tail)
    fwd = [_head_message(chain, sched)]
    for t in range(T):
        s = sched.forward_schedule(_sig(fwd[-1]))
        msgs = _run_section(s, nodes_t[t], {cin: fwd[-1]})
        fwd.append(msgs[s.entries[-1].message])
    bwd = [None] * (T + 1)
    tail = bwd[T] = _tail_message(chain, sched)
    if not smooth:
        return ChainPosterior(chain, sched, fwd, None, "sequential", tail=tail)
    if sched.backward == "dual":
        bwd[T] = bwd[T].to("dual", ref=fwd[T])
    inner_end = _open_end(sec, cin)
    for t in range(T - 1, -1, -1):
        s = sched.full_schedule(_sig(fwd[t]), _sig(bwd[t + 1]))
        msgs = _run_section(s, nodes_t[t], {cin: fwd[t], cout: bwd[t + 1]})
        bwd[t] = msgs[inner_end]
    return ChainPosterior(chain, sched, fwd, bwd, "sequential", tail=tail)
