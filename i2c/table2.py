"""Table 2 over planning seeds: medians, spreads and a computed swing-up success rate.

One seed is not a result: the planned cost of I2C (and of iLQR and GPS) depends on the planning seed, which
sets the random initial input. :func:`table2_seeds` plans each algorithm on each task from ``seeds``
seeds, evaluates every plan's controller with ``trials`` noisy rollouts and reports, per task and
algorithm, the median and interquartile range of the predicted and the evaluated cost over the seeds, the
median evaluated/predicted ratio and two success rates:

* **plans**: the fraction of seeds whose planned trajectory swings up (:func:`swung_up`);
* **rollouts**: the fraction of all noisy rollouts (all seeds) that do.

A trajectory *swings up* when, over the last ``fraction`` of the horizon, every pole is within
``angle_tol`` radians of upright (angles wrapped to ``(-pi, pi]``) and the cart, where there is one, within
``cart_tol`` metres of its goal: the cart's position is part of the cost on both cartpoles.
"""

from __future__ import annotations

import csv
import inspect
import json
import numbers
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgraph.exceptions import ParameterError

from i2c.checks import integer_option

__all__ = ["TASKS", "ALGORITHMS", "I2C_VARIANTS", "PLANNERS", "POLES", "SwingUp", "swung_up", "optimise", "check_names", "table2_seeds",
           "SEED_COLUMNS", "PlanRecord", "plan_job", "check_plan_job"]

TASKS = ("pendulum", "cartpole", "double_cartpole")
ALGORITHMS = ("i2c", "ilqr", "gps")
#: I2C with another inference method than the paper's linearisation (:mod:`i2c.approximate`): ``i2c-<method>``.
I2C_VARIANTS = ("i2c-cubature", "i2c-gauss-hermite", "i2c-unscented", "i2c-posterior-linearization")
#: Every planner name Table 2 and the sweeps take.
PLANNERS = ALGORITHMS + I2C_VARIANTS

#: The pole angles and the cart position in each task's state (``None``: no cart).
POLES = {"pendulum": ((0,), None), "cartpole": ((1,), 0), "double_cartpole": ((1, 2), 0)}

#: Columns of ``table2_seeds.csv``.
SEED_COLUMNS = ("task", "algorithm", "seeds", "restarts", "predicted_median", "predicted_iqr", "evaluated_median",
                "evaluated_iqr", "ratio_median", "plan_success", "rollout_success", "seconds_per_iteration")


