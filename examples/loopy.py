"""A loopy model: denoising a field on a grid with loopy Gaussian belief propagation.

A scalar field ``x[i, j]`` on an ``n x n`` grid is observed with noise at every cell, and neighbouring cells
are tied by a smoothness factor: ``x[i, j] - x[k, l]`` is observed to be ``0`` with variance ``s2``. Every
4-cycle of the grid is a loop of the factor graph, so exact inference (``fgraph.schedule``) refuses the graph
with a :class:`fgraph.exceptions.CycleError` that names a cycle; :func:`fgraph.loopy_bp` iterates the same
message-update rules instead: with its default schedule (the messages out of each colour class of nodes in
turn, two vectorised steps per iteration on a grid) with and without damping, and with the breadth-first
sweep and back (fewer, longer iterations).

The example checks the loopy means against the exact posterior (a dense solve of the grid's precision
matrix, built independently of the graph): at convergence they agree to the tolerance (Weiss and Freeman
2001), while the loopy variances are too small (overconfident), as they are for Gaussian loopy BP in general.
It then solves the same graph with ``fgraph.infer(graph, method="exact")``, whose means, variances and log
evidence are exact (checked against the dense solve).

Figures written to ``--out``:

* ``convergence.png``: the residual of each iteration with the default schedule (without and with damping
  0.3) and with the sweep, on a log scale;
* ``field.png``: the true field, the observations, the loopy-BP means and the exact means;
* ``variances.png``: loopy-BP variances against the exact ones;
* ``graph.svg``: the grid's factor graph (for the 3 x 3 grid, to stay readable), drawn as a grid: each
  cell's ``=`` node at its place, the difference node between two neighbours.
"""

from __future__ import annotations

import _common
import numpy as np

import fgraph as fg
from fgraph import view
from fgraph.exceptions import CycleError
from fgraph.view import PALETTE, save_figure

OBS_VAR = 0.3   # variance of each cell's observation
SMOOTH_VAR = 0.3  # variance of each neighbour difference


def cell(i: int, j: int) -> str:
    return f"x{i}_{j}"


def neighbour_pairs(n: int):
    """The grid's neighbour pairs ``((i, j), (k, l))``, right and down."""
    for i in range(n):
        for j in range(n):
            if j + 1 < n:
                yield (i, j), (i, j + 1)
            if i + 1 < n:
                yield (i, j), (i + 1, j)


def grid_graph(y: np.ndarray) -> fg.Graph:
    """The factor graph of the grid: one observation per cell, one smoothness factor per neighbour pair."""
    n = y.shape[0]
    g = fg.Graph(f"grid{n}")
    for i in range(n):
        for j in range(n):
            g.observe(cell(i, j), [y[i, j]], [[OBS_VAR]], name=f"y{i}_{j}")
    for a, b in neighbour_pairs(n):
        d = f"d{a[0]}_{a[1]}-{b[0]}_{b[1]}"
        g.subtraction(d, cell(*a), cell(*b), name=f"sub{a[0]}_{a[1]}-{b[0]}_{b[1]}")
        g.observe(d, [0.0], [[SMOOTH_VAR]], name=f"smooth{a[0]}_{a[1]}-{b[0]}_{b[1]}")
    return g


def grid_positions(n: int, spacing: float = 3.4) -> dict:
    """Places (inches, ``y`` up) for :func:`fgraph.view.to_dot`: the grid's nodes where its cells are."""
    pos = {}
    for i in range(n):
        for j in range(n):
            pos[cell(i, j) + ".="] = (spacing * j, -spacing * i)  # the equality node of a cell's copies
            pos[f"y{i}_{j}"] = (spacing * j + 0.8, -spacing * i + 0.8)
    for a, b in neighbour_pairs(n):
        x, y = spacing * (a[1] + b[1]) / 2, -spacing * (a[0] + b[0]) / 2
        pair = f"{a[0]}_{a[1]}-{b[0]}_{b[1]}"
        pos[f"sub{pair}"] = (x, y)
        pos[f"smooth{pair}"] = (x, y + 0.7) if a[0] == b[0] else (x + 1.0, y)
    return pos


def exact_posterior(y: np.ndarray):
    """Means and variances from the grid's precision matrix (an independent dense reference)."""
    n = y.shape[0]
    idx = {(i, j): i * n + j for i in range(n) for j in range(n)}
    J = np.eye(n * n) / OBS_VAR
    for a, b in neighbour_pairs(n):
        e = np.zeros(n * n)
        e[idx[a]], e[idx[b]] = 1.0, -1.0
        J += np.outer(e, e) / SMOOTH_VAR
    h = y.reshape(-1) / OBS_VAR
    mean = np.linalg.solve(J, h)
    var = np.diag(np.linalg.solve(J, np.eye(n * n)))
    return mean.reshape(n, n), var.reshape(n, n)


