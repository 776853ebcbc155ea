"""Performance of the engine against its peers, measured side by side in one run.

Every figure is a ratio against a peer timed in the same process on the same data (absolute times on a
shared two-core machine are noise; ratios hold). Sections:

``kalman``
    Smoothing a random model with n = 4, m = 2 at T = 10,000: ours (:func:`kalman.kalman_smoother`, build,
    schedule and run included) against filterpy, pykalman, a plain numpy RTS loop, dynamax's compiled
    sequential and parallel smoothers (JAX, float64, compilation timed separately and excluded) and
    ``scipy.linalg.solveh_banded`` on the block-tridiagonal system of the smoothed means (the floor: every
    number read and written once). Then the first call at T = 100 (build, schedule, run in a fresh
    interpreter, imports excluded) for ours and dynamax (trace, compile, run).
``batch``
    1,000 sequences (n = 4, T = 1,000) through one model in one call against calling once per sequence.
``lqr``
    LQR built as a graph for (n, m, T) = (2, 1, 60) and (20, 5, 60), like for like: the controller
    (:func:`i2c.lqr.solve_lqr` with ``trajectory=None``: the chain, its backward messages, the gains and
    value functions) against a plain numpy Riccati loop that keeps its gains and value functions (the
    ``lqr_n*_ours_over_numpy`` keys), and the default solve (also the closed-loop trajectory from ``x0`` and
    its cost) against the loop plus a rollout (``lqr_n*_with_trajectory_ours_over_numpy``); a batch of 1,000
    problems in one call against a loop over them.
``i2c``
    Seconds per EM iteration of nonlinear I2C on the cartpole (horizon 1,000, the paper's settings), and the
    predicted cost after the same iterations with the sequential schedule.
``chain``
    Building and scheduling a 100,000-section Kalman chain, and the peak memory of smoothing it
    (``tracemalloc``: numpy's buffers) against the size of the returned means and covariances; the keys
    for a time-invariant model, ``chain100k_tv_*`` beside them for one with a transition per section.

Usage::

    python benchmarks/performance.py [--quick] [--only kalman,batch,lqr,i2c,chain]

``--quick`` is a smoke run (fewer repetitions and smaller batches, the loops timed over fewer items and
scaled). Prints a table per section and, as the LAST line, one JSON object with the keys
``kalman_T10000_ours_ms``, ``kalman_T10000_filterpy_ms``, ``kalman_T10000_dynamax_ms`` (null when dynamax is
not installed: ``pip install -e '.[bench]'``), ``kalman_T100_first_call_ms``, ``kalman_batch1000_speedup``,
``lqr_n2_ours_over_numpy``, ``lqr_batch1000_speedup``, ``i2c_cartpole_s_per_iteration``,
``chain100k_build_s`` and ``chain100k_peak_over_output``, and more figures beside them. BLAS runs
single-threaded (small matrices: threads only add overhead on a shared machine).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")  # never probe for accelerators (it waits on the network)

import argparse  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.linalg as sla  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.append(str(HERE))  # after the root: benchmarks/kalman.py must not shadow the kalman package

import fgraph as fg  # noqa: E402
from kalman import kalman_smoother, simulate  # noqa: E402
from fgraph.chain import clear_cache, schedule_chain  # noqa: E402
from kalman.graph import build_chain  # noqa: E402
from _peers import numpy_rts, random_model, run_filterpy, run_pykalman  # noqa: E402

SECTIONS = ("kalman", "batch", "lqr", "i2c", "chain")


# --------------------------------------------------------------------------- helpers
def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def median_s(fn, reps: int):
    """Median wall time of ``reps`` calls (seconds) and the last result."""
    (t,), (out,) = paired_median_s([fn], reps)
    return t, out


def paired_median_s(fns, reps: int):
    """Median wall times (seconds) of the callables ``fns`` run in turn ``reps`` times, and their last results:
    each repetition times all of them in the same few milliseconds, so that a change in the machine's load
    affects every figure alike and the ratios hold."""
    times, outs = [[] for _ in fns], [None] * len(fns)
    for _ in range(reps):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            outs[i] = fn()
            times[i].append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in times], outs


def table(title: str, header: tuple, rows: list) -> None:
    print(f"\n{title}")
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    print("  ".join(str(h).rjust(w) for h, w in zip(header, widths)))
    print("  ".join("-" * w for w in widths))
    for r in rows:
        print("  ".join(str(c).rjust(w) for c, w in zip(r, widths)))


def batch_speedup(title: str, unit: str, single, batched, B: int, loop_n: int, reps: int):
    """Time ``single(i)`` for the first ``loop_n`` of ``B`` problems (scaled to ``B``) against one call of
    ``batched()``, in turn ``reps`` times (medians), print the table; returns ``(seconds per single call,
    batched seconds, batched result, speedup)``."""
    (t_loop, t_batch), (_, res) = paired_median_s([lambda: [single(i) for i in range(loop_n)], batched], reps)
    per = t_loop / loop_n
    speedup = per * B / t_batch
    table(title, ("how", "s", f"per {unit} ms", "speedup"),
          [(f"one call per {unit}", f"{per * B:.2f} (from {loop_n})", f"{1e3 * per:.2f}", "1.0"),
           ("one batched call", f"{t_batch:.3f}", f"{1e3 * t_batch / B:.3f}", f"{speedup:.1f}")])
    return per, t_batch, res, speedup


def fmt_ms(s) -> str:
    return "skipped" if s is None else f"{1e3 * s:.2f}"


def banded_means(model, y):
    """Smoothed means alone from the block-tridiagonal normal equations (``solveh_banded``): the floor."""
    T, n = y.shape[0], model.n
    A, C = model.A, model.C
    Qi = np.linalg.solve(model.Q, np.eye(n))
    Ri = np.linalg.solve(model.R, np.eye(model.m))
    P0i = np.linalg.solve(model.P0, np.eye(n))
    CtRi = C.T @ Ri
    D = np.broadcast_to(CtRi @ C + Qi + A.T @ Qi @ A, (T, n, n)).copy()
    D[0] += P0i - Qi
    D[-1] -= A.T @ Qi @ A
    off = -Qi @ A  # block (t+1, t)
    rhs = y @ CtRi.T
    rhs[0] += P0i @ model.m0
    N = T * n
    ab = np.zeros((2 * n, N))  # upper form: ab[u + i - j, j] = M[i, j], u = 2n - 1
    u = 2 * n - 1
    for t in range(T):
        for i in range(n):
            for j in range(i, n):
                ab[u + i - j, t * n + j] = D[t, i, j]
    if T > 1:
        for i in range(n):  # M[t n + i, (t+1) n + j] = off[j, i] (the transpose of the lower block)
            for j in range(n):
                d = n + j - i
                ab[u - d, n + j::n][: T - 1] = off[j, i]
    return sla.solveh_banded(ab, rhs.reshape(-1), lower=False).reshape(T, n)


DYNAMAX = """
import sys, time, json
sys.path[:0] = [{root!r}]
sys.path.append({here!r})
import numpy as np
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
from dynamax.linear_gaussian_ssm import inference as seq, parallel_inference as par
from _peers import random_model
from kalman import simulate
model = random_model(4, 2, seed={seed})
y = jnp.array(simulate(model, {T}, seed=1).y)
p = seq.make_lgssm_params(jnp.array(model.m0), jnp.array(model.P0), jnp.array(model.A), jnp.array(model.Q),
                          jnp.array(model.C), jnp.array(model.R))
