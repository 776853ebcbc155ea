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

:func:`fgraph.run` of a chain then runs them by the plan chosen when it was scheduled
(:mod:`fgraph.chain.plan`; ``method=`` asks for a strategy), either **sequentially** (a forward sweep then a backward sweep
over ``t``, with every rule bound once and the per-step nodes prepared once) or **in parallel over time**
(:mod:`fgraph.chain.parallel`: the sections become elements of an associative operator that a parallel-prefix
scan combines, vectorised over ``t``; Särkkä and García-Fernández 2021). Both give the messages on every carry
edge; the posterior of any section, or of all sections at once (batched over ``t``), comes from the full
schedule. A time-parallel run checks its messages against the section's rules and, where they miss them
(precisions and covariances of very different sizes cancel in its combines), hands over to the sequential
sweep, saying why in the posterior's plan.
``smooth=False`` runs the forward pass alone (filtering); ``forward=False`` the backward pass alone (a control
problem's value functions), with the backward schedule: the message out through the carry-in edge given the
backward message on the carry-out edge only.

The package's modules import one way, each only those listed before it: :mod:`~fgraph.chain.model` (the
:class:`Chain`), :mod:`~fgraph.chain.schedule` (its schedules and the runs of one section), the sections as
scan elements (:mod:`~fgraph.chain.sections`, on the scan maths of :mod:`fgraph.scan`) and
:mod:`~fgraph.chain.steady`, :mod:`~fgraph.chain.plan` (the strategy of a
run, :class:`ChainPlan`), :mod:`~fgraph.chain.posterior` (the
:class:`ChainPosterior`), :mod:`~fgraph.chain.sequential`, :mod:`~fgraph.chain.guard` (the accuracy check
of the time-parallel runs: their messages against the section's own rules), :mod:`~fgraph.chain.parallel`
and :mod:`~fgraph.chain.run` (:func:`run_chain`).
"""

from fgraph.scan.scans import affine_recurrence

from .model import Chain
from .schedule import ChainSchedule, clear_cache
from .plan import ChainPlan, check_method, estimate_costs, plan_chain, schedule_chain
from .posterior import ChainMessages, ChainPosterior
from .run import run_chain
from .ends import tail_graph, tail_posterior
from .linearize import iterate_chain, linearize_chain

__all__ = ["Chain", "ChainSchedule", "ChainPlan", "ChainMessages", "ChainPosterior", "schedule_chain", "plan_chain",
           "estimate_costs", "check_method", "run_chain", "affine_recurrence", "clear_cache", "linearize_chain",
           "iterate_chain", "tail_graph", "tail_posterior"]
