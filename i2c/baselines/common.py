"""Shared pieces of the baselines: the result record, the Gauss-Newton cost model, a progress bar.

The baselines minimise the environments' cost ``sum_{t<H} (z_t - z_g)' Theta (z_t - z_g) + cost(x_H, u=0)``
times a scale ``s`` (Tables 5 and 6's "α"). The cost is quadratised by Gauss-Newton on the features: with
``J = dphi/dx`` and ``r = phi(x) - phi_g`` at the expansion point,

    s (z - z_g)' Theta (z - z_g) ~ s [(r + J dx)' Q (r + J dx) + u' R u],

so the gradient is ``2 s J' Q r`` (and ``2 s R u``) and the Hessian ``2 s J' Q J`` (and ``2 s R``), positive
semidefinite by construction. This is the reference code's cost (``J x + j - x_g`` with ``J`` from autograd).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

__all__ = ["ControlResult", "quadratize", "scaled_cost"]


@dataclass(frozen=True, eq=False)
class ControlResult:
    """A baseline's optimised deterministic controller and its plan.

    Attributes
    ----------
    name : str
        ``"ilqr"`` or ``"gps"``.
    K : ndarray, shape (H, du, dx)
        Feedback gains of the deterministic controller ``u_t = K_t x_t + k_t``.
    k : ndarray, shape (H, du)
        Feedforward terms (iLQR: ``u_ref - K x_ref``; GPS: the controller's ``k_ff``).
    xs : ndarray, shape (H+1, dx)
        Planned (nominal / EKF mean) states.
    us : ndarray, shape (H, du)
        Planned inputs.
    costs : ndarray, shape (iterations + 1,)
        Predicted (planned) cost before the first and after every iteration, unscaled.
    predicted_cost : float
        ``costs[-1]``.
    seconds_per_iteration : float
        Wall time per iteration (linearisation, passes, line search / dual search).
    iterations : int
        Iterations run (fewer than asked when a stopping rule fired).
    info : mapping
        Algorithm-specific traces (read-only), documented by each algorithm.
    """

    name: str
    K: np.ndarray
    k: np.ndarray
    xs: np.ndarray
    us: np.ndarray
    costs: np.ndarray
    predicted_cost: float
    seconds_per_iteration: float
    iterations: int
    info: Mapping = field(default_factory=dict)

    def __post_init__(self):
        for name in ("K", "k", "xs", "us", "costs"):
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "info", MappingProxyType(dict(self.info)))


def scaled_cost(env, xs, us, scale: float) -> np.ndarray:
    """``scale * env.trajectory_cost(xs, us)`` (terminal step with ``u = 0``), shape (...)."""
    return scale * env.trajectory_cost(xs, us)


def quadratize(env, xs, us, scale: float):
    """Gauss-Newton expansion of the scaled cost about a trajectory, vectorised over time.

    Parameters
    ----------
    env : Env
        The task (features, ``Q``, ``R``, goal).
    xs : ndarray, shape (H+1, dx)
        Expansion states (the last one is terminal, with ``u = 0``).
    us : ndarray, shape (H, du)
        Expansion inputs.
    scale : float
        Cost multiplier ``s``.

    Returns
    -------
    gx : ndarray, shape (H+1, dx)
        Gradient ``2 s J' Q (phi(x) - phi_g)``.
    Gxx : ndarray, shape (H+1, dx, dx)
        Gauss-Newton Hessian ``2 s J' Q J``.
    gu : ndarray, shape (H, du)
        Gradient ``2 s R u``.
    Guu : ndarray, shape (H, du, du)
        Hessian ``2 s R`` (the cost has no x-u cross term).
    """
    J = env.feature_jacobian(xs)  # (H+1, dphi, dx)
    r = env.features(xs) - env.phi_goal
    JQ = np.einsum("tpi,pq->tiq", J, env.Q)
    gx = 2.0 * scale * np.einsum("tiq,tq->ti", JQ, r)
    Gxx = 2.0 * scale * np.einsum("tiq,tqj->tij", JQ, J)
    gu = 2.0 * scale * us @ env.R.T
    Guu = np.broadcast_to(2.0 * scale * env.R, (us.shape[0],) + env.R.shape).copy()
    return gx, Gxx, gu, Guu
