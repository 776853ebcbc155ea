"""Experiments of Watson et al. (2019), reproduced from the command line.

::

    python -m i2c.experiments lqr-equivalence [--out DIR]    # Figure 3: I2C generalises finite-horizon LQR
    python -m i2c.experiments table2 [--tasks ...] [--algorithms i2c,ilqr,gps] [--trials 100] [--out DIR]
                                                             # Table 2, Figures 4, 5, 7, 8: the swing-ups
    python -m i2c.experiments mpc --task pendulum|cartpole [--episodes 100] [--iters 1] [--out DIR]
                                                             # closed-loop I2C-MPC vs open loop and iLQR-MPC
    python -m i2c.experiments sweep --tasks ... --algorithms ... --seeds N [--set key=v1,v2 ...]
                              [--workers N | --scheduler ADDRESS | --serial] [--out DIR]
                                                             # a grid of jobs on Dask (i2c.sweep)

Each experiment prints a readable report and, as its LAST stdout line, one JSON object with its figures;
figures are saved under ``--out``. Subcommands are registered in :data:`COMMANDS` (one function per
experiment that adds its argparse subparser).
"""

from __future__ import annotations

import ast
import json
import os
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np

from fgraph import cli
from fgraph.exceptions import ParameterError
from i2c.checks import integer_option
from i2c.graph import I2CPriors, LinearGaussianDynamics
from i2c.equivalence import (FILTERED_VS_POSTERIOR, EquivalenceWarning, check_conditions, figure_gap_sweep,
                             gap_sweep)
from i2c.inference import solve_i2c
from i2c.lqr import CostObservation, LQRProblem, solve_lqr
from i2c.mpc_experiment import add_mpc_command
from i2c.sweep import JOB_KINDS, grid, run_sweep, settings_product
from i2c.table2 import ALGORITHMS, PLANNERS, TASKS, check_names, optimise, table2_seeds

__all__ = ["COMMANDS", "TABLE2_COLUMNS", "appendix_c1_problem", "build_parser", "lqr_equivalence", "main",
           "table2", "parse_setting"]


def appendix_c1_problem(horizon: int = 60) -> LQRProblem:
    """The linear problem of Watson et al. 2019, Appendix C.1 (eqs. 99-100), from ``x0 = [5, 5]``.

    ``A = [[1.1, 0], [0.1, 1.1]]``, ``B = [0.1, 0]'``, ``a = [-1, -2]`` (``a = x_g - A x_g``: the goal is an
    equilibrium with zero input), ``Q = diag(10, 10)``, ``R = 1``, ``x_g = [10, 10]``, ``u_g = 0``,
    terminal weight ``Q``.
    """
    return LQRProblem(A=[[1.1, 0.0], [0.1, 1.1]], B=[[0.1], [0.0]], a=[-1.0, -2.0], Q=np.diag([10.0, 10.0]),
                      R=[[1.0]], x0=[5.0, 5.0], horizon=horizon, x_goal=[10.0, 10.0], u_goal=[0.0])


