"""Figures: trajectories with bands, gains, costs (matplotlib, Agg, nothing shown).

The drawn data are read back from the artists and compared with the inputs: bands are mean ± 2 std.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

import fgraph as fg

pytest.importorskip("matplotlib")
from fgraph import view


def _band(ax, i=0):
    """(lower, upper) of the i-th filled band of an axes."""
    coll = ax.collections[i]
    verts = coll.get_paths()[0].vertices
    return verts


def test_trajectory_bands_are_two_sigma(tmp_path):
    T = 20
    t = np.arange(T, dtype=float)
    rng = np.random.default_rng(1)
    mean = rng.normal(size=(T, 2))
    L = rng.normal(size=(T, 2, 2))
    cov = L @ np.swapaxes(L, 1, 2) + 0.1 * np.eye(2)
    truth = mean + 0.1
    obs = np.column_stack([mean[:, 0] + 0.3, np.full(T, np.nan)])
    fig = view.plot_trajectory(None, t, mean, cov, truth=truth, observations=obs, labels=["p", "v"],
                               title="track", path=tmp_path / "fig" / "traj.png")
    assert (tmp_path / "fig" / "traj.png").stat().st_size > 1000
    axes = fig.axes
    assert len(axes) == 2 and [a.get_ylabel() for a in axes] == ["p", "v"]
    for i, a in enumerate(axes):
        line = a.lines[0]
        np.testing.assert_allclose(line.get_ydata(), mean[:, i])
        v = _band(a)
        sd = np.sqrt(cov[:, i, i])
        lo, hi = mean[:, i] - 2 * sd, mean[:, i] + 2 * sd
        ys = v[:, 1]
        assert np.isclose(ys.min(), lo.min()) and np.isclose(ys.max(), hi.max())
        for tt, l_, h_ in zip(t, lo, hi):  # every time has its lower and upper band edge
            at = ys[np.isclose(v[:, 0], tt)]
            assert np.any(np.isclose(at, l_)) and np.any(np.isclose(at, h_))
        np.testing.assert_allclose(a.lines[1].get_ydata(), truth[:, i])
    np.testing.assert_allclose(axes[0].lines[2].get_ydata(), obs[:, 0])
    assert len(axes[1].lines) == 2  # the second component is never observed (all NaN): no dots


def test_trajectory_scalar_and_shared_axes():
    t = np.linspace(0, 1, 5)
    fig = view.plot_trajectory(None, t, t ** 2, cov=np.full(5, 0.04))
    (a,) = fig.axes
    ys = _band(a)[:, 1]
    assert np.isclose(ys.min(), -0.4) and np.isclose(ys.max(), 1.4)
    from matplotlib.figure import Figure

    f2 = Figure()
    ax = f2.subplots()
    out = view.plot_trajectory(ax, t, np.column_stack([t, -t]), cov=np.full((5, 2), 0.01),
                               observations=(t[::2], t[::2, None]))
    assert out is f2 and len(ax.lines) == 3 and len(ax.collections) == 2


@pytest.mark.parametrize("kwargs, match", [
    ({"mean": np.zeros((4, 2)), "cov": np.zeros((4, 3))}, "cov must have shape"),
    ({"mean": np.zeros(3)}, "mean must have shape"),
    ({"mean": np.zeros((4, 2)), "truth": np.zeros((4, 3))}, "truth has 3"),
    ({"mean": np.zeros((4, 1)), "observations": np.zeros((4, 2))}, "observations have 2"),
    ({"mean": np.zeros((4, 2)), "labels": ["a"]}, "1 labels for 2"),
])
def test_trajectory_shape_errors(kwargs, match):
    with pytest.raises(fg.DimensionError, match=match):
        view.plot_trajectory(None, np.arange(4.0), **kwargs)


def test_gains(tmp_path):
    T, m, n = 12, 1, 2
    K = np.stack([np.array([[-1.0 - 0.1 * k, -0.5]]) for k in range(T)])
    k = np.linspace(0, 1, T)[:, None]
    fig = view.plot_gains(K, k, path=tmp_path / "gains.svg")
    assert (tmp_path / "gains.svg").read_text().lstrip().startswith("<?xml")
    a, b = fig.axes
    assert len(a.lines) == m * n
    for idx, line in enumerate(a.lines):
        i, j = divmod(idx, n)
        np.testing.assert_allclose(line.get_ydata(), K[:, i, j])
    np.testing.assert_allclose(b.lines[0].get_ydata(), k[:, 0])
    fig = view.plot_gains([Kt for Kt in K], t=np.arange(T) * 0.1, labels=["kx", "kv"])
    assert [ln.get_label() for ln in fig.axes[0].lines] == ["kx", "kv"]
    with pytest.raises(fg.DimensionError, match="k must have 1 columns"):
        view.plot_gains(K, np.zeros((T, 2)))
    with pytest.raises(fg.DimensionError, match="t must have shape"):
        view.plot_gains(K, t=np.arange(3))


def test_costs():
    fig = view.plot_costs({"I2C": [1000.0, 10.0, 1.2, 1.01], "iLQR": ([0, 2, 4], [50.0, 2.0, 1.0])},
                          references={"LQR": 1.0})
    (a,) = fig.axes
    assert a.get_yscale() == "log"
    np.testing.assert_allclose(a.lines[0].get_ydata(), [1000.0, 10.0, 1.2, 1.01])
    np.testing.assert_allclose(a.lines[1].get_xdata(), [0, 2, 4])
    assert view.plot_costs({"c": [-1.0, 2.0]}).axes[0].get_yscale() == "linear"
    with pytest.raises(fg.DimensionError, match="non-empty dict"):
        view.plot_costs([1, 2])
    with pytest.raises(fg.DimensionError, match="curve 'bad'"):
        view.plot_costs({"bad": np.zeros((2, 2))})


def test_missing_matplotlib_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(fg.FGraphError, match="needs matplotlib"):
        view.plot_costs({"c": [1.0, 2.0]})