def loopy_field(res, n: int):
    means = np.array([[res.marginal(cell(i, j)).mean[0] for j in range(n)] for i in range(n)])
    var = np.array([[res.marginal(cell(i, j)).cov[0, 0] for j in range(n)] for i in range(n)])
    return means, var


def main(argv=None) -> None:
    args = _common.setup("loopy", __doc__, argv, extra=lambda p: p.add_argument(
        "--size", type=int, default=6, help="grid side n (default 6)"))
    n = args.size
    rng = np.random.default_rng(3)
    u = np.linspace(0.0, 1.0, n)
    truth = np.sin(3.0 * u)[:, None] * np.cos(2.0 * u)[None, :] * 2.0
    y = truth + np.sqrt(OBS_VAR) * rng.standard_normal((n, n))
    g = grid_graph(y)
    print(f"  grid {n} x {n}: {len(g.nodes)} nodes, {len(g.edges)} edges")

    try:
        fg.schedule(g)
        raise SystemExit("exact scheduling should have refused the loopy grid")
    except CycleError as err:
        print(f"  exact inference refuses it: {str(err).splitlines()[0][:110]}...")

    runs = {}
    settings = {"colours": {}, "colours, damping 0.3": dict(damping=0.3), "sweep": dict(schedule="sweep")}
    for label, kw in settings.items():
        res = fg.loopy_bp(g, max_iter=300, tol=1e-10, **kw)
        runs[label] = res
        print(f"  {label}: {res.report()}; {res.plan}")
    exact_mean, exact_var = exact_posterior(y)
    mean, var = loopy_field(runs["colours"], n)
    sweep_mean, _ = loopy_field(runs["sweep"], n)
    err_mean = float(np.max(np.abs(mean - exact_mean)))
    ratio = var / exact_var
    print(f"  max |loopy mean - exact mean| = {err_mean:.2e}")
    print(f"  loopy variance / exact variance: min {ratio.min():.3f}, max {ratio.max():.3f} "
          "(below 1: loopy BP is overconfident)")
    err_sweep = float(np.max(np.abs(sweep_mean - exact_mean)))
    if not all(r.converged for r in runs.values()) or max(err_mean, err_sweep) > 1e-6:
        raise SystemExit("loopy BP did not reach the exact means")

    # the exact method on the same graph: the joint of all edges solved at once, variances and evidence too
    cells = [cell(i, j) for i in range(n) for j in range(n)]
    post = fg.infer(g, cells, method="exact")
    ex_mean = np.array([post.marginal(c).mean[0] for c in cells]).reshape(n, n)
    ex_var = np.array([post.marginal(c).cov[0, 0] for c in cells]).reshape(n, n)
    gap = max(float(np.max(np.abs(ex_mean - exact_mean))), float(np.max(np.abs(ex_var - exact_var))))
    print(f"  fgraph exact ({post.method} path): means and variances within {gap:.1e} of the dense solve; "
          f"log evidence {float(post.log_evidence):.3f}")
    if gap > 1e-9:
        raise SystemExit("the exact method disagrees with the dense solve")

    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    for (label, res), color in zip(runs.items(), PALETTE):
        ax.semilogy(np.arange(1, len(res.residuals) + 1), res.residuals, color=color,
                    label=f"{label} ({res.iterations} iterations)")
    ax.axhline(1e-10, color="0.5", lw=0.8, ls="--", label="tolerance")
    ax.set(xlabel="iteration", ylabel="residual (largest change of a message)",
           title=f"loopy BP on the {n} x {n} grid")
    ax.legend()
    _common.wrote(save_figure(fig, args.out / "convergence.png"))

    fig, axes = plt.subplots(1, 4, figsize=(12.0, 3.3))
    lim = np.abs(np.concatenate([truth, y])).max()
    for a, (title, field) in zip(axes, [("truth", truth), ("observations", y), ("loopy BP means", mean),
                                        ("exact means", exact_mean)]):
        im = a.imshow(field, vmin=-lim, vmax=lim, cmap="coolwarm")
        a.set(title=title, xticks=[], yticks=[])
    fig.colorbar(im, ax=list(axes), shrink=0.8)
    _common.wrote(save_figure(fig, args.out / "field.png"))

    fig, ax = plt.subplots(figsize=(4.2, 4.0))
    ax.scatter(exact_var.ravel(), var.ravel(), s=14, color=PALETTE[0])
    lo, hi = min(var.min(), exact_var.min()), max(var.max(), exact_var.max())
    ax.plot([lo, hi], [lo, hi], color="0.5", lw=0.8, ls="--", label="equal")
    ax.set(xlabel="exact variance", ylabel="loopy BP variance", title="variances: loopy BP vs exact")
    ax.legend()
    _common.wrote(save_figure(fig, args.out / "variances.png"))

    small = grid_graph(y[:3, :3])
    view.render(small, path=args.out / "graph.svg", positions=grid_positions(3))
    _common.wrote(args.out / "graph.svg")


if __name__ == "__main__":
    main()
