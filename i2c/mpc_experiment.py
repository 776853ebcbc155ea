"""``python -m i2c.experiments mpc``: closed-loop I2C-MPC against the open-loop controller and iLQR-MPC.

For one task, :func:`mpc_experiment` plans offline with I2C and iLQR (the task's settings), then runs
``episodes`` noisy closed-loop episodes of

* the **open-loop** time-varying controller: the offline I2C plan's ``u = K_t x + k_t`` in closed loop
  without replanning (the paper's evaluation, :meth:`i2c.envs.Env.rollout`);
* **I2C-MPC** (:class:`i2c.mpc.I2CPlanner`) and **iLQR-MPC** (:class:`i2c.mpc.ILQRPlanner`), replanning
  every ``replan_every`` steps from the simulated state,

all under the same process noise (one seed). It writes ``mpc_<task>.md`` and ``.csv`` (the table),
``mpc_<task>.png`` (the closed-loop trajectories) and ``mpc_<task>.gif`` (one I2C-MPC episode), and
returns the figures as a dict (the command prints it as its last line). The replan time is measured in
the loop (every replan of every episode); beside it, one E-step alone and one replan alone, best of
``repeats``, on the same warm start, so the share of the E-step can be read on a loaded machine.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from fgraph import cli
from fgraph.exceptions import ParameterError

from i2c.checks import integer_option
from i2c.mpc import APPLY, I2CPlanner, ILQRPlanner, closed_loop
from i2c.table2 import check_names, swung_up

__all__ = ["MPC_COLUMNS", "MPC_TASKS", "MPCRecord", "add_mpc_command", "check_mpc_job", "control_steps", "mpc_experiment",
           "mpc_job"]

#: The tasks of the MPC evaluation.
MPC_TASKS = ("pendulum", "cartpole")

#: Columns of ``mpc_<task>.csv``.
MPC_COLUMNS = ("controller", "episodes", "cost_mean", "cost_std", "cost_median", "swing_up", "plan_ms_median",
               "plan_ms_p90", "replans_per_episode")

#: The control period of the default replanning rate (50 Hz).
CONTROL_PERIOD = 0.02


def control_steps(env, period: float = CONTROL_PERIOD) -> int:
    """Simulator steps per control period: ``max(1, round(period / env.dt))`` (pendulum 1, cartpole 10)."""
    return max(1, int(round(period / env.dt)))


def _best_ms(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return float(best * 1e3)


def _row(name, costs, xs, env, secs, replans) -> dict:
    secs = np.asarray(secs, float)
    return dict(controller=name, episodes=len(costs), cost_mean=float(np.mean(costs)), cost_std=float(np.std(costs)),
                cost_median=float(np.median(costs)), swing_up=float(np.mean(swung_up(env, xs))),
                plan_ms_median=float(np.median(secs) * 1e3) if secs.size else None,
                plan_ms_p90=float(np.percentile(secs, 90) * 1e3) if secs.size else None,
                replans_per_episode=int(replans))


def mpc_experiment(task: str = "pendulum", out="out/mpc", *, episodes: int = 100, iterations: int = 1,
                   ilqr_iterations: int | None = None, seed: int = 0, variant: str = "paper",
                   apply: str = "feedback", replan_every: int | None = None, horizon: int | None = None,
                   offline_iterations: int | None = None, repeats: int = 5, gif: bool = True,
                   progress: bool = True) -> dict:
    """Closed-loop cost of I2C-MPC, the open-loop I2C controller and iLQR-MPC on one task (module docstring).

    Parameters
    ----------
    task : {"pendulum", "cartpole"}
    out : str or Path
        Output folder.
    episodes : int
        Noisy closed-loop episodes per controller (one noise seed for all).
    iterations : int
        EM iterations per I2C replan.
    ilqr_iterations : int, optional
        iLQR iterations per replan (default ``iterations``).
    seed : int
        Seed of the offline plans and of the process noise.
    variant : {"paper", "corrected"}
    apply : {"feedback", "mean"}
        What the MPC loops apply (:mod:`i2c.mpc`).
    replan_every : int, optional
        Simulator steps between replans (default :func:`control_steps`: 50 Hz).
    horizon : int, optional
        Planning horizon of the MPC (default the task's; the open-loop controller always plans the task's).
    offline_iterations : int, optional
        Iterations of the offline I2C and iLQR plans (default the task's, as in Table 2).
    repeats : int
        Repeats of the side-by-side timing of one E-step and one replan (best of).
    gif : bool
        Write the GIF of one I2C-MPC episode.
    progress : bool
        Progress on stderr.

    Returns
    -------
    dict
        ``mpc_closed_loop_cost``, ``open_loop_cost``, ``ilqr_mpc_cost`` (mean closed-loop costs),
        ``plan_ms_per_step`` (median I2C replan time in the loop), the timing side by side, the table's
        rows and the files written.
    """
    from i2c import envs
    from i2c.inference import estep_chain
    from i2c.nonlinear import linearised_models, planning_noise

    (task,) = check_names(task, MPC_TASKS, "task")
    if apply not in APPLY:
        raise ParameterError(f"mpc: apply must be one of {APPLY}, got {apply!r}")
    episodes = integer_option(episodes, "mpc: episodes")
    repeats = integer_option(repeats, "mpc: repeats")
    env = envs.make(task, variant=variant)
    penv = env if horizon is None else env.replace(horizon=integer_option(horizon, "mpc: horizon"))
    every = control_steps(env) if replan_every is None else integer_option(replan_every, "mpc: replan_every")
    ilqr_iterations = iterations if ilqr_iterations is None else ilqr_iterations
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    say = (lambda m: print(f"[mpc] {m}", file=sys.stderr, flush=True)) if progress else (lambda m: None)
    wall = time.perf_counter()

    say(f"{task}: offline I2C plan (horizon {penv.horizon}) ...")
    i2c = I2CPlanner(penv, iterations=iterations, offline_iterations=offline_iterations, seed=seed)
    plan0 = i2c.plan(progress=progress)
    full = plan0 if penv is env else I2CPlanner(env, offline_iterations=offline_iterations, seed=seed).plan(
        progress=progress)
    ol = env.rollout(full.K, full.k, trials=episodes, seed=seed)
    say(f"{task}: open-loop controller {np.mean(ol.costs):.6g}; I2C-MPC, {episodes} episodes, replanning every "
        f"{every} step(s) with {iterations} EM iteration(s) ...")
    mpc = closed_loop(env, i2c, episodes=episodes, seed=seed, apply=apply, replan_every=every, first_plan=plan0,
                      progress=progress)
    say(f"{task}: offline iLQR plan ...")
    il = ILQRPlanner(penv, iterations=ilqr_iterations, offline_iterations=offline_iterations, seed=seed)
    iplan0 = il.plan(progress=progress)
    say(f"{task}: iLQR-MPC, {episodes} episodes ...")
    impc = closed_loop(env, il, episodes=episodes, seed=seed, apply=apply, replan_every=every, first_plan=iplan0,
                       progress=progress)
    iol = env.rollout(iplan0.K, iplan0.k, trials=episodes, seed=seed) if penv is env else None

    # one E-step and one replan alone, side by side, on the warm start of the first replan of episode 0
    x1 = mpc.xs[0, every]
    warm = plan0.shifted(every, x1)
    models = linearised_models(penv, warm.x_lin, warm.u_lin, planning_noise(penv), x_obs=warm.x_obs)
    estep_ms = _best_ms(lambda: estep_chain(*models, warm.priors, warm.alpha, method=i2c.method), repeats)
    replan_ms = _best_ms(lambda: i2c.replan(plan0, x1, every), repeats)

    R = mpc.plan_seconds.shape[1]
    rows = [_row("open-loop I2C controller", ol.costs, ol.xs, env, [], 0),
            _row(f"I2C-MPC ({iterations} EM it./replan)", mpc.costs, mpc.xs, env, mpc.plan_seconds, R),
            _row(f"iLQR-MPC ({ilqr_iterations} it./replan)", impc.costs, impc.xs, env, impc.plan_seconds, R)]
    if iol is not None:
        rows.insert(2, _row("open-loop iLQR controller", iol.costs, iol.xs, env, [], 0))
    stem = out / f"mpc_{task}"
    files = {"table": str(stem.with_suffix(".md")), "csv": str(stem.with_suffix(".csv"))}
    settings = dict(task=task, variant=variant, episodes=episodes, seed=seed, iterations=iterations,
                    ilqr_iterations=ilqr_iterations, replan_every=every, horizon=penv.horizon, apply=apply,
                    dt=env.dt, offline_iterations=i2c.offline_iterations)
    _write_table(stem, rows, settings, estep_ms, replan_ms)
    try:
        from i2c.mpc_views import closed_loop_figure, episode_gif

        files["figure"] = str(closed_loop_figure(stem.with_suffix(".png"), env, {
            "open-loop I2C controller": (ol.xs, ol.us), "I2C-MPC": (mpc.xs, mpc.us),
            "iLQR-MPC": (impc.xs, impc.us)}))
        if gif:
            files["gif"] = str(episode_gif(stem.with_suffix(".gif"), env, mpc.xs[0], mpc.us[0],
                                           title=f"{task}: I2C-MPC, episode 0"))
    except ImportError:  # matplotlib (and Pillow) are the optional plot extra
        pass
    return dict(settings, mpc_closed_loop_cost=mpc.mean_cost, open_loop_cost=float(np.mean(ol.costs)),
                ilqr_mpc_cost=impc.mean_cost,
                ilqr_open_loop_cost=None if iol is None else float(np.mean(iol.costs)),
                plan_ms_per_step=mpc.plan_ms_per_step if R else None,
                plan_ms_min=float(np.min(mpc.plan_seconds) * 1e3) if R else None,
                ilqr_plan_ms_per_step=impc.plan_ms_per_step if R else None, estep_ms_best=estep_ms, replan_ms_best=replan_ms,
                offline_predicted_cost=plan0.predicted_cost, wall_seconds=time.perf_counter() - wall,
                rows=rows, files=files)


def _write_table(stem: Path, rows, settings, estep_ms, replan_ms) -> None:
    with open(stem.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=MPC_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in MPC_COLUMNS})
    s = settings
    lines = [f"# Closed-loop MPC on the {s['task']} ({s['variant']} variant)", "",
             f"{s['episodes']} noisy episodes per controller, the same process noise (seed {s['seed']}) for all; "
             f"planning horizon {s['horizon']}, a replan every {s['replan_every']} step(s) "
             f"({s['replan_every'] * s['dt'] * 1e3:g} ms), applied: {s['apply']}.", "",
             "| controller | closed-loop cost, mean ± std | median | swing-up | replan ms, median (p90) |",
             "|---|---|---|---|---|"]
    for r in rows:
        ms = "—" if r["plan_ms_median"] is None else f"{r['plan_ms_median']:.1f} ({r['plan_ms_p90']:.1f})"
        lines.append(f"| {r['controller']} | {r['cost_mean']:.6g} ± {r['cost_std']:.3g} | {r['cost_median']:.6g} | "
                     f"{r['swing_up']:.0%} | {ms} |")
    lines += ["", f"Side by side, best of repeats on one warm start: one E-step {estep_ms:.1f} ms, one I2C replan "
                  f"(shift, linearise, E-step(s), M-step, controller) {replan_ms:.1f} ms."]
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")


def _run(args) -> int:
    r = mpc_experiment(args.task, args.out, episodes=args.episodes, iterations=args.iters,
                       ilqr_iterations=args.ilqr_iters, seed=args.seed, variant=args.variant, apply=args.apply,
                       replan_every=args.replan_every, horizon=args.horizon, offline_iterations=args.offline_iters,
                       gif=not args.no_gif)
    print(Path(r["files"]["table"]).read_text())
    for k in ("figure", "gif"):
        if k in r["files"]:
            print(f"{k}: {r['files'][k]}")
    print(json.dumps(r, allow_nan=False))
    return 0


def add_mpc_command(sub) -> None:
    """Add the ``mpc`` subcommand to the subparsers ``sub`` of ``python -m i2c.experiments``."""
    p = sub.add_parser("mpc", help="closed-loop I2C-MPC against the open-loop controller and iLQR-MPC, under noise",
                       description=mpc_experiment.__doc__.split("\n")[0])
    p.add_argument("--task", choices=MPC_TASKS, default="pendulum", help="task (default %(default)s)")
    p.add_argument("--episodes", type=cli.positive_int, default=100,
                   help="noisy closed-loop episodes per controller (default %(default)s)")
    p.add_argument("--iters", type=cli.positive_int, default=1, help="EM iterations per I2C replan (default %(default)s)")
    p.add_argument("--ilqr-iters", type=cli.positive_int, default=None,
                   help="iLQR iterations per replan (default: --iters)")
    p.add_argument("--seed", type=cli.nonnegative_int, default=0,
                   help="seed of the offline plans and of the noise (default %(default)s)")
    p.add_argument("--variant", choices=("paper", "corrected"), default="paper", help="model variant (default %(default)s)")
    p.add_argument("--apply", choices=APPLY, default="feedback",
                   help="feedback: the posterior's K x + k; mean: the planned inputs (default %(default)s)")
    p.add_argument("--replan-every", type=cli.positive_int, default=None,
                   help="simulator steps between replans (default: 50 Hz; pendulum 1, cartpole 10)")
    p.add_argument("--horizon", type=cli.positive_int, default=None, help="planning horizon (default: the task's)")
    p.add_argument("--offline-iters", type=cli.positive_int, default=None,
                   help="iterations of the offline I2C and iLQR plans (default: the task's)")
    p.add_argument("--no-gif", action="store_true", help="do not write the GIF")
    p.add_argument("--out", default="out/mpc", help="output folder (default %(default)s)")
    p.set_defaults(func=_run)


# --------------------------------------------------------------------------- the sweep's "mpc" job
_PLANNERS = {"i2c": I2CPlanner, "ilqr": ILQRPlanner}
_LOOP = ("apply", "replan_every")


@dataclasses.dataclass(frozen=True)
class MPCRecord:
    """What one MPC job (:func:`mpc_job`) found, over its noisy episodes.

    Attributes
    ----------
    closed_loop, closed_loop_std : float
        Mean and standard deviation of the receding-horizon controller's cost.
    open_loop : float
        Mean cost of the offline plan's controller under the same noise.
    rollouts_up : float
        The fraction of the receding-horizon episodes that swing up (:func:`i2c.table2.swung_up`).
    plan_ms : float
        Median replan time (a measurement: see :attr:`timings`).
    """

    closed_loop: float
    closed_loop_std: float
    open_loop: float
    rollouts_up: float
    plan_ms: float

    #: The fields that measure time, not functions of the job's parameters.
    timings = ("plan_ms",)


def check_mpc_job(task: str, algorithm: str, settings: dict, options: dict) -> None:
    """Refuse an MPC job that cannot run (:class:`~fgraph.exceptions.ParameterError`)."""
    check_names(task, MPC_TASKS, "task")
    check_names(algorithm, tuple(_PLANNERS), "MPC planner")
    fields = [f.name for f in dataclasses.fields(_PLANNERS[algorithm]) if f.init and f.name not in ("env", "seed")]
    bad = [k for k in settings if k not in fields and k not in _LOOP]
    if bad:
        raise ParameterError(f"mpc job: {algorithm} takes no setting(s) {bad}; its settings: {fields + list(_LOOP)}")
    integer_option(options.get("trials", 10), "mpc job: trials (episodes)")
    if options.get("iterations") is not None:
        integer_option(options["iterations"], "mpc job: iterations (per replan)")


def mpc_job(task: str, algorithm: str, seed: int, settings: dict, *, trials: int = 10, iterations=None,
            variant: str = "paper") -> MPCRecord:
    """Receding-horizon control of one task by one planner over ``trials`` noisy episodes (the sweep's
    ``"mpc"`` job), with the offline plan's controller under the same noise beside it.

    Parameters
    ----------
    task : str
        Among :data:`MPC_TASKS`.
    algorithm : {"i2c", "ilqr"}
        The planner (:class:`~i2c.mpc.I2CPlanner`, :class:`~i2c.mpc.ILQRPlanner`).
    seed : int
        Seed of the planner and of the episodes' noise.
    settings : dict
        The planner's fields, and ``apply`` / ``replan_every`` of :func:`~i2c.mpc.closed_loop`.
    trials : int
        Episodes.
    iterations : int, optional
        Iterations per replan (default: the planner's).
    variant : {"paper", "corrected"}

    Returns
    -------
    MPCRecord
    """
    from i2c.envs import make

    check_mpc_job(task, algorithm, settings, {"trials": trials, "iterations": iterations})
    env = make(task, variant=variant)
    loop = {k: settings[k] for k in _LOOP if k in settings}
    kw = {k: v for k, v in settings.items() if k not in _LOOP}
    if iterations is not None:
        kw["iterations"] = iterations
    planner = _PLANNERS[algorithm](env, seed=seed, **kw)
    first = planner.plan()
    run = closed_loop(env, planner, episodes=trials, seed=seed, first_plan=first, **loop)
    offline = env.rollout(first.K, first.k, trials=trials, seed=seed, noise=True)
    replans = np.asarray(run.plan_seconds, float)
    return MPCRecord(closed_loop=float(np.mean(run.costs)), closed_loop_std=float(np.std(run.costs)),
                     open_loop=float(np.mean(offline.costs)), rollouts_up=float(np.mean(swung_up(env, run.xs))),
                     plan_ms=float(1e3 * np.median(replans)) if replans.size else 0.0)
