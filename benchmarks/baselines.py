"""Benchmark of the iLQR and GPS baselines on the paper's swing-up tasks.

Runs each baseline for the reference iteration counts (pendulum 100, cartpoles 200) with the paper's settings,
then evaluates its deterministic controller on the seeded stochastic simulator (100 trials, the variant's noise
law, and again with noise drawn from N(0, Sigma_eta), the planners' model). Saves each controller and plan to
``OUT/<algorithm>_<task>_<variant>.npz`` and a trajectory figure beside it. Prints a table and, as the last
line, a JSON list of rows with the keys ``task``, ``algorithm``, ``variant``, ``horizon``, ``iterations``,
``seconds_per_iteration``, ``predicted_cost``, ``paper_predicted_cost``, ``evaluated_mean``, ``evaluated_std``,
``ratio`` (evaluated mean / predicted), ``evaluated_mean_cov_noise``, ``evaluated_std_cov_noise``,
``ratio_cov_noise``.

    python benchmarks/baselines.py [--tasks pendulum,cartpole,double_cartpole] [--algorithms ilqr,gps]
                                   [--iterations N] [--variant paper|corrected] [--trials 100]
                                   [--seed 0] [--out out/baselines]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from i2c.baselines import gps, ilqr
from i2c.envs import make

#: Table 2's predicted costs of the baselines.
PAPER = {
    ("pendulum", "ilqr"): 1.66e4,
    ("pendulum", "gps"): 2.00e4,
    ("cartpole", "ilqr"): 1.14e5,
    ("cartpole", "gps"): 1.65e5,
    ("double_cartpole", "ilqr"): 2.37e5,
    ("double_cartpole", "gps"): 3.76e5,
}


def main(argv=None) -> list:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="pendulum,cartpole,double_cartpole")
    ap.add_argument("--algorithms", default="ilqr,gps")
    ap.add_argument("--iterations", type=int, default=None, help="default: the paper's counts")
    ap.add_argument("--variant", default="paper", choices=("paper", "corrected"))
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/baselines")
    args = ap.parse_args(argv)
    solvers = {"ilqr": ilqr, "gps": gps}
    rows = []
    for task in args.tasks.split(","):
        env = make(task, variant=args.variant)
        for alg in args.algorithms.split(","):
            res = solvers[alg](env, args.iterations, seed=args.seed, progress=True)
            ro = env.rollout(res.K, res.k, trials=args.trials, seed=args.seed)
            mean, std = float(ro.costs.mean()), float(ro.costs.std())
            ro_cov = env.replace(simulator_noise="covariance").rollout(
                res.K, res.k, trials=args.trials, seed=args.seed
            )
            mean_c, std_c = float(ro_cov.costs.mean()), float(ro_cov.costs.std())
            out = Path(args.out)
            out.mkdir(parents=True, exist_ok=True)
            stem = f"{alg}_{task}_{args.variant}"
            np.savez(out / f"{stem}.npz", K=res.K, k=res.k, xs=res.xs, us=res.us, costs=res.costs)
            env.render(
                ro_cov.xs[:10],
                ro_cov.us[:10],
                path=out / f"{stem}.png",
                title=f"{alg} {task} ({args.variant}): plan under N(0, Σ_η) noise, 10 trials",
            )
            rows.append(
                {
                    "task": task,
                    "algorithm": alg,
                    "variant": args.variant,
                    "horizon": env.horizon,
                    "iterations": res.iterations,
                    "seconds_per_iteration": res.seconds_per_iteration,
                    "predicted_cost": res.predicted_cost,
                    "paper_predicted_cost": PAPER[(task, alg)],
                    "evaluated_mean": mean,
                    "evaluated_std": std,
                    "ratio": mean / res.predicted_cost,
                    "evaluated_mean_cov_noise": mean_c,
                    "evaluated_std_cov_noise": std_c,
                    "ratio_cov_noise": mean_c / res.predicted_cost,
                }
            )
    head = (
        f"{'task':16s} {'alg':5s} {'H':>5s} {'iters':>5s} {'s/iter':>8s} {'predicted':>11s} {'paper':>9s} "
        f"{'eval mean':>11s} {'eval std':>9s} {'ratio':>7s} {'N(0,Σ) mean':>11s} {'ratio':>8s}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r['task']:16s} {r['algorithm']:5s} {r['horizon']:5d} {r['iterations']:5d} "
            f"{r['seconds_per_iteration']:8.4f} {r['predicted_cost']:11.5g} {r['paper_predicted_cost']:9.3g} "
            f"{r['evaluated_mean']:11.5g} {r['evaluated_std']:9.3g} {r['ratio']:7.3f}"
        )
    print(json.dumps(rows))
    return rows


if __name__ == "__main__":
    main()
