"""Figures of an environment's trajectories (matplotlib, imported when a figure is drawn)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["render_trajectory"]


def render_trajectory(env, xs, us=None, path="out/trajectory.png", title=None, frames: int = 6) -> Path:
    """Save a figure of a trajectory of ``env`` (:meth:`i2c.envs.base.Env.render`): states and input over
    time, plus sketch frames of the system.

    Parameters
    ----------
    xs : array_like, shape (T+1, dx) or (N, T+1, dx)
        States; several trials are drawn faintly, the first one solid.
    us : array_like, shape (T, du) or (N, T, du), optional
        Inputs.
    path : str or Path
        Output image (directories are created).
    title : str, optional
        Figure title (default: name and variant).
    frames : int
        Number of sketch frames of the system (0 for none).

    Returns
    -------
    Path
        The file written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    xs = np.asarray(xs, dtype=float)
    xs3 = xs[None] if xs.ndim == 2 else xs
    us3 = None
    if us is not None:
        us = np.asarray(us, dtype=float)
        us3 = us[None] if us.ndim == 2 else us
    T = xs3.shape[1] - 1
    t = env.dt * np.arange(T + 1)
    rows = env.dim_x + (env.dim_u if us3 is not None else 0)
    sketch = frames > 0 and env._geometry(xs3[0, 0]) is not None
    fig = Figure(figsize=(10 if sketch else 7, 1.6 * rows + 0.8))
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(rows, 2 if sketch else 1, width_ratios=[2, 1] if sketch else None)
    names = env.state_names or tuple(f"x{i}" for i in range(env.dim_x))
    axes = []
    for i in range(env.dim_x):
        ax = fig.add_subplot(grid[i, 0], sharex=axes[0] if axes else None)
        for n in range(xs3.shape[0]):
            ax.plot(t, xs3[n, :, i], color="C0", lw=1.2 if n == 0 else 0.5, alpha=1 if n == 0 else 0.3)
        ax.set_ylabel(names[i])
        axes.append(ax)
    if us3 is not None:
        for j in range(env.dim_u):
            ax = fig.add_subplot(grid[env.dim_x + j, 0], sharex=axes[0])
            for n in range(us3.shape[0]):
                ax.step(
                    t[:-1],
                    us3[n, :, j],
                    where="post",
                    color="C1",
                    lw=1.2 if n == 0 else 0.5,
                    alpha=1 if n == 0 else 0.3,
                )
            for lim in (env.u_low[j], env.u_high[j]):
                if abs(lim) < 1e6:
                    ax.axhline(lim, color="0.6", ls="--", lw=0.8)
            ax.set_ylabel(env.input_names[j] if j < len(env.input_names) else f"u{j}")
            axes.append(ax)
    axes[-1].set_xlabel("time [s]")
    if sketch:
        ax = fig.add_subplot(grid[:, 1])
        from matplotlib import colormaps

        cmap = colormaps["Blues"]
        idx = np.linspace(0, T, frames).round().astype(int)
        for j, ti in enumerate(idx):
            cart, pts = env._geometry(xs3[0, ti])
            color = cmap(0.3 + 0.7 * j / max(1, frames - 1))
            if cart is not None:
                ax.add_patch(_cart_patch(cart, color))
            ax.plot(pts[:, 0], pts[:, 1], "-o", color=color, lw=2, ms=3)
            ax.annotate(f"{ti * env.dt:.2f}s", pts[-1], fontsize=7, color=color)
        ax.axhline(0.0, color="0.7", lw=0.8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title("frames (darker = later)", fontsize=9)
    fig.suptitle(title or f"{env.name} ({env.variant})")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


def _cart_patch(x, color):
    from matplotlib.patches import Rectangle

    return Rectangle((x - 0.1, -0.05), 0.2, 0.1, facecolor="none", edgecolor=color, lw=1.5)
