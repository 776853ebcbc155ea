"""How the chain strategies scale: the default plan against every strategy and a plain numpy RTS loop.

A random Kalman model with ``n`` states and ``m = n / 2`` observations is smoothed at horizon ``T``, time
invariant (``ti``) and with a transition per step (``tv``), by :func:`kalman.kalman_smoother` with each
``strategy=`` (``auto``, ``sequential``, ``parallel``, ``steady-state``, ``blocked``) and by a numpy RTS loop
(a filter and the RTS recursion, one step at a time, ``solve`` for the gains). Each time is the best of a
few runs, the strategies and the loop timed in turn. Cells whose arrays would not fit a memory budget (``T n^2`` above ``--budget``) are skipped, and
the sequential sweep and the numpy loop are timed only up to ``--seq-max`` steps (they take ``O(T)``
Python steps; their time is then extrapolated from that horizon and marked so).

Usage::

    python benchmarks/scaling.py [--quick] [--n 2,4,8] [--T 100,1000] [--budget 2e7] [--seq-max 10000]

Prints a table per cell and, as the last line, one JSON object with a key per cell,
``"{ti|tv}_n{n}_T{T}"``, holding the seconds of every strategy, ``numpy_rts``, the strategy the default
ran, ``default_over_fastest`` and ``default_over_numpy``, and the lists ``cells_over_1.1x_fastest`` and
``cells_slower_than_numpy`` (the issue's targets: both empty). ``--quick`` runs n in 2, 8, 32 and T in 100,
1,000 only (the full grid takes long on a shared machine).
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

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from kalman import LGSSM, kalman_smoother, simulate  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _peers import numpy_rts as _peers_rts  # noqa: E402

STRATEGIES = ("auto", "sequential", "parallel", "steady-state", "blocked")


def model(n: int, T: int, tv: bool, seed: int = 0) -> LGSSM:
    rng = np.random.default_rng(seed)
    m = max(1, n // 2)

    def rot():
        Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
        return 0.97 * Q

    A = np.stack([rot() for _ in range(min(T - 1, 64))]) if tv else rot()
    if tv:  # a transition per step (T - 1 of them): 64 rotations repeated (building all would dominate the set-up)
        A = np.concatenate([A] * (-(-(T - 1) // 64)))[:T - 1]
    return LGSSM(A=A, C=rng.standard_normal((m, n)), Q=0.1 * np.eye(n), R=0.5 * np.eye(m), m0=np.zeros(n),
                 P0=np.eye(n))


def numpy_rts(model: LGSSM, y: np.ndarray):
    """The plain filter and RTS smoother of the benchmarks (:func:`_peers.numpy_rts`)."""
    return _peers_rts(model.A, model.C, model.Q, model.R, model.m0, model.P0, y)


def best(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def cell(n: int, T: int, tv: bool, reps: int, seq_max: int) -> dict:
    mod = model(n, T, tv)
    y = simulate(mod, T, seed=1).y
    out: dict = {}
    runs = {}  # what is timed at this cell's horizon, round-robin so that the machine's load drifts over all
    for s in STRATEGIES:
        if s == "steady-state" and tv:
            continue
        if s == "sequential" and T > seq_max:
            short = model(n, seq_max, tv)
            ys = simulate(short, seq_max, seed=1).y
            out[s] = best(lambda mod=short, y=ys, s=s: kalman_smoother(mod, y, strategy=s), 1) * T / seq_max
            out[s + "_extrapolated"] = True
            continue
        runs[s] = lambda s=s: kalman_smoother(mod, y, strategy=s)
    ran = kalman_smoother(mod, y, strategy="auto").plan.strategy
    if T > seq_max:
        short = model(n, seq_max, tv)
        ys = simulate(short, seq_max, seed=1).y
        out["numpy_rts"] = best(lambda: numpy_rts(short, ys), 1) * T / seq_max
        out["numpy_rts_extrapolated"] = True
    else:
        runs["numpy_rts"] = lambda: numpy_rts(mod, y)
    for f in runs.values():  # once untimed: schedules derived, caches warm
        f()
    for _ in range(reps):
        for s, f in runs.items():
            out[s] = min(out.get(s, np.inf), best(f, 1))
    times = {k: v for k, v in out.items() if k in STRATEGIES and k != "auto"}
    out["default_ran"] = ran
    out["default_over_fastest"] = out["auto"] / min(times.values())
    out["default_over_numpy"] = out["auto"] / out["numpy_rts"]
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="n in 2, 8, 32 and T in 100, 1,000, two runs each")
    ap.add_argument("--n", default="2,4,8,16,32,64")
    ap.add_argument("--T", default="100,1000,10000,100000")
    ap.add_argument("--budget", type=float, default=2e7, help="largest T n^2 timed (memory)")
    ap.add_argument("--seq-max", type=int, default=10_000, help="longest horizon the O(T) loops are timed at")
    args = ap.parse_args(argv)
    ns = [2, 8, 32] if args.quick else [int(v) for v in args.n.split(",")]
    Ts = [100, 1000] if args.quick else [int(v) for v in args.T.split(",")]
    reps = 2 if args.quick else 3
    results: dict = {}
    print(f"{'cell':18s} " + " ".join(f"{s:>12s}" for s in STRATEGIES) + f" {'numpy_rts':>10s}  default ran, /fastest, /numpy")
    for tv in (False, True):
        for n in ns:
            for T in Ts:
                key = f"{'tv' if tv else 'ti'}_n{n}_T{T}"
                if T * n * n > args.budget:
                    print(f"{key:18s} skipped: T n^2 = {T * n * n:.2g} above the budget {args.budget:g}")
                    continue
                r = cell(n, T, tv, reps, args.seq_max)
                results[key] = r
                row = " ".join(f"{r[s]:12.4f}" if s in r else f"{'-':>12s}" for s in STRATEGIES)
                print(f"{key:18s} {row} {r['numpy_rts']:10.4f}  {r['default_ran']}, "
                      f"{r['default_over_fastest']:.2f}x, {r['default_over_numpy']:.2f}x", flush=True)
    slow = sorted(k for k, r in results.items() if r["default_over_fastest"] > 1.1)
    behind = sorted(k for k, r in results.items() if r["default_over_numpy"] > 1.0)
    print(f"default within 1.1x of the fastest strategy: {len(results) - len(slow)} of {len(results)} cells"
          + (f" (not: {', '.join(slow)})" if slow else ""))
    print(f"default not slower than the numpy RTS loop: {len(results) - len(behind)} of {len(results)} cells"
          + (f" (slower: {', '.join(behind)})" if behind else ""))
    results["cells_over_1.1x_fastest"] = slow
    results["cells_slower_than_numpy"] = behind
    print(json.dumps(results))
    return results


if __name__ == "__main__":
    main()
