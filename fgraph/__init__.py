"""fgraph: Gaussian message passing on Forney-style factor graphs.

Build a graph from a handful of node types, let the engine derive the message schedule, and read off
marginals, joints, conditionals and the evidence::

    import numpy as np, fgraph as fg
    g = fg.Graph("fusion")
    g.source("x", mean=[0.0, 0.0], cov=np.eye(2))
    g.observe("x", [1.0, 0.5], cov=0.1 * np.eye(2))   # a variable in three factors gets an "=" node
    g.observe("x", [0.8, 0.7], cov=0.2 * np.eye(2))
    sched = fg.schedule(g)         # inspectable data: print(sched)
    post = fg.run(g, sched)        # the messages
    post.marginal("x").mean, post.log_evidence

The pieces: :mod:`fgraph.gaussian` (messages in moment, canonical and dual form), :mod:`fgraph.nodes`,
:mod:`fgraph.graph`, :mod:`fgraph.rules` (the rule registry), :mod:`fgraph.schedule`, :mod:`fgraph.engine`,
:mod:`fgraph.loopy` (loopy belief propagation) and :mod:`fgraph.view` (drawings of graphs and schedules).
"""

from .exceptions import (
    CycleError,
    DimensionError,
    FGraphError,
    GraphError,
    NumericalError,
    ParameterError,
    RuleNotFoundError,
    ScheduleError,
)
from .gaussian import FORMS, Gaussian
from .nodes import (
    PerStep,
    per_step,
    Addition,
    Composite,
    Equality,
    InputBlock,
    MatMul,
    MeasurementBlock,
    Node,
    Observation,
    Source,
    Stack,
    Subtraction,
)
from .graph import Edge, Graph
from . import rules
from .schedule import Schedule, ScheduleEntry, schedule
from .engine import LinearGaussian, Posterior, infer, run
from .loopy import LoopyResult, loopy_bp
from .chain import Chain, ChainPosterior, ChainSchedule

__all__ = [
    "Gaussian", "FORMS",
    "Node", "Equality", "Addition", "Subtraction", "MatMul", "Source", "Observation", "Composite",
    "MeasurementBlock", "InputBlock", "Stack",
    "Graph", "Edge", "rules",
    "Schedule", "ScheduleEntry", "schedule",
    "run", "infer", "Posterior", "LinearGaussian", "loopy_bp", "LoopyResult",
    "Chain", "ChainSchedule", "ChainPosterior", "PerStep", "per_step",
    "FGraphError", "DimensionError", "ParameterError", "GraphError", "CycleError", "ScheduleError",
    "RuleNotFoundError", "NumericalError",
]

__version__ = "0.1.0"
