"""The demo: Input Inference for Control on a swing-up, from the command line.

``python -m i2c demo`` (what ``make demo`` runs) optimises the pendulum swing-up by nonlinear I2C (EM over
the cost scale ``alpha`` and the input priors, every E-step message passing on the linearised chain), shows
its progress, prints the predicted cost, evaluates the deterministic controller on the noisy simulator and
compares it with iLQR on the same task. It writes into ``--out`` (default ``out/demo``):

* ``trajectory.png``: the planned states and input with 2-sigma bands, and iLQR's plan;
* ``gains.png``: the feedback and feedforward gains ``K_t, k_t`` over time;
* ``costs.png``: the predicted cost over EM iterations (I2C and iLQR);
* ``swingup.png``: sketches of the swing-up;
* ``section.svg``: one time step's factor graph with its message schedule;
* ``controller.npz``: ``K``, ``k``, ``Sigma_k`` and the planned trajectory.

``--task lqr`` runs the linear LQR-equivalence problem of the paper's Appendix C.1 instead (Figure 3).
The last line printed is one JSON object with the results. The experiments of :mod:`i2c.experiments`
(``lqr-equivalence``, ``table2``, ``mpc``, ``sweep``) are commands here too. Bad input ends in one line
``error: ...`` on stderr and exit status 2 (:mod:`fgraph.cli`).
"""

from __future__ import annotations

import os

# the engine's matrices are small: a multi-threaded BLAS only adds overhead (83 against 13 ms per EM
# iteration on the pendulum, two cores); set before numpy is imported, unless the caller chose
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from fgraph import cli  # noqa: E402

__all__ = ["demo", "main"]

TASKS = ("pendulum", "cartpole", "double_cartpole", "lqr")


def demo(task: str = "pendulum", *, iterations: int | None = None, variant: str = "paper", out="out/demo",
         trials: int = 20, baseline: bool = True, seed: int = 0) -> dict:
    """Run the demo (see the module docstring) and return its figures as a dict."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if task == "lqr":
        from i2c.experiments import lqr_equivalence

        return lqr_equivalence(out)
    from fgraph import view

    from i2c import envs
    from i2c.baselines import ilqr
    from i2c.nonlinear import i2c_solve

    env = envs.make(task, variant=variant)
    t0 = time.perf_counter()
    res = i2c_solve(env, iterations=iterations, init_noise=1e-2, seed=seed, progress=True, patience=10**9)
    elapsed = time.perf_counter() - t0
    ro = env.rollout(res.K, res.k, trials=trials, seed=seed)
    summary = {
        "task": task, "variant": variant, "iterations": res.n_iter, "predicted_cost": res.final_cost,
        "evaluated_mean": float(ro.costs.mean()), "evaluated_std": float(ro.costs.std()),
        "ratio": float(ro.costs.mean() / res.final_cost), "seconds": elapsed,
        "seconds_per_iteration": res.seconds_per_iteration, "final_state": [float(v) for v in res.x_mean[-1]],
        "goal": [float(v) for v in env.x_goal], "swung_up": _swung_up(env, res.x_mean),
    }
    curves = {"I2C": res.predicted_cost}
    base = None
    if baseline:
        base = ilqr(env, iterations=iterations, seed=seed, progress=True)
        bro = env.rollout(base.K, base.k, trials=trials, seed=seed)
        summary.update(ilqr_predicted_cost=float(base.predicted_cost), ilqr_evaluated_mean=float(bro.costs.mean()),
                       ilqr_final_state=[float(v) for v in base.xs[-1]], ilqr_swung_up=_swung_up(env, base.xs))
        curves["iLQR"] = base.costs
    # figures
    t = np.arange(env.horizon + 1)
    fig = view.plot_trajectory(None, t, res.x_mean, res.x_cov, labels=_labels(env),
                               title=f"{task}: I2C's planned states (mean and 2-sigma band)", name="I2C")
    if base is not None:
        for ax, i in zip(fig.axes, range(env.dim_x)):
            ax.plot(t, base.xs[:, i], "k--", lw=1, label="iLQR")
        fig.axes[0].legend(fontsize=8)
    view.save_figure(fig, out / "trajectory.png")
    view.plot_gains(res.K, res.k, title=f"{task}: I2C controller u = k + K x (k in absolute coordinates)",
                    path=out / "gains.png")
    view.plot_costs(curves, title=f"{task}: predicted cost over iterations", path=out / "costs.png")
    env.render(res.x_mean, res.u_mean, path=out / "swingup.png", title=f"{task} swing-up planned by I2C")
    np.savez(out / "controller.npz", K=res.K, k=res.k, Sigma_k=res.Sigma_k, x=res.x_mean, u=res.u_mean)
    step = res.estep
    ic = step.graph
    sched = _section_schedule(ic)
    view.render(ic.chain.section, sched, path=out / "section.svg", format="svg", show_forms=True)
    return summary


def _swung_up(env, xs):
    """Whether a planned trajectory swings up and stays up (:func:`i2c.table2.swung_up`), None off the tasks
    it knows."""
    from i2c.table2 import POLES, swung_up

    return bool(swung_up(env, xs)) if env.name in POLES else None


def _section_schedule(ic):
    """The full schedule of one section of the I2C chain (boundary messages as in a run)."""
    import fgraph as fg
    from fgraph.inference.schedule import Inbound

    sec = ic.chain.section
    cin, cout = ic.chain.carry
    return fg.schedule(sec, boundary={cin: Inbound("moments", "definite"), cout: Inbound("canonical", "definite")})


def _labels(env) -> list:
    return {"pendulum": ["theta", "theta dot"], "cartpole": ["x", "theta", "x dot", "theta dot"],
            "double_cartpole": ["x", "theta1", "theta2", "x dot", "theta1 dot", "theta2 dot"]}[env.name]


def _demo_description() -> str:
    """The module docstring's account of the demo, with the list of files it writes (plain text)."""
    parts = __doc__.split("\n\n")
    return "\n\n".join(parts[1:4]).replace("``", "").replace(":mod:", "").replace("`", "")


