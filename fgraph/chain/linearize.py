"""Chains whose sections hold nonlinear nodes: linearised per step, then run as linear chains.

A section with adaptive :class:`~fgraph.Nonlinear` nodes cannot be compiled into scan elements (its
messages are not affine in the carry). :func:`linearize_chain` gives each nonlinear node a linearisation
per step (per-step ``A``, ``b``, ``Omega``), after which the chain is an ordinary linear one and runs with
any strategy, time-parallel included:

* **first pass** (``about=None``): the filter's linearisation points. The section's forward schedule (carry
  in, carry out left open) runs step by step; in it every nonlinear node linearises about the forward
  messages of its inputs, as its rules do: a transition about the filtered density, an observation function
  about the predicted one. This pass is sequential in time, as a filter is; the linearised chain's smoother
  is then the extended / unscented / cubature Rauch-Tung-Striebel smoother.
* **relinearisation** (``about=`` a posterior of the chain): every node about the posterior of its inputs in
  every section, all steps in one vectorised call of its function: iterated posterior linearisation
  (Garcia-Fernandez, Svensson & Sarkka 2017), each pass time-parallel (Yaghoobi, Corenflos, Hassan & Sarkka
  2021).
"""

from __future__ import annotations

import numpy as np

from fgraph.exceptions import FGraphError, GraphError, ParameterError
from fgraph.messages.gaussian import Gaussian
from fgraph.model.nodes import per_step
from fgraph.model.nonlinear import Nonlinear
from fgraph.inference.engine import infer as _infer
from fgraph.inference.linearize import (Convergence, IteratedPosterior, belief_change, check_iteration,
                                        input_dims, input_posterior, linearize, linearize_in_order)
from fgraph.inference.schedule import Inbound, schedule as _schedule
from fgraph.rules.nonlinear import input_belief

from .ends import tail_graph
from .model import Chain, _open_end
from .schedule import _run_section
from .sequential import _Leaves, _pick_schedule, _StepNodes
from fgraph.inference.compute import compute_entry

__all__ = ["chain_nonlinear_nodes", "tail_nonlinear_nodes", "needs_linearization", "linearize_chain", "iterate_chain"]


def chain_nonlinear_nodes(chain: Chain, adaptive_only: bool = False) -> list:
    """Names of the nonlinear nodes of the chain's section (``adaptive_only``: those without a
    linearisation)."""
    return [n for n, node in chain.section.nodes.items()
            if isinstance(node, Nonlinear) and not (adaptive_only and node.is_linearized)]


def _check_ends(chain: Chain):
    if chain.head is not None and any(isinstance(n, Nonlinear) for n in chain.head.nodes.values()):
        raise GraphError(f"chain {chain.name!r}: nonlinear nodes are supported in the section and the tail, not in "
                         f"the head (give the first carry edge a Gaussian prior there)")
    if chain.batch_ndim:
        raise ParameterError(f"chain {chain.name!r}: a section with nonlinear nodes takes no batch axes yet "
                             f"(run one chain per problem)")


def needs_linearization(chain: Chain) -> bool:
    """Whether the chain's section or tail holds a nonlinear node without a linearisation."""
    tail = chain.tail.nodes.values() if chain.tail is not None else ()
    return bool(chain_nonlinear_nodes(chain, adaptive_only=True)) or any(
        isinstance(n, Nonlinear) and not n.is_linearized for n in tail)


def tail_nonlinear_nodes(chain: Chain) -> list:
    """Names of the nonlinear nodes of the chain's tail."""
    if chain.tail is None:
        return []
    return [n for n, node in chain.tail.nodes.items() if isinstance(node, Nonlinear)]


def _head_forward(chain: Chain) -> Gaussian:
    cin = chain.carry[0]
    if chain.head is None:
        raise GraphError(f"chain {chain.name!r}: a section with nonlinear nodes needs a head (a prior on the "
                         f"first carry edge) to linearise about")
    end = _open_end(chain.head, cin)
    sched = _schedule(chain.head, messages=[end])
    return _run_section(sched, dict(chain.head.nodes), {})[end]