@dataclass(frozen=True)
class SwingUp:
    """The swing-up criterion (see the module docstring).

    Parameters
    ----------
    angle_tol : float
        Largest angle from upright, radians (default 0.3, about 17 degrees).
    cart_tol : float
        Largest distance of the cart from its goal, metres (default 0.5).
    fraction : float
        The final part of the horizon that must be upright (default 0.1).
    """

    angle_tol: float = 0.3
    cart_tol: float = 0.5
    fraction: float = 0.1

    def __post_init__(self):
        for name in ("angle_tol", "cart_tol", "fraction"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ParameterError(f"SwingUp: {name} must be positive, got {v!r}")
        if self.fraction > 1:
            raise ParameterError(f"SwingUp: fraction must be at most 1, got {self.fraction!r}")


def swung_up(env, xs, criterion: SwingUp = SwingUp()) -> np.ndarray:
    """Whether trajectories swing up and stay up (see the module docstring).

    Parameters
    ----------
    env : i2c.envs.Env
        One of the tasks of :data:`POLES`.
    xs : array_like, shape (..., H + 1, dx)
    criterion : SwingUp

    Returns
    -------
    ndarray of bool, shape (...)
    """
    if env.name not in POLES:
        raise ParameterError(f"swung_up: no swing-up criterion for task {env.name!r}; tasks: {sorted(POLES)}")
    poles, cart = POLES[env.name]
    xs = np.asarray(xs, float)
    n = xs.shape[-2]
    last = xs[..., n - max(1, int(np.ceil(criterion.fraction * n))):, :]
    goal = np.asarray(env.x_goal, float)
    d = last[..., list(poles)] - goal[list(poles)]
    wrapped = np.abs(np.angle(np.exp(1j * d)))
    ok = np.all(wrapped <= criterion.angle_tol, axis=(-2, -1))
    if cart is not None:
        ok &= np.all(np.abs(last[..., cart] - goal[cart]) <= criterion.cart_tol, axis=-1)
    return ok


def optimise(env, algorithm: str, iterations, seed: int, init_noise: float = 0.0, progress: bool = False,
             about: str | None = None, **settings) -> dict:
    """Run one algorithm on an environment: its controller ``K, k``, plan ``xs, us``, cost curve and seconds
    per iteration (a dict). ``init_noise`` and ``about`` are I2C's; ``settings`` are further keyword
    arguments of the planner (:func:`check_plan_job` checks them against its signature). ``"i2c-<method>"``
    is I2C with ``inference="<method>"``."""
    if algorithm.startswith("i2c"):
        from i2c.nonlinear import i2c_solve

        if algorithm != "i2c":
            settings = {"inference": algorithm.removeprefix("i2c-"), **settings}
        r = i2c_solve(env, **{"iterations": iterations, "seed": seed, "init_noise": init_noise, "progress": progress,
                              "patience": 10**9, "about": about, **settings})
        return dict(K=r.K, k=r.k, xs=np.array(r.x_mean), us=np.array(r.u_mean), costs=np.array(r.predicted_cost),
                    predicted=r.final_cost, seconds=r.seconds_per_iteration)
    from i2c.baselines import gps, ilqr

    r = (ilqr if algorithm == "ilqr" else gps)(env, iterations=iterations, seed=seed, progress=progress, **settings)
    return dict(K=r.K, k=r.k, xs=np.array(r.xs), us=np.array(r.us), costs=np.array(r.costs),
                predicted=float(r.predicted_cost), seconds=float(r.seconds_per_iteration))


def check_names(given, valid: tuple, what: str) -> tuple:
    """``given`` (a name or a sequence of names) as a tuple of names among ``valid``."""
    names = (given,) if isinstance(given, str) else tuple(given)
    bad = [n for n in names if n not in valid]
    if bad or not names:
        raise ParameterError(f"unknown {what}(s) {bad}; expected names among {list(valid)}" if bad
                             else f"no {what} given; expected names among {list(valid)}")
    return names


@dataclass(frozen=True)
class PlanRecord:
    """What one plan job (:func:`plan_job`) found.

    Attributes
    ----------
    predicted : float
        The planner's predicted cost (I2C: of the posterior mean trajectory).
    evaluated : float
        Mean cost of the controller over the noisy rollouts.
    evaluated_std : float
        Their standard deviation.
    plan_up : bool
        Whether the planned trajectory swings up (:func:`swung_up`).
    rollouts_up : float
        The fraction of the noisy rollouts that swing up.
    seconds : float
        Seconds per planner iteration (a measurement: see :attr:`timings`).
    """

    predicted: float
    evaluated: float
    evaluated_std: float
    plan_up: bool
    rollouts_up: float
    seconds: float

    #: The fields that measure time, not functions of the job's parameters.
    timings = ("seconds",)


def _planner(algorithm: str):
    if algorithm.startswith("i2c"):
        from i2c.nonlinear import i2c_solve

        return i2c_solve
    from i2c.baselines import gps, ilqr

    return ilqr if algorithm == "ilqr" else gps


def check_plan_job(task: str, algorithm: str, settings: dict, options: dict) -> None:
    """Refuse a plan job that cannot run: an unknown task or algorithm, a setting the planner does not take,
    bad trials, iterations, variant or criterion (:class:`~fgraph.exceptions.ParameterError`)."""
    check_names(task, TASKS, "task")
    check_names(algorithm, PLANNERS, "algorithm")
    params = inspect.signature(_planner(algorithm)).parameters
    accepted = [p for p in params if p not in ("env", "iterations", "seed", "progress", "callback")]
    bad = [k for k in settings if k not in accepted]
    if bad:
        raise ParameterError(f"plan job: {algorithm} takes no setting(s) {bad}; its settings: {accepted}")
    trials = options.get("trials", 30)
    if isinstance(trials, bool) or not isinstance(trials, numbers.Integral) or trials < 1:
        raise ParameterError(f"plan job: trials must be a positive integer, got {trials!r}")
    it = options.get("iterations")
    if it is not None and (isinstance(it, bool) or not isinstance(it, numbers.Integral) or it < 1):
        raise ParameterError(f"plan job: iterations must be a positive integer or None, got {it!r}")
    if options.get("variant", "paper") not in ("paper", "corrected"):
        raise ParameterError(f"plan job: variant must be 'paper' or 'corrected', got {options['variant']!r}")
    if not isinstance(options.get("criterion", SwingUp()), SwingUp):
        raise ParameterError(f"plan job: criterion must be a SwingUp, got {options['criterion']!r}")


def plan_job(task: str, algorithm: str, seed: int, settings: dict, *, trials: int = 30, variant: str = "paper",
             iterations: int | None = None, criterion: SwingUp = SwingUp()) -> PlanRecord:
    """One cell of Table 2 over seeds: plan, then evaluate the controller under noise (the sweep's ``"plan"`` job).

    Parameters
    ----------
    task, algorithm : str
        Among :data:`TASKS` and :data:`ALGORITHMS`.
    seed : int
        Seed of the planner's initialisation and of the ``trials`` noisy rollouts.
    settings : dict
        Keyword arguments of the planner (:func:`i2c.nonlinear.i2c_solve`, :func:`i2c.baselines.ilqr`,
        :func:`i2c.baselines.gps`), e.g. ``{"init_noise": 0.01, "about": "posterior"}``.
    trials : int
    variant : {"paper", "corrected"}
    iterations : int, optional
        The planner's iterations (default: the paper's).
    criterion : SwingUp

    Returns
    -------
    PlanRecord
    """
    from i2c import envs

    env = envs.make(task, variant=variant)
    run = optimise(env, algorithm, iterations, seed, **settings)
    ro = env.rollout(run["K"], run["k"], trials=trials, seed=seed, noise=True)
    return PlanRecord(predicted=float(run["predicted"]), evaluated=float(np.mean(ro.costs)),
                      evaluated_std=float(np.std(ro.costs)), plan_up=bool(swung_up(env, run["xs"], criterion)),
                      rollouts_up=float(np.mean(swung_up(env, ro.xs, criterion))), seconds=float(run["seconds"]))


def _iqr(v) -> float:
    q1, q3 = np.percentile(v, [25, 75])
    return float(q3 - q1)


def table2_seeds(out="out/table2", *, tasks=None, algorithms=None, seeds: int = 5, first_seed: int = 0,
                 trials: int = 30, iterations=None, variant: str = "paper", init_noise: float = 1e-2,
                 about: str | None = None, u_init: float | None = None, restarts: int = 1,
                 criterion: SwingUp = SwingUp(), progress: bool = True,
                 workers: int | None = None, scheduler: str | None = None) -> dict:
    """Table 2 over planning seeds (see the module docstring), one sweep job per (task, algorithm, seed).

    Parameters
    ----------
    out : str or Path
        Folder for ``table2_seeds.md``, ``.csv``, ``.json`` and ``costs_over_seeds.png``.
    tasks, algorithms : sequence of str, optional
        Default: all of :data:`TASKS` and :data:`ALGORITHMS`.
    seeds : int
        Planning seeds ``first_seed .. first_seed + seeds - 1``.
    first_seed : int
    trials : int
        Noisy rollouts per plan (seeded by the planning seed).
    iterations : int, optional
        Iterations of every algorithm (default: the paper's).
    variant : {"paper", "corrected"}
    init_noise : float
        I2C's initial input prior mean scale (0: the symmetric start).
    about : str, optional
        Where I2C linearises (default: each task's).
    u_init : float, optional
        A constant added to I2C's initial input prior mean (:func:`i2c.nonlinear.i2c_solve`).
    restarts : int
        Starts of every I2C plan (:func:`i2c.nonlinear.i2c_solve`: the cheapest of the seeds ``s, [s, 1],
        ..., [s, restarts - 1]`` is kept); default 1, one start. iLQR and GPS plan once. Recorded in the
        rows (I2C's; 1 for the others) and in the table's caption.
    criterion : SwingUp
    progress : bool
        A progress bar of finished jobs on stderr.
    workers, scheduler : optional
        Run the jobs on a local Dask cluster of ``workers`` processes or on the Dask scheduler at the
        address ``scheduler`` (:func:`i2c.sweep.run_sweep`; the ``dask`` extra); default serially. The
        numbers are the same either way.

    Returns
    -------
    dict
        ``{"rows": [...], "runs": [...]}``: one aggregated row per (task, algorithm) with the keys of
        :data:`SEED_COLUMNS`, and one run per (task, algorithm, seed).
    """
    from i2c.sweep import Job, run_sweep

    tasks = check_names(TASKS if tasks is None else tasks, TASKS, "task")
    algorithms = check_names(ALGORITHMS if algorithms is None else algorithms, PLANNERS, "algorithm")
    if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 1:
        raise ParameterError(f"seeds must be a positive integer, got {seeds!r}")
    restarts = integer_option(restarts, "table2: restarts")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    options = dict(trials=trials, variant=variant, iterations=iterations, criterion=criterion)
    i2c_settings = dict(init_noise=init_noise, about=about, **({} if u_init is None else {"u_init": float(u_init)}),
                        **({} if restarts == 1 else {"restarts": restarts}))
    jobs = [Job("plan", task, alg, s, settings=dict(i2c_settings) if alg.startswith("i2c") else {}, options=options)
            for task in tasks for alg in algorithms for s in range(first_seed, first_seed + seeds)]
    sweep = run_sweep(jobs, workers=workers, scheduler=scheduler, progress=progress)
    runs = [dict(task=j.task, algorithm=j.algorithm, seed=j.seed, predicted=r.predicted, evaluated=r.evaluated,
                 plan_up=r.plan_up, rollouts_up=r.rollouts_up, seconds=r.seconds)
            for j, r in zip(sweep.jobs, sweep.records)]
    rows = []
    for task in tasks:
        for alg in algorithms:
            mine = [r for r in runs if r["task"] == task and r["algorithm"] == alg]
            pred = np.array([r["predicted"] for r in mine])
            ev = np.array([r["evaluated"] for r in mine])
            rows.append(dict(task=task, algorithm=alg, seeds=seeds, restarts=restarts if alg.startswith("i2c") else 1,
                             predicted_median=float(np.median(pred)),
                             predicted_iqr=_iqr(pred), evaluated_median=float(np.median(ev)), evaluated_iqr=_iqr(ev),
                             ratio_median=float(np.median(ev / pred)),
                             plan_success=float(np.mean([r["plan_up"] for r in mine])),
                             rollout_success=float(np.mean([r["rollouts_up"] for r in mine])),
                             seconds_per_iteration=float(np.median([r["seconds"] for r in mine]))))
    _write(out, rows, runs, variant, criterion, init_noise, u_init, restarts)
    try:
        _figure(out / "costs_over_seeds.png", runs, tasks, algorithms)
    except ImportError:  # matplotlib is an optional extra
        pass
    return {"rows": rows, "runs": runs}


def _write(out: Path, rows, runs, variant, criterion, init_noise, u_init=None, restarts: int = 1) -> None:
    with open(out / "table2_seeds.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=SEED_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in SEED_COLUMNS})
    (out / "table2_seeds.json").write_text(json.dumps({"rows": rows, "runs": runs}, indent=1))
    seeds = rows[0]["seeds"] if rows else 0
    start = f"initial input scale {init_noise:g}" + ("" if u_init is None else f", constant initial input {u_init:g}")
    if restarts > 1:
        start += f", I2C the cheapest of {restarts} starts per seed"
    lines = [f"# Table 2 over {seeds} planning seeds ({variant} variant, {start})", "",
             f"Swing-up: every pole within {criterion.angle_tol:g} rad of upright and the cart within "
             f"{criterion.cart_tol:g} m of its goal over the last {criterion.fraction:.0%} of the horizon.", "",
             "| task | algorithm | predicted cost, median (IQR) | evaluated cost, median (IQR) | ratio | "
             "plans up | rollouts up | s/iteration |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['task']} | {r['algorithm']} | {r['predicted_median']:.4g} ({r['predicted_iqr']:.3g}) | "
                     f"{r['evaluated_median']:.4g} ({r['evaluated_iqr']:.3g}) | {r['ratio_median']:.3g} | "
                     f"{r['plan_success']:.0%} | {r['rollout_success']:.0%} | {r['seconds_per_iteration']:.3g} |")
    (out / "table2_seeds.md").write_text("\n".join(lines) + "\n")


def _figure(path: Path, runs, tasks, algorithms) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4 * len(tasks), 3.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(tasks)))
    for ax, task in zip(axes, tasks):
        for j, alg in enumerate(algorithms):
            mine = [r for r in runs if r["task"] == task and r["algorithm"] == alg]
            for key, dx, marker in (("predicted", -0.12, "o"), ("evaluated", 0.12, "x")):
                v = [r[key] for r in mine]
                ax.scatter(np.full(len(v), j + dx), v, marker=marker, s=22,
                           color=["C0", "C1", "C2"][j % 3], label=key if j == 0 else None)
        ax.set_yscale("log")
        ax.set_xticks(range(len(algorithms)), algorithms)
        ax.set_title(f"{task}: cost over seeds")
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
