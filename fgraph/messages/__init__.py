"""Gaussian messages: the three parametrisations with their conversions, and the products on an edge."""

from fgraph.messages.gaussian import FORMS, Gaussian
from fgraph.messages.products import log_integral, marginal, product

__all__ = ["Gaussian", "FORMS", "product", "marginal", "log_integral"]