f = jax.jit(seq.lgssm_smoother if {which!r} == "sequential" else par.lgssm_smoother)
t0 = time.perf_counter()
f(p, y).smoothed_means.block_until_ready()
first = time.perf_counter() - t0
times = []
for _ in range({reps}):
    t0 = time.perf_counter()
    r = f(p, y)
    r.smoothed_means.block_until_ready()
    times.append(time.perf_counter() - t0)
np.save({out!r}, np.asarray(r.smoothed_means))
print(json.dumps({{"compile_and_first_s": first, "run_s": float(np.median(times))}}))
"""


def dynamax_available() -> bool:
    try:
        import dynamax  # noqa: F401
        import jax  # noqa: F401
    except ImportError:
        return False
    return True


def dynamax_smoother(which: str, T: int, seed: int, reps: int, timeout: float):
    """dynamax's compiled smoother (float64) in a fresh interpreter: ``{compile_and_first_s, run_s, means}``,
    ``{"timeout": s}`` when compiling takes longer than ``timeout``, or None when dynamax is absent."""
    if not dynamax_available():
        return None
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "means.npy")
        code = DYNAMAX.format(root=str(ROOT), here=str(HERE), seed=seed, T=T, which=which, reps=reps, out=out)
        try:
            proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout,
                                  env=dict(os.environ))
        except subprocess.TimeoutExpired:
            return {"timeout": timeout}
        if proc.returncode != 0:
            log(f"dynamax {which} failed: {proc.stderr[-800:]}")
            return None
        res = json.loads(proc.stdout.strip().splitlines()[-1])
        res["means"] = np.load(out)
        return res


FIRST_CALL = """
import os, sys, time, json
sys.path[:0] = [{root!r}]
sys.path.append({here!r})
import numpy as np
from _peers import random_model
from kalman import simulate
model = random_model(4, 2, seed=4100)
y = simulate(model, 100, seed=1).y
if {which!r} == "ours":
    from kalman import kalman_smoother
    t0 = time.perf_counter(); kalman_smoother(model, y); t = time.perf_counter() - t0
