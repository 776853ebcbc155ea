"""fgraph/bulk.py: the cyclic collector is paused for a decorated call and restored after it, also when
the call raises, and a nested call leaves it to the outermost; the engine's bulk phases run paused."""

import gc

import numpy as np
import pytest

import fgraph as fg
from fgraph.bulk import paused_collector


def test_the_collector_is_paused_inside_and_restored_after_a_return_and_a_raise():
    seen = []

    @paused_collector
    def inner():
        seen.append(("inner", gc.isenabled()))

    @paused_collector
    def outer(fail):
        seen.append(("outer", gc.isenabled()))
        inner()
        seen.append(("after inner", gc.isenabled()))
        if fail:
            raise KeyError("x")
        return 3

    assert gc.isenabled()
    assert outer(False) == 3 and gc.isenabled()
    with pytest.raises(KeyError):
        outer(True)
    assert gc.isenabled()
    assert seen == [("outer", False), ("inner", False), ("after inner", False)] * 2
    gc.disable()
    try:
        outer(False)
        assert not gc.isenabled()  # (a collector paused by the caller stays paused)
    finally:
        gc.enable()


def test_building_scheduling_and_compiling_run_with_the_collector_paused(monkeypatch):
    states = []
    sec = fg.Graph("section")
    sec.measurement([[1.0]], "xf", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step(np.zeros((200, 1))), [[1.0]], name="y")
    sec.matmul([[0.9]], "x_next", "xf", name="a")
    head = fg.Graph("prior")
    head.source("x", [0.0], [[1.0]], name="prior")
    chain = fg.Chain(sec, 200, carry=("x", "x_next"), head=head)
    original = gc.disable

    def disable():
        states.append("paused")
        original()

    monkeypatch.setattr(gc, "disable", disable)
    g = chain.unroll()
    sched = fg.schedule(g)
    fg.run(g, sched, plan="batched")
    assert gc.isenabled()
    assert len(states) >= 3  # the unroll, the schedule, the batched run (which compiles)
