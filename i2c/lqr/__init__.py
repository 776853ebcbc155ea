"""Finite-horizon LQR as message passing on a factor graph.

The problem (Watson et al. 2019, Appendix A)::

    minimise   sum_{t<T} (x_t - xg_t)' Q_t (x_t - xg_t) + (u_t - ug_t)' R_t (u_t - ug_t)
               + (x_T - xg_T)' Qf (x_T - xg_T)
    subject to x_{t+1} = A_t x_t + B_t u_t + a_t,   x_0 given.

As a factor graph (:func:`lqr_graph`) the dynamics are a chain of deterministic nodes and every cost term is
a Gaussian pseudo-observation: ``exp(-alpha (x - xg)' Q (x - xg) / 2)`` is the likelihood of observing the
goal ``xg`` with noise precision ``alpha Q`` (given with ``precision=``, since ``Q`` may be singular). The
inputs have vague (zero-precision) priors and ``x_0`` is clamped. Then

* the **backward messages are the Riccati recursion** (Watson et al. 2019, Table 1, Section B.5): the backward message on
  ``x_t`` is ``exp(-alpha (x' P_t x + 2 p_t' x) / 2)``, so its precision is ``alpha P_t`` and its
  precision-weighted mean is ``-alpha p_t``;
* the **controller** ``u_t = K_t x_t + k_t`` is the mean of the posterior conditional ``p(u_t | x_t)``,
  read at the stack node ``s_t = [x_t; u_t]``;
* the **optimal trajectory** is the posterior mean (the forward pass from the clamped ``x_0`` combined
  with the backward messages), because the posterior is Gaussian and its mean is its mode.

:func:`solve_lqr` builds the graph, runs the engine and reads these off into an :class:`LQRSolution`.
By default it builds the same model as a :class:`fgraph.Chain` (:func:`lqr_chain`): one section, the
graph of one step below, repeated ``T`` times with per-step parameters, which the engine runs by scans
vectorised over time and, for a sequence of problems, over the batch of problems too.

One graph per step (names with the step ``t``)::

    x_t --[=]-- xs_t --[stack]-- s_t --[A_t B_t]-- y_t --[+]-- x_{t+1}
           |                 |                           |
          xq_t              us_t                        w_t = N(a_t, 0)   (a point mass)
           |                 |
      obs(xg_t, alpha Q_t)  [=]-- u_t -- vague prior
                             |
                            uq_t -- obs(ug_t, alpha R_t)

The state cost sits on the state edge and the input cost on the input edge, not on ``s_t`` through
``[E F]``: with ``x_0`` clamped and vague input priors, the forward message of ``s_t`` would be a point
mass in ``x`` and flat in ``u``, which has neither a moment nor a canonical form. With the input cost on
``u_t``, the forward message into the stack is the proper ``N(ug_t, (alpha R_t)^-1)`` and every message of
the forward pass exists. The general cost observation ``z = E x + F u + e`` (:class:`CostObservation`) is
what I2C (:mod:`i2c.graph`), with its proper input priors, consumes.

Examples
--------
>>> import numpy as np
>>> from i2c.lqr import LQRProblem, solve_lqr
>>> prob = LQRProblem(A=[[1.0]], B=[[1.0]], Q=[[1.0]], R=[[1.0]], x0=[1.0], horizon=1, Qf=[[0.0]])
>>> sol = solve_lqr(prob)
>>> sol.K.shape, abs(float(sol.K[0, 0, 0])), float(sol.P[0, 0, 0])  # no future cost: do nothing
((1, 1, 1), 0.0, 1.0)
>>> prob = LQRProblem(A=[[1.0]], B=[[1.0]], Q=[[1.0]], R=[[1.0]], x0=[1.0], horizon=1)
>>> sol = solve_lqr(prob)
>>> [round(float(v), 12) for v in (sol.K[0, 0, 0], sol.P[0, 0, 0], sol.cost)]  # K = -P_1/(R+P_1), P_0 = 1 + 1/2
[-0.5, 1.5, 1.5]
"""

from i2c.lqr.build import LQRChain, LQRGraph, lqr_chain, lqr_graph
from i2c.checks import frozen as _frozen  # noqa: F401
from i2c.checks import step_matrices as _matrix  # noqa: F401
from i2c.checks import step_psd as _psd  # noqa: F401
from i2c.checks import step_vectors as _vector  # noqa: F401
from i2c.lqr.problem import CostObservation, LQRProblem
from i2c.lqr.solve import LQRSolution, solve_lqr

# the underscored aliases keep ``from i2c.lqr import _frozen`` (i2c.duality) working; new code imports the
# helpers from i2c.checks
__all__ = ["CostObservation", "LQRChain", "LQRGraph", "LQRProblem", "LQRSolution", "lqr_chain", "lqr_graph",
           "solve_lqr"]
