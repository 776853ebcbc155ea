"""Figures: trajectories with bands, gains, costs.

Trajectories with uncertainty bands, gains over time, costs over iterations.

Needs matplotlib (the optional extra ``plot``: ``pip install 'fgraph[plot]'``), imported only when a function
is called. Figures are built with :class:`matplotlib.figure.Figure` directly, so nothing here opens a
window or touches pyplot's global state; each function returns the figure and saves it when given
``path=`` (any format matplotlib writes: ``.png``, ``.svg``, ``.pdf``).

Colours follow the Okabe-Ito palette, as the drawings of :mod:`fgraph.view.draw` do.

Examples
--------
>>> import numpy as np
>>> from fgraph.view import plot_trajectory
>>> t = np.arange(5.0)
>>> fig = plot_trajectory(None, t, np.sin(t), cov=np.full(5, 0.1), truth=np.sin(t))
>>> len(fig.axes)
1
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fgraph.exceptions import DimensionError, FGraphError

__all__ = ["plot_trajectory", "plot_gains", "plot_costs", "save_figure", "PALETTE"]

#: Okabe-Ito colours (colour-blind safe), in the order lines are drawn.
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442", "#000000")


def _mpl():
    try:
        import matplotlib  # noqa: F401
        from matplotlib.figure import Figure
    except ImportError:
        raise FGraphError(
            "fgraph.view.plot needs matplotlib, which is not installed: pip install 'fgraph[plot]'"
        ) from None
    return Figure


def save_figure(fig, path) -> Path:
    """Save ``fig`` to ``path``, creating parent folders."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=120, bbox_inches="tight")
    return p


def _axes(ax, n: int, *, figsize, sharex=True):
    """``(figure, list of n axes)``: new axes stacked vertically, or the given axes."""
    Figure = _mpl()
    if ax is None:
        fig = Figure(figsize=figsize, layout="constrained")
        axes = fig.subplots(n, 1, sharex=sharex, squeeze=False)[:, 0]
        return fig, list(axes)
    axes = list(np.ravel(ax)) if isinstance(ax, (list, tuple, np.ndarray)) else [ax]
    if len(axes) == 1 and n > 1:
        return axes[0].figure, axes * n
    if len(axes) != n:
        raise DimensionError(f"expected 1 or {n} axes, got {len(axes)}")
    return axes[0].figure, axes


def _as_2d(x, name: str, T: int):
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] != T:
        raise DimensionError(f"{name} must have shape ({T},) or ({T}, n), got {np.shape(x)}")
    return a


