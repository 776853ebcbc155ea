"""Experiments of the seed paper, reproduced from the command line.

::

    python -m i2c.experiments lqr-equivalence [--out DIR]    # Figure 3: I2C generalises finite-horizon LQR

Each experiment prints a readable report and, as its LAST stdout line, one JSON object with its figures;
figures are saved under ``--out``. Subcommands are registered in :data:`COMMANDS` (one function per
experiment that adds its argparse subparser).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .graph import I2CPriors, LinearGaussianDynamics
from .inference import solve_i2c
from .lqr import CostObservation, LQRProblem, solve_lqr

__all__ = ["COMMANDS", "appendix_c1_problem", "build_parser", "lqr_equivalence", "main"]


def appendix_c1_problem(horizon: int = 60) -> LQRProblem:
    """The linear problem of seed Appendix C.1 (eqs. 99-100), from ``x0 = [5, 5]``.

    ``A = [[1.1, 0], [0.1, 1.1]]``, ``B = [0.1, 0]'``, ``a = [-1, -2]`` (``a = x_g - A x_g``: the goal is an
    equilibrium with zero input), ``Q = diag(10, 10)``, ``R = 1``, ``x_g = [10, 10]``, ``u_g = 0``,
    terminal weight ``Q``.
    """
    return LQRProblem(A=[[1.1, 0.0], [0.1, 1.1]], B=[[0.1], [0.0]], a=[-1.0, -2.0], Q=np.diag([10.0, 10.0]),
                      R=[[1.0]], x0=[5.0, 5.0], horizon=horizon, x_goal=[10.0, 10.0], u_goal=[0.0])


def _figure_lqr_equivalence(path: Path, lqr, step, K_i2c, k_i2c) -> None:
    from matplotlib.figure import Figure

    T = lqr.K.shape[0]
    t_x = np.arange(T + 1)
    fig = Figure(figsize=(11, 6.5), layout="constrained")
    axes = fig.subplots(2, 2)
    for i in range(2):
        ax = axes[i, 0]
        ax.plot(np.arange(T), step.filtered_mean[:, i], "o", ms=3, mfc="none", label="Filtered")
        ax.plot(np.arange(1, T + 1), step.predicted_mean[:, i], "x", ms=3, label="Prediction")
        ax.plot(t_x, step.x_mean[:, i], "-", lw=3, alpha=0.5, label="Posterior")
        ax.plot(t_x, lqr.xs[:, i], "k--", lw=1, label="LQR")
        ax.set_ylabel(f"$x_{i + 1}$")
        ax.grid(alpha=0.3)
    axes[0, 0].set_title("(a) State trajectory")
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].set_xlabel("Timesteps")
    t_u = np.arange(T)
    m, n = lqr.K.shape[1:]
    for j in range(m):
        for i in range(n):
            lab = f"[{j},{i}]" if m * n > 1 else ""
            axes[0, 1].plot(t_u, K_i2c[:, j, i], "-", lw=3, alpha=0.5, label=f"I2C {lab}".strip())
            axes[0, 1].plot(t_u, lqr.K[:, j, i], "k--", lw=1, label=f"LQR {lab}".strip())
        axes[1, 1].plot(t_u, k_i2c[:, j], "-", lw=3, alpha=0.5, label="I2C")
        axes[1, 1].plot(t_u, lqr.k[:, j], "k--", lw=1, label="LQR")
    axes[0, 1].set_title("(b) Time-varying linear controller")
    axes[0, 1].set_ylabel("Feedback gains, K")
    axes[1, 1].set_ylabel("Feedforward gains, k")
    axes[1, 1].set_xlabel("Timesteps")
    for ax in axes[:, 1]:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def lqr_equivalence(out="out/lqr-equivalence", *, alpha: float = 1e5, sigma_u: float = 100.0,
                    sigma_eta: float = 0.0, sigma_x0: float = 0.0, horizon: int = 60, em_iters: int = 1,
                    figure: bool = True) -> dict:
    """Seed Figure 3: I2C on the Appendix C.1 problem against the dynamic-programming LQR solution.

    I2C runs ``em_iters`` E-steps (default one forward-backward pass, as in the authors' comparison script)
    with input priors ``N(0, sigma_u)``, cost precision ``alpha Theta``, process noise ``sigma_eta I`` and
    ``x0 ~ N(x0, sigma_x0 I)``; zero means exact (the engine passes point masses).

    Returns
    -------
    dict
        ``max_abs_diff_K``, ``max_abs_diff_k``, ``max_abs_diff_x`` (I2C posterior means against the LQR
        trajectory), ``K0``, ``k0`` (I2C's first gains), ``cost_i2c``, ``cost_lqr`` (closed-loop cost of each
        controller from ``x0``, terminal step included), and the settings and figure path.
    """
    prob = appendix_c1_problem(horizon)
    lqr = solve_lqr(prob)
    n = prob.n
    dyn = LinearGaussianDynamics.from_lqr(prob, Sigma_eta=sigma_eta * np.eye(n))
    priors = I2CPriors.from_lqr(prob, Sigma_u=sigma_u, Sigma_x0=sigma_x0 * np.eye(n))
    res = solve_i2c(dyn, CostObservation.from_lqr(prob), priors, alpha, max_iter=em_iters, progress=em_iters > 1)
    xs_i, us_i = prob.closed_loop(res.K, res.k)
    xs_l, us_l = prob.closed_loop(lqr.K, lqr.k)
    result = {
        "max_abs_diff_K": float(np.max(np.abs(res.K - lqr.K))),
        "max_abs_diff_k": float(np.max(np.abs(res.k - lqr.k))),
        "max_abs_diff_x": float(np.max(np.abs(res.x_mean - lqr.xs))),
        "K0": res.K[0].tolist(),
        "k0": res.k[0].tolist(),
        "cost_i2c": prob.cost(xs_i, us_i),
        "cost_lqr": prob.cost(xs_l, us_l),
        "alpha": float(res.alpha[-1]),
        "sigma_u": float(sigma_u),
        "horizon": int(horizon),
        "em_iters": int(res.n_iter),
    }
    if figure:
        path = Path(out) / "lqr_equivalence.png"
        _figure_lqr_equivalence(path, lqr, res.estep, res.K, res.k)
        result["figure"] = str(path)
    return result


def _print_lqr_equivalence(r: dict) -> None:
    print("Seed Figure 3 / Appendix C.1: I2C against finite-horizon LQR (dynamic programming)")
    print(f"  horizon {r['horizon']}, alpha {r['alpha']:.3g}, Sigma_u {r['sigma_u']:.3g}, "
          f"{r['em_iters']} E-step(s)")
    print(f"  max |K_i2c - K_lqr|       {r['max_abs_diff_K']:.3e}")
    print(f"  max |k_i2c - k_lqr|       {r['max_abs_diff_k']:.3e}")
    print(f"  max |x_posterior - x_lqr| {r['max_abs_diff_x']:.3e}")
    print(f"  K0 (I2C) {np.array2string(np.array(r['K0']), precision=6)}   k0 (I2C) "
          f"{np.array2string(np.array(r['k0']), precision=6)}")
    print(f"  closed-loop cost from x0: I2C {r['cost_i2c']:.6f}, LQR {r['cost_lqr']:.6f} "
          f"(ratio {r['cost_i2c'] / r['cost_lqr']:.9f})")
    if "figure" in r:
        print(f"  figure: {r['figure']}")


def _run_lqr_equivalence(args) -> int:
    r = lqr_equivalence(args.out, alpha=args.alpha, sigma_u=args.sigma_u, sigma_eta=args.sigma_eta,
                        sigma_x0=args.sigma_x0, horizon=args.horizon, em_iters=args.em_iters)
    _print_lqr_equivalence(r)
    print(json.dumps(r))
    return 0


def _add_lqr_equivalence(sub) -> None:
    p = sub.add_parser("lqr-equivalence", help="seed Figure 3: I2C generalises finite-horizon LQR",
                       description=lqr_equivalence.__doc__.split("\n")[0])
    p.add_argument("--out", default="out/lqr-equivalence", help="folder for the figure (default %(default)s)")
    p.add_argument("--alpha", type=float, default=1e5, help="cost precision scale (default %(default)g)")
    p.add_argument("--sigma-u", type=float, default=100.0, help="input prior variance (default %(default)g)")
    p.add_argument("--sigma-eta", type=float, default=0.0, help="process noise variance (default %(default)g)")
    p.add_argument("--sigma-x0", type=float, default=0.0, help="initial state variance (default %(default)g)")
    p.add_argument("--horizon", type=int, default=60, help="number of steps (default %(default)s)")
    p.add_argument("--em-iters", type=int, default=1, help="number of E-steps (default %(default)s)")
    p.set_defaults(func=_run_lqr_equivalence)


#: One function per experiment; each adds its subparser (with ``set_defaults(func=...)``).
COMMANDS = [_add_lqr_equivalence]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with one subcommand per entry of :data:`COMMANDS`."""
    parser = argparse.ArgumentParser(prog="python -m i2c.experiments", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="experiment")
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv=None) -> int:
    """Run the experiment named on the command line."""
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