def _figure_lqr_equivalence(path: Path, lqr, step, K_i2c, k_i2c, notes=()) -> None:
    """Figure 3's two panels; ``notes`` (the warnings of :func:`i2c.equivalence.check_conditions`) head it."""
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
    if notes:  # the figure says itself that this setting is not the equivalence
        fig.suptitle("\n".join(textwrap.fill("Not LQR: " + w, 140) for w in notes), color="C3", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def lqr_equivalence(out="out/lqr-equivalence", *, alpha: float = 1e5, sigma_u: float = 100.0,
                    sigma_eta: float = 0.0, sigma_x0: float = 0.0, horizon: int = 60, em_iters: int = 1,
                    figure: bool = True) -> dict:
    """Figure 3 of Watson et al. (2019): I2C on the Appendix C.1 problem against the dynamic-programming LQR solution.

    I2C runs ``em_iters`` E-steps (default one forward-backward pass, as in the authors' comparison script)
    with input priors ``N(0, sigma_u)``, cost precision ``alpha Theta``, process noise ``sigma_eta I`` and
    ``x0 ~ N(x0, sigma_x0 I)``; zero means exact (the engine passes point masses).

    Returns
    -------
    dict
        ``max_abs_diff_K``, ``max_abs_diff_k``, ``max_abs_diff_x`` (I2C posterior means against the LQR
        trajectory), ``K0``, ``k0`` (I2C's first gains), ``cost_i2c``, ``cost_lqr`` (closed-loop cost of each
        controller from ``x0``, terminal step included), ``warnings`` (where process noise or EM move I2C
        away from LQR, :mod:`i2c.equivalence`), and the settings and figure paths (the comparison, and the
        gap swept over ``alpha`` and ``Sigma_u``).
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
        "alpha_start": float(alpha),
        "sigma_u": float(sigma_u),
        "horizon": int(horizon),
        "em_iters": int(res.n_iter),
    }
    result["warnings"] = check_conditions(sigma_eta, res.n_iter, result["max_abs_diff_K"])
    if figure:
        path = Path(out) / "lqr_equivalence.png"
        _figure_lqr_equivalence(path, lqr, res.estep, res.K, res.k, result["warnings"])
        result["figure"] = str(path)
        result["sweep_figure"] = str(figure_gap_sweep(gap_sweep(prob), Path(out) / "lqr_equivalence_sweep.png"))
    return result


def _print_lqr_equivalence(r: dict) -> None:
    print("Watson et al. (2019), Figure 3 / Appendix C.1: I2C against finite-horizon LQR (dynamic programming)")
    start = r.get("alpha_start", r["alpha"])
    alpha = f"alpha {start:.3g}" + (f" (EM's last estimate {r['alpha']:.3g})" if r["alpha"] != start else "")
    print(f"  horizon {r['horizon']}, {alpha}, Sigma_u {r['sigma_u']:.3g}, {r['em_iters']} E-step(s)")
    print(f"  max |K_i2c - K_lqr|       {r['max_abs_diff_K']:.3e}")
    print(f"  max |k_i2c - k_lqr|       {r['max_abs_diff_k']:.3e}")
    print(f"  max |x_posterior - x_lqr| {r['max_abs_diff_x']:.3e}")
    print(f"  K0 (I2C) {np.array2string(np.array(r['K0']), precision=6)}   k0 (I2C) "
          f"{np.array2string(np.array(r['k0']), precision=6)}")
    print(f"  closed-loop cost from x0: I2C {r['cost_i2c']:.6f}, LQR {r['cost_lqr']:.6f} "
          f"(ratio {r['cost_i2c'] / r['cost_lqr']:.9f})")
    print("  Without process noise and after one E-step, I2C is the LQR controller of the input weight")
    print("  R + (alpha Sigma_u)^-1: the gap vanishes as alpha or Sigma_u grows (the sweep figure).")
    print(textwrap.fill(FILTERED_VS_POSTERIOR, 98, initial_indent="  ", subsequent_indent="  "))
    for w in r.get("warnings", ()):
        print(textwrap.fill(f"warning: {w}", 98, initial_indent="  ", subsequent_indent="    "))
    if "figure" in r:
        print(f"  figures: {r['figure']}")
        print(f"           {r['sweep_figure']} (the gap against alpha and Sigma_u)")


def _run_lqr_equivalence(args) -> int:
    with warnings.catch_warnings():  # the report prints them, one line each
        warnings.simplefilter("ignore", EquivalenceWarning)
        r = lqr_equivalence(args.out, alpha=args.alpha, sigma_u=args.sigma_u, sigma_eta=args.sigma_eta,
                            sigma_x0=args.sigma_x0, horizon=args.horizon, em_iters=args.em_iters)
    _print_lqr_equivalence(r)
    print(json.dumps(r))
    return 0


def _add_lqr_equivalence(sub) -> None:
    p = sub.add_parser("lqr-equivalence", help="Watson et al. 2019, Figure 3: I2C generalises finite-horizon LQR",
                       description=lqr_equivalence.__doc__.split("\n")[0])
    p.add_argument("--out", default="out/lqr-equivalence", help="folder for the figure (default %(default)s)")
    p.add_argument("--alpha", type=cli.positive_float, default=1e5, help="cost precision scale (default %(default)g)")
    p.add_argument("--sigma-u", type=cli.positive_float, default=100.0,
                   help="input prior variance (default %(default)g)")
    p.add_argument("--sigma-eta", type=cli.nonnegative_float, default=0.0,
                   help="process noise variance (default %(default)g)")
    p.add_argument("--sigma-x0", type=cli.nonnegative_float, default=0.0,
                   help="initial state variance (default %(default)g)")
    p.add_argument("--horizon", type=cli.positive_int, default=60, help="number of steps (default %(default)s)")
    p.add_argument("--em-iters", type=cli.positive_int, default=1, help="number of E-steps (default %(default)s)")
    p.set_defaults(func=_run_lqr_equivalence)


# --------------------------------------------------------------------------- Table 2
#: Columns of ``table2.csv`` (and keys of the JSON rows).
TABLE2_COLUMNS = ("task", "algorithm", "restarts", "predicted_cost", "evaluated_mean", "evaluated_std", "ratio",
                  "seconds_per_iteration")
PAPER_TABLE2 = {  # Watson et al. 2019, Table 2: predicted cost, evaluated mean (100 trials)
    ("pendulum", "i2c"): (1.35e4, 1.37e4), ("pendulum", "ilqr"): (1.66e4, 1.11e5), ("pendulum", "gps"): (2.00e4, 7.01e4),
    ("cartpole", "i2c"): (1.73e5, 1.74e5), ("cartpole", "ilqr"): (1.14e5, 1.76e7), ("cartpole", "gps"): (1.65e5, 2.94e6),
    ("double_cartpole", "i2c"): (3.12e5, 3.21e5), ("double_cartpole", "ilqr"): (2.37e5, 1.75e8),
    ("double_cartpole", "gps"): (3.76e5, 2.08e7),
}
# The printed Table 2 repeats the cartpole's evaluated iLQR and GPS costs (1.76e7, 2.94e6) in the double
# cartpole's row, a misprint: the authors' stored evaluation data give 1.75e8 and 2.08e7, used above.


def _figure_costs(path: Path, task: str, runs: dict) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4), layout="constrained")
    ax = fig.subplots()
    for name, run in runs.items():
        ax.plot(np.arange(len(run["costs"])), run["costs"], label=_label(name))
    ax.set_xlabel("Iterations")
    ax.set_ylabel("Cost")
    ax.set_title(f"{task}: predicted cost over iterations (Watson et al. 2019, Figure 4)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.savefig(path, dpi=110)


def _figure_trajectories(path: Path, env, runs: dict) -> None:
    from matplotlib.figure import Figure

    names = _statecheck_names(env)
    rows = env.dim_x + env.dim_u
    fig = Figure(figsize=(9, 1.6 * rows + 0.6), layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True)
    for name, run in runs.items():
        label = _label(name)
        for i in range(env.dim_x):
            axes[i].plot(run["xs"][:, i], label=label)
            axes[i].set_ylabel(names[i])
        for j in range(env.dim_u):
            axes[env.dim_x + j].plot(run["us"][:, j], label=label)
            axes[env.dim_x + j].set_ylabel("u")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=len(runs), fontsize=8)
    axes[-1].set_xlabel("Timesteps")
    axes[0].set_title(f"{env.name}: planned state-action trajectories at the last iteration (Watson et al. 2019, Figures 5, 7, 8)")
    fig.savefig(path, dpi=110)


def _label(name: str) -> str:
    """``i2c`` -> ``I2C``, ``i2c-cubature`` -> ``I2C (cubature)``, ``ilqr`` -> ``ILQR``."""
    if name.startswith("i2c-"):
        return f"I2C ({name.removeprefix('i2c-')})"
    return "I2C" if name == "i2c" else name.upper()


def _statecheck_names(env) -> list:
    return {"pendulum": ["θ", "θ̇"], "cartpole": ["x", "θ", "ẋ", "θ̇"],
            "double_cartpole": ["x", "θ₁", "θ₂", "ẋ", "θ̇₁", "θ̇₂"]}.get(env.name, [f"x{i}" for i in range(env.dim_x)])


def table2(out="out/table2", *, tasks=TASKS, algorithms=ALGORITHMS, trials: int = 100, iterations=None,
           variant: str = "paper", seed: int = 0, init_noise: float = 1e-2, progress: bool = True,
           about: str | None = None, u_init: float | None = None, restarts: int = 1) -> list:
    """Table 2 of Watson et al. (2019): optimise each algorithm on each swing-up, evaluate its deterministic controller.

    Every controller ``u_t = K_t x_t + k_t`` runs ``trials`` seeded times on the stochastic simulator
    (:meth:`i2c.envs.Env.rollout`); the row reports the predicted cost (I2C: the posterior mean trajectory's
    cost; iLQR, GPS: their plan's), the evaluated mean and standard deviation, their ratio, and the seconds
    per iteration. Figures: cost curves per task (Watson et al. 2019, Figure 4) and planned trajectories (Figures 5, 7, 8).

    Parameters
    ----------
    out : str or Path
        Folder for ``table2.csv``, ``table2.md`` and the figures.
    tasks, algorithms : sequence of str
    trials : int
    iterations : int, optional
        Iterations of every algorithm (default: the paper's per task and algorithm).
    variant : {"paper", "corrected"}
    seed : int
    init_noise : float
        I2C's initial input prior mean ``init_noise * N(0, 1)`` (the authors' later code; 0 is the exactly
        symmetric start, which only round-off breaks).
    progress : bool
    about : {"filtered", "posterior", "rollout"}, optional
        Where I2C linearises (default: each task's, :attr:`i2c.envs.I2CSettings.about`).
    u_init : float, optional
        A constant initial input prior mean of I2C, added to the seeded one (with ``init_noise=0``: the
        symmetric start broken deterministically, :func:`i2c.nonlinear.i2c_solve`).
    restarts : int
        Starts of every I2C plan, the cheapest kept (:func:`i2c.nonlinear.i2c_solve`); default 1. Recorded
        in the rows and the table's caption.

    Returns
    -------
    list of dict
        One row per (task, algorithm) with the keys of :data:`TABLE2_COLUMNS`.
    """
    from i2c import envs

    tasks, algorithms = check_names(tasks, TASKS, "task"), check_names(algorithms, PLANNERS, "algorithm")
    restarts = integer_option(restarts, "table2: restarts")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for task in tasks:
        env = envs.make(task, variant=variant)
        runs = {}
        for alg in algorithms:
            if progress:
                print(f"[table2] {task}: optimising with {alg} ...", file=sys.stderr, flush=True)
            extra = {"u_init": u_init} if u_init is not None and alg.startswith("i2c") else {}
            if restarts > 1 and alg.startswith("i2c"):
                extra["restarts"] = restarts
            run = optimise(env, alg, iterations, seed, init_noise, progress, about, **extra)
            ro = env.rollout(run["K"], run["k"], trials=trials, seed=seed, noise=True)
            mean, std = float(np.mean(ro.costs)), float(np.std(ro.costs))
            rows.append(dict(task=task, algorithm=alg, restarts=extra.get("restarts", 1),
                             predicted_cost=run["predicted"], evaluated_mean=mean,
                             evaluated_std=std, ratio=mean / run["predicted"],
                             seconds_per_iteration=run["seconds"]))
            runs[alg] = run
            if progress:
                print(f"[table2] {task}/{alg}: predicted {run['predicted']:.4g}, evaluated {mean:.4g} ± {std:.3g}",
                      file=sys.stderr, flush=True)
        try:
            _figure_costs(out / f"costs_{task}.png", task, runs)
            _figure_trajectories(out / f"trajectories_{task}.png", env, runs)
        except ImportError:  # matplotlib is an optional extra
            pass
    _write_table2(out, rows, variant, restarts)
    return rows


def _write_table2(out: Path, rows: list, variant: str, restarts: int = 1) -> None:
    import csv

    with open(out / "table2.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=TABLE2_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in TABLE2_COLUMNS})
    starts = "" if restarts == 1 else f", I2C the cheapest of {restarts} starts"
    lines = [f"# Table 2 ({variant} variant{starts})", "",
             "| task | algorithm | predicted cost | evaluated cost (mean ± std) | ratio | s/iteration | paper predicted | paper evaluated |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p = PAPER_TABLE2.get((r["task"], r["algorithm"]), (float("nan"), float("nan")))
        lines.append(f"| {r['task']} | {r['algorithm']} | {r['predicted_cost']:.4g} | {r['evaluated_mean']:.4g} ± "
                     f"{r['evaluated_std']:.3g} | {r['ratio']:.4g} | {r['seconds_per_iteration']:.3g} | {p[0]:.3g} | "
                     f"{p[1]:.3g} |")
    (out / "table2.md").write_text("\n".join(lines) + "\n")


def _print_table2(rows: list) -> None:
    print(f"{'task':<16} {'algorithm':<9} {'predicted':>12} {'evaluated':>12} {'± std':>10} {'ratio':>8} {'s/it':>8}")
    for r in rows:
        print(f"{r['task']:<16} {r['algorithm']:<9} {r['predicted_cost']:>12.5g} {r['evaluated_mean']:>12.5g} "
              f"{r['evaluated_std']:>10.3g} {r['ratio']:>8.4f} {r['seconds_per_iteration']:>8.3f}")


def _run_table2(args) -> int:
    if args.seeds > 1:
        res = table2_seeds(args.out, tasks=args.tasks, algorithms=args.algorithms, seeds=args.seeds,
                           first_seed=args.seed, trials=args.trials, iterations=args.iterations,
                           variant=args.variant, init_noise=args.init_noise, about=args.about,
                           u_init=args.u_init, restarts=args.restarts, workers=args.workers,
                           scheduler=args.scheduler)
        print((Path(args.out) / "table2_seeds.md").read_text())
        print(json.dumps(res["rows"]))
        return 0
    if args.workers is not None or args.scheduler is not None:
        raise ParameterError("table2: --workers and --scheduler run the seeds of --seeds N > 1 on Dask; "
                             "the single-seed table runs here")
    rows = table2(args.out, tasks=args.tasks, algorithms=args.algorithms,
                  trials=args.trials, iterations=args.iterations, variant=args.variant, seed=args.seed,
                  init_noise=args.init_noise, about=args.about, u_init=args.u_init, restarts=args.restarts)
    _print_table2(rows)
    print(json.dumps(rows))
    return 0


def _add_table2(sub) -> None:
    p = sub.add_parser("table2", help="Watson et al. 2019, Table 2: I2C, iLQR and GPS on the swing-ups, evaluated under noise",
                       description=table2.__doc__.split("\n")[0])
    p.add_argument("--tasks", type=cli.names_among(TASKS, "task"), default=",".join(TASKS),
                   help="comma-separated tasks (default %(default)s)")
    p.add_argument("--algorithms", type=cli.names_among(PLANNERS, "algorithm"), default=",".join(ALGORITHMS),
                   help="comma-separated algorithms (default %(default)s; I2C with another inference method: "
                        + ", ".join(PLANNERS[len(ALGORITHMS):]) + ")")
    p.add_argument("--trials", type=cli.positive_int, default=100,
                   help="evaluation rollouts per controller (default %(default)s)")
    p.add_argument("--iterations", type=cli.positive_int, default=None,
                   help="iterations of every algorithm (default: the paper's)")
    p.add_argument("--variant", choices=("paper", "corrected"), default="paper", help="model variant (default %(default)s)")
    p.add_argument("--seed", type=cli.nonnegative_int, default=0,
                   help="seed of initialisations and evaluation; with --seeds the first one (default %(default)s)")
    p.add_argument("--seeds", type=cli.positive_int, default=5,
                   help="planning seeds: medians, spreads and swing-up success rates over them (default "
                        "%(default)s; 1: the single-seed table with the paper's values beside it)")
    p.add_argument("--init-noise", type=cli.nonnegative_float, default=1e-2,
                   help="I2C initial input prior mean scale (default %(default)g; 0: the symmetric start)")
    p.add_argument("--u-init", type=float, default=None,
                   help="a constant added to I2C's initial input prior mean (with --init-noise 0: the symmetric "
                        "start broken deterministically; its sign picks one of two mirrored plans)")
    p.add_argument("--about", choices=("filtered", "posterior", "rollout"), default=None,
                   help="where I2C linearises (default: each task's; pendulum filtered, cartpole rollout, double "
                        "cartpole posterior)")
    p.add_argument("--restarts", type=cli.positive_int, default=1,
                   help="starts of every I2C plan, from the seeds s, [s, 1], ..., [s, K - 1]; the plan of least "
                        "predicted cost is kept, at K times the time (default %(default)s; iLQR and GPS plan once)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=cli.positive_int, default=None,
                       help="with --seeds: run the jobs on a local Dask cluster of N processes (default: serially)")
    where.add_argument("--scheduler", default=None,
                       help="with --seeds: run the jobs on the Dask scheduler at this address (tcp://host:8786)")
    p.add_argument("--out", default="out/table2", help="output folder (default %(default)s)")
    p.set_defaults(func=_run_table2)


# --------------------------------------------------------------------------- sweeps
def parse_setting(text: str) -> tuple:
    """``key=v1,v2,...`` (a ``--set`` option) as ``(key, [v1, v2, ...])``; each value a Python literal
    (number, ``True``, ``None``, a quoted string) or else the text itself."""
    key, eq, values = text.partition("=")
    key = key.strip()
    if not eq or not key.isidentifier() or not values.strip():
        raise ParameterError(f"--set: expected key=value or key=v1,v2,... with a keyword-argument name as key, "
                             f"got {text!r}")

    def literal(v: str):
        try:
            return ast.literal_eval(v)
        except (ValueError, SyntaxError):
            return v

    return key, [literal(v.strip()) for v in values.split(",")]


def _run_sweep(args) -> int:
    axes = {}
    for text in args.set or ():
        key, values = parse_setting(text)
        if key in axes:
            raise ParameterError(f"--set: {key!r} given twice; give its values once, comma-separated")
        axes[key] = values
    options = {k: getattr(args, k) for k in ("trials", "iterations", "variant") if getattr(args, k) is not None}
    jobs = grid(args.tasks, args.algorithms, args.seeds, settings_product(axes), kind=args.kind,
                      first_seed=args.first_seed, **options)
    workers = args.workers
    if not args.serial and args.scheduler is None and workers is None:
        workers = max(1, min(os.cpu_count() or 1, len(jobs)))
    result = run_sweep(jobs, workers=workers, scheduler=args.scheduler)
    paths = result.write(args.out)
    print(paths["md"].read_text())
    print(json.dumps({"jobs": len(jobs), "where": result.where, "wall_seconds": result.wall_seconds,
                      "csv": str(paths["csv"]), "md": str(paths["md"]), "rows": result.rows()}))
    return 0


def _add_sweep(sub) -> None:
    p = sub.add_parser("sweep", help="a grid of independent jobs (tasks x algorithms x settings x seeds), on Dask",
                       description="A grid of independent jobs, tasks x algorithms x settings x seeds, run on a "
                                   "local Dask cluster (default), an existing one (--scheduler) or serially; "
                                   "writes sweep.md and sweep.csv (one row per job).")
    p.add_argument("--kind", choices=sorted(JOB_KINDS), default="plan",
                   help="what each job computes (default %(default)s: plan, then evaluate under noise)")
    p.add_argument("--tasks", type=lambda t: tuple(s.strip() for s in t.split(",")), default=",".join(TASKS),
                   help="comma-separated tasks (default %(default)s)")
    p.add_argument("--algorithms", type=lambda t: tuple(s.strip() for s in t.split(",")), default="i2c",
                   help="comma-separated algorithms (default %(default)s)")
    p.add_argument("--seeds", type=cli.positive_int, default=3, help="number of seeds (default %(default)s)")
    p.add_argument("--first-seed", type=cli.nonnegative_int, default=0, help="the first seed (default %(default)s)")
    p.add_argument("--set", action="append", metavar="KEY=V1[,V2...]",
                   help="a planner keyword and its values, one grid axis (repeatable; e.g. --set "
                        "inference=linearization,cubature --set about=posterior)")
    p.add_argument("--trials", type=cli.positive_int, default=None,
                   help="noisy evaluation rollouts per job (default: the job kind's, 30 for plan)")
    p.add_argument("--iterations", type=cli.positive_int, default=None,
                   help="planner iterations (default: the paper's)")
    p.add_argument("--variant", choices=("paper", "corrected"), default=None, help="model variant (default paper)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=cli.positive_int, default=None,
                       help="processes of the local Dask cluster (default: the cores, at most one per job)")
    where.add_argument("--scheduler", default=None,
                       help="address of a running Dask scheduler (tcp://host:8786) whose workers run the jobs")
    where.add_argument("--serial", action="store_true", help="run the jobs one after another in this process")
    p.add_argument("--out", default="out/sweep", help="output folder (default %(default)s)")
    p.set_defaults(func=_run_sweep)


#: One function per experiment; each adds its subparser (with ``set_defaults(func=...)``).
COMMANDS = [_add_lqr_equivalence, _add_table2, add_mpc_command, _add_sweep]


def build_parser() -> cli.Parser:
    """The argument parser with one subcommand per entry of :data:`COMMANDS`."""
    parser = cli.Parser(prog="python -m i2c.experiments", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="experiment")
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv=None) -> int:
    """Run the experiment named on the command line; bad input ends in ``error: ...`` and exit status 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    cli.check_out(parser, args.out)
    return cli.run(parser, args.func, args)


if __name__ == "__main__":
    sys.exit(main())
