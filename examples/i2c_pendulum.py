"""I2C on the pendulum swing-up: control as inference over the inputs, EM over the cost scale alpha.

The pendulum starts hanging down and must be swung upright within the horizon. Nonlinear I2C
(:func:`i2c.nonlinear.i2c_solve`, Algorithm 1 of Watson et al. 2019) alternates an E-step (Gaussian message
passing on the chain of linearised sections: the forward messages are the filter over states and inputs
given the quadratic cost as pseudo-observations, forward times backward the smoother) with an M-step on the
cost scale ``alpha`` and the input priors; every iteration re-linearises the dynamics around the latest
filtered means. The result is a time-varying linear-Gaussian controller ``u = K_t x + k_t`` read off the
posterior's conditionals ``p(u_t | x_t)``.

The controller is evaluated on the seeded, noisy simulator with Monte-Carlo rollouts, next to the planned
(posterior) trajectory.

Figures written to ``--out``:

* ``em.png``: the predicted cost and the cost scale ``alpha`` over EM iterations;
* ``rollouts.png``: the planned angle and input with their 2-sigma bands, and the noisy closed-loop rollouts;
* ``gains.png``: the feedback gains ``K_t`` and feedforward ``k_t``;
* ``swingup.png``: the planned swing-up drawn as pendulum sketches.
"""

from __future__ import annotations

import _common
import numpy as np

from fgraph.view import PALETTE, plot_gains, save_figure
from i2c import envs
from i2c.nonlinear import i2c_solve


def upright_error(theta):
    """Angle from upright, in ``[-pi, pi)`` (the pendulum hangs at ``pi``; ``0`` and ``2 pi`` are upright)."""
    return np.mod(np.asarray(theta) + np.pi, 2 * np.pi) - np.pi


def main(argv=None) -> None:
    args = _common.setup("i2c_pendulum", __doc__, argv, extra=lambda p: (
        p.add_argument("--iterations", type=int, default=100, help="EM iterations (default 100)"),
        p.add_argument("--trials", type=int, default=20, help="noisy rollouts (default 20)")))
    env = envs.make("pendulum")
    res = i2c_solve(env, iterations=args.iterations, init_noise=1e-2, seed=0, progress=True, patience=10**9)
    ro = env.rollout(res.K, res.k, trials=args.trials, seed=1)
    theta_end = upright_error(ro.xs[:, -1, 0])
    plan_end = float(upright_error(res.x_mean[-1, 0]))
    print(f"  predicted cost {res.final_cost:.1f}; noisy rollouts {ro.costs.mean():.1f} +- {ro.costs.std():.1f} "
          f"(ratio {ro.costs.mean() / res.final_cost:.3f})")
    print(f"  final angle from upright: planned {plan_end:+.3f} rad, "
          f"rollouts max |.| {np.abs(theta_end).max():.3f} rad")

    import matplotlib.pyplot as plt

    it = np.arange(1, len(res.predicted_cost) + 1)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9.0, 3.4))
    a1.semilogy(it, res.predicted_cost, color=PALETTE[0])
    a1.set(xlabel="EM iteration", ylabel="predicted cost", title="cost of the planned trajectory")
    a2.semilogy(np.arange(len(res.alpha)), res.alpha, color=PALETTE[1])
    a2.set(xlabel="EM iteration", ylabel="alpha", title="cost scale alpha (M-step)")
    _common.wrote(save_figure(fig, args.out / "em.png"))

    t = np.arange(env.horizon + 1)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8.0, 5.4), sharex=True)
    for x in ro.xs:
        a1.plot(t, x[:, 0], color="0.6", lw=0.6)
    sd = np.sqrt(res.x_cov[:, 0, 0])
    a1.fill_between(t, res.x_mean[:, 0] - 2 * sd, res.x_mean[:, 0] + 2 * sd, color=PALETTE[0], alpha=0.25)
    a1.plot(t, res.x_mean[:, 0], color=PALETTE[0], label="planned (posterior mean, 2-sigma)")
    a1.plot([], [], color="0.6", lw=0.6, label=f"{args.trials} noisy closed-loop rollouts")
    a1.set(ylabel="theta (rad; pi hangs, 2 pi upright)", title="pendulum swing-up by I2C")
    a1.legend(fontsize=8)
    tu = t[:-1]
    for u in ro.us:
        a2.plot(tu, u[:, 0], color="0.6", lw=0.6)
    su = np.sqrt(res.u_cov[:, 0, 0])
    a2.fill_between(tu, res.u_mean[:, 0] - 2 * su, res.u_mean[:, 0] + 2 * su, color=PALETTE[1], alpha=0.25)
    a2.plot(tu, res.u_mean[:, 0], color=PALETTE[1], label="planned input")
    a2.set(xlabel="time step", ylabel="u")
    a2.legend(fontsize=8)
    _common.wrote(save_figure(fig, args.out / "rollouts.png"))

    plot_gains(res.K, res.k, title="I2C controller u = K x + k (x, u and k in absolute coordinates)",
               labels=["theta", "theta dot"], path=args.out / "gains.png")
    _common.wrote(args.out / "gains.png")
    env.render(res.x_mean, res.u_mean, path=args.out / "swingup.png", title="planned swing-up")
    _common.wrote(args.out / "swingup.png")
    if not np.isfinite(res.final_cost) or abs(plan_end) > 0.2:
        raise SystemExit("I2C did not swing the pendulum up")


if __name__ == "__main__":
    main()
