"""Nonlinear smoothers on two standard problems, and the unscented smoother's speed against filterpy.

* **UNGM**, the univariate nonstationary growth model (Kitagawa 1996; Sarkka 2013, Ex. 5.1):
  ``x[t+1] = x/2 + 25 x / (1 + x^2) + 8 cos(1.2 t) + w``, ``y = x^2 / 20 + v``, ``Q = 10``, ``R = 1``,
  ``x[0] ~ N(0, 5)``, T = 100.
* **Bearings-only coordinated turn** (Sarkka 2013, Ex. 4.3 / 5.x): state ``(px, py, vx, vy, omega)``, two
  bearing sensors, T = 100 steps of 0.1 s.

For each, ``--runs`` Monte-Carlo runs (default 100) of EKS (linearised about the filter's densities), IEKS
(the linearisation iterated about the posterior, Gauss-Newton without a line search, 10 relinearisations at
most), UKS, CKS, GHKS (degree 3) and IPLS (cubature, 10 relinearisations at most): the RMSE of the smoothed means and the NEES per state dimension (1 for a
consistent smoother), averaged over steps and runs. Then the times at T = 1,000 (n = 4, m = 2): filterpy's
``UnscentedKalmanFilter.batch_filter`` + ``rts_smoother`` against ``kalman.unscented_smoother`` and IPLS,
measured in the same run, with a bare numpy unscented filter and RTS smoother (:func:`numpy_uks`) as the
floor of any sequential numpy implementation; the ten relinearised passes of IPLS are timed alone, from
one first pass. Last line: one JSON object with ``ungm_rmse`` (per method), ``bearings_rmse``,
``*_nees``, ``ipls_T1000_ms``, ``ipls_10_iterations_ms``, ``ukf_rts_T1000_filterpy_ms``,
``uks_T1000_ours_ms``, ``uks_T1000_numpy_floor_ms``, ``uks_T1000_numpy_floor_gap``. ``--quick``: 10
runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import fgraph as fg  # noqa: E402
from kalman import (  # noqa: E402
    NonlinearSSM,
    build_nonlinear_chain,
    posterior_linearization_smoother,
    sigma_point_smoother,
)
from benchmarks._peers import best_of  # noqa: E402
from tests.kalman.test_sigma import coupled, simulate  # noqa: E402

METHODS = ("EKS", "IEKS", "UKS", "CKS", "GHKS", "IPLS")


# --------------------------------------------------------------------------- the problems
def ungm():
    def f(x, t):
        return 0.5 * x + 25 * x / (1 + x**2) + 8 * np.cos(1.2 * t)

    def h(x, t):
        return x**2 / 20

    return NonlinearSSM(f=f, h=h, Q=10.0, R=1.0, m0=[0.0], P0=5.0), "complex"


SENSORS = np.array([[-1.5, 0.5], [1.0, 1.0]])


def bearings(dt=0.1):
    def f(x, u=None):
        px, py, vx, vy, w = (x[..., i] for i in range(5))
        wt = w * dt
        small = np.abs(np.real(wt)) < 1e-6
        ws = np.where(small, 1.0, w)
        s = np.where(small, dt - wt**2 * dt / 6, np.sin(wt) / ws)
        c = np.where(small, wt * dt / 2, (1 - np.cos(wt)) / ws)
        return np.stack([px + s * vx - c * vy, py + c * vx + s * vy, np.cos(wt) * vx - np.sin(wt) * vy,
                         np.sin(wt) * vx + np.cos(wt) * vy, w], axis=-1)

    def h(x, u=None):
        return np.stack([np.arctan2(x[..., 1] - sy, x[..., 0] - sx) for sx, sy in SENSORS], axis=-1)

    q = 0.1
    Qblock = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) * q
    Q = np.zeros((5, 5))
    Q[np.ix_([0, 2], [0, 2])] = Qblock
    Q[np.ix_([1, 3], [1, 3])] = Qblock
    Q[4, 4] = 0.01 * dt
    return NonlinearSSM(f=f, h=h, Q=Q, R=0.05**2 * np.eye(2), m0=[0.0, 0.0, 1.0, 0.0, 0.0],
                        P0=np.diag([0.1, 0.1, 0.1, 0.1, 0.1])), "fd"


def sample(model, T, rng, u=None):
    x = rng.multivariate_normal(model.m0, model.P0)
    xs, ys = [], []
    for t in range(T):
        ut = () if u is None else (u[t],)
        xs.append(x)
        ys.append(np.atleast_1d(model.h(x, *ut)) + rng.multivariate_normal(np.zeros(model.m), model.R))
        x = np.atleast_1d(model.f(x, *ut)) + rng.multivariate_normal(np.zeros(model.n), model.Q)
    return np.array(xs), np.array(ys)


def run_method(name, model, y, u, jac):
    lin = fg.Linearization(jacobian=jac)
    if name == "EKS":
        return sigma_point_smoother(model, y, u, approximation=lin)
    if name == "IEKS":  # Gauss-Newton: the linearisation iterated about the posterior, 10 times at most
        return sigma_point_smoother(model, y, u, approximation=lin, iterations=10, tol=1e-8)
    if name == "UKS":
        return sigma_point_smoother(model, y, u, approximation=fg.Unscented())
    if name == "CKS":
        return sigma_point_smoother(model, y, u, approximation=fg.Cubature())
    if name == "GHKS":
        return sigma_point_smoother(model, y, u, approximation=fg.GaussHermite(3))
    return posterior_linearization_smoother(model, y, u, approximation="cubature", iterations=10, tol=1e-8)


def monte_carlo(problem, runs, T=100, seed=0):
    model, jac = problem()
    rng = np.random.default_rng(seed)
    err = {k: [] for k in METHODS}
    nees = {k: [] for k in METHODS}
    fails = {k: 0 for k in METHODS}
    for r in range(runs):
        u = np.arange(T, dtype=float)[:, None] if problem is ungm else None
        x, y = sample(model, T, rng, u)
        for name in METHODS:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    res = run_method(name, model, y, u, jac)
            except fg.FGraphError:
                fails[name] += 1
                continue
            d = res.smoothed_means - x
            err[name].append(np.mean(d**2))
            nees[name].append(np.mean(np.einsum("ti,tij,tj->t", d, np.linalg.inv(res.smoothed_covs), d)) / model.n)
        print(f"  {problem.__name__}: run {r + 1}/{runs}", end="\r", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    rmse = {k: float(np.sqrt(np.mean(v))) if v else float("nan") for k, v in err.items()}
    median = {k: float(np.median(np.sqrt(v))) if v else float("nan") for k, v in err.items()}
    mean_nees = {k: float(np.mean(v)) if v else float("nan") for k, v in nees.items()}
    return rmse, median, mean_nees, fails


# --------------------------------------------------------------------------- speed at T = 1,000
def filterpy_uks(model, y):
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    pts = MerweScaledSigmaPoints(model.n, alpha=1.0, beta=0.0, kappa=0.0)
    ukf = UnscentedKalmanFilter(dim_x=model.n, dim_z=model.m, dt=1.0, hx=model.h,
                                fx=lambda x, dt: model.f(x), points=pts)
    ukf.x, ukf.P, ukf.Q, ukf.R = np.array(model.m0, float), np.array(model.P0, float), model.Q, model.R
    xs, Ps = ukf.batch_filter(y)[:2]
    return ukf.rts_smoother(xs, Ps)


def numpy_uks(model, y, kappa=0.0):
    """The floor of any sequential numpy implementation: a bare unscented filter and RTS smoother for this
    model (``alpha = 1``, ``beta = 0``, the update's points drawn from the predicted density, as ours), no
    checks, no missing data, written here for the timing only."""
    n = model.n
    w = np.full(2 * n + 1, 0.5 / (n + kappa))
    w[0] = kappa / (n + kappa)
    E = np.vstack([np.zeros(n), np.eye(n), -np.eye(n)]) * np.sqrt(n + kappa)
    T = len(y)
    mf, Pf = np.empty((T, n)), np.empty((T, n, n))
    mp, Pp, G = np.empty((T, n)), np.empty((T, n, n)), np.empty((T, n, n))
    x, P = np.asarray(model.m0, float), np.asarray(model.P0, float)
    for t in range(T):
        X = x + E @ np.linalg.cholesky(P).T
        Z = model.h(X)
        z = w @ Z
        dZ, dX = Z - z, X - x
        S = (dZ.T * w) @ dZ + model.R
        K = np.linalg.solve(S, ((dX.T * w) @ dZ).T).T
        x, P = x + K @ (y[t] - z), P - K @ S @ K.T
        mf[t], Pf[t] = x, P
        X = x + E @ np.linalg.cholesky(P).T
        F = model.f(X)
        x = w @ F
        dF, dX = F - x, X - mf[t]
        P = (dF.T * w) @ dF + model.Q
        G[t] = np.linalg.solve(P, ((dX.T * w) @ dF).T).T
        mp[t], Pp[t] = x, P
    ms, Ps = mf.copy(), Pf.copy()
    for t in range(T - 2, -1, -1):
        ms[t] = mf[t] + G[t] @ (ms[t + 1] - mp[t])
        Ps[t] = Pf[t] + G[t] @ (Ps[t + 1] - Pp[t]) @ G[t].T
    return ms, Ps


def speed(repeat):
    """Each timing the best of ``repeat``, the contenders taking turns in every round (so that they meet
    the same load)."""
    model = coupled()
    y = simulate(model, 1000, seed=1)
    chain = build_nonlinear_chain(model, y, approximation=fg.Cubature())
    first = fg.chain.linearize_chain(chain)
    start = (first, fg.run(first))
    runs = {
        "ukf_rts_T1000_filterpy_ms": lambda: filterpy_uks(model, y),
        "uks_T1000_ours_ms": lambda: sigma_point_smoother(model, y, approximation=fg.Unscented(kappa=0.0)),
        "uks_T1000_numpy_floor_ms": lambda: numpy_uks(model, y),
        "ipls_T1000_ms": lambda: posterior_linearization_smoother(model, y, iterations=10, tol=0.0),
        "ipls_10_iterations_ms": lambda: fg.chain.iterate_chain(chain, iterations=10, tol=0.0, run=fg.run,
                                                               start=start),
    }
    best = {k: np.inf for k in runs}
    for _ in range(repeat):
        for k, fn in runs.items():
            best[k] = min(best[k], 1e3 * best_of(fn, 1)[0])
    ours = sigma_point_smoother(model, y, approximation=fg.Unscented(kappa=0.0)).smoothed_means
    floor = numpy_uks(model, y)[0]
    best["uks_T1000_numpy_floor_gap"] = float(np.abs(ours - floor).max() / np.abs(floor).max())
    return best


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--quick", action="store_true", help="10 runs, one timing repeat")
    args = ap.parse_args(argv)
    runs = 10 if args.quick else args.runs
    out = {}
    for problem in (ungm, bearings):
        rmse, median, nees, fails = monte_carlo(problem, runs)
        key = problem.__name__
        print(f"\n{key} ({runs} runs, T = 100): RMSE over all runs, the median run's RMSE (a few divergent runs "
              f"dominate the first), NEES per state dimension (1 = consistent)")
        print(f"  {'method':6s} {'RMSE':>10s} {'median':>10s} {'NEES/n':>10s} {'failed':>7s}")
        for k in METHODS:
            print(f"  {k:6s} {rmse[k]:10.4f} {median[k]:10.4f} {nees[k]:10.3f} {fails[k]:7d}")
        out[f"{key}_rmse"] = rmse
        out[f"{key}_median_rmse"] = median
        out[f"{key}_nees"] = nees
    t = speed(1 if args.quick else 3)
    fp = t["ukf_rts_T1000_filterpy_ms"]
    print("\nT = 1,000, n = 4, m = 2 (best of the repeats, taking turns in the same run):")
    print(f"  filterpy UKF + RTS smoother       {fp:9.1f} ms")
    print(f"  ours, unscented smoother          {t['uks_T1000_ours_ms']:9.1f} ms  "
          f"({fp / t['uks_T1000_ours_ms']:.2f}x filterpy; target 10x)")
    print(f"  a bare numpy UKF + RTS loop       {t['uks_T1000_numpy_floor_ms']:9.1f} ms  "
          f"({fp / t['uks_T1000_numpy_floor_ms']:.2f}x filterpy: the floor of a sequential numpy filter; "
          f"its means equal ours to {t['uks_T1000_numpy_floor_gap']:.1e} of their scale)")
    print(f"  ours, IPLS (cubature first pass + 10 relinearisations) {t['ipls_T1000_ms']:9.1f} ms")
    print(f"  ten relinearised passes alone     {t['ipls_10_iterations_ms']:9.1f} ms  "
          f"({t['ipls_10_iterations_ms'] / fp:.2f} of one filterpy pass; target < 1)")
    out.update(t)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