def plot_trajectory(ax, t, mean, cov=None, truth=None, observations=None, labels=None, *, title=None,
                    path=None, xlabel="t", sigma: float = 2.0, name: str = "estimate"):
    """Plot trajectories with sigma bands, truth and observations.

    Parameters
    ----------
    ax : matplotlib Axes, sequence of Axes, or None
        Where to draw: one axes per state component (or one for all); None makes a new figure with one
        panel per component.
    t : array_like, shape (T,)
        Times.
    mean : array_like, shape (T,) or (T, n)
        Estimated means.
    cov : array_like, shape (T,), (T, n) or (T, n, n), optional
        Variances (scalar or per component) or covariances; bands are ``mean ± sigma * std``.
    truth : array_like, shape (T,) or (T, n), optional
        True trajectory.
    observations : array_like of shape (T,) or (T, k) with k <= n, or tuple (t_obs, y_obs), optional
        Observations of the first ``k`` components (NaN where missing), drawn as dots.
    labels : sequence of str, optional
        Names of the components (default ``x1, x2, ...``).
    title : str, optional
    path : str or Path, optional
        Save the figure there.
    xlabel : str
    sigma : float
        Band half-width in standard deviations (default 2).
    name : str
        Legend entry of the estimate.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    DimensionError
        When the shapes do not fit together.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise DimensionError(f"t must have shape (T,), got {t.shape}")
    T = t.shape[0]
    m = _as_2d(mean, "mean", T)
    n = m.shape[1]
    std = None
    if cov is not None:
        c = np.asarray(cov, dtype=float)
        if c.shape == (T,) and n == 1 or c.shape == (T, n):
            var = c.reshape(T, n)
        elif c.shape == (T, n, n):
            var = np.diagonal(c, axis1=1, axis2=2)
        else:
            raise DimensionError(f"cov must have shape ({T},), ({T}, {n}) or ({T}, {n}, {n}), got {c.shape}")
        if np.any(var < -1e-12 * np.maximum(1.0, np.abs(var).max())):
            raise DimensionError("cov has negative variances")
        std = np.sqrt(np.clip(var, 0.0, None))
    tr = None if truth is None else _as_2d(truth, "truth", T)
    if tr is not None and tr.shape[1] != n:
        raise DimensionError(f"truth has {tr.shape[1]} components, mean has {n}")
    obs_t, obs = None, None
    if observations is not None:
        if isinstance(observations, tuple) and len(observations) == 2:
            obs_t = np.asarray(observations[0], dtype=float)
            obs = _as_2d(observations[1], "observations", obs_t.shape[0])
        else:
            obs_t = t
            obs = _as_2d(observations, "observations", T)
        if obs.shape[1] > n:
            raise DimensionError(f"observations have {obs.shape[1]} components, the state has {n}")
    labels = list(labels) if labels is not None else [f"x{i + 1}" for i in range(n)] if n > 1 else ["x"]
    if len(labels) != n:
        raise DimensionError(f"{len(labels)} labels for {n} components")
    fig, axes = _axes(ax, n, figsize=(8, 1.6 + 2.0 * n))
    shared = len(set(map(id, axes))) == 1 and n > 1
    for i in range(n):
        a = axes[i]
        col = PALETTE[i % len(PALETTE)] if shared else PALETTE[0]
        lab = f"{name} {labels[i]}" if shared else name
        a.plot(t, m[:, i], color=col, lw=1.6, label=lab)
        if std is not None:
            a.fill_between(t, m[:, i] - sigma * std[:, i], m[:, i] + sigma * std[:, i], color=col, alpha=0.2,
                           lw=0, label=f"\u00b1{sigma:g}\u03c3" if (i == 0 or not shared) else None)
        if tr is not None:
            a.plot(t, tr[:, i], color="black" if not shared else col, lw=1.0, ls="--",
                   label="truth" if (i == 0 or not shared) else None)
        if obs is not None and i < obs.shape[1] and np.any(np.isfinite(obs[:, i])):
            a.plot(obs_t, obs[:, i], ls="none", marker=".", ms=5, color=PALETTE[1] if not shared else col,
                   alpha=0.8, label="observations" if (i == 0 or not shared) else None)
        if not shared:
            a.set_ylabel(labels[i])
        a.grid(True, alpha=0.3)
    axes[-1].set_xlabel(xlabel)
    axes[0].legend(loc="best", fontsize=8, frameon=False)
    if title:
        axes[0].set_title(title)
    if path is not None:
        save_figure(fig, path)
    return fig


def plot_gains(K, k=None, *, t=None, ax=None, labels=None, title="controller gains", path=None,
               xlabel="t"):
    """Plot feedback gains and feedforward terms over time.

    Every entry of ``K[t]``, and optionally ``k[t]`` in a second panel.

    Parameters
    ----------
    K : array_like of shape (T, m, n), or a list of T arrays of shape (m, n)
        Gains over time.
    k : array_like of shape (T, m), optional
        Feedforward (offset) terms, drawn in a second panel.
    t : array_like, shape (T,), optional
        Times (default ``0, ..., T-1``).
    ax : Axes or sequence of 1 or 2 Axes, optional
    labels : sequence of str, optional
        Names of the ``m * n`` entries of ``K`` in row-major order (default ``K[i,j]``).
    title : str
    path : str or Path, optional
    xlabel : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    Ka = np.asarray([np.atleast_2d(np.asarray(Kt, dtype=float)) for Kt in K]) if isinstance(K, (list, tuple)) \
        else np.asarray(K, dtype=float)
    if Ka.ndim == 2:
        Ka = Ka[:, None, :]
    if Ka.ndim != 3:
        raise DimensionError(f"K must have shape (T, m, n), got {np.shape(K)}")
    T, m, n = Ka.shape
    tt = np.arange(T, dtype=float) if t is None else np.asarray(t, dtype=float)
    if tt.shape != (T,):
        raise DimensionError(f"t must have shape ({T},), got {tt.shape}")
    ka = None
    if k is not None:
        ka = _as_2d(k, "k", T)
        if ka.shape[1] != m:
            raise DimensionError(f"k must have {m} columns (one per row of K), got {ka.shape[1]}")
    names = list(labels) if labels is not None else [f"K[{i},{j}]" for i in range(m) for j in range(n)]
    if len(names) != m * n:
        raise DimensionError(f"{len(names)} labels for the {m * n} entries of K")
    panels = 2 if ka is not None else 1
    fig, axes = _axes(ax, panels, figsize=(8, 2.6 * panels + 0.6))
    a = axes[0]
    for idx in range(m * n):
        i, j = divmod(idx, n)
        a.plot(tt, Ka[:, i, j], color=PALETTE[idx % len(PALETTE)], lw=1.5, label=names[idx])
    a.set_ylabel("feedback gain")
    a.grid(True, alpha=0.3)
    a.legend(loc="best", fontsize=8, frameon=False, ncol=min(4, m * n))
    if title:
        a.set_title(title)
    if ka is not None:
        b = axes[1]
        for i in range(m):
            b.plot(tt, ka[:, i], color=PALETTE[i % len(PALETTE)], lw=1.5, label=f"k[{i}]")
        b.set_ylabel("feedforward")
        b.grid(True, alpha=0.3)
        b.legend(loc="best", fontsize=8, frameon=False)
    axes[-1].set_xlabel(xlabel)
    if path is not None:
        save_figure(fig, path)
    return fig


