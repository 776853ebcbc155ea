"""Fixtures of the engine's tests."""

from __future__ import annotations

import pytest


@pytest.fixture
def rule_calls(monkeypatch) -> dict:
    """``{message: how many times a rule computed it}`` over the chain runs of the test (the sequential
    sweeps and a nonlinear chain's first pass, which call :func:`fgraph.inference.compute.compute_entry`
    through :mod:`fgraph.chain.sequential` and :mod:`fgraph.chain.linearize`)."""
    from fgraph.chain import linearize, sequential

    counts: dict = {}
    compute = sequential.compute_entry

    def counting(g, entry, *args, **kwargs):
        counts[entry.message] = counts.get(entry.message, 0) + 1
        return compute(g, entry, *args, **kwargs)

    monkeypatch.setattr(sequential, "compute_entry", counting)
    monkeypatch.setattr(linearize, "compute_entry", counting)
    return counts