def _inbound(sec, msgs, boundary, name, iface):
    src = sec.other_end(name, iface)
    if src is None:
        return boundary[sec.conn[name][iface]]
    return msgs[src]


def _with_linearizations(chain: Chain, lins: dict, tail: dict | None = None) -> Chain:
    sec = chain.section
    nodes = {}
    for name, (A, b, Om) in lins.items():
        lin = sec.nodes[name].linearized(per_step(A), per_step(b), per_step(Om), in_dims=input_dims(sec, name))
        lin.name = name
        nodes[name] = lin
    new_tail = chain.tail if not tail else chain.tail.copy(nodes=tail)
    return Chain(sec.copy(nodes=nodes), chain.length, chain.carry, head=chain.head, tail=new_tail,
                 name=chain.name)


def _tail_linearized(chain: Chain, message: Gaussian, about_tail=None) -> dict:
    """The tail's nonlinear nodes linearised: in order about the forward beliefs given ``message`` on
    ``x[T]`` (``about_tail=None``), or about the posterior of their inputs in the tail graph whose nodes
    ``about_tail`` holds (a linearised tail of an earlier run)."""
    names = tail_nonlinear_nodes(chain)
    if not names:
        return {}
    if about_tail is None:
        lin = linearize_in_order(tail_graph(chain, message))
    else:
        post = _infer(tail_graph(chain, message, nodes={n: about_tail.nodes[n] for n in names}))
        lin = linearize(tail_graph(chain, message), {n: input_posterior(post, n) for n in names})
    return {n: lin.nodes[n] for n in names}


def _first_pass(chain: Chain) -> dict:
    """Step by step, the section's forward schedule; each nonlinear node is linearised the first time a
    message out of it needs a linearisation point (its inputs' inbound messages are then known), and that
    step's messages use the linearisation."""
    sec = chain.section
    cin, cout = chain.carry
    names = chain_nonlinear_nodes(chain, adaptive_only=True)
    end = _open_end(sec, cout)
    carry = _head_forward(chain)
    open_out = {cout: Inbound("canonical", "zero", False)}
    scheds = {}
    per = {n: [] for n in names}
    vague = _vague(chain)
    needs_point = {"nonlinear_out_moments", "nonlinear_in_canonical"}
    # (the nonlinear nodes are linearised step by step; the open carry-out is vague at every step)
    leaves = _Leaves(chain, exclude=names, fixed={cout: vague})
    # the messages into the nonlinear nodes first: their backward rules read them
    into = [sec.other_end(n, i) for n in names for i in sec.nodes[n].inputs]
    # (those from single-interface nodes, sources, need nothing and come first)
    first = sorted((m for m in into if m is not None), key=lambda m: len(sec.nodes[m[0]].interfaces) > 1)

    def derive(key):
        if key not in scheds:
            scheds[key] = _schedule(sec, messages=[end], partial=first, boundary={cin: key, **open_out})
        return scheds[key]

    memo: dict = {}
    for t in range(chain.length):
        sched = _pick_schedule(memo, derive, (carry,))
        nodes = _StepNodes(sec.nodes, t)
        boundary = {cin: carry, cout: vague}
        msgs: dict = {}
        done = set()
        free = leaves.of(sched)
        for k, (entry, rule) in enumerate(zip(sched.entries, sched.rules)):
            n = entry.node
            if k in free:
                msgs[entry.message] = leaves.value(entry, rule, t)
                continue
            if n in per and n not in done and rule.name in needs_point:
                nodes[n] = _linearized_at(sec, nodes[n], n, msgs, boundary, per[n])
                done.add(n)
            msgs[entry.message] = compute_entry(sec, entry, rule, leaves.in_forms(entry, msgs, t), boundary,
                                                node=nodes[n])
        for n in set(names) - done:  # no message of this step needed its linearisation point
            _linearized_at(sec, nodes[n], n, msgs, boundary, per[n])
        carry = msgs[end]
    return {n: tuple(np.stack([step[k] for step in per[n]]) for k in range(3)) for n in names}, carry


