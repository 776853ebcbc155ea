"""A node's function as data: the contract every reader of a node's meaning uses.

A node type declares, once, what it means (:meth:`fgraph.model.nodes.Node.factor`):

    f(x_1, ..., x_k) = prod_r delta(sum_i M_ri x_i) * prod_j mu_j(x_j)

the linear relations ``sum_i M_ri x_i = 0`` it imposes and the Gaussian terms ``mu_j`` (a source's density,
an observation's likelihood) it contributes. Dense local elimination (joints and conditionals around nodes,
the numeric fallback rules) and the independent dense test reference both read it; message-update rules are
a fast way to compute with it, and are tested against it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fgraph.exceptions import DimensionError, GraphError
from fgraph.messages.gaussian import Gaussian

__all__ = ["Factor", "checked_factor"]


@dataclass(frozen=True)
class Factor:
    """The node function ``prod_r delta(sum_i M_ri x_i) * prod_j mu_j(x_j)`` of one node.

    Attributes
    ----------
    relations : tuple of dict
        One dict ``{interface: M_ri}`` per block of linear relations ``sum_i M_ri x_i = 0``; ``M_ri`` is an
        array of shape ``(..., r, n_i)`` (``r`` relations of the block, ``n_i`` the dimension of interface
        ``i``; leading axes are batch axes and broadcast). Interfaces a block does not name have zero
        coefficients.
    gaussians : dict
        ``{interface: Gaussian}``: terms ``mu(x_i)`` in moment or canonical form, with their scale
        (``exp(log_scale) N(mean, cov)`` or ``exp(log_scale - x'Wx/2 + xi'x)``, see
        :class:`fgraph.Gaussian`).
    """

    relations: tuple = ()
    gaussians: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "relations", tuple(self.relations))


def checked_factor(node, dims: dict) -> "Factor | None":
    """``node.factor(dims)``, checked against the node's interfaces and the edge dimensions ``dims``.

    Returns None for a composite that leaves its meaning to its inside graph.

    Raises
    ------
    GraphError
        When the node names an interface it does not have, or returns something other than a Factor.
    DimensionError
        When a coefficient does not have ``n_i`` columns, or the blocks of one relation differ in rows.
    """
    fac = node.factor(dims)
    if fac is None:
        return None
    where = f"node {node.name!r} ({node.kind}): factor()"
    if not isinstance(fac, Factor):
        raise GraphError(f"{where} returned {type(fac).__name__}, expected fgraph.model.Factor or None")
    for block in fac.relations:
        rows = set()
        for iface, M in block.items():
            if iface not in node.interfaces:
                raise GraphError(f"{where} relates interface {iface!r}, the node has {node.interfaces}")
            shape = np.shape(M)
            if len(shape) < 2 or shape[-1] != dims[iface]:
                raise DimensionError(f"{where}: the coefficient of {iface!r} has shape {shape}, expected "
                                     f"(..., r, {dims[iface]})")
            rows.add(shape[-2])
        if len(rows) > 1:
            raise DimensionError(f"{where}: the coefficients of one relation have different numbers of rows "
                                 f"{sorted(rows)}")
    for iface, msg in fac.gaussians.items():
        if iface not in node.interfaces:
            raise GraphError(f"{where} puts a Gaussian term on interface {iface!r}, the node has "
                             f"{node.interfaces}")
        if not isinstance(msg, Gaussian) or msg.form == "dual" or msg.dim != dims[iface]:
            raise DimensionError(f"{where}: the term on {iface!r} must be a moment or canonical Gaussian of "
                                 f"dimension {dims[iface]}, got {msg!r}")
    return fac
