"""The message-update rules: the registry (:mod:`fgraph.rules.registry`) and one module per node type.

Importing the package registers the built-in rules; see :mod:`fgraph.rules.registry` for the key, the naming
scheme and how to add a rule.
"""

from fgraph.rules.registry import (
    STATUSES,
    AllOthers,
    DualOf,
    Generic,
    MixedDual,
    OneOf,
    Rule,
    all_rules,
    candidates,
    conversion,
    missing_rule_error,
    register,
    rules_for,
)
from fgraph.rules import addition, composite, equality, local, matmul, nonlinear, nonlinear_divide, source  # noqa: F401,E501  (registers them)

__all__ = [
    "Rule",
    "register",
    "candidates",
    "rules_for",
    "all_rules",
    "AllOthers",
    "OneOf",
    "DualOf",
    "MixedDual",
    "Generic",
    "STATUSES",
    "conversion",
    "missing_rule_error",
]
