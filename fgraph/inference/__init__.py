"""Inference on a graph: deriving a schedule, running it, and reading the posterior; loopy BP.

Importing the package also registers the generic composite rule (:mod:`fgraph.inference.composites`),
which runs a schedule on a composite's inside.
"""

from fgraph.inference import composites  # noqa: F401  (registers the generic composite rule)
from fgraph.inference.engine import LinearGaussian, Posterior, infer, run
from fgraph.inference.exact import ExactPosterior, infer_exact
from fgraph.inference.linearize import (Convergence, IteratedPosterior, input_posterior, iterate, linearize,
                                        linearize_in_order)
from fgraph.inference.loopy import LoopyResult, loopy_bp
from fgraph.inference.schedule import Inbound, Schedule, ScheduleEntry, schedule

__all__ = ["Schedule", "ScheduleEntry", "Inbound", "schedule", "run", "infer", "Posterior", "LinearGaussian",
           "loopy_bp", "LoopyResult", "ExactPosterior", "infer_exact", "linearize", "linearize_in_order", "iterate", "input_posterior",
           "Convergence", "IteratedPosterior"]
