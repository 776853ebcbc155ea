"""Time to build and schedule a chain of T sections, for T = 1,000 and 10,000 (linear in T).

Each section is a Kalman section from fgraph nodes: a measurement block with its observation, the transition
matrix, and the sum with a process-noise source (5 nodes, 5 edges). The script prints a table and, as its last
line, a JSON object with ``build_schedule_s_1000`` and ``build_schedule_s_10000`` (median of repeats) and the
ratio of the two (10 for exactly linear cost).

Usage: ``python benchmarks/build_schedule.py [--quick]``
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

import fgraph as fg


def chain(T: int, n: int = 4, m: int = 2, seed: int = 0) -> fg.Graph:
    """A Kalman chain of ``T`` sections built from fgraph nodes."""
    rng = np.random.default_rng(seed)
    A = 0.9 * np.eye(n) + 0.05 * rng.standard_normal((n, n))
    C = rng.standard_normal((m, n))
    Q, R = 0.1 * np.eye(n), 0.5 * np.eye(m)
    y = rng.standard_normal((T, m))
    g = fg.Graph(f"chain {T}")
    g.source("x0", np.zeros(n), np.eye(n), name="prior")
    for t in range(T):
        g.measurement(C, f"xf{t}", f"x{t}", f"yb{t}", name=f"meas{t}")
        g.observe(f"yb{t}", y[t], R, name=f"y{t}")
        g.matmul(A, f"xa{t}", f"xf{t}", name=f"A{t}")
        g.source(f"w{t}", np.zeros(n), Q, name=f"w{t}")
        g.addition(f"x{t + 1}", f"xa{t}", f"w{t}", name=f"plus{t}")
    return g


def time_build_schedule(T: int, repeats: int) -> tuple[float, float, float]:
    builds, scheds = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        g = chain(T)
        t1 = time.perf_counter()
        fg.schedule(g)
        t2 = time.perf_counter()
        builds.append(t1 - t0)
        scheds.append(t2 - t1)
    total = [b + s for b, s in zip(builds, scheds)]
    return statistics.median(builds), statistics.median(scheds), statistics.median(total)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="one repeat instead of three")
    args = parser.parse_args(argv)
    repeats = 1 if args.quick else 3
    rows = {}
    print(f"{'sections':>9} {'build s':>9} {'schedule s':>11} {'total s':>9}")
    for T in (1000, 10000):
        b, s, tot = time_build_schedule(T, repeats)
        rows[T] = tot
        print(f"{T:>9} {b:>9.3f} {s:>11.3f} {tot:>9.3f}")
    ratio = rows[10000] / rows[1000]
    print(f"ratio 10000/1000: {ratio:.1f} (10 = linear)")
    out = {"build_schedule_s_1000": round(rows[1000], 4), "build_schedule_s_10000": round(rows[10000], 4),
           "ratio_10000_over_1000": round(ratio, 2)}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
