"""Cartpole swing-up (the authors' ``CartpoleKnown``; the paper's Tables 3 and 4).

State ``x = [x_c, theta, x_c_dot, theta_dot]`` (cart position, pole angle with ``theta = 0`` upright); input a
force ``u`` on the cart clipped to ``[-5, 5]``. ``g = 9.81``, cart ``Mc = 0.37``, pole ``Mp = 0.127``,
``Mt = Mc + Mp = 0.497``, ``l = 0.3365`` (the half-length of a uniform pole in the classic equations):

    theta_ddot = (-Mp l sin(theta) c theta_dot^2 + Mt g sin(theta) - u cos(theta))
                 / (l (4/3 Mt - Mp cos(theta)^2))
    x_ddot     = (Mp l sin(theta) theta_dot^2 - Mp l theta_ddot cos(theta) + u) / Mt

with ``u`` clipped, integrated by explicit Euler with ``dt = 1/500`` (positions use the old velocities:
``x' = x + dt x_dot``, ``theta' = theta + dt theta_dot``, ``x_dot' = x_dot + dt x_ddot``,
``theta_dot' = theta_dot + dt theta_ddot``). Horizon ``H = 1000`` (2 s) from ``x0 = [0, pi, 0, 0]``.

Cost observation ``z = [x_c, sin theta, cos theta, x_c_dot, theta_dot, u]``, ``z_g = [0, 0, 1, 0, 0, 0]``,
``Theta = diag(1, 1, 100, 1, 1, 1)``: 400 per step at the start. ``Sigma_eta = diag(1e-12, 1e-12, 1e-6, 1e-6)``,
``Sigma_x0 = 1e-6 I``. I2C: ``alpha = 1/67``, ``tau = 0.993``, ``Sigma_u0 = 0.25``, 200 iterations; our default
plans with a running weight 10 on the cart's position (``I2CSettings.Q``; the paper's 1 stays in the reported
cost), a terminal weight on the cart (``Qf``: ``x_c`` 1e4, ``x_c_dot`` 1e3) and linearises about the
controller's rollout, which swing up from 10/10 tuned seeds (0-9) and 9/10 held-out seeds (20-29; see
``make_cartpole`` and README "Table 2 over planning seeds"). iLQR: 200
iterations, steps ``10**linspace(0, -8, 50)``, ``m = 1.001``, tolerances ``1e-16``, limit 5, cost scale
``1e-3``. GPS: KL bound 1.0, ``Sigma = 1.25``, init noise 0.1, 200 iterations.

Variants
--------
``"paper"``
    ``c = 1``: the centripetal term of ``theta_ddot`` lacks its ``cos(theta)`` factor, as in the authors' code
    (so the model is not a mechanical system: its energy is not conserved with ``u = 0``). The simulator adds
    ``sigma_eta @ n`` (velocity noise std ``1e-6``, covariance ``1e-12``).
``"corrected"``
    ``c = cos(theta)``: the classic cart-pole equations (energy-conserving with ``u = 0``); simulator noise
    ``N(0, Sigma_eta)``. Everything else is the same (positions and ``x_ddot``'s formula are shared; ``x_ddot``
    differs only through ``theta_ddot``).

Examples
--------
>>> import numpy as np
>>> from i2c.envs import make
>>> env = make("cartpole")
>>> float(env.cost(env.x0, np.zeros(1)))
400.0
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from i2c.envs.arrays import stack_last
from i2c.envs.base import Env
from i2c.envs.settings import GPSSettings, I2CSettings, ILQRSettings

__all__ = ["Cartpole", "CartpoleParams", "make_cartpole"]


@dataclass(frozen=True)
class CartpoleParams:
    """Physical constants of the cartpole."""

    g: float = 9.81
    Mc: float = 0.37
    Mp: float = 0.127
    l: float = 0.3365

    @property
    def Mt(self) -> float:
        """Total mass ``Mc + Mp``."""
        return self.Mc + self.Mp


class Cartpole(Env):
    """Cartpole swing-up; see the module docstring."""

    feature_spec = (("x", 0), ("sin", 1), ("cos", 1), ("x", 2), ("x", 3))
    state_names = ("x", "θ", "ẋ", "θ̇")
    input_names = ("u (force)",)
    feature_names = ("x", "sin θ", "cos θ", "ẋ", "θ̇")

    def _step(self, x, u, xp):
        p = self.params
        Mt, Mp, l, g = p.Mt, p.Mp, p.l, p.g
        xc, th, xd, thd = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        u = u[..., 0]
        s, c = xp.sin(th), xp.cos(th)
        cent = Mp * l * s * thd**2
        if self.variant == "corrected":
            cent = cent * c
        thdd = (-cent + Mt * g * s - u * c) / (l * (4.0 / 3.0 * Mt - Mp * c**2))
        xdd = (Mp * l * s * thd**2 - Mp * l * thdd * c + u) / Mt
        dt = self.dt
        return stack_last(xp, [xc + dt * xd, th + dt * thd, xd + dt * xdd, thd + dt * thdd])

    def _geometry(self, x):
        L = 2.0 * self.params.l
        return x[0], np.array([[x[0], 0.0], [x[0] + L * np.sin(x[1]), L * np.cos(x[1])]])


def make_cartpole(variant: str = "paper", **changes) -> Cartpole:
    """The cartpole swing-up task with the paper's settings.

    Parameters
    ----------
    variant : {"paper", "corrected"}
        Model variant (module docstring).
    **changes
        Fields of :class:`~i2c.envs.base.Env` to override (e.g. ``horizon=200``).

    Returns
    -------
    Cartpole
    """
    sigma_x0 = 1e-6 * np.eye(4)
    kw = {
        "name": "cartpole",
        "variant": variant,
        "dt": 1.0 / 500.0,
        "horizon": 1000,
        "x0": np.array([0.0, np.pi, 0.0, 0.0]),
        "sigma_x0": sigma_x0,
        "sigma_eta": np.diag([1e-12, 1e-12, 1e-6, 1e-6]),
        "u_low": np.array([-5.0]),
        "u_high": np.array([5.0]),
        "Q": np.diag([1.0, 1.0, 100.0, 1.0, 1.0]),
        "R": np.array([[1.0]]),
        # the paper's cost barely asks for the cart (weight 1 against the pole's 100, terminal weight Q): from
        # most planning seeds the cheapest swing-ups (1.2-1.35e5) leave the cart about 3 m from its goal, still
        # moving, and fail the swing-up criterion (1/10 seeds). The planner's terminal weight on the cart's
        # position and velocity (1e4, 1e3: the cart 0.5 m from its goal at the end costs 2.5e3, six steps of
        # the hanging pole) asks for the cart home at the end only: from 2 of 10 held-out seeds (14, 19) the
        # plan was up at iteration 50 and by 200 had found a cheaper one that runs the cart 1.6 m out and drops
        # the pole in the last tenth to bring it back. The planner's running weight 10 on the cart's position
        # asks for the cart near its goal all along: the plans stay up from iteration about 50 on. Linearised
        # about the noiseless closed-loop rollout of the last controller (iLQR-like), so that the controller's
        # rollouts follow the plan. Seeds 0-9: 10/10, held-out 10-19 (where the weight 10 was chosen): 10/10,
        # untouched 20-29: 9/10. The costs reported are the paper's (running weight 1, terminal weight Q)
        "i2c": I2CSettings(
            alpha=1.0 / 67.0, alpha_update_tol=0.993, sigma_u0=[[0.25]], iterations=200, sigma_x0=sigma_x0,
            about="rollout", Qf=np.diag([1e4, 1.0, 100.0, 1e3, 1.0]), Q=np.diag([10.0, 1.0, 100.0, 1.0, 1.0]),
        ),
        "ilqr": ILQRSettings(
            iterations=200,
            alphas=tuple(10.0 ** np.linspace(0, -8, 50)),
            mult_lmbda=1.001,
            tolgrad=1e-16,
            tolfun=1e-16,
            u_limit=5.0,
            cost_scale=1e-3,
            init_noise=1e-2,
            table5_lambda_range=(1.0, 1e-7),
        ),
        "gps": GPSSettings(
            iterations=200, kl_bound=1.0, u_limit=5.0, init_ctl_sigma=1.25, init_noise=0.1, cost_scale=1e-3
        ),
        "params": CartpoleParams(),
    }
    kw.update(changes)
    return Cartpole(**kw)
