"""Pendulum swing-up (the authors' ``PendulumKnown``; the paper's Tables 3 and 4).

State ``x = [theta, theta_dot]`` with ``theta = 0`` upright; input a torque ``u`` clipped to ``[-2, 2]``. A rod
of mass ``m = 1`` and length ``l = 1`` about its end (inertia ``m l^2 / 3``), ``g = 9.80665``, damping ``d = 1e-2``:

    theta_ddot = -(3 g / (2 l)) sin(theta + pi) + s * d * theta_dot + 3 / (m l^2) * clip(u, -2, 2)

integrated by semi-implicit Euler with ``dt = 0.05`` (``theta_dot' = theta_dot + dt theta_ddot``, then
``theta' = theta + dt theta_dot'``). Horizon ``H = 100`` (5 s) from ``x0 = [pi, 0]`` (hanging).

Cost observation ``z = [sin theta, cos theta, theta_dot, u]``, ``z_g = [0, 1, 0, 0]``,
``Theta = diag(1, 100, 1, 1)``: 400 per step at the start. ``Sigma_eta = diag(1e-12, 1e-3)``,
``Sigma_x0 = 1e-20 I``. I2C: ``alpha = 1/100`` (code ``alpha_c = 100``), ``tau = 0.99``, ``Sigma_u0 = 0.2``,
100 iterations (our default too). I2C plans with the process noise the simulator adds
(``I2CSettings.sigma_eta = "simulator"``: ``diag(1e-24, 1e-6)`` in the paper variant, where the authors' code
plans with ``sigma_eta`` read as a covariance, velocity variance ``1e-3``). The E-step's posterior is one over
the noise too, and its mean is an actuator the simulator lacks: with variance ``1e-3`` the plans lean on it,
most where the torque is beyond the limit and has no effect (``B = 0``), their mean trajectories are not
trajectories of the dynamics (velocity defects of 0.4-5.8 rad/s summed over the horizon, against at most
0.07 with the simulator's noise) and the controllers of 5 of 30 plans that are up (seeds 5, 14, 19, 20, 29)
do not follow them (plans up 28/30, rollouts 77 %). With the simulator's noise: plans and rollouts up from 30/30 seeds (0-29), median predicted
cost 1.35e4 (README "Table 2 over planning seeds"). iLQR: 100 iterations, steps ``10**linspace(0, -10, 50)``, ``m = 1.002``, tolerances ``1e-14``,
limit 2, cost scale ``1e-4``. GPS: KL bound 0.07, ``Sigma = 2``, init noise ``1e-2``, 100 iterations.

Variants
--------
``"paper"``
    ``s = +1``: the authors' code adds ``+d theta_dot`` (anti-damping; the mechanical energy grows at the rate
    ``+(m l^2/3) d theta_dot^2``). The simulator adds ``sigma_eta @ n`` (velocity std ``1e-3`` instead of
    ``sqrt(1e-3)``; noise covariance ``diag(1e-24, 1e-6)``).
``"corrected"``
    ``s = -1``: damping (energy falls at ``(m l^2/3) d theta_dot^2``); simulator noise ``N(0, Sigma_eta)``.
    Everything else is the same.

Examples
--------
>>> import numpy as np
>>> from i2c.envs import make
>>> env = make("pendulum")
>>> float(env.cost(env.x0, np.zeros(1)))
400.0
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from i2c.envs.arrays import stack_last
from i2c.envs.base import Env
from i2c.envs.settings import GPSSettings, I2CSettings, ILQRSettings

__all__ = ["Pendulum", "PendulumParams", "make_pendulum"]


@dataclass(frozen=True)
class PendulumParams:
    """Physical constants of the pendulum (``d`` is the damping magnitude; the variant sets its sign)."""

    m: float = 1.0
    l: float = 1.0
    g: float = 9.80665
    d: float = 1e-2


class Pendulum(Env):
    """Pendulum swing-up; see the module docstring."""

    feature_spec = (("sin", 0), ("cos", 0), ("x", 1))
    state_names = ("θ", "θ̇")
    input_names = ("u (torque)",)
    feature_names = ("sin θ", "cos θ", "θ̇")

    def _step(self, x, u, xp):
        p = self.params
        sign = 1.0 if self.variant == "paper" else -1.0
        th, thd = x[..., 0], x[..., 1]
        thdd = (
            -3.0 * p.g / (2.0 * p.l) * xp.sin(th + np.pi)
            + sign * p.d * thd
            + 3.0 / (p.m * p.l**2) * u[..., 0]
        )
        thd_new = thd + self.dt * thdd
        th_new = th + self.dt * thd_new
        return stack_last(xp, [th_new, thd_new])

    def _geometry(self, x):
        L = self.params.l
        return None, np.array([[0.0, 0.0], [L * np.sin(x[0]), L * np.cos(x[0])]])


def make_pendulum(variant: str = "paper", **changes) -> Pendulum:
    """The pendulum swing-up task with the paper's settings.

    Parameters
    ----------
    variant : {"paper", "corrected"}
        Model variant (module docstring).
    **changes
        Fields of :class:`~i2c.envs.base.Env` to override (e.g. ``horizon=50``).

    Returns
    -------
    Pendulum
    """
    sigma_x0 = 1e-20 * np.eye(2)
    kw = {
        "name": "pendulum",
        "variant": variant,
        "dt": 0.05,
        "horizon": 100,
        "x0": np.array([np.pi, 0.0]),
        "sigma_x0": sigma_x0,
        "sigma_eta": np.diag([1e-12, 1e-3]),
        "u_low": np.array([-2.0]),
        "u_high": np.array([2.0]),
        "Q": np.diag([1.0, 100.0, 1.0]),
        "R": np.array([[1.0]]),
        # I2C plans with the process noise the simulator adds (diag(1e-24, 1e-6) in the paper variant, where
        # Table 4's sigma_eta = diag(1e-12, 1e-3) is read as a standard-deviation matrix): with the 1000 times
        # larger planning noise the posterior moves the pendulum by the noise's mean, most of all at the
        # saturated steps where the torque has no effect (B = 0), and 4 of 30 plans' controllers fall off
        # their plans (module docstring)
        "i2c": I2CSettings(
            alpha=1.0 / 100.0, alpha_update_tol=0.99, sigma_u0=[[0.2]], iterations=100, sigma_x0=sigma_x0,
            sigma_eta="simulator",
        ),
        "ilqr": ILQRSettings(
            iterations=100,
            alphas=tuple(10.0 ** np.linspace(0, -10, 50)),
            mult_lmbda=1.002,
            tolgrad=1e-14,
            tolfun=1e-14,
            u_limit=2.0,
            cost_scale=1e-4,
            init_noise=1e-2,
            table5_lambda_range=(1.0, 1e-9),
        ),
        "gps": GPSSettings(
            iterations=100, kl_bound=0.07, u_limit=2.0, init_ctl_sigma=2.0, init_noise=1e-2, cost_scale=1e-4
        ),
        "params": PendulumParams(),
    }
    kw.update(changes)
    return Pendulum(**kw)