def _linearized_at(sec, node, name, msgs, boundary, record: list):
    try:
        ins = [_inbound(sec, msgs, boundary, name, i).to("moments") for i in node.inputs]
    except (KeyError, FGraphError):
        raise GraphError(f"nonlinear node {name!r}: the forward messages of its inputs are not known when the "
                         f"section's forward pass needs them, so it has no point to linearise about") from None
    mean, P, dims = input_belief(ins)
    lin = node.regression(mean, P, dims)
    record.append(lin)
    new = node.linearized(*lin, in_dims=dims, check=False)  # (the regression's own arrays)
    new.name = name
    return new


def _forward_belief(about, sec, fwd: Gaussian, name: str) -> Gaussian:
    """The filter's messages into node ``name``'s inputs in every section (each section given the forward
    message on its carry edge only), stacked as independent."""
    node = sec.nodes[name]
    ins = []
    for i in node.inputs:
        src = sec.other_end(name, i)
        edge = sec.conn[name][i]
        if src is None:
            ins.append(fwd.to("moments"))
        elif sec.edges[edge].tail_end() == tuple(src):
            ins.append(about.forward_message(edge).to("moments"))
        else:
            raise GraphError(f"nonlinear node {name!r}: its input edge {edge!r} points into the node's input "
                             f"from the far side, so the run has no forward message on it to linearise about")
    mean, P, _ = input_belief(ins)
    return Gaussian("moments", mean, P, None)


def _as_belief(value, name: str) -> Gaussian:
    if isinstance(value, Gaussian):
        return value.to("moments")
    try:
        mean, cov = value
    except (TypeError, ValueError):
        raise ParameterError(f"linearize_chain: the belief of node {name!r} must be a Gaussian or a pair "
                             f"(mean, cov), got {type(value).__name__}") from None
    return Gaussian("moments", np.asarray(mean, float), np.asarray(cov, float), None)


def linearize_chain(chain: Chain, about=None, *, at: str = "posterior") -> Chain:
    """The chain with every nonlinear node of its section and its tail linearised (the section's per step).

    Parameters
    ----------
    chain : Chain
        Its head holds the prior; no batch axes.
    about : ChainPosterior or dict, optional
        Default: the filter's linearisation points, in one sequential pass (see the module docstring).
        A posterior of the chain (a run of an earlier linearisation): each node is linearised about the
        belief of its inputs in every section, batched over the steps (``at``). A dict: the belief of each
        nonlinear node's stacked inputs by node name, a :class:`~fgraph.Gaussian` or ``(mean, cov)`` of shapes
        ``(T, n)``, ``(T, n, n)`` for section nodes and ``(n,)``, ``(n, n)`` for tail nodes (every
        nonlinear node named).
    at : {"posterior", "forward"}
        With a posterior as ``about``: the posterior of the inputs (iterated posterior linearisation), or
        the forward messages into them (the filter's points of that run, all steps at once).

    Returns
    -------
    Chain
        The same chain with linearised nodes (per-step ``A``, ``b``, ``Omega`` in the section).
    """
    _check_ends(chain)
    if at not in ("posterior", "forward"):
        raise ParameterError(f"linearize_chain: at must be 'posterior' or 'forward', got {at!r}")
    names = chain_nonlinear_nodes(chain)
    tails = tail_nonlinear_nodes(chain)
    if not names and not tails:
        return chain
    sec = chain.section
    if about is None:
        adaptive = chain_nonlinear_nodes(chain, adaptive_only=True)
        if not adaptive and not tails:
            return chain
        lins, carry = _first_pass(chain) if adaptive else ({}, None)
        if tails and carry is None:
            carry = _section_forward(chain)
        return _with_linearizations(chain, lins, _tail_linearized(chain, carry))
    if isinstance(about, dict):
        missing = sorted(set(names + tails) - set(about))
        unknown = sorted(set(about) - set(names + tails))
        if missing or unknown:
            raise GraphError(f"linearize_chain: about must give the belief of every nonlinear node of chain "
                             f"{chain.name!r} ({names + tails}); missing {missing}, unknown {unknown}")
        beliefs = {n: _as_belief(about[n], n) for n in names}
        tail = {}
        if tails:
            lin = linearize(tail_graph(chain, _vague(chain)), {n: _as_belief(about[n], n) for n in tails})
            tail = {n: lin.nodes[n] for n in tails}
    else:
        if at == "posterior":
            beliefs = _tied_beliefs(about, names)
            rest = [n for n in names if n not in beliefs]
            if rest:
                sections = about.sections()
                beliefs.update({n: input_posterior(sections, n) for n in rest})
        else:
            fwd = about.forward()[:chain.length]
            beliefs = {n: _forward_belief(about, sec, fwd, n) for n in names}
        tail = _tail_linearized(chain, about.forward(chain.length), about.chain.tail if at == "posterior" else None)
    lins = {n: sec.nodes[n].regression(b.mean, b.cov, input_dims(sec, n)) for n, b in beliefs.items()}
    return _with_linearizations(chain, lins, tail)


