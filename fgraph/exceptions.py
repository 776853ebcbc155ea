"""The toolkit's exception hierarchy.

Every error the engine raises on purpose derives from :class:`FGraphError`, so callers can catch the toolkit's
errors without catching unrelated ones. Messages name the node, the edge and what was expected.

::

    FGraphError
    ├── DimensionError        (also a ValueError)   shapes that do not fit
    ├── ParameterError        (also a ValueError)   NaN/inf, complex, non-symmetric or indefinite matrices
    ├── GraphError                                  structure: duplicate names, unknown edges, dangling edges
    │   ├── CycleError                              exact inference asked for on a graph with a cycle
    │   └── HandleError       (also a LookupError)  a misspelt name, or a handle of another model
    ├── ScheduleError                               an invalid (partial) schedule
    │   └── RuleNotFoundError (also a LookupError)  no rule for a message, with the rules that exist
    └── NumericalError        (also ArithmeticError) a singular or improper quantity at run time

Warnings about a model that runs but is probably not what was meant derive from :class:`ModelWarning`
(a ``UserWarning``): :class:`DisconnectedModelWarning` (a model of several components) and
:class:`SingleFactorWarning` (a variable in one factor only).
"""

from __future__ import annotations

__all__ = [
    "FGraphError",
    "DimensionError",
    "ParameterError",
    "GraphError",
    "CycleError",
    "ScheduleError",
    "RuleNotFoundError",
    "NumericalError",
    "HandleError",
    "ModelWarning",
    "DisconnectedModelWarning",
    "SingleFactorWarning",
]


class FGraphError(Exception):
    """Base class of all errors raised by the toolkit."""


class DimensionError(FGraphError, ValueError):
    """An array or an edge has a shape that does not fit where it is used."""


class ParameterError(FGraphError, ValueError):
    """A parameter has a bad value: NaN/inf, complex, object dtype, not symmetric, not positive semidefinite."""


class GraphError(FGraphError):
    """The graph's structure is wrong: duplicate or unknown names, a dangling edge where it matters."""


class CycleError(GraphError):
    """Exact inference was asked for on a graph with a cycle.

    Attributes
    ----------
    cycle : list of str
        One cycle, as the alternating sequence of node and edge names.
    """

    def __init__(self, message: str, cycle: list[str] | None = None):
        super().__init__(message)
        self.cycle = list(cycle or [])


class HandleError(GraphError, LookupError):
    """A variable was named that the model does not have (a misspelt name), or a handle of another model
    (or of a chain's step, used outside it) was given."""

    def __str__(self) -> str:  # (LookupError would quote the message like a key)
        return str(self.args[0]) if self.args else ""


class ScheduleError(FGraphError):
    """A schedule cannot be derived, or a schedule given by the user is invalid."""


class RuleNotFoundError(ScheduleError, LookupError):
    """No registered rule computes a scheduled message from the forms available."""


class NumericalError(FGraphError, ArithmeticError):
    """A matrix that must be positive definite is not, or a result would be improper or non-finite."""


class ModelWarning(UserWarning):
    """Base class of the warnings about a model that runs but is probably not what was meant."""


class DisconnectedModelWarning(ModelWarning):
    """The model falls into several components: no factor joins them, so they are inferred independently
    (often a factor given the wrong variable)."""


class SingleFactorWarning(ModelWarning):
    """A variable is in a single factor: nothing else informs it, so its posterior is that factor alone
    (often a variable created and then never used)."""
