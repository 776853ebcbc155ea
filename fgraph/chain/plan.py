"""The plan of a chain run: which strategy runs a chain's schedules, chosen once when the chain is scheduled
and kept as data (:class:`ChainPlan`), printed with the schedule and returned on the posterior.

The strategies:

* ``"sequential"``: a forward sweep then a backward sweep over ``t`` (:mod:`fgraph.chain.sequential`),
  every section schedule bound once; ``O(T)`` work in ``O(T)`` rule calls. The only strategy for dual
  backward messages and for sections that do not fit the scan's element form, and the cheaper one for
  short chains of wide carries (:func:`estimate_costs`), where the scan's combines and its accuracy check
  each repeat about the sweep's matrix work.
* ``"parallel"``: the sections as elements of an associative operator, combined by prefix and suffix scans
  vectorised over ``t`` (:mod:`fgraph.chain.parallel`): ``O(log T)`` numpy calls. How the scan combines
  (``scan``: doubling for short narrow chains, a sweep along the chain where every step already holds a
  batch of problems, else the work-efficient odd-even scan) follows from the shapes.
* ``"steady-state"``: sections whose matrices do not change (only their data do): the covariance
  recursion runs to its fixed point and the means follow linear recurrences (:mod:`fgraph.chain.steady`).
* ``"blocked"``: the scans block by block of ``block`` sections, so that a long smoother whose sections
  change holds one block's work at a time besides what it returns.

``method="auto"`` chooses among them from the chain's shape (length, carry dimension, batch, whether the
sections' matrices change) and, between the sequential sweep and the scan, from a cost model of both
(:func:`estimate_costs`, its figures in the plan's reason); any other method asks for that strategy. Where the chosen strategy cannot run
or detects that it would lose accuracy, the run takes another and says why in the posterior's plan
(:attr:`ChainPlan.fallback`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from fgraph.exceptions import FGraphError, ScheduleError

from .model import batch_shapes, matrices_change
from fgraph.scan.scans import _BATCH_LOOP, _doubles
from .schedule import ChainSchedule, chain_schedules
from .sections import _section_schedules
from .steady import transient_budget

__all__ = ["ChainPlan", "plan_chain", "schedule_chain", "check_method", "estimate_costs", "STRATEGIES", "METHODS"]

STRATEGIES = ("sequential", "parallel", "steady-state", "blocked")
METHODS = ("auto",) + STRATEGIES

BLOCK = 4096  # sections per block of the blocked strategy unless a block size is given
_MIN_SCAN = 4  # below this many sections the scan's fixed cost does not pay
_MIN_STEADY = 256  # from this many sections (or a batch of data sequences) the steady state pays


@dataclass(frozen=True)
class ChainPlan:
    """How a chain runs.

    Attributes
    ----------
    strategy : {"sequential", "parallel", "steady-state", "blocked"}
        The strategy that runs (see :mod:`fgraph.chain.plan`).
    reason : str
        Why it was chosen.
    requested : str
        The ``method=`` asked for (``"auto"`` by default).
    block : int or None
        Sections per block (``"blocked"`` only).
    scan : str or None
        How the scans combine the elements (``"doubling"``, ``"odd-even"`` or ``"sweep"``) for the
        strategies that scan.
    fallback : str or None
        On a posterior: why the run took another strategy than the one planned, else None.
    """

    strategy: str
    reason: str
    requested: str = "auto"
    block: int | None = None
    scan: str | None = None
    fallback: str | None = None

    @property
    def method(self) -> str:
        """``"sequential"`` or ``"parallel"`` (every strategy but the sequential sweep runs in parallel
        over time)."""
        return "sequential" if self.strategy == "sequential" else "parallel"

    def instead(self, strategy: str, why: str) -> "ChainPlan":
        """This plan after the run took ``strategy`` instead, for the reason ``why``."""
        return dataclasses.replace(self, strategy=strategy, fallback=why,
                                   block=self.block if strategy == "blocked" else None,
                                   scan=None if strategy == "sequential" else self.scan)

    def __str__(self) -> str:
        text = f"plan: {self.strategy}"
        if self.block is not None:
            text += f" in blocks of {self.block} sections"
        if self.scan is not None:
            text += f", {self.scan} scan"
        text += f" ({self.reason})"
        if self.requested != "auto":
            text += f"; method={self.requested!r} requested"
        if self.fallback is not None:
            text += f"; ran {self.strategy} instead: {self.fallback}"
        return text


def check_method(method, block=None) -> None:
    """Raise :class:`~fgraph.ScheduleError` unless ``method`` names a strategy (or ``"auto"``) and ``block``
    is None or a positive number of sections."""
    if not isinstance(method, str) or method not in METHODS:
        raise ScheduleError(f"method must be one of {', '.join(map(repr, METHODS))}, got {method!r}")
    if block is not None and (isinstance(block, bool) or not isinstance(block, (int, np.integer)) or block < 1):
        raise ScheduleError(f"block must be a positive number of sections, got {block!r}")


def schedule_chain(chain, *, backward: str = "canonical", prefer: str | None = None, method: str = "auto",
                   block: int | None = None) -> ChainSchedule:
    """Derive the schedules of a chain on one section (see :mod:`fgraph.chain`) and plan its run.

    Parameters
    ----------
    chain : Chain
    backward, prefer : str
        As in :func:`fgraph.schedule`.
    method, block
        The strategy and the block size of the blocked strategy (:func:`plan_chain`).

    Returns
    -------
    ChainSchedule
        Its ``plan`` is the strategy of a full run; printing the schedule shows it.
    """
    cs = chain_schedules(chain, backward, prefer)
    cs.plan = plan_chain(chain, cs, method, block)
    cs.method, cs.block = method, block
    return cs


def plan_chain(chain, sched, method: str = "auto", block: int | None = None, *, forward: bool = True,
               smooth: bool = True) -> ChainPlan:
    """Choose the strategy of a chain run.

    Parameters
    ----------
    chain : Chain
    sched : ChainSchedule
    method : {"auto", "sequential", "parallel", "steady-state", "blocked"}
        ``"auto"`` chooses from the chain's shape; the others ask for a strategy (one that cannot apply to
        the chain is replaced by one that can, the plan saying why).
    block : int, optional
        Sections per block for the blocked strategy (default 4096; with ``"auto"``, chains longer than two
        blocks whose matrices change run blocked).
    forward, smooth : bool
        The run's options (see :func:`fgraph.chain.run_chain`).

    Returns
    -------
    ChainPlan
    """
    check_method(method, block)
    if method == "sequential":
        return ChainPlan("sequential", "asked for", method)
    T = chain.length
    unfit = _why_not_scan(chain, sched)
    if unfit is not None:
        plan = ChainPlan("sequential", unfit, method)
        return plan if method == "auto" else plan.instead("sequential", f"method={method!r}: {unfit}")
    vec, mat = batch_shapes(chain)
    scan = _scan_kind(chain, vec)
    changes = matrices_change(chain)
    size = BLOCK if block is None else int(block)
    if method == "auto":
        if T < _MIN_SCAN:
            return ChainPlan("sequential", f"{T} sections: too few for the scan to pay", method)
        if forward and changes and T > 2 * size:
            return ChainPlan("blocked", f"{T} sections whose matrices change: block by block, so that memory "
                             "holds one block's work", method, size, scan)
        batch = math.prod(vec) // max(1, math.prod(mat))
        if forward and not changes and (T >= _MIN_STEADY or batch >= _BATCH_LOOP):
            why = f"{T} sections" if T >= _MIN_STEADY else f"a batch of {batch} data sequences"
            return ChainPlan("steady-state", f"{why} through matrices that do not change: the covariances "
                             "run to their fixed point", method, None, scan)
        cost = estimate_costs(chain, scan, changes, math.prod(mat), forward=forward, smooth=smooth)
        if forward and not changes and cost["steady"] < cost["scan matrix work"]:
            return ChainPlan("steady-state", f"{T} sections through matrices that do not change, too few for the "
                             f"steady state to pay by their number, but wide: the scan's matrix work "
                             f"({_ms(cost['scan matrix work'])}) exceeds the fixed point's iterations "
                             f"({_ms(cost['steady'])})", method, None, scan)
        figures = f"estimated {_ms(cost['parallel'])} scanning, {_ms(cost['sequential'])} sequentially"
        if cost["sequential"] < cost["parallel"]:
            return ChainPlan("sequential", f"the sweep costs less than the scan's extra work: {figures}", method)
        return ChainPlan("parallel", f"the sections fit the scan's element form; {figures}", method, None, scan)
    plan = ChainPlan(method, "asked for", method, size if method == "blocked" else None, scan)
    if not forward and method in ("steady-state", "blocked"):
        return plan.instead("parallel", f"method={method!r} is for runs with forward messages (forward=False "
                            "scans the backward messages alone)")
    if method == "steady-state" and changes:
        return plan.instead("parallel", "the section's matrices change along the chain: no steady state")
    return plan


def _why_not_scan(chain, sched) -> str | None:
    """Why the chain's sections do not fit the scan's element form, or None where they do."""
    if sched.backward != "canonical":
        return f"{sched.backward} backward messages are defined against the forward ones: sequential sweep"
    try:
        bwd, fwd = _section_schedules(chain, sched)
    except FGraphError as err:
        return f"the section has no element form ({err})"
    b, f = bwd.entries[-1], fwd.entries[-1]
    if not (b.form == "canonical" or b.status == "definite"):
        return f"the section's backward carry message is {b.form} ({b.status}), not canonical"
    if not (f.form == "moments" or f.status == "definite"):
        return f"the section's forward carry message is {f.form} ({f.status}), not in moment form"
    return None


def _scan_kind(chain, vec: tuple | None = None) -> str:
    """How the scans combine the chain's elements (the same tests the scans make); ``vec``: the batch shape
    of the chain's vectors where already known (:func:`_batch_shapes`)."""
    vec = batch_shapes(chain)[0] if vec is None else vec
    if math.prod(vec) >= _BATCH_LOOP:
        return "sweep"
    return "doubling" if _doubles(chain.length + 1, chain.dim) else "odd-even"


