"""Tracking a 2-D target with the Kalman filter and smoother.

A constant-velocity target tracked by the Kalman filter and smoother on a factor graph.

The target's state is ``x = (p_x, p_y, v_x, v_y)``; it moves with nearly constant velocity,
``x[t+1] = A x[t] + w[t]`` with white-acceleration noise ``w[t] ~ N(0, Q)``, and a sensor reports its
position ``y[t] = C x[t] + v[t]``, ``v[t] ~ N(0, R)``, with a gap of missing reports in the middle. The
model is an :class:`kalman.LGSSM`; :func:`kalman.build_chain` assembles it as a chain of sections
(measurement block ``=|C``, matrix ``A``, sum ``+`` with the noise source ``N``) and
:func:`kalman.build_graph` unrolls that chain into the graph drawn here (edges ``xp[t]``, ``x[t]``, ...);
the engine's forward messages are the filter and the marginals the smoother.

Figures written to ``--out``:

* ``tracking.png``: the path in the plane (truth, observations, filtered and smoothed estimates with 2-sigma
  ellipses) and both position coordinates over time with their 2-sigma bands;
* ``smoothed_states.png``: all four smoothed state components with 2-sigma bands and the truth;
* ``section.svg``: one section of the graph (a 2-step chain) with the smoother's schedule, every message
  numbered and its parametrisation shown;
* ``chain.svg``: the whole chain with its schedule, drawn compactly (first and last sections).
"""

from __future__ import annotations

import _common
import numpy as np

from fgraph import view
from kalman import LGSSM, build_graph, chain_schedule, kalman_smoother, simulate


def constant_velocity(dt: float = 0.1, q: float = 0.5, r: float = 0.05) -> LGSSM:
    """The 2-D constant-velocity model, acceleration noise ``q``."""
    I2, Z2 = np.eye(2), np.zeros((2, 2))
    A = np.block([[I2, dt * I2], [Z2, I2]])
    Q = q * np.block([[dt**3 / 3 * I2, dt**2 / 2 * I2], [dt**2 / 2 * I2, dt * I2]])
    C = np.hstack([I2, Z2])
    return LGSSM(A=A, C=C, Q=Q, R=r * I2, m0=[0.0, 0.0, 1.0, 0.5], P0=np.diag([0.1, 0.1, 0.1, 0.1]))


def ellipse(mean, cov, sigma=2.0, k=60):
    """Points of the ``sigma`` ellipse of a 2-D Gaussian."""
    w, U = np.linalg.eigh(cov)
    a = np.linspace(0, 2 * np.pi, k)
    circle = np.stack([np.cos(a), np.sin(a)])
    return (mean[:, None] + sigma * U @ (np.sqrt(np.clip(w, 0, None))[:, None] * circle)).T


def tracking_figure(t, truth, y, filt, smooth, path):
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(11, 6.5))
    grid = fig.add_gridspec(2, 2, width_ratios=[1.1, 1.0])
    ax = fig.add_subplot(grid[:, 0])
    cf, cs = view.PALETTE[0], view.PALETTE[2]
    ax.plot(truth[:, 0], truth[:, 1], "k--", lw=1.0, label="truth")
    ax.plot(y[:, 0], y[:, 1], ".", color=view.PALETTE[1], ms=4, alpha=0.8, label="observations")
    ax.plot(filt.filtered_means[:, 0], filt.filtered_means[:, 1], color=cf, lw=1.2, label="filtered")
    ax.plot(smooth.smoothed_means[:, 0], smooth.smoothed_means[:, 1], color=cs, lw=1.6, label="smoothed")
    for k in range(0, len(t), 10):
        e = ellipse(filt.filtered_means[k, :2], filt.filtered_covs[k, :2, :2])
        ax.plot(e[:, 0], e[:, 1], color=cf, lw=0.6, alpha=0.7)
        e = ellipse(smooth.smoothed_means[k, :2], smooth.smoothed_covs[k, :2, :2])
        ax.plot(e[:, 0], e[:, 1], color=cs, lw=0.6, alpha=0.9)
    ax.set_xlabel("$p_x$")
    ax.set_ylabel("$p_y$")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("path with 2-sigma ellipses (every 10th step)")
    ax.legend(loc="best", fontsize=8, frameon=False)
    ax.grid(True, alpha=0.3)
    for i, name in enumerate(["$p_x$", "$p_y$"]):
        a = fig.add_subplot(grid[i, 1])
        for res_m, res_c, col, lab in (
            (filt.filtered_means, filt.filtered_covs, cf, "filtered"),
            (smooth.smoothed_means, smooth.smoothed_covs, cs, "smoothed"),
        ):
            sd = np.sqrt(res_c[:, i, i])
            a.plot(t, res_m[:, i], color=col, lw=1.3, label=lab)
            a.fill_between(
                t,
                res_m[:, i] - 2 * sd,
                res_m[:, i] + 2 * sd,
                color=col,
                alpha=0.2,
                lw=0,
                label=f"{lab} \u00b12\u03c3",
            )
        a.plot(t, truth[:, i], "k--", lw=0.9, label="truth")
        a.plot(t, y[:, i], ".", color=view.PALETTE[1], ms=3, alpha=0.8, label="observations")
        a.set_ylabel(name)
        a.grid(True, alpha=0.3)
        if i == 0:
            a.legend(loc="best", fontsize=7, frameon=False, ncol=2)
            a.set_title("positions over time (gap of missing reports shaded)")
        gap = np.flatnonzero(np.isnan(y[:, 0]))
        if gap.size:
            a.axvspan(t[gap[0]], t[gap[-1]], color="0.85", alpha=0.5, lw=0)
    a.set_xlabel("t [s]")
    fig.tight_layout()
    view.save_figure(fig, path)
    plt.close(fig)


