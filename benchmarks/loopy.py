"""Loopy belief propagation on an ``n x n`` grid against a scipy sparse exact solve, side by side in one run.

The grid is the one of ``examples/loopy.py``: every cell ``x[i, j]`` observed with noise (variance 0.3),
neighbouring cells tied by a smoothness factor (their difference, a subtraction node, observed to be 0 with
variance 0.3). Rows of the table:

``loopy_bp``
    :func:`fgraph.loopy_bp` with its default schedule, to ``tol = 1e-10`` from vague messages (graph
    building excluded, timed separately), best of ``--repeat`` runs.
``loopy_bp sweep``
    The same with ``schedule="sweep"`` (the forward-backward sweep in breadth-first order), where the
    installed fgraph has the option.
``fgraph exact``
    ``fgraph.infer(graph, cells, method="exact")`` (:mod:`fgraph.inference.exact`): the exact posterior
    from the graph's declared factors, means and the cells' variances; its largest gap to scipy's.
``scipy sparse``
    The exact posterior from the grid's precision matrix (built with scipy.sparse, independent of the
    graph): the means by one sparse LU solve, the marginal variances from the same factorisation (columns
    of the inverse in blocks, their diagonal kept).

Each loopy row gives iterations, seconds (RuntimeWarnings ignored; they are counted in a run of their
own), messages computed per second (:attr:`LoopyResult.computed`; for an fgraph without it, every message
twice per iteration), the largest gap of its means to the exact ones, and the range of its variances over
the exact ones (Gaussian loopy BP's variances are too small on loopy graphs).

Usage: ``python benchmarks/loopy.py [--size 30] [--repeat 3] [--damping 0.0] [--profile]``

Prints the table and, as its LAST line, one JSON object: ``grid``, ``loopy_bp_s``, ``loopy_bp_iterations``,
``loopy_bp_converged``, ``messages_per_s``, ``max_mean_error``, ``var_ratio_min``, ``var_ratio_max``,
``runtime_warnings``, ``exact_sparse_s`` (means and variances), ``sparse_means_s`` (the means alone),
``loopy_over_sparse``, ``build_s``, ``sweep_s`` / ``sweep_iterations`` (null where the schedule option is
missing), and ``exact_s``, ``exact_max_error``, ``exact_over_sparse``. Run against another checkout (e.g. the code before a change) by copying the script into its
``benchmarks/``: it imports the fgraph of the checkout it sits in.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import cProfile
import importlib.util
import inspect
import json
import pstats
import sys
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import fgraph as fg
from benchmarks._peers import best_of as _best  # noqa: E402

def _example():
    """The grid of ``examples/loopy.py`` (its builder, variances and neighbour pairs), loaded by path: this
    script is a module ``loopy`` too."""
    path = Path(__file__).resolve().parents[1] / "examples" / "loopy.py"
    sys.path.insert(0, str(path.parent))  # (the example imports its folder's _common)
    spec = importlib.util.spec_from_file_location("loopy_example", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_EX = _example()
OBS_VAR, SMOOTH_VAR = _EX.OBS_VAR, _EX.SMOOTH_VAR
neighbour_pairs, grid_graph = _EX.neighbour_pairs, _EX.grid_graph


def precision_matrix(n: int):
    """The grid's posterior precision matrix (scipy.sparse, CSC)."""
    N = n * n
    rows, cols = [], []
    for (i, j), (k, l) in neighbour_pairs(n):
        rows.append(i * n + j)
        cols.append(k * n + l)
    rows, cols = np.array(rows), np.array(cols)
    pairs = np.arange(len(rows))
    signs = np.r_[np.ones(len(rows)), -np.ones(len(rows))]
    D = sp.csr_matrix((signs, (np.r_[pairs, pairs], np.r_[rows, cols])), shape=(len(rows), N))
    return (sp.identity(N) / OBS_VAR + D.T @ D / SMOOTH_VAR).tocsc()


def sparse_means(y: np.ndarray):
    """The exact posterior means alone: one sparse solve."""
    return spla.spsolve(precision_matrix(y.shape[0]), y.reshape(-1) / OBS_VAR).reshape(y.shape)


def exact_sparse(y: np.ndarray, block: int = 512):
    """Exact posterior means and marginal variances from the sparse precision matrix (one LU)."""
    n = y.shape[0]
    N = n * n
    lu = spla.splu(precision_matrix(n))
    mean = lu.solve(y.reshape(-1) / OBS_VAR)
    var = np.empty(N)
    for s in range(0, N, block):
        cols = np.arange(s, min(s + block, N))
        E = np.zeros((N, len(cols)))
        E[cols, np.arange(len(cols))] = 1.0
        var[cols] = lu.solve(E)[cols, np.arange(len(cols))]
    return mean.reshape(n, n), var.reshape(n, n)


