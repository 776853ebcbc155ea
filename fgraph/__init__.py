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

The layers, each importing only those before it: :mod:`fgraph.linalg` and :mod:`fgraph.validate` (the
numerics), :mod:`fgraph.messages` (Gaussian messages in moment, canonical and dual form, and their products),
:mod:`fgraph.model` (node types and the graph builder), :mod:`fgraph.rules` (the rule registry, one module
per node type), :mod:`fgraph.inference` (schedules, the engine, the posterior, loopy BP),
:mod:`fgraph.chain` (chains compiled into sequential or time-parallel runs), :mod:`fgraph.api` (schedule,
run and infer for graphs and chains) and :mod:`fgraph.view` (drawings, the step-through, plots).
"""

from fgraph.exceptions import (
    CycleError,
    DimensionError,
    FGraphError,
    GraphError,
    NumericalError,
    ParameterError,
    RuleNotFoundError,
    ScheduleError,
)
from fgraph import linalg, validate
from fgraph.messages import FORMS, Gaussian
from fgraph.messages.approximations import Cubature, GaussHermite, Linearization, Unscented
from fgraph import jacobians
from fgraph.model import (
    Addition,
    Composite,
    Edge,
    Equality,
    Factor,
    Graph,
    InputBlock,
    MatMul,
    MeasurementBlock,
    Node,
    Nonlinear,
    Observation,
    PerStep,
    Source,
    Stack,
    Subtraction,
    inside,
    per_step,
)
from fgraph import rules
from fgraph.inference import (ExactPosterior, IteratedPosterior, LinearGaussian, LoopyResult, Posterior, Schedule,
                              ScheduleEntry, infer_exact, linearize, linearize_in_order, loopy_bp)
from fgraph.chain import Chain, ChainPlan, ChainPosterior, ChainSchedule
from fgraph.api import infer, run, schedule
from fgraph import view
from fgraph.model import display as _display

_display.register_svg(view.to_svg)

__all__ = [
    "Gaussian", "FORMS",
    "Node", "Factor", "Equality", "Addition", "Subtraction", "MatMul", "Source", "Observation", "Composite",
    "MeasurementBlock", "InputBlock", "Stack", "Nonlinear",
    "Graph", "Edge", "inside", "rules", "linalg", "validate", "jacobians",
    "Schedule", "ScheduleEntry", "schedule",
    "run", "infer", "Posterior", "LinearGaussian", "loopy_bp", "LoopyResult", "ExactPosterior", "infer_exact",
    "linearize", "linearize_in_order", "IteratedPosterior", "Unscented", "Cubature", "GaussHermite", "Linearization",
    "Chain", "ChainSchedule", "ChainPlan", "ChainPosterior", "PerStep", "per_step",
    "FGraphError", "DimensionError", "ParameterError", "GraphError", "CycleError", "ScheduleError",
    "RuleNotFoundError", "NumericalError",
]

__version__ = "0.1.0"
