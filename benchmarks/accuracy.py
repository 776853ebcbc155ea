"""Accuracy of the default paths in hard numerical regimes against 50-digit references.

Kalman filtering and smoothing (n = 3, m = 2) with observation noise ``R = r I`` from 1e-6 down to 1e-14,
at T = 2,000 and 10,000, against a decimal Kalman filter and RTS smoother (``tests/precise.py``); LQR
(n = 3, m = 2, T = 200) with state weight ``q I`` and input weight ``r I`` at ratios up to 1e16, against a
decimal Riccati recursion. Each row gives the largest error relative to the reference's scale, the
strategy that ran and, where the time-parallel scan handed over, why.

Usage::

    python benchmarks/accuracy.py [--quick]

The last line is one JSON object: ``kalman_T{T}_r{r}_max_rel_err``, ``kalman_T{T}_r{r}_loglik_abs_err`` and
``lqr_q{q}_r{r}_K_rel_err`` for every case, and ``worst_kalman_rel_err``, ``worst_lqr_K_rel_err``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from i2c.lqr import LQRProblem, solve_lqr  # noqa: E402
from kalman import LGSSM, kalman_smoother, simulate  # noqa: E402
from tests.precise import kalman as precise_kalman  # noqa: E402
from tests.precise import riccati as precise_riccati  # noqa: E402


def kalman_case(T: int, r: float) -> dict:
    rng = np.random.default_rng(0)
    n, m = 3, 2
    Qo, _ = np.linalg.qr(rng.standard_normal((n, n)))
    model = LGSSM(A=0.95 * Qo, C=rng.standard_normal((m, n)), Q=0.1 * np.eye(n), R=r * np.eye(m),
                  m0=np.zeros(n), P0=np.eye(n))
    y = simulate(model, T, seed=1).y
    t0 = time.perf_counter()
    ks = kalman_smoother(model, y)
    secs = time.perf_counter() - t0
    ref = precise_kalman(model.A, model.C, model.Q, model.R, model.m0, model.P0, y)

    def rel(a, b):
        return float(np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b))))

    err = max(rel(ks.filter.filtered_means, ref["filtered_means"]), rel(ks.filter.filtered_covs, ref["filtered_covs"]),
              rel(ks.smoothed_means, ref["smoothed_means"]), rel(ks.smoothed_covs, ref["smoothed_covs"]))
    return {"err": err, "ll": abs(float(ks.log_likelihood) - ref["log_likelihood"]), "ref_ll": ref["log_likelihood"],
            "plan": ks.plan, "s": secs}


def lqr_case(q: float, r: float) -> dict:
    rng = np.random.default_rng(1)
    n, m, T = 3, 2, 200
    p = LQRProblem(A=np.eye(n) + 0.1 * rng.standard_normal((n, n)), B=rng.standard_normal((n, m)), Q=q * np.eye(n),
                   R=r * np.eye(m), x0=rng.standard_normal(n), horizon=T)
    t0 = time.perf_counter()
    sol = solve_lqr(p, trajectory=None)
    secs = time.perf_counter() - t0
    Kd, _ = precise_riccati(p.A[0], p.B[0], p.Q[0], p.R[0], p.Qf, T)
    return {"err": float(np.max(np.abs(sol.K - Kd)) / np.max(np.abs(Kd))), "plan": sol.posterior.plan, "s": secs}


def _why(plan) -> str:
    return "" if plan.fallback is None else plan.fallback.split(":")[0]


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="T = 2,000 only")
    args = ap.parse_args(argv)
    out: dict = {}
    print(f"{'case':34s} {'max rel err':>12s} {'|dloglik|':>10s} {'s':>6s}  strategy (why it handed over)")
    worst_k = 0.0
    for T in (2000,) if args.quick else (2000, 10_000):
        for r in (1e-6, 1e-9, 1e-12, 1e-14):
            res = kalman_case(T, r)
            key = f"kalman_T{T}_r{r:g}"
            out[f"{key}_max_rel_err"], out[f"{key}_loglik_abs_err"] = res["err"], res["ll"]
            worst_k = max(worst_k, res["err"], res["ll"] / max(1.0, abs(res["ref_ll"])))
            print(f"Kalman T={T:<6d} R={r:<8g}          {res['err']:12.2e} {res['ll']:10.2e} {res['s']:6.2f}  "
                  f"{res['plan'].strategy} {_why(res['plan'])}", flush=True)
    worst_l = 0.0
    for q, r in ((1.0, 1.0), (1e8, 1e-8), (1e4, 1e-12), (1e-4, 1e4)):
        res = lqr_case(q, r)
        out[f"lqr_q{q:g}_r{r:g}_K_rel_err"] = res["err"]
        worst_l = max(worst_l, res["err"])
        print(f"LQR Q={q:<6g} R={r:<8g}               {res['err']:12.2e} {'':>10s} {res['s']:6.2f}  "
              f"{res['plan'].strategy} {_why(res['plan'])}", flush=True)
    out["worst_kalman_rel_err"], out["worst_lqr_K_rel_err"] = worst_k, worst_l
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
