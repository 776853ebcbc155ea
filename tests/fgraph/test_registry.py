"""The input assignments of the rule registry (fgraph.rules.registry): choosing which inbound message takes
which form for a rule of an equality node of any degree is the search over every full assignment (the
reference here), done at O(1) per choice."""

import itertools
from dataclasses import dataclass

import numpy as np
import pytest

from fgraph.rules.registry import DualOf, MixedDual, OneOf, _assignment_cost


@dataclass(frozen=True)
class Info:
    form: str
    status: str
    dual_ok: bool


@dataclass
class Node:
    interfaces: tuple


def _best(cands, avail, tie=None):
    """The first assignment of least cost (ties broken by ``tie``), as the plain search over all of them."""
    best, best_cost = None, None
    for cand, j in cands:
        cost = _assignment_cost(cand, avail)
        if cost is None:
            continue
        key = (cost, tie(j)) if tie else cost
        if best is None or key < best_cost:
            best, best_cost = cand, key
    return best


def reference(rule, others, out, avail):
    if isinstance(rule, OneOf):
        cands = [([(j, rule.first)] + [(i, rule.rest) for i in others if i != j], j) for j in others]
        return _best(cands, avail, tie=lambda j: 0 if avail[j].status != "definite" else 1)
    if isinstance(rule, DualOf):
        cands = [([(out, "moments"), (j, "dual")] + [(i, rule.rest) for i in others if i != j], j) for j in others]
        return _best(cands, avail)
    cands = [([(j, "moments"), (k, "dual")] + [(i, rule.rest) for i in others if i not in (j, k)], j)
             for j, k in itertools.permutations(others, 2)]
    return _best(cands, avail)


RULES = [OneOf("moments", "canonical"), OneOf("dual", "canonical"), DualOf("canonical"), MixedDual("canonical")]


@pytest.mark.parametrize("rule", RULES, ids=str)
def test_the_chosen_assignment_is_the_search_over_every_assignment(rule):
    rng = np.random.default_rng(7)
    forms, statuses = ("moments", "canonical", "dual"), ("definite", "singular", "zero", "dual")
    for trial in range(400):
        k = int(rng.integers(2, 7))
        ifaces = tuple(f"x{i}" for i in range(1, k + 1))
        avail = {i: Info(str(rng.choice(forms)), str(rng.choice(statuses)), bool(rng.integers(2)))
                 for i in ifaces if rng.random() > 0.05}
        out = ifaces[int(rng.integers(k))]
        others = [i for i in ifaces if i != out]
        assert rule.assign(Node(ifaces), out, avail) == reference(rule, others, out, avail), (trial, avail, out)
