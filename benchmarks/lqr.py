"""Timing of LQR and linear I2C on the fgraph engine, with a profile of where the time goes.

Measures, for (n, m, T) = (2, 1, 60) and (20, 5, 60):

* one LQR solve by message passing (:func:`i2c.lqr.solve_lqr`, gains by the engine's conditional and by the
  closed form from the messages), against the plain numpy dynamic-programming recursion in the same run;
* one I2C EM iteration (E-step by the engine plus the M-step);
* the split of a solve into graph building, scheduling, running, reading the gains (conditional or from the
  messages) and reading the marginals, and a cProfile summary of the slowest functions;
* with ``--grid``: the controller alone (``solve_lqr(problem, trajectory=None)``) against a plain numpy Riccati
  loop that computes only ``K_t`` and ``P_t``, for (n, m) in (2, 1), (8, 2), (20, 5), (50, 10), (100, 20) at
  T = 60 and n = 4, m = 2 at T = 1,000 and 10,000 (keys ``grid_n{n}_m{m}_T{T}``: both times, their ratio,
  the strategy that ran and the largest relative difference of the gains and value matrices), each pair
  timed alternately and the minimum taken.

Prints a readable table and, as the LAST line, one JSON object. BLAS runs single-threaded unless
``--blas-threads`` says otherwise: the matrices are small, and multi-threaded OpenBLAS on a shared machine
made the engine's dense conditional 10-100 times slower in our measurements.

Usage: ``python benchmarks/lqr.py [--repeat 3] [--blas-threads 1] [--profile] [--grid] [--grid-only]``
"""

from __future__ import annotations

import argparse
import os
import sys


def _args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeat", type=int, default=3, help="repetitions, the median is reported (default 3)")
    p.add_argument("--blas-threads", default="1", help="OPENBLAS/OMP/MKL threads (default 1; 'keep' leaves them)")
    p.add_argument("--profile", action="store_true", help="print the cProfile summaries")
    p.add_argument("--grid", action="store_true", help="also time the controller against a Riccati loop on the grid")
    p.add_argument("--grid-only", action="store_true", help="the grid alone")
    return p.parse_args(argv)


ARGS = _args(sys.argv[1:]) if __name__ == "__main__" else _args([])
if ARGS.blas_threads != "keep":
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = ARGS.blas_threads

import cProfile
import io
import json
import pstats
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import fgraph as fg
from i2c.graph import I2CPriors, LinearGaussianDynamics
from i2c.inference import estep, update_alpha, update_priors
from i2c.lqr import CostObservation, LQRProblem, lqr_graph, solve_lqr
from i2c.policy import gains_from_conditional, gains_from_messages

SIZES = [(2, 1, 60), (20, 5, 60)]


def problem(n, m, T, seed=0) -> LQRProblem:
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 1.05 / max(np.abs(np.linalg.eigvals(A)))
    M = rng.standard_normal((n, n))
    return LQRProblem(A=A, B=rng.standard_normal((n, m)), Q=M @ M.T + 0.1 * np.eye(n), R=np.eye(m),
                      x0=rng.standard_normal(n), horizon=T, a=0.1 * rng.standard_normal(n),
                      x_goal=rng.standard_normal(n))


def dp(p: LQRProblem):
    """The numpy DP Riccati recursion (the peer)."""
    T = p.horizon
    P, pv = p.Qf.copy(), -p.Qf @ p.x_goal[T]
    K, k = np.empty((T, p.m, p.n)), np.empty((T, p.m))
    for t in reversed(range(T)):
        A, B, a, R = p.A[t], p.B[t], p.a[t], p.R[t]
        S = R + B.T @ P @ B
        K[t] = -np.linalg.solve(S, B.T @ P @ A)
        k[t] = -np.linalg.solve(S, B.T @ P @ a + B.T @ pv - R @ p.u_goal[t])
        P, pv = (p.Q[t] + A.T @ P @ A + A.T @ P @ B @ K[t],
                 A.T @ (P @ a + pv + P @ B @ k[t]) - p.Q[t] @ p.x_goal[t])
    return K, k


GRID = [(2, 1, 60), (8, 2, 60), (20, 5, 60), (50, 10, 60), (100, 20, 60), (4, 2, 1000), (4, 2, 10000)]


def riccati(p: LQRProblem):
    """The plain numpy Riccati loop that computes only the gains ``K_t`` and value matrices ``P_t`` (the peer
    of ``solve_lqr(p, trajectory=None)``'s ``K`` and ``P``)."""
    T = p.horizon
    A, B, Q, R = p.A, p.B, p.Q, p.R
    K, P = np.empty((T, p.m, p.n)), np.empty((T + 1, p.n, p.n))
    P[T] = Pt = p.Qf
    for t in range(T - 1, -1, -1):
        At, Bt = A[t], B[t]
        BP = Bt.T @ Pt
        K[t] = Kt = -np.linalg.solve(R[t] + BP @ Bt, BP @ At)
        Pt = Q[t] + At.T @ Pt @ At + (BP @ At).T @ Kt
        P[t] = Pt = 0.5 * (Pt + Pt.T)
    return K, P


