"""Double-cartpole swing-up (the authors' ``DoubleCartpoleKnown``; the paper's Tables 3 and 4).

State ``x = [q, theta1, theta2, q_dot, theta1_dot, theta2_dot]``, both angles absolute from the upward vertical
(``0`` upright); input ``u`` clipped to ``[-10, 10]`` and amplified: the cart force is ``3 clip(u)``. Cart
``Mc = 0.37``, poles ``Mp1 = Mp2 = 0.127`` (``Mt = 0.624``), lengths ``L1 = L2 = 0.3365``, centres of mass
``l_i = L_i / 2``, inertias about the centres ``J_i``, ``g = 9.81``. With generalised coordinates ``(q, theta1,
theta2)``:

    M = [[Mt,                       (Mp1 l1 + Mp2 L1) cos th1,  Mp2 l2 cos th2        ],
         [(Mp1 l1 + Mp2 L1) cos th1, Mp1 l1^2 + Mp2 L1^2 + J1,   L1 l2 Mp2 cos(th1-th2)],
         [Mp2 l2 cos th2,            L1 l2 Mp2 cos(th1-th2),     Mp2 l2^2 + J2         ]]
    C q_dot = [-(Mp1 l1 + Mp2 L1) sin th1 th1_dot^2 - Mp2 l2 sin th2 th2_dot^2,
               L1 l2 Mp2 sin(th1-th2) th2_dot^2,  -L1 l2 Mp2 sin(th1-th2) th1_dot^2]
    G = [0, -(Mp1 l1 + Mp2 L1) g sin th1, -Mp2 l2 g sin th2]
    q_ddot = M^-1 ([3 clip(u), 0, 0] - C q_dot - G)

(the 3 x 3 symmetric solve is written out by cofactors, so it is complex-step and autograd safe), integrated by
semi-implicit Euler with ``dt = 1/500`` (velocities first, positions with the new velocities). Horizon
``H = 1000`` (2 s) from ``x0 = [0, pi, pi, 0, 0, 0]``.

Cost observation ``z = [q, sin th1, cos th1, sin th2, cos th2, q_dot, th1_dot, th2_dot, u]``,
``z_g = [0, 0, 1, 0, 1, 0, 0, 0, 0]``, ``Q = diag(1, 1, 100, 1, 100, 1, 1, 1)``, ``R = 0.1``: 800 per step at
the start. ``R = 0.1`` is the authors' code (Table 3 of the paper prints 1; the start cost is 800 either way).
``Sigma_eta = diag(1e-12 x3, 1e-6 x3)``, ``Sigma_x0 = 1e-6 I``. I2C (Table 4): ``alpha = 1/90``, ``tau = 0.9995``,
``Sigma_u0 = 0.04``, 200 iterations; our default plans with ``tau = 0.99``, 600 iterations and a terminal weight
on the cart (``Qf``: ``q`` 1e4, ``q_dot`` 1e3), which swing up from 9/10 tuned seeds (0-9) and 8/10 held-out
seeds (20-29); the failures are a worse basin of the paper's cost (3.2-3.3e5 against 2.5e5; see
``make_double_cartpole`` and ``i2c_solve(restarts=...)``). iLQR: 200 iterations, steps ``10**linspace(0, -8, 50)``,
``m = 1.001``, tolerances ``1e-7``, limit ``1e9`` (none beyond the dynamics' clip at 10), cost scale ``1e-3``. GPS: KL bound
0.75, ``Sigma = 5``, init noise 0.1, 200 iterations.

Variants
--------
``"paper"``
    ``J_i = Mp_i L_i / 12``, without the square, as in the authors' code (about 3 times the true inertia for
    ``L = 0.3365``; the model is still a valid mechanical system, with that inertia). The code writes
    ``Mp2 L2`` where ``Mp2 L1`` is meant in ``M12`` and ``C12``; ``L1 = L2``, so this changes nothing. The
    simulator adds ``sigma_eta @ n`` (velocity noise std ``1e-6``).
``"corrected"``
    ``J_i = Mp_i L_i^2 / 12`` (a uniform rod about its centre); ``L1`` in ``M12``/``C12``; simulator noise
    ``N(0, Sigma_eta)``. Everything else is the same.

Examples
--------
>>> import numpy as np
>>> from i2c.envs import make
>>> env = make("double_cartpole")
>>> float(env.cost(env.x0, np.zeros(1)))
800.0
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from i2c.envs.arrays import stack_last
from i2c.envs.base import Env
from i2c.envs.settings import GPSSettings, I2CSettings, ILQRSettings

__all__ = ["DoubleCartpole", "DoubleCartpoleParams", "make_double_cartpole"]


@dataclass(frozen=True)
class DoubleCartpoleParams:
    """Physical constants of the double cartpole (inertias follow from the variant)."""

    g: float = 9.81
    Mc: float = 0.37
    Mp1: float = 0.127
    Mp2: float = 0.127
    L1: float = 0.3365
    L2: float = 0.3365
    input_amp: float = 3.0

    @property
    def Mt(self) -> float:
        """Total mass ``Mc + Mp1 + Mp2``."""
        return self.Mc + self.Mp1 + self.Mp2

    def inertias(self, variant: str) -> tuple[float, float]:
        """``(J1, J2)``: ``Mp L / 12`` for ``"paper"``, ``Mp L^2 / 12`` for ``"corrected"``."""
        if variant == "paper":
            return self.Mp1 * self.L1 / 12.0, self.Mp2 * self.L2 / 12.0
        return self.Mp1 * self.L1**2 / 12.0, self.Mp2 * self.L2**2 / 12.0


def _solve_sym3(a, b, c, d, e, f, r0, r1, r2):
    """Solve ``[[a, b, c], [b, d, e], [c, e, f]] y = r`` elementwise by cofactors (complex/autograd safe)."""
    A11 = d * f - e * e
    A12 = c * e - b * f
    A13 = b * e - c * d
    A22 = a * f - c * c
    A23 = b * c - a * e
    A33 = a * d - b * b
    det = a * A11 + b * A12 + c * A13
    return (
        (A11 * r0 + A12 * r1 + A13 * r2) / det,
        (A12 * r0 + A22 * r1 + A23 * r2) / det,
        (A13 * r0 + A23 * r1 + A33 * r2) / det,
    )


class DoubleCartpole(Env):
    """Double-cartpole swing-up; see the module docstring."""

    feature_spec = (("x", 0), ("sin", 1), ("cos", 1), ("sin", 2), ("cos", 2), ("x", 3), ("x", 4), ("x", 5))
    state_names = ("q", "θ₁", "θ₂", "q̇", "θ̇₁", "θ̇₂")
    input_names = ("u (force / 3)",)
    feature_names = ("q", "sin θ₁", "cos θ₁", "sin θ₂", "cos θ₂", "q̇", "θ̇₁", "θ̇₂")

    def _step(self, x, u, xp):
        p = self.params
        Mp1, Mp2, L1, L2, g = p.Mp1, p.Mp2, p.L1, p.L2, p.g
        l1, l2 = L1 / 2.0, L2 / 2.0
        J1, J2 = p.inertias(self.variant)
        L12 = L2 if self.variant == "paper" else L1  # the code's M12/C12 use L2 where L1 is meant
        th1, th2 = x[..., 1], x[..., 2]
        qd, th1d, th2d = x[..., 3], x[..., 4], x[..., 5]
        s1, c1, s2, c2 = xp.sin(th1), xp.cos(th1), xp.sin(th2), xp.cos(th2)
        s12, c12 = xp.sin(th1 - th2), xp.cos(th1 - th2)
        m12 = (Mp1 * l1 + Mp2 * L12) * c1
        m13 = Mp2 * l2 * c2
        m22 = Mp1 * l1**2 + Mp2 * L1**2 + J1
        m23 = L1 * l2 * Mp2 * c12
        m33 = Mp2 * l2**2 + J2
        cq0 = -(Mp1 * l1 + Mp2 * L12) * th1d * s1 * th1d - Mp2 * l2 * th2d * s2 * th2d
        cq1 = L1 * l2 * Mp2 * th2d * s12 * th2d
        cq2 = -L1 * l2 * Mp2 * th1d * s12 * th1d
        g1 = -(Mp1 * l1 + Mp2 * L1) * g * s1
        g2 = -Mp2 * l2 * g * s2
        force = p.input_amp * u[..., 0]
        a0, a1, a2 = _solve_sym3(p.Mt, m12, m13, m22, m23, m33, force - cq0, -cq1 - g1, -cq2 - g2)
        dt = self.dt
        qd_n, th1d_n, th2d_n = qd + dt * a0, th1d + dt * a1, th2d + dt * a2
        return stack_last(
            xp, [x[..., 0] + dt * qd_n, th1 + dt * th1d_n, th2 + dt * th2d_n, qd_n, th1d_n, th2d_n]
        )

    def _geometry(self, x):
        L1, L2 = self.params.L1, self.params.L2
        p1 = np.array([x[0] + L1 * np.sin(x[1]), L1 * np.cos(x[1])])
        p2 = p1 + np.array([L2 * np.sin(x[2]), L2 * np.cos(x[2])])
        return x[0], np.array([[x[0], 0.0], p1, p2])


def make_double_cartpole(variant: str = "paper", **changes) -> DoubleCartpole:
    """The double-cartpole swing-up task with the paper's settings.

    Parameters
    ----------
    variant : {"paper", "corrected"}
        Model variant (module docstring).
    **changes
        Fields of :class:`~i2c.envs.base.Env` to override (e.g. ``horizon=200``).

    Returns
    -------
    DoubleCartpole
    """
    sigma_x0 = 1e-6 * np.eye(6)
    kw = {
        "name": "double_cartpole",
        "variant": variant,
        "dt": 1.0 / 500.0,
        "horizon": 1000,
        "x0": np.array([0.0, np.pi, np.pi, 0.0, 0.0, 0.0]),
        "sigma_x0": sigma_x0,
        "sigma_eta": np.diag([1e-12] * 3 + [1e-6] * 3),
        "u_low": np.array([-10.0]),
        "u_high": np.array([10.0]),
        "Q": np.diag([1.0, 1.0, 100.0, 1.0, 100.0, 1.0, 1.0, 1.0]),
        "R": np.array([[0.1]]),
        # linearised about the posterior means (Gauss-Newton): about the filtered means, as the authors' code,
        # the plan leans on the process noise (transition residuals up to 125 standard deviations), does not
        # swing up and evaluates 1.5 times its prediction. With the paper's settings the plans (3.0-3.1e5,
        # Table 2: 3.12e5) leave the cart 1-2 m from its goal and the cost is still falling at iteration 200
        # with alpha held by tau = 0.9995 (alpha_c 90 -> 81.5): 2/10 seeds swing up. The planner's terminal
        # weight on the cart (1e4, 1e3, as the cartpole's) asks for the cart home, tau = 0.99 (the pendulum's
        # and the cartpole's bound) lets alpha follow the cost, and 600 iterations let the poles arrive: at
        # 350 four of the held-out seeds 10-19 were still falling by 0.27 % per 10 iterations with the poles
        # 0.30-0.32 rad from upright in the judged tenth. Seeds 0-9: 9/10 (median 2.53e5), 10-19: 8/10,
        # 20-29: 8/10; every failure is the worse basin (poles swung up opposite ways, 3.2-3.3e5, one pole
        # ending 0.3-0.4 rad off), among them seed 0 (3.21e5; Table 2: 3.12e5). The costs reported are the
        # paper's (terminal weight Q)
        "i2c": I2CSettings(
            alpha=1.0 / 90.0, alpha_update_tol=0.99, sigma_u0=[[0.04]], iterations=600, sigma_x0=sigma_x0,
            about="posterior", Qf=np.diag([1e4, 1.0, 100.0, 1.0, 100.0, 1e3, 1.0, 1.0]),
        ),
        "ilqr": ILQRSettings(
            iterations=200,
            alphas=tuple(10.0 ** np.linspace(0, -8, 50)),
            mult_lmbda=1.001,
            tolgrad=1e-7,
            tolfun=1e-7,
            u_limit=1e9,
            cost_scale=1e-3,
            init_noise=1e-2,
            table5_lambda_range=(1.0, 1e-7),
        ),
        "gps": GPSSettings(
            iterations=200, kl_bound=0.75, u_limit=10.0, init_ctl_sigma=5.0, init_noise=0.1, cost_scale=1e-3
        ),
        "params": DoubleCartpoleParams(),
    }
    kw.update(changes)
    return DoubleCartpole(**kw)