def main(argv=None) -> None:
    args = _common.setup("kalman_tracking", __doc__, argv)
    dt, T = 0.1, 100
    model = constant_velocity(dt)
    sim = simulate(model, T, seed=4)
    y = sim.y.copy()
    y[45:60] = np.nan  # the sensor drops out for 1.5 s
    y[20, 1] = np.nan  # and one coordinate is lost once

    chain = build_graph(model, y)
    sched = chain_schedule(chain, "rts")
    smooth = kalman_smoother(model, y, chain=chain)
    filt = smooth.filter
    dual = kalman_smoother(model, y, method="dual")
    print(
        f"  {len(chain.graph.nodes)} nodes, {len(sched)} scheduled messages; "
        f"log-likelihood {float(smooth.log_likelihood):.3f}"
    )
    print(
        f"  RTS-style and dual (modified Bryson-Frazier) smoothers agree to "
        f"{np.max(np.abs(smooth.smoothed_means - dual.smoothed_means)):.1e}"
    )
    for name, m in (("filtered", filt.filtered_means), ("smoothed", smooth.smoothed_means)):
        err = np.sqrt(np.mean(np.sum((m[:, :2] - sim.x[:, :2]) ** 2, 1)))
        print(f"  RMS position error, {name}: {err:.3f}")
    ok = ~np.isnan(y).any(1)
    raw = np.sqrt(np.mean(np.sum((y[ok] - sim.x[ok, :2]) ** 2, 1)))
    print(f"  RMS position error of the raw observations: {raw:.3f}")
    sd = np.sqrt(np.diagonal(smooth.smoothed_covs, axis1=1, axis2=2))
    inside = np.mean(np.abs(smooth.smoothed_means - sim.x) <= 2 * sd)
    print(f"  truth inside the smoothed 2-sigma bands for {100 * inside:.0f}% of the state entries")

    t = dt * np.arange(T)
    tracking_figure(t, sim.x, y, filt, smooth, args.out / "tracking.png")
    _common.wrote(args.out / "tracking.png")
    view.plot_trajectory(
        None,
        t,
        smooth.smoothed_means,
        smooth.smoothed_covs,
        truth=sim.x,
        observations=y,
        labels=["p_x", "p_y", "v_x", "v_y"],
        title="smoothed state with 2-sigma bands",
        path=args.out / "smoothed_states.png",
        name="smoothed",
    )
    _common.wrote(args.out / "smoothed_states.png")

    # one section of the graph, with the smoother's schedule (a 2-step chain: one full section)
    short = build_graph(model, y[:2])
    s_short = chain_schedule(short, "rts")
    if view.dot_available():
        view.render(
            short.graph,
            s_short,
            args.out / "section.svg",
            show_forms=True,
            title="one section: measurement =|C, matrix A, sum + with the noise source N",
        )
        _common.wrote(args.out / "section.svg")
        view.render(chain.graph, sched, args.out / "chain.svg", compact=1,
                    title=f"the {T}-step chain (compact view: its first and last sections)")
        _common.wrote(args.out / "chain.svg")
    else:  # Graphviz missing: keep the DOT text, which any Graphviz can render later
        (args.out / "section.dot").write_text(view.to_dot(short.graph, s_short, show_forms=True))
        _common.wrote(args.out / "section.dot")
        print("  (Graphviz 'dot' not found: wrote the DOT source instead of section.svg)")
    print("  schedule of the 2-step chain:")
    print("\n".join("    " + line for line in str(s_short).splitlines()))


if __name__ == "__main__":
    main()
