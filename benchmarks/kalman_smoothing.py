"""Benchmark: our Kalman smoother against its peers.

Our smoother (chain graph on the fgraph engine) against filterpy, pykalman and a numpy loop.

For n=4, m=2 at T = 100, 1,000, 10,000 and n=20, m=10 at T = 1,000, all in one run on the same data:

* ``ours``: :func:`kalman.kalman_smoother` end to end (graph building, scheduling, running, reading);
* ``filterpy``: ``KalmanFilter.batch_filter`` + ``rts_smoother``;
* ``pykalman``: ``KalmanFilter.smooth``;
* ``numpy_loop``: a plain Kalman filter + RTS smoother loop in numpy.

Prints the median times, the ratio of each to ours, where our time goes (build / schedule / run / read),
and as the last line one JSON object keyed by case with ``ours_ms``, ``filterpy_ms``, ``pykalman_ms``,
``numpy_loop_ms`` and ``max_abs_diff`` (our smoothed means against pykalman's).

Usage::

    python benchmarks/kalman_smoothing.py [--quick] [--profile]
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
from kalman import LGSSM, build_graph, chain_schedule, kalman_smoother, simulate
from kalman.smoother import _read_smoother

CASES = [
    ("n4_T100", 4, 2, 100),
    ("n4_T1000", 4, 2, 1000),
    ("n4_T10000", 4, 2, 10000),
    ("n20_T1000", 20, 10, 1000),
]


def random_model(n, m, seed):
    rng = np.random.default_rng(seed)
    Qo, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A = 0.95 * Qo
    M = rng.standard_normal((n, n))
    Q = 0.1 * (M @ M.T / n + 0.5 * np.eye(n))
    M = rng.standard_normal((m, m))
    R = M @ M.T / m + 0.5 * np.eye(m)
    return LGSSM(A=A, C=rng.standard_normal((m, n)), Q=Q, R=R, m0=np.zeros(n), P0=np.eye(n))


def numpy_rts(A, C, Q, R, m0, P0, y):
    """Textbook Kalman filter + RTS smoother (the reference loop)."""
    T, n = y.shape[0], len(m0)
    mf = np.zeros((T, n))
    Pf = np.zeros((T, n, n))
    mp = np.zeros((T, n))
    Pp = np.zeros((T, n, n))
    m, P = m0, P0
    for t in range(T):
        if t:
            m = A @ m
            P = A @ P @ A.T + Q
        mp[t], Pp[t] = m, P
        S = C @ P @ C.T + R
        K = np.linalg.solve(S, C @ P).T
        m = m + K @ (y[t] - C @ m)
        P = P - K @ S @ K.T
        mf[t], Pf[t] = m, P
    ms, Ps = mf.copy(), Pf.copy()
    for t in range(T - 2, -1, -1):
        G = np.linalg.solve(Pp[t + 1], A @ Pf[t]).T
        ms[t] = mf[t] + G @ (ms[t + 1] - mp[t + 1])
        Ps[t] = Pf[t] + G @ (Ps[t + 1] - Pp[t + 1]) @ G.T
    return ms, Ps


def run_filterpy(model, y):
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=model.n, dim_z=model.m)
    kf.F, kf.H, kf.Q, kf.R = model.A, model.C, model.Q, model.R
    kf.x, kf.P = model.m0.copy(), model.P0.copy()
    mu, cov, _, _ = kf.batch_filter(y, update_first=True)
    xs, _, _, _ = kf.rts_smoother(mu, cov)
    return xs


def run_pykalman(model, y):
    from pykalman import KalmanFilter

    kf = KalmanFilter(
        transition_matrices=model.A,
        observation_matrices=model.C,
        transition_covariance=model.Q,
        observation_covariance=model.R,
        initial_state_mean=model.m0,
        initial_state_covariance=model.P0,
    )
    return kf.smooth(y)[0]


def median_ms(fn, reps):
    times, out = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        times.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(times)), out


def stages(model, y):
    """Our time split into build, schedule, run and read."""
    t0 = time.perf_counter()
    chain = build_graph(model, y)
    t1 = time.perf_counter()
    sched = chain_schedule(chain, "rts")
    t2 = time.perf_counter()
    post = fg.run(chain.graph, sched)
    t3 = time.perf_counter()
    _read_smoother(chain, post, "rts")
    t4 = time.perf_counter()
    return {
        "build_ms": 1e3 * (t1 - t0),
        "schedule_ms": 1e3 * (t2 - t1),
        "run_ms": 1e3 * (t3 - t2),
        "read_ms": 1e3 * (t4 - t3),
        "messages": len(sched),
    }


def progress(i, k, label):
    bar = "#" * i + "." * (k - i)
    print(f"\r[{bar}] {label:<40}", end="", file=sys.stderr, flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--profile", action="store_true", help="print a cProfile summary of ours on n4_T1000")
    args = ap.parse_args(argv)
    reps = {100: 3, 1000: 2, 10000: 1} if args.quick else {100: 9, 1000: 5, 10000: 3}
    results, split = {}, {}
    steps = len(CASES) * 4
    k = 0
    for key, n, m, T in CASES:
        model = random_model(n, m, seed=n * 1000 + T)
        y = simulate(model, T, seed=1).y
        r = reps[T]
        progress(k, steps, f"{key}: ours")
        ours_ms, ours = median_ms(lambda model=model, y=y: kalman_smoother(model, y), r)
        k += 1
        progress(k, steps, f"{key}: filterpy")
        fp_ms, fp = median_ms(lambda model=model, y=y: run_filterpy(model, y), r)
        k += 1
        progress(k, steps, f"{key}: pykalman")
        pk_ms, pk = median_ms(lambda model=model, y=y: run_pykalman(model, y), r)
        k += 1
        progress(k, steps, f"{key}: numpy loop")
        np_ms, (nm, _) = median_ms(
            lambda mo=model, y=y: numpy_rts(mo.A, mo.C, mo.Q, mo.R, mo.m0, mo.P0, y), r
        )
        k += 1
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
    print("Where our time goes (one run; build = build_graph, schedule = fgraph.schedule, run = fgraph.run,")
    print("read = marginals, cross-covariances and filter read-out)")
    head = f"{'case':<11} {'messages':>8} {'build':>9} {'schedule':>9} {'run':>9} {'read':>9}   {'us/message':>10}"
    print(head)
    print("-" * len(head))
    for key, s in split.items():
        total = s["build_ms"] + s["schedule_ms"] + s["run_ms"] + s["read_ms"]
        print(
            f"{key:<11} {s['messages']:>8d} {s['build_ms']:>9.1f} {s['schedule_ms']:>9.1f} {s['run_ms']:>9.1f} "
            f"{s['read_ms']:>9.1f}   {1e3 * total / s['messages']:>10.1f}"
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