def _tied_beliefs(post, names) -> dict:
    """The posterior of the nodes among ``names`` whose one input an equality node ties to a carry edge:
    the carry's marginals, without the section posterior (which the other nodes need)."""
    chain = post.chain
    sec = chain.section
    ties = chain.carry_ties()
    beliefs, T = {}, chain.length
    for n in names:
        ins = sec.nodes[n].inputs
        side = ties.get(sec.conn[n][ins[0]]) if len(ins) == 1 else None
        if side is not None:  # x[t] or x[t + 1] in section t
            m = post.marginal().to("moments")
            beliefs[n] = Gaussian("moments", m.mean[side:side + T], m.cov[side:side + T], None)
    return beliefs


def _vague(chain: Chain) -> Gaussian:
    return Gaussian("canonical", np.zeros(chain.dim), np.zeros((chain.dim, chain.dim)), None)


def _section_forward(chain: Chain) -> Gaussian:
    """The forward message on ``x[T]`` of a chain whose section is linear (its tail alone nonlinear)."""
    from .run import run_chain

    head_only = Chain(chain.section, chain.length, chain.carry, head=chain.head, tail=None, name=chain.name)
    return run_chain(head_only, smooth=False).forward(chain.length)


def _as_before(plan, options: dict) -> dict:
    """The strategy of the next relinearised pass where the chooser left open: the blocked scan where the last
    pass ran it, whether the chooser chose it or a scan over the whole chain had missed its rules (the
    relinearised chain is the same model, and a miss costs a whole scan each pass); checked like every scan,
    it still falls back."""
    if options.get("method", "auto") != "auto" or plan is None:
        return {}
    if plan.strategy == "blocked":
        return {"method": "blocked", "block": plan.block}
    return {}


def iterate_chain(chain: Chain, *, iterations: int = 0, tol: float = 1e-9, run=None, start=None, **options):
    """Linearise a chain's nonlinear nodes (first pass), run it, and relinearise about the posterior up to
    ``iterations`` times until the carry marginals move by at most ``tol`` (iterated posterior
    linearisation, each pass time-parallel where the plan chooses so).

    Parameters
    ----------
    chain : Chain
    iterations : int
    tol : float
    run : callable
        ``run(chain, **options) -> ChainPosterior`` (the chain runner).
    start : (Chain, ChainPosterior), optional
        A linearised chain and its posterior to relinearise from, instead of the first pass.
    **options
        Passed to ``run`` (``method=``, ``block=``, ...).

    Returns
    -------
    IteratedPosterior
        The last linearised chain's posterior, that chain (as ``graph``) and the convergence record.
    """
    check_iteration(iterations, tol)
    if start is None:
        lin = linearize_chain(chain)
        post = run(lin, **options)
    else:
        lin, post = start
    changes = []
    for _ in range(iterations):
        old = post.marginal()
        lin = linearize_chain(chain, about=post)
        try:
            post = run(lin, **{**_as_before(post.plan, options), **options})
        except FGraphError as exc:
            raise type(exc)(f"iterated linearisation of chain {chain.name!r}, relinearisation "
                            f"{len(changes) + 1}: {exc}") from None
        changes.append(belief_change(old, post.marginal()))
        if changes[-1] <= tol:
            break
    conv = Convergence(len(changes), np.asarray(changes), bool(changes) and changes[-1] <= tol, float(tol))
    return IteratedPosterior(post, lin, conv)
