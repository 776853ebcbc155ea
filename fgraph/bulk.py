"""Phases that make many small objects at once: the cyclic garbage collector paused while they run.

Building an unrolled chain, deriving a schedule and compiling a batched plan each allocate tens of thousands
of tuples, lists, dictionaries and records for a graph of real size, none of them in reference cycles.
CPython's cyclic collector counts the allocations and, every few hundred, walks the young objects and, ever
more rarely, all of them: on the 4,000-step walk of ``benchmarks/graphs.py`` (40,001 messages) that walking
was about a third of building, scheduling and compiling together. :func:`paused_collector` suspends the
collector for the call (reference counting frees memory as usual; a cycle made meanwhile is collected after)
and restores it, also when the call raises; nested calls leave it to the outermost.
"""

from __future__ import annotations

import functools
import gc

__all__ = ["paused_collector"]


def paused_collector(fn):
    """Decorate ``fn`` so that the cyclic garbage collector does not run while it does."""

    @functools.wraps(fn)
    def run(*args, **kwargs):
        if not gc.isenabled():
            return fn(*args, **kwargs)
        gc.disable()
        try:
            return fn(*args, **kwargs)
        finally:
            gc.enable()

    return run