else:
    import jax, jax.numpy as jnp
    jax.config.update("jax_enable_x64", True)
    from dynamax.linear_gaussian_ssm.inference import lgssm_smoother, make_lgssm_params
    t0 = time.perf_counter()
    p = make_lgssm_params(jnp.array(model.m0), jnp.array(model.P0), jnp.array(model.A), jnp.array(model.Q),
                          jnp.array(model.C), jnp.array(model.R))
    jax.jit(lgssm_smoother)(p, jnp.array(y)).smoothed_means.block_until_ready()
    t = time.perf_counter() - t0
print(json.dumps(t))
"""


def first_call_s(which: str):
    """Seconds of the first smoothing call at T = 100 in a fresh interpreter (imports excluded)."""
    code = FIRST_CALL.format(root=str(ROOT), here=str(HERE), which=which)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                          env=dict(os.environ))
    if proc.returncode != 0:
        log(f"first call ({which}) failed: {proc.stderr[-500:]}")
        return None
    return float(json.loads(proc.stdout.strip().splitlines()[-1]))


# --------------------------------------------------------------------------- sections
def section_kalman(quick: bool) -> dict:
    log("[kalman] T = 10,000: ours, filterpy, pykalman, numpy loop, banded solve, dynamax ...")
    model = random_model(4, 2, seed=10004)
    y = simulate(model, 10000, seed=1).y
    reps = 3 if quick else 7
    kalman_smoother(model, y)  # schedules are cached per structure: the first call is measured below
    ours, res = median_s(lambda: kalman_smoother(model, y), reps)
    fp, fp_m = median_s(lambda: run_filterpy(model, y), max(1, reps // 2))
    pk, pk_m = median_s(lambda: run_pykalman(model, y), 1)
    nl, (nl_m, _) = median_s(lambda: numpy_rts(model.A, model.C, model.Q, model.R, model.m0, model.P0, y),
                             max(1, reps // 2))
    bd, bd_m = median_s(lambda: banded_means(model, y), reps)
    dyn = None
    if dynamax_available():
        log("[kalman] dynamax: compiling and running in a fresh interpreter ...")
        dyn = {"sequential": dynamax_smoother("sequential", 10000, 10004, reps, 600),
               "parallel": dynamax_smoother("parallel", 10000, 10004, reps, 180)}
    ref = res.smoothed_means
    rows = [("ours", fmt_ms(ours), "1.00", "-", "-"),
            ("filterpy", fmt_ms(fp), f"{fp / ours:.2f}", "-", f"{np.max(np.abs(fp_m - ref)):.1e}"),
            ("pykalman", fmt_ms(pk), f"{pk / ours:.2f}", "-", f"{np.max(np.abs(pk_m - ref)):.1e}"),
            ("numpy RTS loop", fmt_ms(nl), f"{nl / ours:.2f}", "-", f"{np.max(np.abs(nl_m - ref)):.1e}"),
            ("solveh_banded (means only)", fmt_ms(bd), f"{bd / ours:.2f}", "-",
             f"{np.max(np.abs(bd_m - ref)):.1e}")]
    out = {"kalman_T10000_ours_ms": 1e3 * ours, "kalman_T10000_filterpy_ms": 1e3 * fp,
           "kalman_T10000_pykalman_ms": 1e3 * pk, "kalman_T10000_numpy_loop_ms": 1e3 * nl,
           "kalman_T10000_banded_ms": 1e3 * bd, "kalman_T10000_dynamax_ms": None,
           "kalman_T10000_dynamax_parallel_ms": None, "kalman_T10000_filterpy_over_ours": fp / ours,
           "kalman_T10000_max_abs_diff_pykalman": float(np.max(np.abs(pk_m - ref)))}
    if dyn is None:
        rows.append(("dynamax (not installed: pip install -e '.[bench]')", "skipped", "-", "-", "-"))
    else:
        for name, d in dyn.items():
            if d is None:
                rows.append((f"dynamax {name}", "failed", "-", "-", "-"))
            elif "timeout" in d:
                rows.append((f"dynamax {name}", "-", "-", f"> {d['timeout']:.0f} s", "compile timed out"))
            else:
                rows.append((f"dynamax {name} (compiled)", fmt_ms(d["run_s"]), f"{d['run_s'] / ours:.2f}",
                             f"{d['compile_and_first_s']:.2f} s", f"{np.max(np.abs(d['means'] - ref)):.1e}"))
                tag = "" if name == "sequential" else "_parallel"
                out[f"kalman_T10000_dynamax{tag}_ms"] = 1e3 * d["run_s"]
                out[f"kalman_T10000_dynamax{tag}_over_ours"] = d["run_s"] / ours
                out[f"kalman_T10000_dynamax{tag}_compile_s"] = d["compile_and_first_s"]
    table(f"Kalman smoothing, n = 4, m = 2, T = 10,000 (median of {reps}; ratio = peer / ours, > 1: we are "
          "faster)", ("smoother", "ms", "peer/ours", "compile+first", "max|diff means|"), rows)

    log("[kalman] first call at T = 100 in a fresh interpreter: ours, dynamax ...")
    ours1 = first_call_s("ours")
    dyn1 = first_call_s("dynamax") if dynamax_available() else None
    table("First call at T = 100 (fresh interpreter, imports excluded; ours: build + schedule + run; dynamax: "
          "trace + compile + run)", ("smoother", "ms"), [("ours", fmt_ms(ours1)), ("dynamax", fmt_ms(dyn1))])
    out["kalman_T100_first_call_ms"] = None if ours1 is None else 1e3 * ours1
    out["kalman_T100_dynamax_first_call_ms"] = None if dyn1 is None else 1e3 * dyn1
    return out


def section_batch(quick: bool) -> dict:
    B = 200 if quick else 1000
    loop_n = 10 if quick else 40
    log(f"[batch] {B} sequences of T = 1,000 in one call, against {loop_n} single calls (scaled) ...")
    model = random_model(4, 2, seed=4001)
    Y = np.stack([simulate(model, 1000, seed=s).y for s in range(B)])
    kalman_smoother(model, Y[0])
    kalman_smoother(model, Y)  # the first batched call also warms the allocator for arrays of this size
    per_seq, t_batch, res, speedup = batch_speedup(
        f"A batch of {B} sequences (n = 4, m = 2, T = 1,000) through one model", "sequence",
        lambda i: kalman_smoother(model, Y[i]), lambda: kalman_smoother(model, Y), B, loop_n, 1 if quick else 3)
    one = kalman_smoother(model, Y[B - 1])
    diff = float(np.max(np.abs(one.smoothed_means - res.smoothed_means[B - 1])))
    print(f"max |batched - single| on the last sequence: {diff:.1e}")
    return {"kalman_batch1000_speedup": speedup, "kalman_batch_size": B, "kalman_batch_s": t_batch,
            "kalman_single_call_ms": 1e3 * per_seq, "kalman_batch_max_abs_diff": diff}


def numpy_riccati(p):
    """A plain numpy finite-horizon Riccati loop (the peer): gains ``K, k`` and value functions ``P, p``
    (``x' P_t x + 2 p_t' x``), what :func:`i2c.lqr.solve_lqr` returns with ``trajectory=None``."""
    T = p.horizon
    K, k = np.empty((T, p.m, p.n)), np.empty((T, p.m))
    Ps, ps = np.empty((T + 1, p.n, p.n)), np.empty((T + 1, p.n))
    P, pv = p.Qf.copy(), -p.Qf @ p.x_goal[T]
    Ps[T], ps[T] = P, pv
    for t in range(T - 1, -1, -1):
        A, B, a, R = p.A[t], p.B[t], p.a[t], p.R[t]
        BtP = B.T @ P
        S = R + BtP @ B
        G = np.linalg.solve(S, np.column_stack([BtP @ A, BtP @ a + B.T @ pv - R @ p.u_goal[t]]))
        K[t], k[t] = -G[:, :-1], -G[:, -1]
        PB = P @ B
        P, pv = (p.Q[t] + A.T @ (P @ A + PB @ K[t]), A.T @ (P @ a + pv + PB @ k[t]) - p.Q[t] @ p.x_goal[t])
        P = 0.5 * (P + P.T)
        Ps[t], ps[t] = P, pv
    return K, k, Ps, ps


def numpy_lqr_solution(p):
    """:func:`numpy_riccati`, then the closed-loop trajectory from ``x0`` and its cost (a plain loop): what
    :func:`i2c.lqr.solve_lqr` returns by default."""
    K, k, P, pv = numpy_riccati(p)
    xs, us = [np.asarray(p.x0, float)], []
    for t in range(p.horizon):
        us.append(K[t] @ xs[-1] + k[t])
        xs.append(p.A[t] @ xs[-1] + p.B[t] @ us[-1] + p.a[t])
    xs, us = np.array(xs), np.array(us)
    dx, du = xs - p.x_goal, us - p.u_goal
    cost = (np.einsum("ti,tij,tj->", dx[:-1], p.Q, dx[:-1]) + dx[-1] @ p.Qf @ dx[-1]
            + np.einsum("ti,tij,tj->", du, p.R, du))
    return K, k, P, pv, xs, us, float(cost)


def _rel_diff(ours, ref) -> float:
    """``max |ours - ref| / max |ref|``."""
    return float(np.max(np.abs(ours - ref)) / np.max(np.abs(ref)))


def lqr_problem(n, m, T, seed):
    from i2c.lqr import LQRProblem

    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 0.98 / max(np.abs(np.linalg.eigvals(A)))
    M = rng.standard_normal((n, n))
    return LQRProblem(A=A, B=rng.standard_normal((n, m)), Q=M @ M.T / n + 0.1 * np.eye(n), R=np.eye(m),
                      x0=rng.standard_normal(n), horizon=T, a=0.1 * rng.standard_normal(n),
                      x_goal=rng.standard_normal(n))


def section_lqr(quick: bool) -> dict:
    from i2c.lqr import solve_lqr

    log("[lqr] n = 2 and n = 20 at T = 60: ours against a numpy Riccati loop; a batch of problems ...")
    reps = 5 if quick else 101  # a few ms each: many pairs, so that the medians are steady on a loaded machine
    rows, out = [], {}
    full = []
    for n, m in ((2, 1), (20, 5)):
        p = lqr_problem(n, m, 60, seed=n)
        solve_lqr(p)
        # like for like: the controller (gains and value functions) against the Riccati loop, and the
        # default solve (also the closed-loop trajectory from x0 and its cost) against the loop that adds them
        (t_ours, t_np), (sol, (K, k, P, _)) = paired_median_s(
            [lambda p=p: solve_lqr(p, trajectory=None), lambda p=p: numpy_riccati(p)], reps)
        err = max(_rel_diff(sol.K, K), _rel_diff(sol.P, P))
        rows.append((f"n={n}, m={m}, T=60", fmt_ms(t_ours), fmt_ms(t_np), f"{t_ours / t_np:.2f}", f"{err:.1e}",
                     sol.posterior.method))
        (f_ours, f_np), (fsol, ref) = paired_median_s(
            [lambda p=p: solve_lqr(p), lambda p=p: numpy_lqr_solution(p)], reps)
        ferr = _rel_diff(fsol.xs, ref[4])
        full.append((f"n={n}, m={m}, T=60", fmt_ms(f_ours), fmt_ms(f_np), f"{f_ours / f_np:.2f}", f"{ferr:.1e}"))
        out[f"lqr_n{n}_ours_ms"] = 1e3 * t_ours
        out[f"lqr_n{n}_numpy_ms"] = 1e3 * t_np
        out[f"lqr_n{n}_ours_over_numpy"] = t_ours / t_np
        out[f"lqr_n{n}_with_trajectory_ours_over_numpy"] = f_ours / f_np
    table(f"LQR built as a graph against a numpy Riccati loop (median of {reps} pairs; ours: build the chain, "
          "run its backward messages, read the gains and value functions)",
          ("problem", "ours ms", "numpy loop ms", "ours/numpy", "max rel |dK|, |dP|", "schedule"), rows)
    table("... and with the closed-loop trajectory from x0 and its cost (solve_lqr's default; the numpy loop "
          "adds a rollout loop)", ("problem", "ours ms", "numpy ms", "ours/numpy", "max rel |dxs|"), full)
    B = 200 if quick else 1000
    loop_n = 20 if quick else 50
    probs = [lqr_problem(2, 1, 60, seed=100 + i) for i in range(B)]
    solve_lqr(probs[:2])
    _, _, sol, speedup = batch_speedup(
        f"A batch of {B} LQR problems (n = 2, m = 1, T = 60, each its own dynamics, costs and start)", "problem",
        lambda i: solve_lqr(probs[i]), lambda: solve_lqr(probs), B, loop_n, 1 if quick else 5)
    one = solve_lqr(probs[-1])
    diff = float(np.max(np.abs(one.K - sol.K[-1])))
    print(f"max |batched K - single K| on the last problem: {diff:.1e}")
    out.update(lqr_batch1000_speedup=speedup, lqr_batch_size=B, lqr_batch_max_abs_diff=diff)
    return out


def section_i2c(quick: bool) -> dict:
    from i2c import envs
    from i2c.nonlinear import i2c_solve

    its = 5 if quick else 20
    log(f"[i2c] cartpole, horizon 1,000: {its} EM iterations, parallel and sequential schedules ...")
    env = envs.make("cartpole")
    runs = {}
    for method in ("auto", "sequential"):
        t0 = time.perf_counter()
        res = i2c_solve(env, iterations=its, init_noise=1e-2, seed=0, progress=False, patience=10**9,
                        method=method)
        runs[method] = (res, time.perf_counter() - t0)
    (a, _), (b, _) = runs["auto"], runs["sequential"]
    rel = float(abs(a.final_cost - b.final_cost) / abs(b.final_cost))
    table(f"I2C on the cartpole (horizon {env.horizon}, {its} EM iterations; the authors' code: 7.1 s per "
          "iteration)", ("schedule", "s/iteration", "predicted cost", "speedup over authors"),
          [("time-parallel (auto)", f"{a.seconds_per_iteration:.4f}", f"{a.final_cost:.6g}",
            f"{7.1 / a.seconds_per_iteration:.0f}"),
           ("sequential", f"{b.seconds_per_iteration:.4f}", f"{b.final_cost:.6g}",
            f"{7.1 / b.seconds_per_iteration:.0f}")])
    print(f"relative difference of the predicted costs: {rel:.1e}")
    return {"i2c_cartpole_s_per_iteration": a.seconds_per_iteration,
            "i2c_cartpole_sequential_s_per_iteration": b.seconds_per_iteration,
            "i2c_cartpole_cost_rel_diff_sequential": rel, "i2c_cartpole_iterations": its}


def _chain_model(time_varying: bool, T: int):
    model = random_model(4, 2, seed=100000)
    if time_varying:
        from kalman import LGSSM

        rng = np.random.default_rng(5)
        A = model.A[None] + 0.01 * rng.standard_normal((T - 1, 4, 4))
        model = LGSSM(A=A, C=model.C, Q=model.Q, R=model.R, m0=model.m0, P0=model.P0)
    return model


def section_chain(quick: bool) -> dict:
    T = 100_001
    log("[chain] 100,000 sections: build + schedule; peak memory of smoothing ...")
    rows, out = [], {}
    for label, tv in (("time-invariant", False), ("time-varying A_t", True)):
        model = _chain_model(tv, T)
        y = simulate(model, T, seed=2).y
        clear_cache()  # schedule from scratch: the build is timed as a first use would pay it
        t0 = time.perf_counter()
        kc = build_chain(model, y)
        sched = schedule_chain(kc.chain)
        t_build = time.perf_counter() - t0
        t0 = time.perf_counter()
        post = fg.run(kc.chain, sched)
        marg = post.marginal("x")
        t_run = time.perf_counter() - t0
        del post, marg
        gc.collect()
        tracemalloc.start()
        post = fg.run(kc.chain, sched)
        marg = post.marginal("x")
        mean, cov = np.asarray(marg.mean), np.asarray(marg.cov)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        size = mean.nbytes + cov.nbytes
        ratio = peak / size
        rows.append((label, f"{t_build:.3f}", f"{t_run:.2f}", f"{size / 2**20:.1f}", f"{peak / 2**20:.1f}",
                     f"{ratio:.2f}", len(sched)))
        key = "chain100k" if not tv else "chain100k_tv"
        out[f"{key}_build_s"] = t_build
        out[f"{key}_smooth_s"] = t_run
        out[f"{key}_peak_over_output"] = ratio
        del post, marg, mean, cov
        gc.collect()
    table("A Kalman chain of 100,000 sections (n = 4, m = 2): build + schedule, smoothing, peak memory "
          "(tracemalloc) against the returned means and covariances",
          ("model", "build+schedule s", "smooth s", "output MiB", "peak MiB", "peak/output", "plan entries"),
          rows)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a smaller smoke run")
    ap.add_argument("--only", default=",".join(SECTIONS), help=f"comma-separated sections of {SECTIONS}")
    args = ap.parse_args(argv)
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    bad = [s for s in only if s not in SECTIONS]
    if bad:
        ap.error(f"unknown sections {bad}; choose from {SECTIONS}")
    runners = {"kalman": section_kalman, "batch": section_batch, "lqr": section_lqr, "i2c": section_i2c,
               "chain": section_chain}
    keys = ("kalman_T10000_ours_ms", "kalman_T10000_filterpy_ms", "kalman_T10000_dynamax_ms",
            "kalman_T100_first_call_ms", "kalman_batch1000_speedup", "lqr_n2_ours_over_numpy",
            "lqr_batch1000_speedup", "i2c_cartpole_s_per_iteration", "chain100k_build_s",
            "chain100k_peak_over_output")
    result = dict.fromkeys(keys)
    result["quick"] = args.quick
    print(f"fgraph performance ({'quick' if args.quick else 'full'} run; numpy {np.__version__}, "
          f"{os.cpu_count()} cores, BLAS threads {os.environ.get('OPENBLAS_NUM_THREADS')})")
    for name in only:
        t0 = time.perf_counter()
        result.update(runners[name](args.quick))
        log(f"[{name}] done in {time.perf_counter() - t0:.1f} s")
    print(json.dumps({k: (float(f"{v:.6g}") if isinstance(v, float) else v) for k, v in result.items()}))
    return result


if __name__ == "__main__":
    main()
