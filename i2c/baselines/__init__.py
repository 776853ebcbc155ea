"""Baselines of the paper's Table 2: iLQR (Table 5) and GPS as KL-constrained max-entropy iLQG (Table 6).

Both optimise the environments' cost (Gauss-Newton on the features, cost at all ``H + 1`` steps with ``u = 0``
at the last, scaled by Tables 5/6's "α") and return a deterministic time-varying linear controller
``u_t = K_t x_t + k_t`` in a :class:`ControlResult`. They are plain numpy, not built on the engine.
"""

from __future__ import annotations

from i2c.baselines.common import ControlResult
from i2c.baselines.gps import GPSIterate, gps
from i2c.baselines.ilqr import ilqr

__all__ = ["ControlResult", "GPSIterate", "gps", "ilqr"]
