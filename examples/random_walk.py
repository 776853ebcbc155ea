"""A scalar random walk smoothed by message passing, with its schedule drawn and animated.

The model ``x[t+1] = x[t] + w[t]``, ``w[t] ~ N(0, q)``, observed as ``y[t] = x[t] + v[t]``, ``v[t] ~ N(0, r)``, is
a chain of Forney-style factors: a prior ``N``, an ``=`` node where each observation joins the state, and a
``+`` node where the process noise (a source ``N``) enters. The engine derives the schedule (the forward
Kalman filter, then the backward pass) and the smoothed marginals are the products of the two messages on
each edge.

Figures written to ``--out``:

* ``trajectory.png``: smoothed mean with its 2-sigma band, the truth and the observations;
* ``schedule.svg``: the long chain with its schedule, drawn compactly (first and last sections);
* ``schedule_short.svg``: a 4-step chain with every message numbered, forms shown;
* ``steps.html``: the 4-step schedule stepped through message by message (open it in a browser: play,
  pause, step, slider), and ``steps.gif``, the same as an animation.
"""

from __future__ import annotations

import _common
import numpy as np

import fgraph as fg
from fgraph import view


def random_walk(y, q: float, r: float, *, prior_var: float = 4.0) -> fg.Graph:
    """The factor graph of a scalar random walk observed as ``y`` (shape ``(T,)``)."""
    g = fg.Graph("random walk")
    g.source("x0", [0.0], [[prior_var]], name="prior")
    for t, yt in enumerate(y):
        g.observe(f"x{t}", [float(yt)], [[r]], name=f"y{t}")
        if t + 1 < len(y):
            g.source(f"w{t}", [0.0], [[q]], name=f"w{t}")
            g.addition(f"x{t + 1}", f"x{t}", f"w{t}", name=f"plus{t}")
    return g


def simulate(T: int, q: float, r: float, seed: int = 1):
    """Truth ``x`` and observations ``y``, each of shape ``(T,)``."""
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.normal(0.0, np.sqrt(q), T))
    return x, x + rng.normal(0.0, np.sqrt(r), T)


def main(argv=None) -> None:
    args = _common.setup("random_walk", __doc__, argv)
    T, q, r = 50, 0.3, 1.0
    x, y = simulate(T, q, r)

    g = random_walk(y, q, r)
    sched = fg.schedule(g)
    post = fg.run(g, sched)
    marg = [post.marginal(f"x{t}") for t in range(T)]
    mean = np.array([m.mean[0] for m in marg])
    var = np.array([m.cov[0, 0] for m in marg])
    print(f"  {len(sched)} messages on {len(g.nodes)} factors; log evidence {float(post.log_evidence):.3f}")
    print(f"  RMS error of the smoothed mean {np.sqrt(np.mean((mean - x) ** 2)):.3f}, "
          f"of the raw observations {np.sqrt(np.mean((y - x) ** 2)):.3f}")
    inside = np.mean(np.abs(mean - x) <= 2 * np.sqrt(var))
    print(f"  truth inside the 2-sigma band at {100 * inside:.0f}% of the steps")

    t = np.arange(T)
    view.plot_trajectory(None, t, mean, var, truth=x, observations=y, labels=["x"],
                         title="random walk: smoothed marginals", path=args.out / "trajectory.png")
    _common.wrote(args.out / "trajectory.png")
    view.render(g, sched, args.out / "schedule.svg", title=f"random walk, {T} steps (compact view)")
    _common.wrote(args.out / "schedule.svg")

    short = random_walk(y[:4], q, r)
    s_short = fg.schedule(short)
    view.render(short, s_short, args.out / "schedule_short.svg", show_forms=True)
    _common.wrote(args.out / "schedule_short.svg")
    p_short = fg.run(short, s_short)
    _common.wrote(view.save_html(short, s_short, args.out / "steps.html", p_short,
                                    title="random walk, 4 steps: the schedule message by message"))
    _common.wrote(view.save_gif(short, s_short, args.out / "steps.gif", p_short, duration=700))


if __name__ == "__main__":
    main()
