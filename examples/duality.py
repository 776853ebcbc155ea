"""The estimation-control duality: LQR's backward pass is a Kalman filter's forward pass.

A walk-through for newcomers. We take a small control problem (steer a cart, a double integrator, to a goal),
write it as a factor graph whose backward messages solve it, and write down the dual estimation problem
(a Kalman filter running backwards in time) as a second factor graph. The engine passes messages on both;
the matrices they compute are the same. Then the correspondence table, with numbers, and the figures:

* ``duality_graphs.png``: the two graphs side by side with their numbered messages (the dual drawn right to
  left, time reversed), the matched messages of the last backward step (t = 0) highlighted;
* ``duality_steps.html``: a step-through of the two recursions (a 5-step problem): at each LQR step the
  backward message on ``x_t`` beside the dual filter's forward message on ``xd_{T-t}``, with both matrices;
* ``duality_table.md``: the correspondence table at three steps, with values;
* ``duality_recursions.png``: the value matrix P_t from the LQR graph and the predicted covariance of the
  dual filter at step T - t, and the LQR gain next to minus the transposed Kalman gain times A.

Run it with ``python examples/duality.py [--out DIR]`` (default ``out/examples/duality``); it takes seconds
and needs no display.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import fgraph as fg
from i2c.duality import correspondence_table, duality, format_values, table_markdown
from i2c.duality_views import draw_side_by_side, save_paired_steps
from i2c.lqr import LQRProblem


def cart_problem(horizon: int = 40) -> LQRProblem:
    """A cart (position, velocity) pushed by a force, to be brought from rest at 0 to rest at 1."""
    dt = 0.1
    return LQRProblem(A=[[1.0, dt], [0.0, 1.0]], B=[[0.5 * dt**2], [dt]], Q=np.diag([1.0, 0.1]), R=[[0.01]],
                      x0=[0.0, 0.0], horizon=horizon, Qf=np.diag([100.0, 10.0]), x_goal=[1.0, 0.0])


def _figure(d, path: Path) -> None:
    from matplotlib.figure import Figure

    T = d.problem.horizon
    t = np.arange(T + 1)
    fig = Figure(figsize=(10, 4), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    for (i, j), c in zip([(0, 0), (0, 1), (1, 1)], ["C0", "C1", "C2"]):
        ax1.plot(t, d.P[:, i, j], "-", color=c, lw=3, alpha=0.5, label=f"LQR graph: P_t[{i},{j}]")
        ax1.plot(t, d.P_dual[:, i, j], "k--", lw=1, label="dual filter: Pi_{T-t}" if i + j == 0 else None)
    ax1.set_yscale("symlog")
    ax1.set_xlabel("LQR time t (the dual filter runs from right to left)")
    ax1.set_title("value matrix = predicted covariance")
    ax1.legend(fontsize=8)
    for j, c in zip(range(2), ["C0", "C1"]):
        ax2.plot(t[:-1], d.K[:, 0, j], "-", color=c, lw=3, alpha=0.5, label=f"LQR: K_t[0,{j}]")
        ax2.plot(t[:-1], d.K_dual[:, 0, j], "k--", lw=1, label="-L' A (dual Kalman gain)" if j == 0 else None)
    ax2.set_xlabel("LQR time t")
    ax2.set_title("feedback gain = -(Kalman gain)' A")
    ax2.legend(fontsize=8)
    fig.savefig(path, dpi=110)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="out/examples/duality", help="output folder (default %(default)s)")
    parser.add_argument("--horizon", type=int, default=40, help="number of steps (default %(default)s)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    print(__doc__.split("\n")[0])
    print("=" * len(__doc__.split("\n")[0]))
    prob = cart_problem(args.horizon)
    T = prob.horizon
    print(f"\n1. The control problem: a cart, n = {prob.n} states, m = {prob.m} input, T = {T} steps,")
    print("   cost sum (x - xg)'Q(x - xg) + u'R u + terminal (x - xg)'Qf(x - xg).")

    d = duality(prob)
    lg = d.lqr.graph
    print(f"\n2. LQR as a factor graph: {len(lg.graph.nodes)} nodes, {len(lg.graph.edges)} edges.")
    print("   Costs are Gaussian pseudo-observations (precision Q on the state, R on the input), x0 is")
    print("   clamped and the inputs have flat priors. The engine's schedule runs the dynamics forward,")
    print("   then the backward messages; a few backward ones (the Riccati recursion, canonical form):")
    sched = d.lqr.posterior.schedule
    backward = [e for e in sched if e.direction == "backward" and e.node.startswith(("plus", "AB", "stack"))]
    for e in backward[:6]:
        print("     ", e)
    print(f"   P_{T - 1} from the backward message on x_{T - 1}:\n{_indent(d.P[T - 1])}")

    dk = d.dual
    print(f"\n3. The dual estimation problem as a factor graph: {len(dk.graph.nodes)} nodes.")
    print("   Time runs backwards (dual step k is LQR step T - k); the transition is A', the measurement")
    print("   matrix B', the process noise covariance Q, the measurement noise covariance R and the prior")
    print("   covariance Qf. Its forward messages are a Kalman filter; the predicted covariance after one")
    print("   step:")
    print(_indent(d.P_dual[T - 1]))

    print("\n4. The two recursions produce the same matrices (largest differences, relative):")
    print(f"   value matrix P_t vs predicted covariance Pi_(T-t):            {d.max_rel_diff_P:.2e}")
    print(f"   gain K_t vs -L_(T-1-t)' A_t (L the Kalman gain):              {d.max_rel_diff_K:.2e}")
    print(f"   R + B'P_(t+1)B (control precision) vs innovation covariance:  {d.max_rel_diff_S:.2e}")

    print("\n5. The correspondence (Watson et al. 2019, Table 1), values at three steps; the table with what")
    print("   each quantity is in each graph is in duality_table.md:")
    for t in (0, T // 2, T - 1):
        print(f"\n   t = {t} (dual step {T - 1 - t}):")
        print("\n".join("   " + line for line in format_values(correspondence_table(d, t), width=97).splitlines()))
    (out / "duality_table.md").write_text(table_markdown(d, (0, T // 2, T - 1)))

    files = draw_side_by_side(d, out)
    files["table"] = out / "duality_table.md"
    if fg.view.dot_available():  # the paired step-through, on a short horizon so that every step is drawn
        files["steps"] = save_paired_steps(duality(cart_problem(5)), out / "duality_steps.html")
    fig_path = out / "duality_recursions.png"
    _figure(d, fig_path)
    print("\n6. Figures:")
    for kind, path in sorted(files.items()):
        print(f"   {kind:9s} {path}")
    print(f"   {'plot':9s} {fig_path}")
    if "png" not in files:
        print("   (Graphviz was not found: the graphs are saved as DOT text only)")
    return {"max_rel_diff_P": d.max_rel_diff_P, "max_rel_diff_K": d.max_rel_diff_K,
            "max_rel_diff_S": d.max_rel_diff_S, "files": {k: str(v) for k, v in files.items()},
            "figure": str(fig_path), "engine": fg.__version__}


def _indent(a) -> str:
    return "\n".join("      " + line for line in np.array2string(np.asarray(a), precision=4).splitlines())


if __name__ == "__main__":
    main()
