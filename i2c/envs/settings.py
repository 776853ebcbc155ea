"""Algorithm settings of a task: I2C (the paper's Table 4), iLQR (Table 5) and GPS (Table 6)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgraph.validate import check_psd
from fgraph.exceptions import ParameterError

from i2c.envs.arrays import frozen

__all__ = ["GPSSettings", "I2CSettings", "ILQRSettings"]


@dataclass(frozen=True, eq=False)
class I2CSettings:
    """I2C settings of a task (the paper's Table 4, the reference code's values).

    Attributes
    ----------
    alpha : float
        Initial cost precision scale in the paper's convention (``Lambda_xi = alpha Theta``); the authors'
        code stores ``alpha_c = 1 / alpha`` (pendulum ``alpha = 1/100``).
    alpha_update_tol : float
        ``tau`` (the paper's ``delta_alpha^-1``): each M-step clips ``alpha_c,new / alpha_c,old`` to
        ``[tau, 2 - tau]``.
    sigma_u0 : ndarray, shape (du, du)
        Initial input prior covariance (the same for every time step; prior mean 0).
    iterations : int
        EM iterations of the paper's runs.
    sigma_x0 : ndarray, shape (dx, dx)
        Initial state covariance of the planner.
    about : {"filtered", "posterior", "rollout"}
        Where each E-step linearises by default (:func:`i2c.nonlinear.i2c_solve`): the point that reproduces
        the paper's run of the task (pendulum: the filtered means; cartpole and double cartpole: the
        posterior means; each environment's module gives the figures of the alternative).
    Qf : ndarray, shape (d_phi, d_phi), optional
        The planner's terminal weight on ``phi(x_H)`` (default ``None``: the planner's running weight, ``Q``
        below or the task's, as in the paper). The tasks' costs (Table 2's predicted and evaluated costs) keep
        the task's ``Q`` at the terminal step whatever the planner uses.
    Q : ndarray, shape (d_phi, d_phi), optional
        The planner's running weight on ``phi(x_t)`` (default ``None``: the task's ``Env.Q``, the paper's). Like
        ``Qf`` it changes what the planner minimises, not the cost it reports: the predicted and evaluated costs
        are always the task's (:meth:`Env.trajectory_cost`).
    sigma_eta : ndarray, shape (dx, dx), or "simulator", optional
        The planner's process-noise covariance (default ``None``: the task's ``Env.sigma_eta``, as in the
        paper's runs). ``"simulator"``: the covariance of the noise the simulator adds
        (:attr:`Env.simulator_cov`), which differs from ``Env.sigma_eta`` under the paper variants'
        ``"std_matrix"`` law. It changes the plan, not the simulator or the reported costs.
    """

    alpha: float
    alpha_update_tol: float
    sigma_u0: np.ndarray
    iterations: int
    sigma_x0: np.ndarray
    about: str = "filtered"
    Qf: np.ndarray | None = None
    Q: np.ndarray | None = None
    sigma_eta: np.ndarray | str | None = None

    def __post_init__(self):
        if self.about not in ("filtered", "posterior", "rollout"):
            raise ParameterError("I2CSettings.about must be 'filtered', 'posterior' or 'rollout', "
                                 f"got {self.about!r}")
        object.__setattr__(self, "sigma_u0", frozen(check_psd(self.sigma_u0, "I2CSettings.sigma_u0")))
        object.__setattr__(self, "sigma_x0", frozen(check_psd(self.sigma_x0, "I2CSettings.sigma_x0")))
        if self.Qf is not None:
            object.__setattr__(self, "Qf", frozen(check_psd(self.Qf, "I2CSettings.Qf")))
        if self.Q is not None:
            object.__setattr__(self, "Q", frozen(check_psd(self.Q, "I2CSettings.Q")))
        if isinstance(self.sigma_eta, str):
            if self.sigma_eta != "simulator":
                raise ParameterError(f"I2CSettings.sigma_eta must be None, 'simulator' or a covariance, "
                                     f"got {self.sigma_eta!r}")
        elif self.sigma_eta is not None:
            object.__setattr__(self, "sigma_eta", frozen(check_psd(self.sigma_eta, "I2CSettings.sigma_eta")))

    @property
    def alpha_code(self) -> float:
        """``alpha_c = 1 / alpha``, the value the authors' code calls ``ALPHA``."""
        return 1.0 / self.alpha


@dataclass(frozen=True)
class ILQRSettings:
    """iLQR settings (the paper's Table 5 and the reference code's ``baseline_experiments``).

    Attributes
    ----------
    iterations : int
        Iterations of the paper's runs.
    alphas : tuple of float
        Line-search step sizes, tried in order (``10**linspace(0, -10 or -8, 50)``).
    mult_lmbda : float
        Levenberg-Marquardt multiplier ``m`` of the regularisation schedule (Table 5's "λ multiplier").
    tolgrad, tolfun : float
        Stop when the relative feedforward norm is below ``tolgrad`` (with ``lmbda < 1e-5``) or when an
        accepted step improves the (scaled) cost by less than ``tolfun``.
    u_limit : float
        The forward pass clips inputs to ``[-u_limit, u_limit]`` (double cartpole ``1e9``: none; the
        dynamics still clip at the task's limit).
    cost_scale : float
        The cost is multiplied by this for the optimisation (Table 5's "α", ``1/s`` of the reference code:
        pendulum ``1e-4``, cartpoles ``1e-3``); reported costs are unscaled.
    init_noise : float
        The initial feedforward is ``init_noise * N(0, 1)`` (Table 5's "σ_k (init.)").
    lmbda_init, dlmbda_init, lmbda_min, lmbda_max : float
        Regularisation start, start of its multiplier, and range (trajopt defaults 1, 1, 1e-6, 1e3).
    min_imp : float
        A line-search step is accepted when actual / expected improvement exceeds this.
    table5_lambda_range : tuple of float
        Table 5's "λ range" column, kept for the record; its meaning is not stated in the paper and the
        reference code's schedule uses ``lmbda_min``/``lmbda_max`` instead.
    """

    iterations: int
    alphas: tuple
    mult_lmbda: float
    tolgrad: float
    tolfun: float
    u_limit: float
    cost_scale: float
    init_noise: float = 1e-2
    lmbda_init: float = 1.0
    dlmbda_init: float = 1.0
    lmbda_min: float = 1e-6
    lmbda_max: float = 1e3
    min_imp: float = 0.0
    table5_lambda_range: tuple = ()


@dataclass(frozen=True)
class GPSSettings:
    """GPS (KL-constrained max-entropy iLQG) settings (the paper's Table 6, the reference code).

    Attributes
    ----------
    iterations : int
        Iterations of the paper's runs.
    kl_bound : float
        Base KL bound per time step ``epsilon``; the total bound is ``H * epsilon * kl_mult``.
    u_limit : float
        Input limit of the baseline (equal to the task's limit, which the dynamics apply).
    init_ctl_sigma : float
        Initial controller covariance ``init_ctl_sigma * I`` (Table 6's "Σ explore").
    init_noise : float
        The initial feedforward is ``init_noise * N(0, 1)`` (Table 6's "σ_k (init.)").
    cost_scale : float
        Cost multiplier for the optimisation (Table 6's "α"); reported costs are unscaled.
    kl_mult_min, kl_mult_max : float
        Range of the adaptive multiplier of the KL bound.
    kl_accept_tol : float
        An update is accepted when its KL is below ``(1 + kl_accept_tol) * H * epsilon``.
    eta_bounds : tuple of float
        Search range of the Lagrange multiplier ``eta`` of the KL constraint (``-alpha`` of trajopt).
    """

    iterations: int
    kl_bound: float
    u_limit: float
    init_ctl_sigma: float
    init_noise: float
    cost_scale: float
    kl_mult_min: float = 0.1
    kl_mult_max: float = 5.0
    kl_accept_tol: float = 0.1
    eta_bounds: tuple = (1e-8, 1e8)
