"""Sensor fusion: one 2-D position seen by several sensors, joined by automatic equality nodes.

A position ``x`` with a broad prior is observed by three sensors: a GPS fix of both coordinates, a range
sensor that sees only the first coordinate (``H1 = [1, 0]``), and a sensor that sees the sum of the two
(``H2 = [1, 1]``). Each sensor is one more factor on the same variable; when ``x`` gets its third
connection the graph builder inserts an equality node ``x.=`` and each further sensor widens it, so the
fused posterior is the product of all the sensors' messages. The example compares the fused marginal with
the posterior from each sensor alone.

Figures written to ``--out``:

* ``fusion.png``: 2-sigma ellipses of the prior, of each single-sensor posterior and of the fused posterior,
  with the true position;
* ``graph.svg`` and ``graph.png``: the fusion graph with its schedule (forms shown).
"""

from __future__ import annotations

import _common
import numpy as np

import fgraph as fg
from fgraph import view
from fgraph.view import PALETTE, save_figure

PRIOR_COV = 25.0 * np.eye(2)
SENSORS = {  # name: (matrix or None for the identity, noise covariance)
    "gps": (None, np.array([[1.0, 0.6], [0.6, 1.5]])),
    "range": (np.array([[1.0, 0.0]]), np.array([[0.15]])),
    "sum": (np.array([[1.0, 1.0]]), np.array([[0.3]])),
}


def fusion_graph(readings: dict, names) -> fg.Graph:
    """The graph of the prior and the sensors ``names`` observing the position ``x``."""
    g = fg.Graph("fusion")
    g.source("x", [0.0, 0.0], PRIOR_COV, name="prior")
    for name in names:
        H, R = SENSORS[name]
        if H is None:
            g.observe("x", readings[name], R, name=name)
        else:
            g.matmul(H, f"{name}_y", "x", name=f"H_{name}", label=f"H {name}")
            g.observe(f"{name}_y", readings[name], R, name=name)
    return g


def ellipse(mean, cov, n: int = 100):
    """Points of the 2-sigma ellipse of ``N(mean, cov)``, shape ``(n, 2)``."""
    w, U = np.linalg.eigh(cov)
    t = np.linspace(0.0, 2 * np.pi, n)
    root = U * np.sqrt(np.clip(w, 0.0, None))
    return (np.asarray(mean)[:, None] + 2.0 * root @ np.vstack([np.cos(t), np.sin(t)])).T


def main(argv=None) -> None:
    args = _common.setup("sensor_fusion", __doc__, argv)
    rng = np.random.default_rng(0)
    truth = np.array([2.0, -1.0])
    readings = {}
    for name, (H, R) in SENSORS.items():
        Hm = np.eye(2) if H is None else H
        readings[name] = Hm @ truth + rng.multivariate_normal(np.zeros(len(R)), R)

    g = fusion_graph(readings, SENSORS)
    eq = g.nodes["x.="]
    print(f"  the builder inserted {eq.name!r}, an equality node of degree {eq.degree}: "
          f"{', '.join(sorted(e for e in g.edges if e.startswith('x')))}")
    sched = fg.schedule(g)
    post = fg.run(g, sched)
    fused = post.marginal("x")
    print(f"  fused:   mean {np.round(fused.mean, 3)}, std {np.round(np.sqrt(np.diag(fused.cov)), 3)}")
    singles = {}
    for name in SENSORS:
        m = fg.infer(fusion_graph(readings, [name])).marginal("x")
        singles[name] = m
        print(f"  {name:>6} alone: mean {np.round(m.mean, 3)}, std {np.round(np.sqrt(np.diag(m.cov)), 3)}")
    # the fused precision is the sum of the prior's and the sensors' information H' R^-1 H
    info = np.linalg.solve(PRIOR_COV, np.eye(2)) + sum(
        (np.eye(2) if H is None else H).T @ np.linalg.solve(R, np.eye(2) if H is None else H)
        for H, R in SENSORS.values())
    err = np.max(np.abs(np.linalg.solve(info, np.eye(2)) - fused.cov))
    print(f"  fused covariance vs (sum of informations)^-1: max difference {err:.2e}")
    if err > 1e-9:
        raise SystemExit("the fused covariance does not match the information sum")

    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 5.5), layout="constrained")
    ax = fig.subplots()
    e = ellipse(np.zeros(2), PRIOR_COV)
    ax.plot(e[:, 0], e[:, 1], color="#999999", ls=":", label="prior")
    for i, (name, m) in enumerate(singles.items()):
        e = ellipse(m.mean, m.cov)
        ax.plot(e[:, 0], e[:, 1], color=PALETTE[i + 1], lw=1.2, ls="--", label=f"{name} alone")
    e = ellipse(fused.mean, fused.cov)
    ax.fill(e[:, 0], e[:, 1], color=PALETTE[0], alpha=0.25, lw=0)
    ax.plot(e[:, 0], e[:, 1], color=PALETTE[0], lw=2.0, label="fused")
    ax.plot(*truth, marker="*", color="black", ms=12, ls="none", label="truth")
    ax.set_xlim(truth[0] - 4, truth[0] + 4)
    ax.set_ylim(truth[1] - 4, truth[1] + 4)
    ax.set_aspect("equal")
    ax.set_xlabel("x1")
    ax.set_ylabel("x2")
    ax.set_title("2-sigma ellipses: each sensor alone and all fused")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    _common.wrote(save_figure(fig, args.out / "fusion.png"))
    view.render(g, sched, args.out / "graph.svg", show_forms=True, show_names=True)
    _common.wrote(args.out / "graph.svg")
    view.render(g, sched, args.out / "graph.png", format="png", show_forms=True, show_names=True)
    _common.wrote(args.out / "graph.png")


if __name__ == "__main__":
    main()
