"""Running a chain: :func:`run_chain` checks the options, chooses between the sequential sweep
(:mod:`fgraph.chain.sequential`) and the time-parallel scan (:mod:`fgraph.chain.parallel`), and runs it."""

from __future__ import annotations

from fgraph.exceptions import ScheduleError

from .model import Chain
from .parallel import run_parallel, supports_parallel
from .posterior import ChainPosterior
from .schedule import ChainSchedule, schedule_chain
from .sequential import _run_sequential


def run_chain(chain: Chain, sched: ChainSchedule | None = None, *, method: str = "auto",
              backward: str = "canonical", prefer: str | None = None, smooth: bool = True,
              forward: bool = True, scales: bool = True) -> ChainPosterior:
    """Run a chain (see :mod:`fgraph.chain`).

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
        return run_parallel(chain, sched, smooth=smooth, forward=forward, scales=scales)
    return _run_sequential(chain, sched, smooth=smooth, forward=forward)


def _parallel_pays(chain: Chain, sched: ChainSchedule) -> bool:
    return chain.length >= 4 and sched.backward == "canonical" and supports_parallel(chain, sched)
