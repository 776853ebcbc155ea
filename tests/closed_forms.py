"""Closed forms of Gaussian conditioning in plain numpy, the reference of the front-end and input tests."""

from __future__ import annotations

import numpy as np

LOG2PI = np.log(2 * np.pi)


def gauss_logpdf(y, mean, cov):
    """``log N(y; mean, cov)``."""
    r = y - mean
    return -0.5 * (len(y) * LOG2PI + np.linalg.slogdet(cov)[1] + r @ np.linalg.solve(cov, r))


def conditioned(m, P, H, y, R):
    """Posterior mean, covariance and log evidence of z ~ N(m, P) observed as y = H z + N(0, R)."""
    S = H @ P @ H.T + R
    G = np.linalg.solve(S, H @ P).T
    return m + G @ (y - H @ m), P - G @ S @ G.T, gauss_logpdf(y, H @ m, S)