def build_parser() -> cli.Parser:
    """The parser of ``python -m i2c``: ``demo``, and the experiments of :mod:`i2c.experiments`."""
    from i2c import experiments

    parser = cli.Parser(prog="python -m i2c", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="command")
    p = sub.add_parser("demo", help="I2C on a swing-up (default: the pendulum), with figures",
                       description=_demo_description(), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=TASKS, default="pendulum", help="task (default %(default)s)")
    p.add_argument("--iterations", type=cli.positive_int, default=None, help="EM iterations (default: the paper's)")
    p.add_argument("--variant", choices=("paper", "corrected"), default="paper", help="model variant")
    p.add_argument("--trials", type=cli.positive_int, default=20,
                   help="noisy evaluation rollouts (default %(default)s)")
    p.add_argument("--no-baseline", action="store_true", help="skip the iLQR comparison")
    p.add_argument("--seed", type=cli.nonnegative_int, default=0,
                   help="random seed of the starts (I2C's initial input prior means, iLQR's initial inputs) "
                        "and of the noisy evaluation rollouts (default %(default)s)")
    p.add_argument("--out", default="out/demo", help="output folder (default %(default)s)")
    p.set_defaults(func=_run_demo)
    for add in experiments.COMMANDS:
        add(sub)
    return parser


def main(argv=None) -> int:
    """Run the command named on the command line; bad input ends in ``error: ...`` and exit status 2."""
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    cli.check_out(parser, args.out)
    return cli.run(parser, args.func, args)


def _run_demo(args) -> int:
    r = demo(args.task, iterations=args.iterations, variant=args.variant, out=args.out, trials=args.trials,
             baseline=not args.no_baseline, seed=args.seed)
    if args.task != "lqr":
        print(f"\nI2C on the {r['task']} ({r['variant']} variant), {r['iterations']} EM iterations in "
              f"{r['seconds']:.1f} s ({r['seconds_per_iteration'] * 1e3:.0f} ms each)")
        print(f"  predicted cost        {r['predicted_cost']:12.1f}")
        print(f"  evaluated (noisy sim) {r['evaluated_mean']:12.1f} +- {r['evaluated_std']:.2f}  "
              f"(ratio {r['ratio']:.3f})")
        goal = np.round(r["goal"], 3).tolist()
        print(f"  I2C's plan ends at {np.round(r['final_state'], 3).tolist()} (goal {goal}): "
              f"{_up_words(r['swung_up'])}")
        if "ilqr_predicted_cost" in r:
            print(f"  iLQR with the same iteration budget: predicted {r['ilqr_predicted_cost']:.1f}, evaluated "
                  f"{r['ilqr_evaluated_mean']:.1f}")
            print(f"  iLQR's plan ends at {np.round(r['ilqr_final_state'], 3).tolist()}: "
                  f"{_up_words(r['ilqr_swung_up'])}")
        print(f"  figures in {args.out}")
    print(json.dumps(r))
    return 0


def _up_words(up) -> str:
    if up is None:
        return "no swing-up criterion for this task"
    return "swings up and stays up" if up else "does NOT swing up within its iteration budget"


if __name__ == "__main__":
    sys.exit(main())
