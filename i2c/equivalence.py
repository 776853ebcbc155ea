"""When I2C is LQR: the conditions of Watson et al. 2019, Figure 3, measured and stated.

With no process noise (``Sigma_eta = 0``) and one E-step, the I2C posterior is proportional to
``exp(-alpha/2 cost - 1/2 sum_t u_t' Sigma_u^-1 u_t)``: I2C's controller ``p(u_t | x_t)`` is *exactly* the LQR
controller of the input weight ``R + (alpha Sigma_u)^-1``. Its gap to LQR's is therefore of first order in
``1 / (alpha Sigma_u)`` and vanishes in the two limits ``alpha -> oo`` (the cost observation becomes exact) and
``Sigma_u -> oo`` (the input prior becomes flat). :func:`gap_sweep` measures the gap over both and
:func:`figure_gap_sweep` draws it.

Two settings move I2C away from LQR for another reason, and :func:`check_conditions` warns about them:

* process noise ``Sigma_eta > 0``: the posterior then weighs the cost under the noise (the planner becomes an
  estimator of a noisy system), so the gains no longer follow the deterministic Riccati recursion;
* more than one E-step: EM re-estimates ``alpha`` (eq. 6) and sets the input prior to the last posterior, so
  the prior is no longer ``N(0, Sigma_u)`` and the controller is that of another problem.

The filtered means (the forward pass given the costs up to ``t``) are not the LQR trajectory; the posterior
(smoothed) means, which use every cost, are.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from fgraph.exceptions import ModelWarning

from i2c.graph import I2CPriors, LinearGaussianDynamics
from i2c.inference import solve_i2c
from i2c.lqr import CostObservation, LQRProblem, solve_lqr

__all__ = ["EquivalenceWarning", "FILTERED_VS_POSTERIOR", "check_conditions", "gain_gap", "gap_sweep",
           "figure_gap_sweep"]

#: The sentence printed under the comparison.
FILTERED_VS_POSTERIOR = ("The filtered means are the forward pass's estimates given the costs up to each t; "
                         "the posterior (smoothed) means use every cost and are the LQR trajectory.")


class EquivalenceWarning(ModelWarning):
    """I2C was run in a setting where it is not LQR (process noise, or EM beyond one E-step)."""


def check_conditions(sigma_eta: float, em_iters: int, gap: float) -> list:
    """Warn (:class:`EquivalenceWarning`) where the setting itself moves I2C away from LQR.

    Parameters
    ----------
    sigma_eta : float
        Process noise variance.
    em_iters : int
        E-steps run.
    gap : float
        The measured ``max |K_i2c - K_lqr|``.

    Returns
    -------
    list of str
        The warnings' messages (also issued).
    """
    msgs = []
    if sigma_eta > 0:
        msgs.append(f"process noise sigma_eta = {sigma_eta:g} > 0: I2C plans for a noisy system and is not LQR "
                    f"(max |K_i2c - K_lqr| = {gap:.3g}); the equivalence holds for sigma_eta = 0")
    if em_iters > 1:
        msgs.append(f"{em_iters} E-steps: EM re-estimates alpha and sets the input prior to the last posterior, so "
                    f"the feedback gains are those of another problem (max |K_i2c - K_lqr| = {gap:.3g}; the "
                    f"noiseless trajectory from x0 may still be LQR's); the equivalence holds for one E-step")
    for m in msgs:
        warnings.warn(m, EquivalenceWarning, stacklevel=3)
    return msgs


def gain_gap(problem: LQRProblem, alpha: float, sigma_u: float, lqr=None) -> float:
    """``max |K_i2c - K_lqr|`` after one noiseless E-step with input priors ``N(0, sigma_u I)``."""
    lqr = solve_lqr(problem) if lqr is None else lqr
    res = solve_i2c(LinearGaussianDynamics.from_lqr(problem), CostObservation.from_lqr(problem),
                    I2CPriors.from_lqr(problem, Sigma_u=sigma_u), alpha, max_iter=1, progress=False)
    return float(np.max(np.abs(res.K - lqr.K)))


def gap_sweep(problem: LQRProblem, alphas=None, sigmas=None) -> dict:
    """The gain gap on a grid of ``alpha`` (default ``1e1 .. 1e9``) and ``Sigma_u`` (default ``1e-1 .. 1e4``).

    Returns
    -------
    dict
        ``alphas (a,)``, ``sigmas (s,)``, ``gap (a, s)``.
    """
    lqr = solve_lqr(problem)
    alphas = 10.0 ** np.arange(1, 10) if alphas is None else np.asarray(alphas, float)
    sigmas = 10.0 ** np.arange(-1, 5) if sigmas is None else np.asarray(sigmas, float)
    gap = np.array([[gain_gap(problem, a, s, lqr) for s in sigmas] for a in alphas])
    return {"alphas": alphas, "sigmas": sigmas, "gap": gap}


def figure_gap_sweep(sweep: dict, path) -> Path:
    """Two panels: the gap against ``alpha`` (one line per ``Sigma_u``) and against ``Sigma_u`` (one line per
    ``alpha``), with the first-order law ``1 / (alpha Sigma_u)`` dashed."""
    from matplotlib.figure import Figure

    a, s, gap = sweep["alphas"], sweep["sigmas"], sweep["gap"]
    fig = Figure(figsize=(11, 4.6), layout="constrained")
    left, right = fig.subplots(1, 2)
    floor = 1e-16
    for j in range(0, len(s), max(1, len(s) // 3)):
        line, = left.loglog(a, np.maximum(gap[:, j], floor), "o-", label=f"$\\Sigma_u$ = {s[j]:g}")
        left.loglog(a, gap[0, j] * a[0] / a, "--", color=line.get_color(), lw=0.8)
    for i in range(0, len(a), max(1, len(a) // 3)):
        line, = right.loglog(s, np.maximum(gap[i], floor), "o-", label=f"$\\alpha$ = {a[i]:g}")
        right.loglog(s, gap[i, 0] * s[0] / s, "--", color=line.get_color(), lw=0.8)
    left.set_xlabel("cost precision scale $\\alpha$")
    right.set_xlabel("input prior variance $\\Sigma_u$")
    for ax in (left, right):
        ax.set_ylabel("max $|K_{I2C} - K_{LQR}|$")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=9)
    left.set_title("I2C approaches LQR as $\\alpha \\to \\infty$")
    right.set_title("... and as $\\Sigma_u \\to \\infty$ (dashed: $\\propto 1/(\\alpha \\Sigma_u)$)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