def grid(repeat: int) -> dict:
    """The controller against :func:`riccati` on :data:`GRID`, each pair timed alternately (min of runs)."""
    out = {}
    print("\nthe controller (solve_lqr, trajectory=None) against a numpy Riccati loop computing K_t and P_t")
    print(f"{'cell':>18} | {'ours ms':>9} | {'loop ms':>9} | {'ours/loop':>9} | {'max rel diff':>12} | plan")
    for n, m, T in GRID:
        p = problem(n, m, T)
        reps = max(3, repeat) if T * n ** 3 < 1e7 else max(1, min(repeat, 3))
        ours, loop = [], []
        for _ in range(reps):
            t0 = time.perf_counter()
            sol = solve_lqr(p, trajectory=None)
            ours.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            K, P = riccati(p)
            loop.append(time.perf_counter() - t0)
        diff = max(float(np.max(np.abs(sol.K - K)) / np.max(np.abs(K))),
                   float(np.max(np.abs(sol.P - P)) / np.max(np.abs(P))))
        key = f"grid_n{n}_m{m}_T{T}"
        out[key] = {"ours_s": min(ours), "loop_s": min(loop), "ours_over_loop": min(ours) / min(loop),
                    "strategy": sol.posterior.plan.strategy, "max_rel_diff": diff}
        print(f"{key:>18} | {min(ours) * 1e3:9.2f} | {min(loop) * 1e3:9.2f} | {min(ours) / min(loop):9.2f} | "
              f"{diff:12.1e} | {sol.posterior.plan.strategy}", flush=True)
    return out


def timed(fn, repeat):
    times = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def breakdown(p, repeat):
    """Median seconds of each stage of an LQR solve."""
    stages = {}
    stages["build"], lg = timed(lambda: lqr_graph(p), repeat)
    stages["schedule"], sched = timed(lambda: fg.schedule(lg.graph, lg.targets), repeat)
    stages["run"], post = timed(lambda: fg.run(lg.graph, sched), repeat)
    stages["conditional"], _ = timed(lambda: gains_from_conditional(post, lg.stack), repeat)
    stages["gains_from_messages"], _ = timed(lambda: gains_from_messages(post, lg.stack), repeat)

    def marginals():
        post._cache.clear()
        return [post.marginal(e) for e in lg.x + lg.u]

    stages["marginals"], _ = timed(marginals, repeat)
    return stages


def em_iteration(p, alpha=1.0):
    dyn = LinearGaussianDynamics.from_lqr(p, Sigma_eta=1e-3 * np.eye(p.n))
    cost = CostObservation.from_lqr(p)
    pri = I2CPriors.from_lqr(p, Sigma_u=1.0, Sigma_x0=1e-3 * np.eye(p.n))

    def once():
        s = estep(dyn, cost, pri, alpha)
        return update_alpha(s, alpha), update_priors(s)

    return once


def profile(fn, top=12) -> str:
    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    return buf.getvalue()


def main() -> dict:
    repeat = ARGS.repeat
    result = {"blas_threads": ARGS.blas_threads, "repeat": repeat}
    if ARGS.grid_only:
        result.update(grid(repeat))
        print(json.dumps(result))
        return result
    rows = []
    profiles = {}
    for n, m, T in SIZES:
        key = f"n{n}_m{m}_T{T}"
        p = problem(n, m, T)
        t_cond, _ = timed(lambda p=p: solve_lqr(p), repeat)
        t_msg, _ = timed(lambda p=p: solve_lqr(p, method="messages"), repeat)
        t_dp, _ = timed(lambda p=p: dp(p), max(repeat, 5))
        t_em, _ = timed(em_iteration(p), repeat)
        stages = breakdown(p, repeat)
        result[f"lqr_solve_{key}_s"] = t_cond
        result[f"lqr_solve_messages_{key}_s"] = t_msg
        result[f"dp_riccati_{key}_s"] = t_dp
        result[f"em_iteration_{key}_s"] = t_em
        result[f"lqr_stages_{key}_s"] = stages
        rows.append((key, t_cond, t_msg, t_dp, t_em, stages))
        profiles[key] = (profile(lambda p=p: solve_lqr(p)), profile(em_iteration(p)))
    print(f"LQR and linear I2C on fgraph (median of {repeat}; BLAS threads: {ARGS.blas_threads})\n")
    print(f"{'size':>14} | {'LQR solve':>10} | {'LQR (msgs)':>10} | {'numpy DP':>9} | {'graph/DP':>8} | "
          f"{'EM iter':>8}")
    for key, t_cond, t_msg, t_dp, t_em, _ in rows:
        print(f"{key:>14} | {t_cond:9.3f}s | {t_msg:9.3f}s | {t_dp * 1e3:7.2f}ms | {t_cond / t_dp:7.0f}x | "
              f"{t_em:7.3f}s")
    print("\nwhere an LQR solve spends its time (seconds)")
    names = list(rows[0][5])
    print(f"{'size':>14} | " + " | ".join(f"{s:>19}" for s in names))
    for key, *_, stages in rows:
        print(f"{key:>14} | " + " | ".join(f"{stages[s]:19.4f}" for s in names))
    if ARGS.grid:
        result.update(grid(repeat))
    if ARGS.profile:
        for key, (lq, em) in profiles.items():
            print(f"\n--- cProfile: LQR solve {key}\n{lq}\n--- cProfile: EM iteration {key}\n{em}")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