def _loopy(g, n, repeat, damping, profile, **kw):
    def run():
        return fg.loopy_bp(g, max_iter=1000, tol=1e-10, damping=damping, **kw)

    if profile:
        prof = cProfile.Profile()
        prof.enable()
        run()
        prof.disable()
        pstats.Stats(prof, stream=sys.stdout).sort_stats("tottime").print_stats(25)
    with warnings.catch_warnings(record=True) as caught:  # counted in a run of its own (recording is slow)
        warnings.simplefilter("always", RuntimeWarning)
        run()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        secs, res = _best(run, repeat)
    computed = getattr(res, "computed", 0) or 2 * len(res.order) * res.iterations  # before: sweep and back
    mean = np.array([[res.marginal(f"x{i}_{j}").mean[0] for j in range(n)] for i in range(n)])
    var = np.array([[res.marginal(f"x{i}_{j}").cov[0, 0] for j in range(n)] for i in range(n)])
    return dict(s=secs, res=res, mean=mean, var=var, rate=computed / secs, warnings=len(caught))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=30)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--damping", type=float, default=0.0)
    p.add_argument("--profile", action="store_true",
                   help="print the 25 costliest functions of one loopy_bp run")
    args = p.parse_args(argv)
    n = args.size
    rng = np.random.default_rng(3)
    u = np.linspace(0.0, 1.0, n)
    truth = 2.0 * np.sin(3.0 * u)[:, None] * np.cos(2.0 * u)[None, :]
    y = truth + np.sqrt(OBS_VAR) * rng.standard_normal((n, n))
    build, g = _best(lambda: grid_graph(y), 1)
    sparse_s, (emean, evar) = _best(lambda: exact_sparse(y), args.repeat)
    means_s, smean = _best(lambda: sparse_means(y), args.repeat)
    assert np.allclose(smean, emean, rtol=0, atol=1e-10)
    runs = {"loopy_bp": _loopy(g, n, args.repeat, args.damping, args.profile)}
    if "schedule" in inspect.signature(fg.loopy_bp).parameters:
        runs["loopy_bp sweep"] = _loopy(g, n, args.repeat, args.damping, False, schedule="sweep")

    print(f"grid {n} x {n}: {n * n} unknowns; {len(g.nodes)} nodes, {len(g.edges)} edges; graph built in "
          f"{build:.2f} s; damping {args.damping}")
    print(f"{'method':<16}{'iterations':>11}{'seconds':>10}{'messages/s':>12}{'max |mean err|':>16}"
          f"{'var / exact':>16}{'warnings':>10}")
    for name, r in runs.items():
        ratio = r["var"] / evar
        err = float(np.max(np.abs(r["mean"] - emean)))
        r.update(err=err, rmin=float(ratio.min()), rmax=float(ratio.max()))
        state = "" if r["res"].converged else " (not converged)"
        print(f"{name:<16}{r['res'].iterations:>11}{r['s']:>10.3f}{r['rate']:>12.0f}{err:>16.2e}"
              f"{r['rmin']:>8.3f}-{r['rmax']:<7.3f}{r['warnings']:>10}{state}")
    print(f"{'scipy sparse':<16}{'':>11}{sparse_s:>10.4f}{'':>12}{'(exact)':>16}{'1':>16}"
          f"   (means alone: {means_s:.4f} s)")
    main_run = runs["loopy_bp"]
    plan = getattr(main_run["res"], "plan", "")
    if plan:
        print(f"loopy_bp plan: {plan}")
    print(f"loopy_bp / scipy sparse: {main_run['s'] / sparse_s:.0f} x (means and variances), "
          f"{main_run['s'] / means_s:.0f} x (the means alone)")
    sweep = runs.get("loopy_bp sweep")
    cells = [f"x{i}_{j}" for i in range(n) for j in range(n)]

    def exact():
        post = fg.infer(g, cells, method="exact")
        ms = [post.marginal(c) for c in cells]
        return (np.array([m.mean[0] for m in ms]).reshape(n, n), np.array([m.cov[0, 0] for m in ms]).reshape(n, n))

    exact_s, (xm, xv) = _best(exact, args.repeat)
    exact_err = max(float(np.max(np.abs(xm - emean))), float(np.max(np.abs(xv - evar))))
    print(f"fgraph exact: {exact_s:.3f} s (means and variances), largest gap to scipy's {exact_err:.1e}; "
          f"{exact_s / sparse_s:.0f} x scipy sparse")
    print(json.dumps({
        "grid": n, "loopy_bp_s": round(main_run["s"], 4), "loopy_bp_iterations": main_run["res"].iterations,
        "loopy_bp_converged": bool(main_run["res"].converged), "messages_per_s": round(main_run["rate"]),
        "max_mean_error": main_run["err"], "var_ratio_min": round(main_run["rmin"], 4),
        "var_ratio_max": round(main_run["rmax"], 4), "runtime_warnings": main_run["warnings"],
        "exact_sparse_s": round(sparse_s, 5), "sparse_means_s": round(means_s, 5),
        "loopy_over_sparse": round(main_run["s"] / sparse_s, 1),
        "build_s": round(build, 3), "sweep_s": None if sweep is None else round(sweep["s"], 4),
        "sweep_iterations": None if sweep is None else sweep["res"].iterations,
        "exact_s": round(exact_s, 4), "exact_max_error": exact_err, "exact_over_sparse": round(exact_s / sparse_s, 1),
    }))


if __name__ == "__main__":
    main()
