"""A tracker written as a Model: one step as a Python function of handles, run as a chain and as a loop.

A cart with position and velocity is pushed by a known control input and seen by two sensors, a position
sensor (with a gap of missing readings, NaN) and a velocity sensor. The model is written with
:class:`fgraph.Model`: ``x`` is a handle, ``A @ x + B @ u + noise`` builds the matrix, sum and source
nodes, ``m.observe`` puts the readings on expressions of it. The step is written once: ``m.chain`` turns
it into a :class:`fgraph.Chain` that the engine runs time-parallel, and the same function called in a
plain for-loop unrolls the model into one graph; the example checks that the two give the same smoothed
states and evidence.

Figures written to ``--out``:

* ``track.png``: the true position and velocity, the readings and the smoothed means with 2-sigma bands;
* ``step.svg``: the graph of one step, as the front end wired it (generated names hold a ``:``).
"""

from __future__ import annotations

import _common
import numpy as np

import fgraph as fg
from fgraph import view
from fgraph.view import PALETTE, save_figure

DT, T = 0.1, 80
A = np.array([[1.0, DT], [0.0, 1.0]])
B = np.array([[0.5 * DT**2], [DT]])
Q = 0.01 * np.array([[DT**3 / 3, DT**2 / 2], [DT**2 / 2, DT]])
C1, R1 = np.array([[1.0, 0.0]]), 0.05**2   # position sensor
C2, R2 = np.array([[0.0, 1.0]]), 0.2**2    # velocity sensor


def simulate(rng):
    u = np.sin(np.arange(T) * DT)[:, None]
    x = np.zeros((T + 1, 2))
    for t in range(T):
        x[t + 1] = A @ x[t] + B @ u[t] + rng.multivariate_normal(np.zeros(2), Q)
    y1 = x[:, :1] + 0.05 * rng.normal(size=(T + 1, 1))
    y2 = x[:, 1:] + 0.2 * rng.normal(size=(T + 1, 1))
    y1[30:45] = np.nan  # the position sensor drops out
    return u, x, y1, y2


def tracker(u, y1, y2, layout: str):
    """The model, with the step run as a chain (``layout="chain"``) or unrolled by a loop."""
    m = fg.Model(f"tracker ({layout})")

    def sense(x, a, b):
        m.observe(C1 @ x, a, cov=R1)   # NaN: a missing reading
        m.observe(C2 @ x, b, cov=R2)

    def step(x, u_t, a, b):
        x_next = A @ x + B @ m.normal(u_t, 0.0) + m.normal(np.zeros(2), Q)  # the known input: a point mass
        sense(x_next, a, b)
        return x_next

    x = m.normal(np.zeros(2), np.eye(2), name="x")
    sense(x, y1[0], y2[0])
    if layout == "chain":
        P = fg.per_step
        xs = m.chain(step, x, P(u), P(y1[1:]), P(y2[1:]))
        post = m.infer()
        return m, post, post[xs].mean, post[xs].cov
    hs = [x]
    for t in range(T):
        hs.append(step(hs[-1], u[t], y1[t + 1], y2[t + 1]))
    post = m.infer()
    return m, post, np.stack([post[h].mean for h in hs]), np.stack([post[h].cov for h in hs])


def main(argv=None) -> None:
    args = _common.setup("model_frontend", __doc__, argv)
    u, truth, y1, y2 = simulate(np.random.default_rng(4))
    m, post, mean, cov = tracker(u, y1, y2, "chain")
    _, post_loop, mean_loop, cov_loop = tracker(u, y1, y2, "loop")
    print(f"  chain: {post.posterior.plan}")
    gap = max(np.abs(mean - mean_loop).max(), np.abs(cov - cov_loop).max())
    rel = abs(post.log_evidence - post_loop.log_evidence) / abs(post_loop.log_evidence)
    print(f"  chain against the unrolled loop: states differ by {gap:.1e} at most, the log evidence "
          f"{post.log_evidence:.4f} by {rel:.1e} relatively")
    if gap > 1e-9 or rel > 1e-10:  # (the scan and the sweep add the evidence in different orders)
        raise SystemExit("the chain and the unrolled loop disagree")

    from matplotlib.figure import Figure

    t = np.arange(T + 1) * DT
    fig = Figure(figsize=(8, 5.5), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for k, (ax, y, what) in enumerate(zip(axes, (y1, y2), ("position", "velocity"))):
        sd = np.sqrt(cov[:, k, k])
        ax.fill_between(t, mean[:, k] - 2 * sd, mean[:, k] + 2 * sd, color=PALETTE[0], alpha=0.25, lw=0)
        ax.plot(t, mean[:, k], color=PALETTE[0], lw=1.5, label="smoothed (2-sigma band)")
        ax.plot(t, truth[:, k], color="black", lw=1.0, ls="--", label="truth")
        ax.plot(t, y[:, 0], ".", color=PALETTE[1], ms=3, label="readings")
        ax.set_ylabel(what)
        ax.grid(True, alpha=0.3)
    axes[0].axvspan(30 * DT, 44 * DT, color="#dddddd", alpha=0.5, lw=0, label="missing")
    axes[0].legend(loc="upper left", fontsize=8)
    axes[1].set_xlabel("time")
    axes[0].set_title("a tracker written as a fgraph.Model, smoothed time-parallel")
    _common.wrote(save_figure(fig, args.out / "track.png"))
    view.render(m.build().section, None, args.out / "step.svg", show_names=True)
    _common.wrote(args.out / "step.svg")


if __name__ == "__main__":
    main()
