"""Running a chain: :func:`run_chain` checks the options, plans the run (:mod:`fgraph.chain.plan`), runs the
sequential sweep (:mod:`fgraph.chain.sequential`) or a time-parallel strategy (:mod:`fgraph.chain.parallel`),
and builds the :class:`~fgraph.chain.ChainPosterior` from what it computed."""

from __future__ import annotations

from fgraph.exceptions import RuleNotFoundError, ScheduleError

from .model import Chain
from .parallel import run_parallel
from .plan import check_method, plan_chain
from .posterior import ChainPosterior
from .schedule import ChainSchedule, chain_schedules
from .sequential import run_dual, run_sequential_checked


def run_chain(chain: Chain, sched: ChainSchedule | None = None, *, method: str | None = None,
              block: int | None = None, backward: str = "canonical", prefer: str | None = None,
              smooth: bool = True, forward: bool = True, scales: bool = True, keep=()) -> ChainPosterior:
    """Run a chain (see :mod:`fgraph.chain`).

    Parameters
    ----------
    chain : Chain
    sched : ChainSchedule, optional
    method : {"auto", "sequential", "parallel", "steady-state", "blocked"}, optional
        The strategy (:mod:`fgraph.chain.plan`); default: the schedule's (``"auto"`` unless it was scheduled
        with another), which chooses from the chain's shape.
    block : int, optional
        Sections per block of the blocked strategy.
    backward, prefer : str
        As in :func:`fgraph.schedule` (used when ``sched`` is derived here).
    smooth : bool
        Compute the backward messages too (False: the forward messages only, i.e. filtering).
    forward : bool
        Compute the forward messages (False: the backward messages only, e.g. the value functions of a
        control problem; needs ``smooth`` and canonical backward messages). Reads that need forward
        messages (marginals, the evidence) then raise :class:`~fgraph.ScheduleError`.
    scales : bool
        With ``forward=False``: False lets the run skip the backward messages' log-scales (a determinant per
        combine of the scan, a determinant and quadratic forms per step of the sweep), which are then None.
    keep : sequence of (node, interface), optional
        Section messages that :meth:`ChainPosterior.section_messages` will be asked for: the sequential
        sweep keeps them as it computes them (a second run of every section would cost about as much as the
        sweep), a backward-only scan those its accuracy check computed; others are computed on request.

    Returns
    -------
    ChainPosterior
        Its ``plan`` says which strategy ran, why, and the fallback taken if any.
    """
    if not forward:
        if not smooth:
            raise ScheduleError("forward=False and smooth=False leave nothing to compute")
        form = backward if sched is None else sched.backward
        if form != "canonical":
            raise ScheduleError(f"a backward-only run needs canonical backward messages; the {form} "
                                "form is defined against the forward messages")
    elif not scales:
        raise ScheduleError("scales=False is for backward-only runs (forward=False): a full run's scales are "
                            "its evidence")
    if sched is None:  # schedule and plan once, for this run's options
        check_method(method or "auto", block)
        sched = chain_schedules(chain, backward, prefer)
        sched.method, sched.block = method or "auto", block
        plan = plan_chain(chain, sched, sched.method, block, forward=forward, smooth=smooth)
        if forward and smooth:
            sched.plan = plan  # the plan of a full run, which the schedule prints
    else:
        method = sched.method if method is None else method
        block = sched.block if block is None else block
        if (sched.plan is not None and sched.chain is chain and forward and smooth and method == sched.method
                and block == sched.block):
            plan = sched.plan  # planned for this chain and these options when it was scheduled
        else:
            plan = plan_chain(chain, sched, method, block, forward=forward, smooth=smooth)
    try:
        if plan.strategy == "sequential":
            messages, plan, sched = run_sequential_checked(chain, sched, plan, smooth=smooth, forward=forward,
                                                           keep=keep, scales=scales)
        else:
            messages, plan, sched = run_parallel(chain, sched, plan, smooth=smooth, forward=forward,
                                                 scales=scales, keep=keep)
    except RuleNotFoundError as err:  # e.g. x with C x = y for sensors without noise: neither form holds it
        got = (run_dual(chain, sched, plan, "the canonical backward messages have no Gaussian form "
                                            f"({str(err).splitlines()[0]})", keep)
               if smooth and forward and sched.backward == "canonical" else None)
        if got is None:
            raise
        messages, plan, sched = got
    return ChainPosterior(chain, sched, messages, plan)