# The cost model's figures, in seconds, measured on the development machine with single-threaded BLAS
# (their ratios matter, not their values): the fixed cost of one rule call on one step's messages
# (validation, dispatch, a dozen small numpy calls; about half that for the canonical rules of a backward-only
# sweep, which carry no log-scales where none is asked for), of one rule call batched over all steps, of one numpy
# call of a scan, and the time per ``n^3`` of a rule's matrix work on one step (forward and full schedules,
# whose moment-form products factor covariances, and the canonical backward schedule of a backward-only run)
# and of a combine of two elements (a solve and three products of carry-sized matrices).
RULE_CALL = 5e-5
BACKWARD_RULE_CALL = 2.5e-5
BATCHED_RULE_CALL = 1e-4
SCAN_CALL = 4e-6
RULE_WORK = 2e-9
BACKWARD_RULE_WORK = 1e-10
COMBINE_WORK = 1.2e-9
_CALLS_PER_LEVEL = 40  # numpy calls of one level of a scan (one combine of every pair, its vectors and scales)
STEADY_STEP_CALLS = 10  # numpy calls of one step of the steady state's covariance recursion


def estimate_costs(chain, scan: str, changes: bool, problems: int = 1, *, forward: bool = True,
                   smooth: bool = True) -> dict:
    """Estimated seconds of a run by the sequential sweep and by the time-parallel scan.

    The sweep calls each rule of the section once per step and pass (``RULE_CALL`` plus its matrix work);
    the scan computes the elements in batched runs of the section (the probes share one run's covariance
    work), combines them (``O(T log T)`` combines by doubling, ``O(T)`` by the odd-even scan or a sweep,
    ``O(log T)`` levels of numpy calls) and checks its messages against the rules in one more batched run
    (:mod:`fgraph.chain.guard`). A short chain of wide carries is where the sweep can win: the scan's combines
    and its check each cost about as much matrix work as the sweep itself.

    Parameters
    ----------
    chain : Chain
    scan : {"doubling", "odd-even", "sweep"}
        How the scans would combine (:func:`_scan_kind`).
    changes : bool
        Whether the section's matrices change along the chain (:func:`matrices_change`).
    problems : int
        Sets of matrices per step (a batch of problems each with its own matrices).
    forward, smooth : bool
        The run's options: a smoother passes the section twice per step (the forward schedule, then the
        full one, about two messages per node), a filter or a backward-only run once.

    Returns
    -------
    dict
        ``{"sequential": seconds, "parallel": seconds, "scan matrix work": seconds, "steady": seconds}``: the
        last two the scan's matrix products alone and the calls of the steady state's covariance steps (its
        budget of them, :func:`fgraph.chain.steady.transient_budget`), which the plan compares for chains
        whose matrices do not change.
    """
    T, n = chain.length, chain.dim
    entries = len(chain.section.nodes)  # about one message per node in each direction
    passes = 3 if forward and smooth else 1
    work = (RULE_WORK if forward else BACKWARD_RULE_WORK) * n ** 3 * problems  # one rule on one step
    per_step = T if changes else 1  # batched matrix work: once where the matrices do not change
    if forward:
        sequential = T * passes * entries * (RULE_CALL + work)
    else:  # the sweep computes the leaves' messages once, batched (fgraph.chain.sequential)
        inner = sum(len(node.interfaces) > 1 for node in chain.section.nodes.values())
        sequential = (T * inner * (BACKWARD_RULE_CALL + work)
                      + (entries - inner) * (BATCHED_RULE_CALL + per_step * work))
    # the elements and the check: a backward-only run's backward schedule alone, without log-scales
    share, check_share = (1.0, 1.0) if forward else (1 / 3, 1 / 2)
    elements = share * entries * (3 * BATCHED_RULE_CALL + 1.5 * per_step * work)
    guard = check_share * entries * (BATCHED_RULE_CALL + min(T, 512) * work)  # (fgraph.chain.guard.CHECK_STEPS)
    levels = max(1, math.ceil(math.log2(T + 1)))
    combines = {"doubling": (T + 1) * levels, "odd-even": 2 * (T + 1), "sweep": T + 1}[scan]
    if not changes:  # one set of matrices shared by every product of a span (fgraph.scan.carry)
        combines = T + 1 + levels
    calls = (T + 1) * _CALLS_PER_LEVEL if scan == "sweep" else 2 * levels * _CALLS_PER_LEVEL
    scans = 2 if forward and smooth else 1  # a smoother's prefix scan and its RTS scan
    matrix = scans * combines * COMBINE_WORK * n ** 3 * problems
    parallel = elements + guard + scans * calls * SCAN_CALL + matrix
    # the steady state spends its scan-free covariance steps (forward, and back for a smoother), at most its
    # budget of them, each a few numpy calls: it pays where they cost less than the scan's matrix work
    steady = scans * transient_budget(T) * STEADY_STEP_CALLS * SCAN_CALL
    return {"sequential": sequential, "parallel": parallel, "scan matrix work": matrix, "steady": steady}


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:.2g} ms"
