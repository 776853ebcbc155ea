"""Figures of closed-loop episodes: trajectories of several controllers, and a GIF of one episode.

matplotlib (and Pillow, which it brings) are imported when a figure is drawn: the ``plot`` extra.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["closed_loop_figure", "episode_gif"]


def closed_loop_figure(path, env, runs: dict, *, dpi: int = 110) -> Path:
    """Save the closed-loop trajectories of several controllers, one column each.

    Parameters
    ----------
    path : str or Path
        The PNG to write (at most 13 x 12 inches at ``dpi``: 1430 px wide at the default).
    env : i2c.envs.Env
    runs : dict
        ``{label: (xs (N, T + 1, dx), us (N, T, du))}``; every episode faint, the mean trajectory solid.
    dpi : int

    Returns
    -------
    Path
    """
    from matplotlib.figure import Figure

    rows = env.dim_x + env.dim_u
    cols = len(runs)
    names = list(env.state_names or [f"x{i}" for i in range(env.dim_x)])
    names += [env.input_names[j] if j < len(env.input_names) else f"u{j}" for j in range(env.dim_u)]
    fig = Figure(figsize=(min(13.0, 4.2 * cols + 0.6), min(12.0, 1.9 * rows + 1.0)), layout="constrained")
    axes = np.asarray(fig.subplots(rows, cols, sharex=True, sharey="row", squeeze=False))
    for c, (label, (xs, us)) in enumerate(runs.items()):
        xs, us = np.asarray(xs, float), np.asarray(us, float)
        T = us.shape[1]
        tx, tu = env.dt * np.arange(T + 1), env.dt * np.arange(T)
        cost = env.trajectory_cost(xs, us)
        for r in range(rows):
            ax = axes[r, c]
            data, t = (xs[..., r], tx) if r < env.dim_x else (us[..., r - env.dim_x], tu)
            ax.plot(t, data.T, color=f"C{c}", lw=0.5, alpha=0.15)
            ax.plot(t, data.mean(axis=0), color="k", lw=1.3, label="mean" if r == 0 else None)
            ax.grid(alpha=0.3)
            if c == 0:
                ax.set_ylabel(names[r], fontsize=11)
            ax.tick_params(labelsize=9)
        axes[0, c].set_title(f"{label}\ncost {np.mean(cost):.5g} ± {np.std(cost):.2g} ({len(cost)} episodes)",
                             fontsize=11)
        axes[-1, c].set_xlabel("time [s]", fontsize=11)
    axes[0, 0].legend(fontsize=9, loc="best")
    fig.suptitle(f"{env.name} ({env.variant}): closed-loop trajectories under the simulator's noise", fontsize=12)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


def episode_gif(path, env, xs, us, *, title: str | None = None, frames: int = 40, size: float = 4.0,
                dpi: int = 90, duration: int | None = None) -> Path:
    """Save an animated GIF of one episode: the system's sketch and the input over time.

    Parameters
    ----------
    path : str or Path
    env : i2c.envs.Env
        An environment with a sketch (pendulum, cartpoles).
    xs : array_like, shape (T + 1, dx)
    us : array_like, shape (T, du)
    title : str, optional
    frames : int
        Number of frames (evenly spaced in time, the last state included).
    size : float
        Height of a frame in inches (the width is twice that).
    dpi : int
    duration : int, optional
        Milliseconds per frame (default: real time, at least 20 ms).

    Returns
    -------
    Path
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle
    from PIL import Image

    xs, us = np.asarray(xs, float), np.asarray(us, float)
    T = us.shape[0]
    idx = np.unique(np.linspace(0, T, max(2, frames)).round().astype(int))
    pts = [env._geometry(x) for x in xs[idx]]
    reach = max(float(np.max(np.abs(p[1][:, 1]))) for p in pts) * 1.15
    carts = [c for c, _ in pts if c is not None]
    xlo = min([-reach] + [float(np.min(p[1][:, 0])) - 0.2 for p in pts])
    xhi = max([reach] + [float(np.max(p[1][:, 0])) + 0.2 for p in pts])
    lim = (env.u_low[0] * 1.1, env.u_high[0] * 1.1) if abs(env.u_high[0]) < 1e6 else None
    cost = np.concatenate([[0.0], np.cumsum(env.cost(xs[:-1], us))])
    # one figure whose artists move from frame to frame (a figure per frame costs a layout each)
    fig = Figure(figsize=(2 * size, size), dpi=dpi)
    FigureCanvasAgg(fig)
    ax, axu = fig.subplots(1, 2, width_ratios=[1, 1.2])
    fig.subplots_adjust(left=0.07, right=0.97, bottom=0.16, top=0.82, wspace=0.3)
    box = Rectangle((0.0, -0.05), 0.2, 0.1, facecolor="0.85", edgecolor="k", visible=bool(carts))
    ax.add_patch(box)
    (rod,) = ax.plot([], [], "-o", color="C0", lw=3, ms=5)
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlim(xlo, xhi)
    ax.set_ylim(-reach, reach)
    ax.set_aspect("equal")
    if carts:
        ax.set_xlabel("cart position [m]", fontsize=9)
    t = env.dt * np.arange(T)
    axu.plot(t, us[:, 0], color="0.75", lw=1)
    (done,) = axu.plot([], [], color="C1", lw=1.5)
    if lim is not None:
        axu.set_ylim(*lim)
    axu.set_xlabel("time [s]", fontsize=9)
    axu.set_ylabel(env.input_names[0], fontsize=9)
    axu.grid(alpha=0.3)
    fig.suptitle(title or f"{env.name}", fontsize=11)
    images = []
    for n, ti in enumerate(idx):
        cart, p = pts[n]
        if cart is not None:
            box.set_x(cart - 0.1)
        rod.set_data(p[:, 0], p[:, 1])
        done.set_data(t[:ti], us[:ti, 0])
        ax.set_title(f"t = {ti * env.dt:.2f} s", fontsize=10)
        axu.set_title(f"cost so far {cost[ti]:.4g}", fontsize=10)
        fig.canvas.draw()
        rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
        images.append(Image.fromarray(rgb).convert("P", palette=Image.ADAPTIVE))
    if duration is None:
        duration = max(20, int(round(1e3 * env.dt * (idx[1] - idx[0]))))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=duration, loop=0)
    return path
