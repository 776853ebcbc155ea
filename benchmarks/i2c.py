"""Seconds per EM iteration of nonlinear I2C on each task, like for like against the authors' code.

For the pendulum (horizon 100), the cartpole and the double cartpole (1,000 each), with the paper's
settings (``paper`` variant): ``i2c.nonlinear.i2c_solve`` for a number of EM iterations with the engine's
time-parallel schedule and again with the sequential sweep, reporting seconds per iteration, the predicted
cost after those iterations for both schedules (they must agree: the schedule changes the speed, not the
answer), and the speed-up over the authors' CoRL code, like for like:

* **EM step** (linearisation, E-step, M-step; ours also evaluates the predicted cost): ours against the
  authors' EM step alone, 0.175 s on the pendulum and 6.7 s on the cartpole;
* **whole iteration** (the EM step and the controller ``p(u_t | x_t)`` read from the posterior): ours, the
  same run with the controller read from every E-step's posterior inside the iteration (``callback``),
  against the authors' whole iteration, 0.36 s and 12.9 s (their EM step and the controller's extra
  forward, backward and Riccati pass).

Beside these: ``s_planner_iteration``, the iteration of the cartpole's planner default (``about="rollout"``:
the controller read and rolled out noiselessly through the nonlinear dynamics every iteration, the next
E-step linearised about that rollout; a rollout the authors' iteration does not do), and ``s_controller``,
the controller read-out from a fresh run of the last E-step's chain alone, which recomputes the section
marginals an iteration has already computed for its M-step.

The authors' figures were measured side by side with ours on this kind of machine (2 cores, BLAS
single-threaded, the CoRL code's own timers around its EM step and its iteration, the minimum over runs;
recorded in issue 18); there is none for the double cartpole. Ours likewise: the minimum over three runs
(``REPEATS``) of the seconds per EM step, per whole iteration and per planner iteration, and over five
controller read-outs. The EM
step is timed with the linearisation of ``ABOUT`` (the pendulum's default, the filtered means; the carts'
posterior means).

Usage::

    python benchmarks/i2c.py [--quick] [--iterations N]

``--quick`` runs 5 iterations per task (default: the pendulum's full 100, 20 on the carts, where one
sequential iteration takes seconds). Prints a table and, as the LAST line, a JSON object with
``i2c_pendulum_em_step_speedup``, ``i2c_cartpole_em_step_speedup``, ``i2c_cartpole_iteration_speedup`` and
``rows``, one object per task: ``task``, ``horizon``, ``iterations``, ``s_per_iteration`` (the EM step),
``s_whole_iteration``, ``s_planner_iteration``, ``s_controller``, ``s_per_iteration_sequential``, ``predicted_cost``, ``predicted_cost_sequential``,
``cost_rel_diff``, ``em_step_speedup``, ``iteration_speedup``, ``planner_iteration_speedup``.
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

import fgraph as fg  # noqa: E402
from i2c import envs  # noqa: E402
from i2c.nonlinear import i2c_solve  # noqa: E402
from i2c.policy import controller  # noqa: E402

#: The authors' seconds per EM step and per whole iteration (see the module docstring).
AUTHORS_EM = {"pendulum": 0.175, "cartpole": 6.7, "double_cartpole": None}
AUTHORS_ITERATION = {"pendulum": 0.36, "cartpole": 12.9, "double_cartpole": None}
FULL = {"pendulum": 100, "cartpole": 20, "double_cartpole": 20}
#: The linearisation of the EM step timed: the pendulum's default (the filtered means, as the authors' forward
#: pass) and the posterior means on the carts (the cartpole's planner default, the controller's rollout, reads
#: the controller and rolls it out inside every EM step, so its EM step is already a whole iteration).
REPEATS = 3
ABOUT = {"pendulum": "filtered", "cartpole": "posterior", "double_cartpole": "posterior"}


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
        # the minimum over runs, as the authors' figures: the seconds of a run on a shared machine are its own
        # plus the other processes' (the sequential sweep, seconds per iteration, runs once)
        def read_controller(it, step, alpha, cost):
            controller(step.graph, step.posterior)

        for key, method, about, callback, repeats in (("auto", "auto", ABOUT[task], None, REPEATS),
                                                      ("whole", "auto", ABOUT[task], read_controller, REPEATS),
                                                      ("planner", "auto", "rollout", None, REPEATS),
                                                      ("sequential", "sequential", ABOUT[task], None, 1)):
            print(f"[i2c] {task}: {its} iterations, {method} schedule, about {about}"
                  f"{', controller every iteration' if callback else ''} ...", file=sys.stderr, flush=True)
            for _ in range(repeats):
                res = i2c_solve(env, iterations=its, init_noise=1e-2, seed=0, progress=False, patience=10**9,
                                method=method, about=about, callback=callback)
                if key not in runs or res.seconds_per_iteration < runs[key].seconds_per_iteration:
                    runs[key] = res
        par, seq, whole, planner = runs["auto"], runs["sequential"], runs["whole"], runs["planner"]
        t_ctrl = min(_controller_seconds(par.estep) for _ in range(5))
        em, it = AUTHORS_EM[task], AUTHORS_ITERATION[task]
        rows.append({
            "task": task, "horizon": env.horizon, "iterations": its,
            "s_per_iteration": par.seconds_per_iteration, "s_whole_iteration": whole.seconds_per_iteration,
            "s_planner_iteration": planner.seconds_per_iteration,
            "s_controller": t_ctrl,
            "s_per_iteration_sequential": seq.seconds_per_iteration,
            "predicted_cost": par.final_cost, "predicted_cost_sequential": seq.final_cost,
            "cost_rel_diff": abs(par.final_cost - seq.final_cost) / abs(seq.final_cost),
            "em_step_speedup": None if em is None else em / par.seconds_per_iteration,
            "iteration_speedup": None if it is None else it / whole.seconds_per_iteration,
            "planner_iteration_speedup": None if it is None else it / planner.seconds_per_iteration,
        })
    print("I2C seconds per EM step and per whole iteration (paper variant and settings; BLAS single-threaded);")
    print("speed-ups like for like against the authors' EM step and whole iteration")
    head = (f"{'task':<16} {'H':>5} {'its':>4} {'EM s':>8} {'iter s':>8} {'plan s':>8} {'ctrl s':>8} {'EM seq s':>9} {'EM x':>7} "
            f"{'iter x':>7} {'cost':>12} {'cost seq':>12} {'rel diff':>9}")
    print(head)
    print("-" * len(head))
    for r in rows:
        em = "-" if r["em_step_speedup"] is None else f"{r['em_step_speedup']:.0f}x"
        it = "-" if r["iteration_speedup"] is None else f"{r['iteration_speedup']:.0f}x"
        print(f"{r['task']:<16} {r['horizon']:>5} {r['iterations']:>4} {r['s_per_iteration']:>8.4f} "
              f"{r['s_whole_iteration']:>8.4f} {r['s_planner_iteration']:>8.4f} "
              f"{r['s_controller']:>8.4f} {r['s_per_iteration_sequential']:>9.4f} {em:>7} {it:>7} "
              f"{r['predicted_cost']:>12.6g} {r['predicted_cost_sequential']:>12.6g} {r['cost_rel_diff']:>9.1e}")
    by = {r["task"]: r for r in rows}
    result = {"i2c_pendulum_em_step_speedup": by["pendulum"]["em_step_speedup"],
              "i2c_cartpole_em_step_speedup": by["cartpole"]["em_step_speedup"],
              "i2c_cartpole_iteration_speedup": by["cartpole"]["iteration_speedup"], "rows": rows}
    print(json.dumps(result))
    return result


def _controller_seconds(step) -> float:
    """Seconds to read the controller from a fresh run of the last E-step's chain (the posterior caches
    what the controller reads, so the run is repeated and only the read-out timed)."""
    post = fg.run(step.graph.chain)
    t0 = time.perf_counter()
    controller(step.graph, post)
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()
