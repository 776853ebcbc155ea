"""Seconds per EM iteration of nonlinear I2C on each task, against the authors' code, with the converged cost.

For the pendulum (horizon 100), the cartpole and the double cartpole (1,000 each), with the paper's
settings (``paper`` variant): ``i2c.nonlinear.i2c_solve`` for a number of EM iterations with the engine's
time-parallel schedule and again with the sequential sweep, reporting seconds per iteration, the predicted
cost after those iterations for both schedules (they must agree: the schedule changes the speed, not the
answer) and the speed-up over the authors' code (0.19 s per iteration on the pendulum and 7.1 s on the
cartpole on a CPU like ours; no figure is given for the double cartpole).

Usage::

    python benchmarks/i2c.py [--quick] [--iterations N]

``--quick`` runs 5 iterations per task (default: the pendulum's full 100, 20 on the carts, where one
sequential iteration takes seconds). Prints a table and, as the LAST line, a JSON list with one object per
task: ``task``, ``horizon``, ``iterations``, ``s_per_iteration``, ``s_per_iteration_sequential``,
``predicted_cost``, ``predicted_cost_sequential``, ``cost_rel_diff``, ``authors_s_per_iteration``,
``speedup_over_authors``.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from i2c import envs  # noqa: E402
from i2c.nonlinear import i2c_solve  # noqa: E402

AUTHORS = {"pendulum": 0.19, "cartpole": 7.1, "double_cartpole": None}  # s per EM iteration (issue 5)
FULL = {"pendulum": 100, "cartpole": 20, "double_cartpole": 20}


def main(argv=None) -> list:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="5 iterations per task")
    ap.add_argument("--iterations", type=int, default=None, help="iterations per task (overrides the defaults)")
    args = ap.parse_args(argv)
    rows = []
    for task in ("pendulum", "cartpole", "double_cartpole"):
        env = envs.make(task, variant="paper")
        its = args.iterations or (5 if args.quick else FULL[task])
        runs = {}
        for method in ("auto", "sequential"):
            print(f"[i2c] {task}: {its} iterations, {method} schedule ...", file=sys.stderr, flush=True)
            t0 = time.perf_counter()
            res = i2c_solve(env, iterations=its, init_noise=1e-2, seed=0, progress=False, patience=10**9,
                            method=method)
            runs[method] = (res, time.perf_counter() - t0)
        par, seq = runs["auto"][0], runs["sequential"][0]
        authors = AUTHORS[task]
        rows.append({
            "task": task, "horizon": env.horizon, "iterations": its,
            "s_per_iteration": par.seconds_per_iteration,
            "s_per_iteration_sequential": seq.seconds_per_iteration,
            "predicted_cost": par.final_cost, "predicted_cost_sequential": seq.final_cost,
            "cost_rel_diff": abs(par.final_cost - seq.final_cost) / abs(seq.final_cost),
            "authors_s_per_iteration": authors,
            "speedup_over_authors": None if authors is None else authors / par.seconds_per_iteration,
        })
    print("I2C seconds per EM iteration (paper variant and settings; BLAS single-threaded)")
    head = (f"{'task':<16} {'H':>5} {'its':>4} {'s/it':>8} {'s/it seq':>9} {'authors':>8} {'speedup':>8} "
            f"{'cost':>12} {'cost seq':>12} {'rel diff':>9}")
    print(head)
    print("-" * len(head))
    for r in rows:
        a = "-" if r["authors_s_per_iteration"] is None else f"{r['authors_s_per_iteration']:.2f}"
        sp = "-" if r["speedup_over_authors"] is None else f"{r['speedup_over_authors']:.0f}x"
        print(f"{r['task']:<16} {r['horizon']:>5} {r['iterations']:>4} {r['s_per_iteration']:>8.4f} "
              f"{r['s_per_iteration_sequential']:>9.4f} {a:>8} {sp:>8} {r['predicted_cost']:>12.6g} "
              f"{r['predicted_cost_sequential']:>12.6g} {r['cost_rel_diff']:>9.1e}")
    print(json.dumps(rows))
    return rows


if __name__ == "__main__":
    main()