def plot_costs(curves, *, ax=None, logy=None, title="cost", path=None, xlabel="iteration",
               ylabel="cost", references=None):
    """Plot cost (or any scalar) curves over iterations.

    Parameters
    ----------
    curves : dict of str to array_like of shape (I,), or to a tuple (iterations, values)
        One line per entry.
    ax : Axes, optional
    logy : bool, optional
        Logarithmic y axis; default: when all values are positive and span more than two decades.
    title, xlabel, ylabel : str
    path : str or Path, optional
    references : dict of str to float, optional
        Horizontal reference levels (for example the optimal LQR cost).

    Returns
    -------
    matplotlib.figure.Figure
    """
    if not isinstance(curves, dict) or not curves:
        raise DimensionError("curves must be a non-empty dict {name: values}")
    fig, (a,) = _axes(ax, 1, figsize=(7, 4))
    allv = []
    for i, (name, c) in enumerate(curves.items()):
        if isinstance(c, tuple) and len(c) == 2:
            x, y = np.asarray(c[0], dtype=float), np.asarray(c[1], dtype=float)
        else:
            y = np.asarray(c, dtype=float)
            x = np.arange(y.shape[0], dtype=float) if y.ndim == 1 else None
        if y.ndim != 1 or x is None or x.shape != y.shape:
            raise DimensionError(f"curve {name!r}: expected values of shape (I,) (and matching iterations), "
                                 f"got {np.shape(c)}")
        allv.append(y[np.isfinite(y)])
        a.plot(x, y, color=PALETTE[i % len(PALETTE)], lw=1.6, marker="o" if len(y) <= 30 else None, ms=3,
               label=name)
    for j, (name, level) in enumerate((references or {}).items()):
        a.axhline(float(level), color=PALETTE[(len(curves) + j) % len(PALETTE)], ls="--", lw=1.0, label=name)
        allv.append(np.asarray([float(level)]))
    v = np.concatenate(allv) if allv else np.zeros(0)
    if logy is None:
        logy = v.size > 0 and np.all(v > 0) and v.max() / v.min() > 100
    if logy:
        a.set_yscale("log")
    a.set_xlabel(xlabel)
    a.set_ylabel(ylabel)
    a.grid(True, alpha=0.3, which="both")
    a.legend(loc="best", fontsize=8, frameon=False)
    if title:
        a.set_title(title)
    if path is not None:
        save_figure(fig, path)
    return fig
