"""Writing a custom node type with its own message-update rules, checked against built-in nodes.

A *scaling* node ``f(out, in) = delta(out - c in)`` with a scalar ``c`` is declared in a few lines (its
interfaces, the output direction, a kind for the rule registry and a label for drawings). Its rules are
two small pure functions registered with :func:`fgraph.rules.register`, keyed by (node kind, outgoing
interface, inbound forms):

* forward ``out`` from a moment-form message: ``m_out = c m``, ``V_out = c^2 V``;
* backward ``in`` from a canonical message: ``xi_in = c xi``, ``W_in = c^2 W``.

Both invert nothing, so they hold for ``c = 0`` too. Before the backward rule is registered the scheduler
refuses the model with an error that names the missing key and prints a stub to paste; afterwards an AR(1)
chain ``x[t+1] = c x[t] + w[t]`` built with the new node gives the same marginals and evidence as the
same chain built with the built-in matrix node ``MatMul(c I)``.

Figures written to ``--out``: ``trajectory.png`` (smoothed marginals of both models, which coincide) and
``graph.svg`` (a short chain with the new ``×c`` boxes and its schedule, rules shown).
"""

from __future__ import annotations

import _common
import numpy as np

import fgraph as fg
from fgraph import view
from fgraph.exceptions import DimensionError
from fgraph.rules import register


class Scale(fg.Node):
    """Scaling by a scalar: ``f(out, in) = delta(out - c in)``."""

    interfaces, outputs, kind = ("out", "in"), ("out",), "scale"

    def __init__(self, c: float):
        super().__init__()
        self.c = float(c)
        self.label = f"\u00d7{self.c:g}"

    def check_dims(self, dims: dict) -> dict:
        """Both edges have the same dimension."""
        known = {n for n in dims.values() if n is not None}
        if len(known) > 1:
            raise DimensionError(f"scale node {self.name!r}: its edges have different dimensions {dims}")
        if not known:
            return dict(dims)
        n = known.pop()
        return {i: n for i in self.interfaces}

    def signature(self) -> tuple:
        return (self.c == 0.0,)  # rule choices depend on whether c is zero


def _status(node, statuses):
    """A zero scale sends a point mass forward and a vague message backward; otherwise nothing changes."""
    return "zero" if node.c == 0.0 else statuses[0]


def register_forward():
    @register("scale", "out", inputs={"in": "moments"}, out="moments", check=_status)
    def scale_out_moments(node, x):
        """``m = c m_in``, ``V = c^2 V_in`` (the scale of the message is unchanged)."""
        c = node.c
        return fg.Gaussian.moments(c * x.mean, c * c * x.cov, x.log_scale, check=False)


def register_backward():
    @register("scale", "in", inputs={"out": "canonical"}, out="canonical", check=_status)
    def scale_in_canonical(node, y):
        """``xi = c xi_out``, ``W = c^2 W_out``: the message ``mu_out(c x)``."""
        c = node.c
        return fg.Gaussian.canonical(c * y.xi, c * c * y.precision, y.log_scale, check=False)


def ar1(y, c: float, q: float, r: float, *, custom: bool) -> fg.Graph:
    """AR(1) chain observed as ``y`` (shape ``(T,)``), with the new node or with ``MatMul([[c]])``."""
    g = fg.Graph("ar1 (scale node)" if custom else "ar1 (matmul)")
    g.source("x0", [0.0], [[1.0]], name="prior")
    for t, yt in enumerate(y):
        g.observe(f"x{t}", [float(yt)], [[r]], name=f"y{t}")
        if t + 1 < len(y):
            node = Scale(c) if custom else fg.MatMul([[c]], label=f"{c:g}")
            g.add(node, f"a{t}", f"x{t}", name=f"c{t}")
            g.source(f"w{t}", [0.0], [[q]], name=f"w{t}")
            g.addition(f"x{t + 1}", f"a{t}", f"w{t}", name=f"plus{t}")
    return g


def main(argv=None) -> None:
    args = _common.setup("custom_node", __doc__, argv)
    T, c, q, r = 40, 0.9, 0.2, 0.5
    rng = np.random.default_rng(7)
    x = np.zeros(T)
    x[0] = rng.normal()
    for t in range(1, T):
        x[t] = c * x[t - 1] + rng.normal(0.0, np.sqrt(q))
    y = x + rng.normal(0.0, np.sqrt(r), T)

    register_forward()
    try:
        fg.schedule(ar1(y[:3], c, q, r, custom=True))
    except fg.RuleNotFoundError as exc:
        print("  with only the forward rule registered, the scheduler says:")
        for line in str(exc).splitlines()[:3]:
            print(f"    | {line}")
    else:
        raise SystemExit("expected a RuleNotFoundError before the backward rule is registered")
    register_backward()

    custom = ar1(y, c, q, r, custom=True)
    builtin = ar1(y, c, q, r, custom=False)
    pc, pb = fg.infer(custom), fg.infer(builtin)
    mc = np.array([pc.marginal(f"x{t}").mean[0] for t in range(T)])
    vc = np.array([pc.marginal(f"x{t}").cov[0, 0] for t in range(T)])
    mb = np.array([pb.marginal(f"x{t}").mean[0] for t in range(T)])
    vb = np.array([pb.marginal(f"x{t}").cov[0, 0] for t in range(T)])
    d_mean, d_var = np.max(np.abs(mc - mb)), np.max(np.abs(vc - vb))
    d_ev = abs(float(pc.log_evidence) - float(pb.log_evidence))
    print(f"  scale node vs MatMul: max |mean difference| {d_mean:.2e}, max |variance difference| {d_var:.2e}, "
          f"|log evidence difference| {d_ev:.2e}")
    if max(d_mean, d_var, d_ev) > 1e-10:
        raise SystemExit("the custom node disagrees with the built-in matrix node")
    zero = fg.infer(ar1(y[:3], 0.0, q, r, custom=True)).marginal("x1")
    print(f"  with c = 0 the chain restarts: x1 ~ N({zero.mean[0]:.3f}, {zero.cov[0, 0]:.3f})")

    t = np.arange(T)
    fig = view.plot_trajectory(None, t, mb, vb, truth=x, observations=y, name="MatMul model",
                               title="AR(1): the custom scale node and the built-in matrix node agree")
    fig.axes[0].plot(t, mc, ls="none", marker="x", ms=4, color=view.PALETTE[2], label="scale-node model")
    fig.axes[0].legend(loc="best", fontsize=8, frameon=False)
    _common.wrote(view.save_figure(fig, args.out / "trajectory.png"))
    short = ar1(y[:3], c, q, r, custom=True)
    view.render(short, fg.schedule(short), args.out / "graph.svg", show_rules=True)
    _common.wrote(args.out / "graph.svg")


if __name__ == "__main__":
    main()
