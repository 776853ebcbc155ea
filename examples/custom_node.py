"""Writing a custom node type with its own message-update rules, checked against built-in nodes.

A *scaling* node ``f(out, in) = delta(out - c in)`` is one class that says what it is once: its interfaces,
the output direction, a kind for the rule registry, a label for drawings, its array parameter with its core
rank (``params = (("c", 0),)``: ``c`` is a scalar, any leading axes are batch or chain-step axes) and its
function as data (``factor``: the relation ``out - c in = 0``). Its rules are two small pure functions
registered with :func:`fgraph.rules.register`, keyed by (node kind, outgoing interface, inbound forms):

* forward ``out`` from a moment-form message: ``m_out = c m``, ``V_out = c^2 V``;
* backward ``in`` from a canonical message: ``xi_in = c xi``, ``W_in = c^2 W``.

Both invert nothing, so they hold for ``c = 0`` too. Before the backward rule is registered the scheduler
computes the backward messages with the numeric fallback rule, which eliminates the declared factor densely
(a node without rules or factor would get an error that names the missing key and prints a stub to paste);
registered, the closed-form rule takes its place. An AR(1) chain ``x[t+1] = c x[t] + w[t]`` built with the new node gives the same marginals and evidence as the
same chain built with the built-in matrix node ``MatMul(c I)``. Nothing else in the toolkit knows the new
node, yet joints and conditionals around it come from its declared factor, and a :class:`fgraph.Chain` with
a per-step ``c = fg.per_step(...)`` runs sequentially and in parallel over time to the unrolled graph's
answer.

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
    """Scaling by a scalar: ``f(out, in) = delta(out - c in)``; ``c`` of shape ``(...)`` (batch axes)."""

    interfaces, outputs, kind, label, params = ("out", "in"), ("out",), "scale", "\u00d7c", (("c", 0),)

    def __init__(self, c):
        super().__init__()
        self.c = c if isinstance(c, fg.PerStep) else np.asarray(c, dtype=float)  # per_step(c) marks itself
        if self.c.ndim == 0:
            self.label = f"\u00d7{float(self.c):g}"

    def factor(self, dims: dict) -> fg.Factor:
        """``out - c in = 0``: what joints, conditionals and fallback rules around the node read."""
        eye = np.eye(dims["out"])
        c = np.asarray(self.c, dtype=float)[..., None, None]
        return fg.Factor([{"out": np.broadcast_to(eye, c.shape[:-2] + eye.shape), "in": -c * eye}])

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
        return (bool(np.all(self.c != 0.0)), bool(np.any(self.c != 0.0)))  # rule choices depend on c = 0


def _status(node, statuses):
    """A zero scale sends a point mass forward and a vague message backward; otherwise nothing changes."""
    if np.all(node.c != 0.0):
        return statuses[0]
    return "zero" if not np.any(node.c) else "singular"


def register_forward():
    @register("scale", "out", inputs={"in": "moments"}, out="moments", check=_status)
    def scale_out_moments(node, x):
        """``m = c m_in``, ``V = c^2 V_in`` (the scale of the message is unchanged)."""
        c = np.asarray(node.c, dtype=float)
        return fg.Gaussian.moments(c[..., None] * x.mean, (c * c)[..., None, None] * x.cov, x.log_scale,
                                   check=False)


def register_backward():
    @register("scale", "in", inputs={"out": "canonical"}, out="canonical", check=_status)
    def scale_in_canonical(node, y):
        """``xi = c xi_out``, ``W = c^2 W_out``: the message ``mu_out(c x)``."""
        c = np.asarray(node.c, dtype=float)
        return fg.Gaussian.canonical(c[..., None] * y.xi, (c * c)[..., None, None] * y.precision, y.log_scale,
                                     check=False)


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


def ar1_chain(y, c, q: float, r: float) -> fg.Chain:
    """The AR(1) model as a :class:`fgraph.Chain` with a per-step ``c`` (shape ``(T,)``): section ``t`` maps
    ``x[t]`` (observed as ``y[t]``) to ``x[t+1]``."""
    sec = fg.Graph("ar1 section")
    sec.equality("x", "xo", "xc", name="eq")
    sec.observe("xo", fg.per_step(np.asarray(y, dtype=float)[:, None]), [[r]], name="y")
    sec.add(Scale(fg.per_step(c)), "a", "xc", name="c")
    sec.source("w", [0.0], [[q]], name="w")
    sec.addition("x_next", "a", "w", name="plus")
    head = fg.Graph("prior")
    head.source("x", [0.0], [[1.0]], name="prior")
    return fg.Chain(sec, len(y), carry=("x", "x_next"), head=head)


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
    short = ar1(y[:3], c, q, r, custom=True)
    before = fg.schedule(short)
    fallback = [e for e in before.entries if e.node == "c0" and e.interface == "in"]
    print(f"  with only the forward rule registered, the backward message {fallback[0].node}.in is planned "
          f"with the numeric fallback [{fallback[0].rule}] (dense elimination of the declared factor)")
    m_before = fg.run(short, before).marginal("x0").mean[0]
    register_backward()
    after = [e.rule for e in fg.schedule(short).entries if e.node == "c0" and e.interface == "in"]
    m_after = fg.infer(short).marginal("x0").mean[0]
    print(f"  registered, the closed-form rule takes its place: [{after[0]}]; "
          f"|change of the marginal| {abs(m_after - m_before):.1e}")
    if after != ["scale_in_canonical"] or abs(m_after - m_before) > 1e-10:
        raise SystemExit("the closed-form backward rule was not chosen, or disagrees with the fallback")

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

    # joints and conditionals around the new node come from its declared factor
    cj, bj = pc.joint("c5"), pb.joint("c5")
    cond = pc.conditional("c5", target="in", given="out")
    d_joint = max(np.max(np.abs(cj.mean - bj.mean)), np.max(np.abs(cj.cov - bj.cov)))
    print(f"  joint of (a5, x5) around the scale node vs MatMul: max difference {d_joint:.2e}; "
          f"p(x5 | a5) = N({cond.K[0, 0]:.4f} a5 + {cond.k[0]:.2e}, {cond.cov[0, 0]:.1e})")
    if d_joint > 1e-10 or abs(cond.K[0, 0] - 1.0 / c) > 1e-10:
        raise SystemExit("the joint around the custom node disagrees with the built-in matrix node")

    # a chain whose sections each have their own c, run both ways and against its unrolled graph
    chain = ar1_chain(y, c + 0.05 * np.sin(np.arange(T)), q, r)
    unrolled = fg.infer(chain.unroll())
    ref = np.stack([unrolled.marginal(f"x[{t}]").mean for t in range(T + 1)])
    for method in ("sequential", "parallel"):
        cp = fg.run(chain, method=method)
        d = max(np.max(np.abs(cp.marginal("x").mean - ref)),
                abs(float(cp.log_evidence) - float(unrolled.log_evidence)))
        print(f"  chain with a per-step c, {method} run vs the unrolled graph: max difference {d:.2e}")
        if d > 1e-9:
            raise SystemExit(f"the {method} chain with the custom node disagrees with its unrolled graph")

    t = np.arange(T)
    fig = view.plot_trajectory(None, t, mb, vb, truth=x, observations=y, name="MatMul model",
                               title="AR(1): the custom scale node and the built-in matrix node agree")
    fig.axes[0].plot(t, mc, ls="none", marker="x", ms=4, color=view.PALETTE[2], label="scale-node model")
    fig.axes[0].legend(loc="best", fontsize=8, frameon=False)
    _common.wrote(view.save_figure(fig, args.out / "trajectory.png"))
    short = ar1(y[:2], c, q, r, custom=True)  # two steps: the rule names fit in 2,000 px
    view.render(short, fg.schedule(short), args.out / "graph.svg", show_rules=True)
    _common.wrote(args.out / "graph.svg")


if __name__ == "__main__":
    main()
