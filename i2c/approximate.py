"""The I2C section of an environment on the engine's nonlinear node, and its E-step by approximate inference.

One step of the plan is one section of an :class:`fgraph.Chain`: the joint ``s_t = [x_t; u_t]`` (the input
prior on ``u_t``), the cost features ``z_t = h(s_t) = [phi(x_t); u_t]`` observed at the goal with precision
``alpha Theta``, and the dynamics ``x_{t+1} = f(s_t) + w_t``, ``w_t ~ N(0, Sigma_eta)``. ``f`` and ``h`` are
:class:`fgraph.Nonlinear` nodes, the terminal features ``phi(x_T)`` one in the tail. Each E-step gives every
nonlinear node a statistical linear regression (``A``, ``b``, ``Omega``) about a Gaussian belief of its inputs,
per step, and runs the linearised chain (time-parallel where it pays):

``inference``
    * ``"linearization"``: the Jacobians at the belief's mean (the paper's Section 2.2; ``Omega = 0``);
    * ``"cubature"``: the spherical-radial rule with ``2n`` points (the authors' later code's
      ``CubatureQuadrature(1, 0, 0)``, whose centre weight is zero);
    * ``"gauss-hermite"``: the tensor Gauss-Hermite rule of degree 3 (``3^n`` points);
    * ``"unscented"``: the unscented transform with positive weights (``alpha = 1``, ``beta = 0``,
      ``kappa = max(3 - n, 0)``), the mean formed with the mean weights;
    * ``"posterior-linearization"``: cubature, then relinearised about the E-step's own smoothed posterior
      ``relinearizations`` times inside the E-step (iterated posterior linearisation, Garcia-Fernandez et
      al. 2017), so the backward pass is not left with the forward pass's regression;
    * or any :class:`fgraph.messages.approximations.Approximation`.

``about`` (the beliefs of the regression, from the previous E-step; see :func:`beliefs`)
    * ``"filtered"``: the forward messages into each node, the dynamics about the filtered joint of
      ``(x_t, u_t)`` and the features about the predicted one (the authors' forward pass, one E-step behind);
    * ``"posterior"``: the smoothed joint of ``(x_t, u_t)`` (iterated smoothing; Gauss-Newton for the
      linearisation);
    * ``"rollout"``: the noiseless closed-loop rollout of the posterior's controller, with the posterior's
      covariances about it.

At the first E-step the beliefs are the noiseless rollout of the prior input means with the input prior's
spread (the state a point mass): all steps in one call, and for the linearisation the rollout's points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import fgraph as fg
from fgraph.exceptions import ParameterError
from fgraph.messages.approximations import Approximation, Cubature, GaussHermite, Linearization, Unscented

from i2c.graph import I2CPriors
from i2c.inference import EStep, I2CChain, read_estep

__all__ = ["INFERENCE", "Inference", "inference_method", "env_chain", "beliefs", "estep_env"]

#: The inference methods by name.
INFERENCE = ("linearization", "cubature", "gauss-hermite", "unscented", "posterior-linearization")

#: Jacobian options of :func:`i2c.nonlinear.i2c_solve` and the engine's methods they select.
_JACOBIANS = {"env": "complex", "complex": "complex", "fd": "fd", "autograd": "autograd"}


@dataclass(frozen=True)
class Inference:
    """An inference method of the I2C E-step.

    Attributes
    ----------
    name : str
        Its name in tables (one of :data:`INFERENCE`, or the approximation's).
    approximation : Approximation
        The statistical linear regression of the nonlinear nodes.
    relinearizations : int
        Relinearisations about the E-step's own posterior (0: none).
    tol : float
        Stop relinearising once the carry marginals move by at most this much.
    """

    name: str
    approximation: Approximation
    relinearizations: int = 0
    tol: float = 1e-9

    @property
    def is_linearization(self) -> bool:
        """Whether the regression is the first-order expansion (exact at a point mass)."""
        return isinstance(self.approximation, Linearization)


def inference_method(spec="linearization", *, jacobians: str = "env", relinearizations: int | None = None,
                     tol: float = 1e-9) -> Inference:
    """The :class:`Inference` of a name or an approximation.

    Parameters
    ----------
    spec : str or Approximation or Inference
        One of :data:`INFERENCE`, or an approximation instance.
    jacobians : {"env", "complex", "fd", "autograd"}
        How the linearisation differentiates (``"env"``: the complex step, as the environments do).
    relinearizations : int, optional
        Relinearisations inside each E-step (default 3 for ``"posterior-linearization"``, else 0).
    tol : float

    Returns
    -------
    Inference
    """
    if isinstance(spec, Inference):
        return spec
    if jacobians not in _JACOBIANS:
        raise ParameterError(f"jacobians must be one of {sorted(_JACOBIANS)}, got {jacobians!r}")
    if isinstance(spec, Approximation):
        name, approx, default = spec.name, spec, 0
    elif isinstance(spec, str) and spec in INFERENCE:
        name, default = spec, 3 if spec == "posterior-linearization" else 0
        approx = {"linearization": Linearization(_JACOBIANS[jacobians]), "cubature": Cubature(),
                  "gauss-hermite": GaussHermite(3), "unscented": Unscented(),
                  "posterior-linearization": Cubature()}[spec]
    else:
        raise ParameterError(f"inference must be one of {INFERENCE} or an Approximation "
                             f"(fgraph.messages.approximations), got {spec!r}")
    k = default if relinearizations is None else relinearizations
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
        raise ParameterError(f"relinearizations must be a non-negative integer, got {relinearizations!r}")
    if not (isinstance(tol, (int, float)) and tol >= 0):
        raise ParameterError(f"tol must be a non-negative number, got {tol!r}")
    return Inference(name, approx, int(k), float(tol))


def env_chain(env, priors: I2CPriors, alpha: float, sigma_eta, *, inference: Inference,
              terminal: bool = True, Qf=None) -> I2CChain:
    """The I2C chain of an environment with its dynamics and cost features as nonlinear nodes (adaptive).

    Parameters
    ----------
    env : i2c.envs.Env
    priors : I2CPriors
    alpha : float
        Scale of the cost precision.
    sigma_eta : ndarray, shape (dx, dx)
        Planning process noise.
    inference : Inference
    terminal : bool
        The terminal cost ``(phi(x_T) - phi_g)' Qf (...)`` in the tail.
    Qf : array_like, shape (d_phi, d_phi), optional
        The terminal weight (default ``env.Q``, the paper's).

    Returns
    -------
    I2CChain
    """
    n, m, H = env.dim_x, env.dim_u, env.horizon
    dz = env.dim_phi + m
    Qf = np.asarray(env.Q if Qf is None else Qf, float)
    approx = inference.approximation
    P = fg.per_step

    def f(s):
        return env.dynamics(s[..., :n], s[..., n:])

    def h(s):
        return env.observe(s[..., :n], s[..., n:])

    sec = fg.Graph("I2C section")
    sec.variable("x", n)
    sec.source("u", P(priors.u_mean), P(priors.u_cov), name="uprior")
    sec.stack("s", "x", "u", name="stack")
    sec.equality("s", "sc", "sd", name="s.=")
    sec.add(fg.Nonlinear(h, dz, n + m, approximation=approx, label="h"), "c", "sc", name="h")
    Theta = np.broadcast_to(env.Theta, (H, dz, dz))
    sec.observe("c", env.z_goal, precision=alpha * env.Theta, name="cost")
    sec.add(fg.Nonlinear(f, n, n + m, approximation=approx, label="f"), "y", "sd", name="f")
    sec.source("w", np.zeros(n), sigma_eta, name="noise")
    sec.addition("x_next", "y", "w", name="plus")
    head = fg.Graph("x0 prior")
    head.source("x", priors.x0_mean, priors.x0_cov, name="x0prior")
    tail = None
    if terminal:
        tail = fg.Graph("terminal cost")
        tail.add(fg.Nonlinear(env.features, env.dim_phi, n, approximation=approx, label="phi"), "cf", "x_next",
                 name="phi")
        tail.observe("cf", env.phi_goal, precision=alpha * Qf, name="cost_f")
    chain = fg.Chain(sec, H, carry=("x", "x_next"), head=head, tail=tail, name=f"I2C {env.name}")
    return I2CChain(chain=chain, priors=priors, alpha=float(alpha), target=np.broadcast_to(env.z_goal, (H, dz)),
                    Theta=Theta, target_f=np.asarray(env.phi_goal, float) if terminal else None,
                    Theta_f=Qf if terminal else None)


def beliefs(x, u, *, s_cov=None, xT_cov=None, terminal: bool = True) -> dict:
    """Gaussians about a trajectory (point masses by default), as the beliefs of the nonlinear nodes of
    :func:`env_chain` (see :func:`fgraph.chain.linearize_chain`).

    Parameters
    ----------
    x : ndarray, shape (H + 1, dx)
    u : ndarray, shape (H, du)
    s_cov : ndarray, shape (H, dx + du, dx + du), optional
        Covariance of ``s_t = [x_t; u_t]`` about the trajectory (default zero).
    xT_cov : ndarray, shape (dx, dx), optional
        Covariance of ``x_H`` (default zero).
    terminal : bool
        Whether the chain has the terminal features node (its tail).

    Returns
    -------
    dict
        By node name: ``(mean, cov)`` of its stacked inputs.
    """
    H = u.shape[0]
    s = np.concatenate([x[:H], u], axis=-1)
    s_cov = np.zeros(s.shape + s.shape[-1:]) if s_cov is None else s_cov
    out = {"f": (s, s_cov), "h": (s, s_cov)}
    if terminal:
        out["phi"] = (x[H], np.zeros((x.shape[-1],) * 2) if xT_cov is None else xT_cov)
    return out


def estep_env(ic: I2CChain, inference: Inference, about, *, at: str = "posterior", method: str = "auto",
              mean_cost=None) -> EStep:
    """One E-step of the environment's I2C chain.

    Parameters
    ----------
    ic : I2CChain
        From :func:`env_chain` (adaptive nodes).
    inference : Inference
    about : None, dict or ChainPosterior
        The beliefs to linearise about: None (the filter's own, one sequential pass), point masses or
        Gaussians by node (:func:`beliefs`), or the previous E-step's posterior (with ``at``).
    at : {"posterior", "forward"}
        Which beliefs of a posterior (see :func:`fgraph.chain.linearize_chain`).
    method : {"auto", "parallel", "sequential"}
        How the linearised chain runs.
    mean_cost : callable, optional
        ``mean_cost(x_mean, u_mean) -> float``: the cost of the posterior mean trajectory.

    Returns
    -------
    EStep
    """
    lin = fg.chain.linearize_chain(ic.chain, about=about, at=at)
    post = fg.run(lin, method=method)
    if inference.relinearizations:
        post = fg.chain.iterate_chain(ic.chain, iterations=inference.relinearizations, tol=inference.tol,
                                      run=fg.run, start=(lin, post), method=method).posterior
    return read_estep(ic.replace(chain=post.chain), post, mean_cost=mean_cost)
