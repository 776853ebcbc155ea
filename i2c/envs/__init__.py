"""The paper's swing-up tasks: pendulum, cartpole, double cartpole (Tables 3 and 4).

Each task comes in two variants: ``"paper"`` reproduces the authors' CoRL 2019 code including its slips (the
pendulum's anti-damping, the cartpole's missing ``cos``, the double cartpole's inertia without its square, the
simulator reading ``Sigma_eta`` as a standard-deviation matrix), ``"corrected"`` is the physically right model.
The modules :mod:`~i2c.envs.pendulum`, :mod:`~i2c.envs.cartpole` and :mod:`~i2c.envs.double_cartpole` document
every constant and difference; :mod:`~i2c.envs.base` the common API.

Examples
--------
>>> import numpy as np
>>> from i2c.envs import make
>>> env = make("pendulum", variant="corrected", horizon=20)
>>> env.dim_x, env.dim_u, env.dim_z, env.horizon
(2, 1, 4, 20)
>>> ro = env.rollout(np.zeros((20, 1, 2)), np.zeros((20, 1)), trials=3, seed=1)
>>> ro.xs.shape, ro.us.shape, ro.costs.shape
((3, 21, 2), (3, 20, 1), (3,))
"""

from __future__ import annotations

from fgraph.exceptions import ParameterError

from i2c.envs.base import VARIANTS, Env, GPSSettings, I2CSettings, ILQRSettings, Rollout, complex_safe_clip
from i2c.envs.cartpole import Cartpole, make_cartpole
from i2c.envs.double_cartpole import DoubleCartpole, make_double_cartpole
from i2c.envs.pendulum import Pendulum, make_pendulum

__all__ = [
    "ENVIRONMENTS",
    "VARIANTS",
    "Cartpole",
    "DoubleCartpole",
    "Env",
    "GPSSettings",
    "I2CSettings",
    "ILQRSettings",
    "Pendulum",
    "Rollout",
    "complex_safe_clip",
    "make",
    "make_cartpole",
    "make_double_cartpole",
    "make_pendulum",
]

#: Task name -> factory ``(variant="paper", **changes) -> Env``.
ENVIRONMENTS = {
    "pendulum": make_pendulum,
    "cartpole": make_cartpole,
    "double_cartpole": make_double_cartpole,
}


def make(name: str, variant: str = "paper", **changes) -> Env:
    """Build a swing-up task by name.

    Parameters
    ----------
    name : {"pendulum", "cartpole", "double_cartpole"}
        The task.
    variant : {"paper", "corrected"}
        ``"paper"`` reproduces the authors' code, ``"corrected"`` is the physically right model.
    **changes
        Fields of :class:`~i2c.envs.base.Env` to override, e.g. ``horizon=50`` or ``sigma_eta=...``.

    Returns
    -------
    Env

    Raises
    ------
    ParameterError
        Unknown task or variant, or an invalid override.
    """
    try:
        factory = ENVIRONMENTS[name]
    except (KeyError, TypeError):
        raise ParameterError(
            f"unknown environment {name!r}; expected one of {sorted(ENVIRONMENTS)}"
        ) from None
    if variant not in VARIANTS:
        raise ParameterError(f"environment {name!r}: variant must be one of {VARIANTS}, got {variant!r}")
    try:
        return factory(variant, **changes)
    except TypeError as exc:
        raise ParameterError(f"environment {name!r}: bad override ({exc})") from None
