"""Kalman filtering, smoothing and learning on fgraph.

Filtering, smoothing and parameter learning of state-space models, on the fgraph engine.

A linear Gaussian state-space model (:class:`LGSSM`) is assembled from :mod:`fgraph` nodes as a chain of
sections (:func:`build_chain`; :func:`build_graph` is the same chain unrolled); the engine's messages are
then the filter (:func:`kalman_filter`), the smoother (:func:`kalman_smoother`, RTS-style or modified
Bryson-Frazier), the lag-one cross-covariances, the log-likelihood and posterior samples
(:func:`sample_posterior`).
:mod:`kalman.nonlinear` adds extended and iterated extended smoothing, :mod:`kalman.em` EM learning.

Examples
--------
>>> import numpy as np
>>> from kalman import LGSSM, simulate, kalman_smoother
>>> model = LGSSM(A=[[1.0, 0.1], [0.0, 1.0]], C=[[1.0, 0.0]], Q=0.01 * np.eye(2), R=[[0.1]],
...               m0=[0.0, 0.0], P0=np.eye(2))
>>> sim = simulate(model, 20, seed=0)
>>> res = kalman_smoother(model, sim.y)
>>> res.smoothed_means.shape, res.smoothed_covs.shape, res.cross_covs.shape
((20, 2), (20, 2, 2), (19, 2, 2))
"""

from kalman.em import EMResult, em
from kalman.graph import ChainGraph, KalmanChain, build_chain, build_graph
from kalman.model import LGSSM, Simulation, simulate
from kalman.nonlinear import (
    NonlinearSmootherResult,
    NonlinearSSM,
    extended_smoother,
    iterated_extended_smoother,
    linearize,
    map_objective,
)
from kalman.sigma import (
    build_nonlinear_chain,
    cubature_smoother,
    gauss_hermite_smoother,
    posterior_linearization_smoother,
    sigma_point_smoother,
    unscented_smoother,
)
from kalman.smoother import (
    FilterResult,
    SmootherResult,
    chain_schedule,
    kalman_filter,
    kalman_smoother,
    sample_posterior,
)

__all__ = [
    "LGSSM",
    "ChainGraph",
    "EMResult",
    "FilterResult",
    "KalmanChain",
    "NonlinearSSM",
    "NonlinearSmootherResult",
    "Simulation",
    "SmootherResult",
    "build_chain",
    "build_graph",
    "build_nonlinear_chain",
    "cubature_smoother",
    "gauss_hermite_smoother",
    "posterior_linearization_smoother",
    "sigma_point_smoother",
    "unscented_smoother",
    "chain_schedule",
    "em",
    "extended_smoother",
    "iterated_extended_smoother",
    "kalman_filter",
    "kalman_smoother",
    "linearize",
    "map_objective",
    "sample_posterior",
    "simulate",
]
