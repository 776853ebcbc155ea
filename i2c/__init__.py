"""LQR and Input Inference for Control (Watson, Abdulsamad, Peters, CoRL 2019) on fgraph.

Finite-horizon LQR is message passing on a factor graph (:class:`LQRProblem`, :func:`solve_lqr`: the
backward messages are the Riccati recursion); linear I2C adds input priors and EM over the cost scale
(:func:`solve_i2c`); nonlinear I2C, the paper's Algorithm 1, runs it on the swing-up tasks of
:mod:`i2c.envs` (:func:`make`, :func:`i2c_solve`), with the paper's iLQR and GPS baselines (:func:`ilqr`,
:func:`gps`). Every solver returns a time-varying linear controller ``u_t = K_t x_t + k_t``
(:class:`LinearGaussianPolicy` for I2C, with its covariance).

The names below load on first use, so that ``import i2c`` stays cheap and ``python -m i2c`` can set the
BLAS threads before numpy is imported.

Examples
--------
>>> import numpy as np
>>> import i2c
>>> prob = i2c.LQRProblem(A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], Q=np.eye(2), R=[[0.1]],
...                       x0=[1.0, 0.0], horizon=50)
>>> sol = i2c.solve_lqr(prob)
>>> sol.K.shape, sol.xs.shape, bool(sol.cost < prob.cost(*prob.closed_loop(0 * sol.K, sol.k)))
((50, 1, 2), (51, 2), True)
>>> res = i2c.i2c_solve(i2c.make("pendulum", horizon=20), iterations=2, progress=False)
>>> res.K.shape, res.k.shape, res.n_iter
((20, 1, 2), (20, 1), 2)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__all__ = [
    "ENVIRONMENTS",
    "ControlResult",
    "CostObservation",
    "Env",
    "I2CPriors",
    "I2CResult",
    "LQRProblem",
    "LQRSolution",
    "LinearGaussianDynamics",
    "LinearGaussianPolicy",
    "NonlinearI2CResult",
    "Rollout",
    "gps",
    "i2c_graph",
    "i2c_solve",
    "ilqr",
    "lqr_chain",
    "lqr_graph",
    "make",
    "solve_i2c",
    "solve_lqr",
]

# where each public name lives (its module is imported on first access)
_HOME = {
    "CostObservation": "i2c.lqr",
    "LQRProblem": "i2c.lqr",
    "LQRSolution": "i2c.lqr",
    "lqr_chain": "i2c.lqr",
    "lqr_graph": "i2c.lqr",
    "solve_lqr": "i2c.lqr",
    "I2CPriors": "i2c.graph",
    "LinearGaussianDynamics": "i2c.graph",
    "i2c_graph": "i2c.graph",
    "I2CResult": "i2c.inference",
    "solve_i2c": "i2c.inference",
    "NonlinearI2CResult": "i2c.nonlinear",
    "i2c_solve": "i2c.nonlinear",
    "LinearGaussianPolicy": "i2c.policy",
    "ENVIRONMENTS": "i2c.envs",
    "Env": "i2c.envs",
    "Rollout": "i2c.envs",
    "make": "i2c.envs",
    "ControlResult": "i2c.baselines",
    "gps": "i2c.baselines",
    "ilqr": "i2c.baselines",
}

if TYPE_CHECKING:  # the same names, for type checkers and editors
    from i2c.baselines import ControlResult, gps, ilqr
    from i2c.envs import ENVIRONMENTS, Env, Rollout, make
    from i2c.graph import I2CPriors, LinearGaussianDynamics, i2c_graph
    from i2c.inference import I2CResult, solve_i2c
    from i2c.lqr import CostObservation, LQRProblem, LQRSolution, lqr_chain, lqr_graph, solve_lqr
    from i2c.nonlinear import NonlinearI2CResult, i2c_solve
    from i2c.policy import LinearGaussianPolicy


def __getattr__(name: str):
    """Import a public name's module on first access (PEP 562) and keep the name here."""
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module 'i2c' has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value


def __dir__() -> list:
    return sorted(set(globals()) | set(__all__))
