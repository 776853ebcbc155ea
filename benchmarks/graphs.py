"""Graphs of real size: trees by the batched plan, grids by loopy BP and the exact method, against scipy.

Rows of the table, all measured in this run:

``tree4000``
    An unrolled random walk of 4,000 steps (``Chain.unroll()`` of a section ``x' = a x + w`` with the state
    observed through a measurement ``y = x + v``: 40,001 messages): build, schedule, and run by the
    sequential and the batched plan (``fg.run(..., plan=...)``; the batched plan scans the walk's long path,
    :mod:`fgraph.inference.paths`), messages per second of each run and end to end (build + schedule +
    the first batched run, which compiles the plan), with the largest gap between the two runs' marginals
    (means and covariances) and the relative gap of their log evidence.
``random tree``
    A random tree of 4,000 scalar variables (each new one attached to a random earlier one through a sum
    with process noise, every one observed): the same columns.
``grid30 loopy``
    :func:`fgraph.loopy_bp` on the 30 x 30 grid of ``examples/loopy.py`` (``benchmarks/loopy.py`` has the
    details), to ``tol = 1e-10``.
``gridN exact`` / ``gridN sparse``
    ``fgraph.infer(grid, cells, method="exact")`` with every cell's marginal (``post.marginals(cells)``: means
    and variances) and the log evidence, against one scipy sparse LU solve of the means alone from the grid's
    precision matrix (built independently of the graph), for N = 100 and 300; their ratio, the largest gap
    of the exact means to scipy's, and how the selected inversion ran (numba or numpy). The graph's build
    (``examples/loopy.py``'s builder) is timed apart: it is not part of either solve. The exact method and
    scipy's solve alternate, best of 5 (100 x 100) and of 2 (300 x 300), so that both meet the same load.
``GTSAM``
    Where ``gtsam`` is importable (it is not a dependency), its linear ``GaussianFactorGraph`` on the same
    grid, eliminated for the means.

Usage: ``python benchmarks/graphs.py [--quick] [--no-300]`` (``--quick``: one repeat and no 300 x 300 grid;
``--no-300``: no 300 x 300 grid, whose graph of 540,000 nodes takes about a minute to build). The 300 x 300
grid is also skipped when the 100 x 100 one takes more than :data:`SKIP_300_AFTER_S`.

Prints the table and, as its LAST line, one JSON object with ``tree4000_messages_per_s`` (the batched run),
``tree4000_sequential_messages_per_s``, ``tree4000_end_to_end_messages_per_s``, ``tree4000_build_s``,
``tree4000_schedule_s``, ``tree4000_max_gap``, ``tree4000_log_evidence_rel_gap``, ``random_tree_messages_per_s``,
``random_tree_sequential_messages_per_s``, ``grid30_loopy_s``, ``grid100_exact_s``,
``grid100_sparse_solve_s``, ``grid100_exact_over_sparse``, ``grid100_build_s``, ``grid300_exact_s``,
``grid300_sparse_solve_s``, ``grid300_exact_over_sparse``, ``grid300_build_s`` (null where skipped),
``selected_inversion`` and ``gtsam`` (null without it).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import importlib.util
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import fgraph as fg
from fgraph.inference import takahashi
from benchmarks._peers import best_of as _best  # noqa: E402


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_GRID = _load("loopy_benchmark", Path(__file__).resolve().parent / "loopy.py")  # the grid, its scipy solve


#: The 300 x 300 exact run is skipped (null in the JSON, the reason printed) when the 100 x 100 one takes longer.
SKIP_300_AFTER_S = 10.0


def walk(T: int, seed: int = 0) -> fg.Graph:
    """The unrolled random walk of ``T`` steps (40,001 messages for ``T = 4000``)."""
    rng = np.random.default_rng(seed)
    sec = fg.Graph("walk section")
    sec.measurement([[1.0]], "xf", "x", "yb", name="meas")
    sec.observe("yb", fg.per_step(rng.standard_normal((T, 1))), [[1.0]], name="y")
    sec.matmul([[0.98]], "xa", "xf", name="a")
    sec.source("w", [0.0], [[0.3]], name="w")
    sec.addition("x_next", "xa", "w", name="plus")
    head = fg.Graph("prior")
    head.source("x", [0.0], [[1.0]], name="prior")
    return fg.Chain(sec, T, carry=("x", "x_next"), head=head).unroll()


def random_tree(n: int, seed: int = 0) -> fg.Graph:
    """A random tree of ``n`` observed scalar variables, each attached to a random earlier one."""
    rng = np.random.default_rng(seed)
    parent = np.r_[0, [rng.integers(k) for k in range(1, n)]]
    y = rng.standard_normal(n)
    g = fg.Graph("random tree")
    g.source("x0", [0.0], [[1.0]], name="prior")
    g.observe("x0", [y[0]], [[1.0]], name="y0")
    for k in range(1, n):
        g.source(f"w{k}", [0.0], [[0.3]], name=f"w{k}")
        g.addition(f"x{k}", f"x{parent[k]}", f"w{k}", name=f"plus{k}")
        g.observe(f"x{k}", [y[k]], [[1.0]], name=f"y{k}")
    return g


def tree_row(build, repeat: int) -> dict:
    t0 = time.perf_counter()
    g = build()
    t1 = time.perf_counter()
    sched = fg.schedule(g)
    t2 = time.perf_counter()
    first = fg.run(g, sched, plan="batched")  # compiles the plan (counted end to end)
    t3 = time.perf_counter()
    bat_s, bat = _best(lambda: fg.run(g, sched, plan="batched"), repeat)
    seq_s, seq = _best(lambda: fg.run(g, sched, plan="sequential"), repeat)
    gap = 0.0
    for e in g.edges:
        a, b = bat.marginal(e), seq.marginal(e)
        gap = max(gap, float(np.abs(a.mean - b.mean).max()), float(np.abs(a.cov - b.cov).max()))
    le_gap = abs(float(bat.log_evidence - seq.log_evidence)) / abs(float(seq.log_evidence))
    n = len(sched)
    return dict(messages=n, build_s=t1 - t0, schedule_s=t2 - t1, first_run_s=t3 - t2, batched_s=bat_s,
                sequential_s=seq_s, rate=n / bat_s, seq_rate=n / seq_s, e2e_rate=n / (t3 - t0), gap=gap,
                le_gap=le_gap, plan=first.plan.describe())


def grid_exact(n: int, repeat: int) -> dict:
    rng = np.random.default_rng(3)
    y = rng.standard_normal((n, n))
    t0 = time.perf_counter()
    g = _GRID.grid_graph(y)
    build_s = time.perf_counter() - t0
    cells = [f"x{i}_{j}" for i in range(n) for j in range(n)]

    def exact():
        post = fg.infer(g, cells, method="exact")
        ms = post.marginals(cells)
        float(post.log_evidence)
        return ms.mean[:, 0].reshape(n, n), ms.cov[:, 0, 0]

    # the two alternate, so that both meet the same load on a shared machine; the best of each is kept
    sparse_s = exact_s = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        smean = _GRID.sparse_means(y)
        t1 = time.perf_counter()
        xm, _ = exact()
        t2 = time.perf_counter()
        sparse_s, exact_s = min(sparse_s, t1 - t0), min(exact_s, t2 - t1)
    return dict(exact_s=exact_s, sparse_s=sparse_s, build_s=build_s, gap=float(np.abs(xm - smean).max()), y=y)


def gtsam_grid(y: np.ndarray, repeat: int):
    """Seconds for GTSAM's linear factor graph of the grid eliminated for the means, or None without it."""
    try:
        import gtsam
    except ImportError:
        return None
    n = y.shape[0]
    sig_o, sig_s = np.sqrt(_GRID.OBS_VAR), np.sqrt(_GRID.SMOOTH_VAR)

    def solve():
        fgr = gtsam.GaussianFactorGraph()
        model_o = gtsam.noiseModel.Isotropic.Sigma(1, sig_o)
        model_s = gtsam.noiseModel.Isotropic.Sigma(1, sig_s)
        one = np.eye(1)
        for i in range(n):
            for j in range(n):
                fgr.add(i * n + j, one, np.array([y[i, j]]), model_o)
        for (i, j), (k, l) in _GRID.neighbour_pairs(n):
            fgr.add(i * n + j, one, k * n + l, -one, np.zeros(1), model_s)
        return fgr.optimize()

    return _best(solve, repeat)[0]


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="one repeat, no 300 x 300 grid")
    p.add_argument("--no-300", action="store_true", help="without the 300 x 300 grid (its build takes a minute)")
    args = p.parse_args(argv)
    repeat = 1 if args.quick else 3
    trees = {"tree4000": tree_row(lambda: walk(4000), repeat),
             "random tree": tree_row(lambda: random_tree(4000), repeat)}
    print(f"{'tree':<12}{'messages':>9}{'build s':>9}{'sched s':>9}{'seq s':>8}{'batch s':>9}"
          f"{'seq msg/s':>11}{'batch msg/s':>13}{'end-to-end':>12}{'max gap':>10}{'log Z gap':>11}")
    for name, r in trees.items():
        print(f"{name:<12}{r['messages']:>9}{r['build_s']:>9.3f}{r['schedule_s']:>9.3f}{r['sequential_s']:>8.3f}"
              f"{r['batched_s']:>9.3f}{r['seq_rate']:>11.0f}{r['rate']:>13.0f}{r['e2e_rate']:>12.0f}"
              f"{r['gap']:>10.1e}{r['le_gap']:>11.1e}")
        print(f"{'':<12}plan: {r['plan']}")

    rng = np.random.default_rng(3)
    y30 = rng.standard_normal((30, 30))
    g30 = _GRID.grid_graph(y30)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        loopy_s, res = _best(lambda: fg.loopy_bp(g30, max_iter=1000, tol=1e-10), repeat)
    print(f"\ngrid30 loopy_bp: {loopy_s:.3f} s, {res.iterations} iterations, converged {res.converged}")
    grids = {100: grid_exact(100, 1 if args.quick else 5)}
    skipped = ""
    if args.quick:
        skipped = "--quick"
    elif args.no_300:
        skipped = "--no-300"
    elif grids[100]["exact_s"] > SKIP_300_AFTER_S:
        skipped = f"the 100 x 100 grid took {grids[100]['exact_s']:.0f} s, more than {SKIP_300_AFTER_S:.0f} s"
    else:
        grids[300] = grid_exact(300, 2)
    print(f"{'grid':<8}{'unknowns':>9}{'build s':>9}{'exact s':>10}{'sparse means s':>16}{'exact / sparse':>16}"
          f"{'max gap':>10}{'GTSAM s':>10}")
    peers = {}
    for n, r in grids.items():
        peers[n] = gtsam_grid(r["y"], 1 if n == 300 else repeat)
        gt = "-" if peers[n] is None else f"{peers[n]:.3f}"
        print(f"{n:>4}x{n:<3}{n * n:>9}{r['build_s']:>9.2f}{r['exact_s']:>10.3f}{r['sparse_s']:>16.4f}"
              f"{r['exact_s'] / r['sparse_s']:>16.1f}{r['gap']:>10.1e}{gt:>10}")
    if skipped:
        print(f"300 x 300 exact skipped: {skipped}")
    inversion = "numba" if takahashi.HAVE_NUMBA else "numpy (install the fast extra for numba)"
    print(f"selected inversion: {inversion}")
    walk_row, rtree = trees["tree4000"], trees["random tree"]
    out = {
        "tree4000_messages_per_s": round(walk_row["rate"]),
        "tree4000_sequential_messages_per_s": round(walk_row["seq_rate"]),
        "tree4000_end_to_end_messages_per_s": round(walk_row["e2e_rate"]),
        "tree4000_build_s": round(walk_row["build_s"], 3), "tree4000_schedule_s": round(walk_row["schedule_s"], 3),
        "tree4000_max_gap": walk_row["gap"], "tree4000_log_evidence_rel_gap": walk_row["le_gap"],
        "random_tree_messages_per_s": round(rtree["rate"]),
        "random_tree_sequential_messages_per_s": round(rtree["seq_rate"]),
        "grid30_loopy_s": round(loopy_s, 4),
        "grid100_exact_s": round(grids[100]["exact_s"], 4),
        "grid100_sparse_solve_s": round(grids[100]["sparse_s"], 5),
        "grid100_exact_over_sparse": round(grids[100]["exact_s"] / grids[100]["sparse_s"], 1),
        "grid100_build_s": round(grids[100]["build_s"], 2),
        "grid300_exact_s": round(grids[300]["exact_s"], 3) if 300 in grids else None,
        "grid300_sparse_solve_s": round(grids[300]["sparse_s"], 4) if 300 in grids else None,
        "grid300_exact_over_sparse": round(grids[300]["exact_s"] / grids[300]["sparse_s"], 1) if 300 in grids else None,
        "grid300_build_s": round(grids[300]["build_s"], 2) if 300 in grids else None,
        "selected_inversion": "numba" if takahashi.HAVE_NUMBA else "numpy",
        "gtsam": None if peers.get(100) is None else {str(k): v for k, v in peers.items()},
    }
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
