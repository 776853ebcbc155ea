"""The engine's demo: ``python -m fgraph`` builds a small model, prints its schedule and its marginals.

A scalar random walk ``x[t+1] = x[t] + w[t]`` observed with noise, assembled from equality, addition,
source and observation nodes; the engine derives the schedule (forward pass, then backward pass), runs it
and prints the smoothed marginals and the log evidence.
"""

from __future__ import annotations

import numpy as np

import fgraph as fg
from fgraph import cli


def random_walk(T: int = 5, q: float = 0.5, r: float = 1.0, seed: int = 0) -> tuple[fg.Graph, np.ndarray]:
    """A scalar random walk of ``T`` steps with observations, as a factor graph; returns (graph, data)."""
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.normal(0.0, np.sqrt(q), T))
    y = x + rng.normal(0.0, np.sqrt(r), T)
    g = fg.Graph("random walk")
    g.source("x0", [0.0], [[1.0]], name="prior")
    for t in range(T):
        g.observe(f"x{t}", [y[t]], [[r]], name=f"y{t}")
        if t + 1 < T:
            g.source(f"w{t}", [0.0], [[q]], name=f"w{t}")
            g.addition(f"x{t + 1}", f"x{t}", f"w{t}", name=f"plus{t}")
    return g, y


def main(argv=None) -> None:
    """Print the demo's schedule and marginals; bad options end in ``error: ...`` and exit status 2."""
    parser = cli.Parser(prog="python -m fgraph", description=__doc__.split("\n")[0].replace("``", ""))
    parser.add_argument("--steps", type=cli.positive_int, default=5, help="number of time steps (default 5)")
    parser.add_argument("--backward", choices=("canonical", "dual"), default="canonical",
                        help="form of the backward messages")
    args = parser.parse_args(argv)
    g, y = random_walk(args.steps)
    sched = fg.schedule(g, backward=args.backward)
    print(sched)
    post = fg.run(g, sched)
    print("\nsmoothed marginals")
    for t in range(args.steps):
        m = post.marginal(f"x{t}")
        print(f"  x{t}: mean {m.mean[0]:+.4f}  std {np.sqrt(m.cov[0, 0]):.4f}   (observed {y[t]:+.4f})")
    print(f"log evidence {float(post.log_evidence):.6f}")


if __name__ == "__main__":
    main()
