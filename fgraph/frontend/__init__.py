"""The model front end: factor graphs written as Python expressions on handles (:class:`Model`).

It sits on the graph builder (:mod:`fgraph.model`), the chains (:mod:`fgraph.chain`) and the three calls of
:mod:`fgraph.api`: a :class:`Model` records its nodes, wires them into a :class:`~fgraph.Graph` or a
:class:`~fgraph.Chain` (:mod:`fgraph.frontend.build`), and reads the posterior by handle
(:class:`~fgraph.frontend.posterior.ModelPosterior`).
"""

from fgraph.frontend.handles import Steps, Variable, stack
from fgraph.frontend.model import Model
from fgraph.frontend.posterior import ModelPosterior

__all__ = ["Model", "Variable", "Steps", "ModelPosterior", "stack"]
