"""The model: node types (elementary and composite) and the graph builder that wires them by edges."""

from fgraph.model.composites import Composite, InputBlock, MeasurementBlock, Stack
from fgraph.model.factor import Factor, checked_factor
from fgraph.model.graph import Edge, Graph, inside, interface_dims
from fgraph.model.nonlinear import Nonlinear
from fgraph.model.nodes import (
    Addition,
    Equality,
    MatMul,
    Node,
    Observation,
    PerStep,
    Source,
    Subtraction,
    covariance_status,
    matrix_status,
    per_step,
)

__all__ = [
    "Node", "Factor", "checked_factor", "Equality", "Addition", "Subtraction", "MatMul", "Source", "Observation",
    "Composite", "MeasurementBlock", "InputBlock", "Stack", "Nonlinear", "PerStep", "per_step",
    "Graph", "Edge", "inside", "interface_dims", "covariance_status", "matrix_status",
]
