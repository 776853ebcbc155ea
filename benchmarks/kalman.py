"""Benchmark: our Kalman smoother against its peers.

Our smoother (chain graph on the fgraph engine) against filterpy, pykalman and a numpy loop.

For n=4, m=2 at T = 100, 1,000, 10,000 and n=20, m=10 at T = 1,000, all in one run on the same data:

* ``ours``: :func:`kalman.kalman_smoother` end to end (graph building, scheduling, running, reading);
* ``filterpy``: ``KalmanFilter.batch_filter`` + ``rts_smoother``;
* ``pykalman``: ``KalmanFilter.smooth``;
* ``numpy_loop``: a plain Kalman filter + RTS smoother loop in numpy.

The four take turns within each repetition (31 at T = 100, 9 at T = 1,000, 3 at T = 10,000), so that a
noisy stretch of the shared machine falls on all of them alike. Prints the median times, the ratio of each
to ours, where our time goes (build / schedule / run / read),
and as the last line one JSON object keyed by case with ``ours_ms``, ``filterpy_ms``, ``pykalman_ms``,
``numpy_loop_ms`` and ``max_abs_diff`` (our smoothed means against pykalman's).

Usage::

    python benchmarks/kalman.py [--quick] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import fgraph as fg
from kalman import kalman_smoother, simulate

sys.path.append(str(Path(__file__).resolve().parent))
from _peers import numpy_rts, random_model, run_filterpy, run_pykalman  # noqa: E402

CASES = [
    ("n4_T100", 4, 2, 100),
    ("n4_T1000", 4, 2, 1000),
    ("n4_T10000", 4, 2, 10000),
    ("n20_T1000", 20, 10, 1000),
]


def stages(model, y):
    """Our time split as :func:`kalman.kalman_smoother` spends it: build the chain, schedule one section
    (cached per structure after the first call: this is the cost of a fresh structure), run, read."""
    from fgraph.chain import clear_cache, schedule_chain
    from kalman.graph import build_chain
    from kalman.smoother import _chain_smoother

    clear_cache()
    t0 = time.perf_counter()
    kc = build_chain(model, y)
    t1 = time.perf_counter()
    sched = schedule_chain(kc.chain)
    t2 = time.perf_counter()
    post = fg.run(kc.chain, sched)
    t3 = time.perf_counter()
    _chain_smoother(kc, post, "rts")
    t4 = time.perf_counter()
    return {
        "build_ms": 1e3 * (t1 - t0),
        "schedule_ms": 1e3 * (t2 - t1),
        "run_ms": 1e3 * (t3 - t2),
        "read_ms": 1e3 * (t4 - t3),
        "plan_entries": len(sched),
        "path": post.method,
    }


def progress(i, k, label):
    bar = "#" * i + "." * (k - i)
    print(f"\r[{bar}] {label:<40}", end="", file=sys.stderr, flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--profile", action="store_true", help="print a cProfile summary of ours on n4_T1000")
    args = ap.parse_args(argv)
    reps = {100: 3, 1000: 2, 10000: 1} if args.quick else {100: 31, 1000: 9, 10000: 3}  # ~0.1 s per peer at T = 100
    results, split = {}, {}
    steps = len(CASES) * 4
    k = 0
    for key, n, m, T in CASES:
        model = random_model(n, m, seed=n * 1000 + T)
        y = simulate(model, T, seed=1).y
        r = reps[T]
        # the four smoothers take turns within each repetition, so that a noisy stretch of the shared
        # machine lands on all of them alike (the ratios are what this benchmark is for)
        runners = {
            "ours": lambda model=model, y=y: kalman_smoother(model, y),
            "filterpy": lambda model=model, y=y: run_filterpy(model, y),
            "pykalman": lambda model=model, y=y: run_pykalman(model, y),
            "numpy loop": lambda mo=model, y=y: numpy_rts(mo.A, mo.C, mo.Q, mo.R, mo.m0, mo.P0, y),
        }
        times = {name: [] for name in runners}
        outs = {}
        for i in range(r):
            for name, fn in runners.items():
                progress(k, steps, f"{key}: {name} ({i + 1}/{r})")
                t0 = time.perf_counter()
                outs[name] = fn()
                times[name].append(1e3 * (time.perf_counter() - t0))
        k += 4
        ours_ms, fp_ms, pk_ms, np_ms = (float(np.median(times[name])) for name in runners)
        ours, fp, pk, (nm, _) = (outs[name] for name in runners)
        split[key] = stages(model, y)
        results[key] = {
            "ours_ms": round(ours_ms, 3),
            "filterpy_ms": round(fp_ms, 3),
            "pykalman_ms": round(pk_ms, 3),
            "numpy_loop_ms": round(np_ms, 3),
            "max_abs_diff": float(np.max(np.abs(ours.smoothed_means - pk))),
            "max_abs_diff_filterpy": float(np.max(np.abs(ours.smoothed_means - fp))),
            "max_abs_diff_numpy_loop": float(np.max(np.abs(ours.smoothed_means - nm))),
        }
    progress(steps, steps, "done")
    print(file=sys.stderr)

    print("Kalman smoother, median wall time in ms (ratio = peer / ours; < 1 means the peer is faster)")
    head = (
        f"{'case':<11} {'ours':>10} {'filterpy':>10} {'pykalman':>10} {'numpy':>10}   "
        f"{'fp/ours':>7} {'pk/ours':>7} {'np/ours':>7}   {'max|diff|':>9}"
    )
    print(head)
    print("-" * len(head))
    for key, res in results.items():
        o = res["ours_ms"]
        print(
            f"{key:<11} {o:>10.1f} {res['filterpy_ms']:>10.1f} {res['pykalman_ms']:>10.1f} "
            f"{res['numpy_loop_ms']:>10.1f}   {res['filterpy_ms'] / o:>7.3f} {res['pykalman_ms'] / o:>7.3f} "
            f"{res['numpy_loop_ms'] / o:>7.3f}   {res['max_abs_diff']:>9.2e}"
        )
    print()
    print("Where our time goes (one run, ms; build = kalman.graph.build_chain, schedule = the section's schedule")
    print("from scratch (cached per structure afterwards), run = fgraph.run, read = marginals, cross-covariances")
    print("and the filter read-out; plan = entries of the section's schedule, independent of T)")
    head = f"{'case':<11} {'plan':>5} {'build':>9} {'schedule':>9} {'run':>9} {'read':>9}   {'path':>10}"
    print(head)
    print("-" * len(head))
    for key, s in split.items():
        print(
            f"{key:<11} {s['plan_entries']:>5d} {s['build_ms']:>9.1f} {s['schedule_ms']:>9.1f} {s['run_ms']:>9.1f} "
            f"{s['read_ms']:>9.1f}   {s['path']:>10}"
        )
    if args.profile:
        model = random_model(4, 2, seed=4 * 1000 + 1000)
        y = simulate(model, 1000, seed=1).y
        pr = cProfile.Profile()
        pr.enable()
        kalman_smoother(model, y)
        pr.disable()
        buf = io.StringIO()
        pstats.Stats(pr, stream=buf).sort_stats("tottime").print_stats(20)
        print()
        print("cProfile of ours on n4_T1000 (top 20 by own time)")
        print(buf.getvalue())
    for key, res in results.items():
        res.update({k2: round(v, 3) if isinstance(v, float) else v for k2, v in split[key].items()})
    print(json.dumps(results))


if __name__ == "__main__":
    main()
