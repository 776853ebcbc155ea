"""Filter and smoother against pykalman, filterpy and dense joints.

Random seeded models of state dimension 1-8 and observation dimension 1-5, constant and time-varying, with
whole and partial missing rows. pykalman handles whole missing rows (masked arrays) and constant noise
covariances; filterpy handles time-varying Q and R but no offsets in its smoother; the dense references
of :mod:`tests.kalman.reference` handle everything. pykalman's ``loglikelihood`` and the sum of filterpy's
per-update ``log_likelihood`` are both ``log p(y)`` of the observed rows, the same quantity as our
evidence. Agreement is to ``RTOL`` relative, per time step, against the largest entry of the reference.
"""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter as FilterpyKF
from pykalman import KalmanFilter as PykalmanKF
from pykalman.standard import _filter as pk_filter
from pykalman.standard import _smooth as pk_smooth
from pykalman.standard import _smooth_pair as pk_smooth_pair

import fgraph as fg
from kalman import LGSSM, build_graph, chain_schedule, kalman_filter, kalman_smoother, sample_posterior, simulate
from tests.kalman.reference import dense_covariance, dense_filter, dense_precision, numpy_rts

RTOL = 1e-8
METHODS = ["rts", "dual"]


def assert_rel(ours, ref, rtol=RTOL, what=""):
    """Per step: ``max |ours - ref| <= rtol * max |ref|``."""
    ours, ref = np.asarray(ours), np.asarray(ref)
    assert ours.shape == ref.shape, (what, ours.shape, ref.shape)
    for t in range(ref.shape[0]):
        scale = max(np.max(np.abs(ref[t])), 1e-300)
        err = np.max(np.abs(ours[t] - ref[t]))
        assert err <= rtol * scale, f"{what} at step {t}: error {err:.3g}, scale {scale:.3g}"


def assert_ll(ours, ref, rtol=RTOL):
    assert abs(float(ours) - float(ref)) <= rtol * abs(float(ref)), (float(ours), float(ref))


def spd(rng, k, scale=1.0):
    M = rng.standard_normal((k, k))
    return scale * (M @ M.T / k + 0.5 * np.eye(k))


def random_model(rng, n, m, T, *, tv=False, tv_noise=False, offsets=True, inputs=0):
    """A well-conditioned random LGSSM.

    ``tv`` makes A, C, b, d per step, ``tv_noise`` Q and R."""

    def A1():
        Qo, _ = np.linalg.qr(rng.standard_normal((n, n)))
        return 0.9 * Qo + 0.1 * rng.standard_normal((n, n)) / np.sqrt(n)

    kw = {
        "A": np.stack([A1() for _ in range(T - 1)]) if tv else A1(),
        "C": rng.standard_normal((T, m, n)) if tv else rng.standard_normal((m, n)),
        "Q": np.stack([spd(rng, n, 0.3) for _ in range(T - 1)]) if tv_noise else spd(rng, n, 0.3),
        "R": np.stack([spd(rng, m, 0.5) for _ in range(T)]) if tv_noise else spd(rng, m, 0.5),
        "m0": rng.standard_normal(n),
        "P0": spd(rng, n),
    }
    if offsets:
        kw["b"] = 0.3 * rng.standard_normal((T - 1, n) if tv else n)
        kw["d"] = 0.3 * rng.standard_normal((T, m) if tv else m)
    if inputs:
        kw["B"] = rng.standard_normal((n, inputs))
        kw["D"] = rng.standard_normal((m, inputs))
    return LGSSM(**kw)


def data(rng, model, T, *, whole=0.0, partial=0.0, u=None):
    """Observations with some rows and entries set missing."""
    y = simulate(model, T, u=u, seed=rng).y.copy()
    rows = rng.random(T) < whole
    y[rows] = np.nan
    if partial:
        cells = rng.random(y.shape) < partial
        cells[rows] = False
        y[cells] = np.nan
    return y


# ------------------------------------------------------------------------------- pykalman
PYKALMAN_CASES = [  # n, m, time-varying, fraction of missing rows
    (1, 1, False, 0.0),
    (2, 1, True, 0.2),
    (3, 2, False, 0.3),
    (5, 3, True, 0.0),
    (8, 5, True, 0.25),
    (6, 4, False, 0.1),
]


def pykalman_of(model: LGSSM, T):
    kw = {
        "transition_matrices": model.A,
        "observation_matrices": model.C,
        "transition_covariance": model.Q,
        "observation_covariance": model.R,
        "initial_state_mean": model.m0,
        "initial_state_covariance": model.P0,
        "transition_offsets": model.b,
        "observation_offsets": model.d,
        "n_dim_state": model.n,
        "n_dim_obs": model.m,
    }
    return PykalmanKF(**kw)


@pytest.mark.parametrize("n,m,tv,whole", PYKALMAN_CASES)
def test_against_pykalman(n, m, tv, whole):
    rng = np.random.default_rng(100 + 10 * n + m)
    T = 25
    model = random_model(rng, n, m, T, tv=tv)
    y = data(rng, model, T, whole=whole)
    Z = np.ma.masked_invalid(y)
    pk = pykalman_of(model, T)
    fm, fc = pk.filter(Z)
    sm, sc = pk.smooth(Z)
    ll = pk.loglikelihood(Z)
    # pykalman's pairwise covariances, from its own internals (t and t-1)
    mp, Pp, _, mf_, Pf_ = pk_filter(
        model.A, model.C, model.Q, model.R, model.b, model.d, model.m0, model.P0, Z
    )
    _, Ps_, gains = pk_smooth(model.A, mf_, Pf_, mp, Pp)
    pair = pk_smooth_pair(Ps_, gains)[1:]

    kf = kalman_filter(model, y)
    assert_rel(kf.filtered_means, fm, what="filtered means")
    assert_rel(kf.filtered_covs, fc, what="filtered covs")
    assert_rel(kf.predicted_means, mp, what="predicted means")
    assert_rel(kf.predicted_covs, Pp, what="predicted covs")
    assert_ll(kf.log_likelihood, ll)
    for method in METHODS:
        ks = kalman_smoother(model, y, method=method)
        assert_rel(ks.smoothed_means, sm, what=f"{method} smoothed means")
        assert_rel(ks.smoothed_covs, sc, what=f"{method} smoothed covs")
        assert_rel(ks.cross_covs, pair, what=f"{method} cross covs")
        assert_ll(ks.log_likelihood, ll)
        assert_rel(ks.filter.filtered_means, fm, what="filtered means of the smoother run")


# ------------------------------------------------------------------------------- filterpy
FILTERPY_CASES = [  # n, m, time-varying (A, C, Q, R), fraction of missing rows
    (1, 1, True, 0.2),
    (2, 2, False, 0.0),
    (4, 3, True, 0.3),
    (7, 5, True, 0.1),
]


def filterpy_run(model: LGSSM, y):
    """filterpy's filter step by step, then its RTS smoother."""
    T, n, m = y.shape[0], model.n, model.m
    _, e = model.offsets(T)
    kf = FilterpyKF(dim_x=n, dim_z=m)
    kf.x = model.m0.copy()
    kf.P = model.P0.copy()
    Fs, Qs = [np.eye(n)], [np.zeros((n, n))]
    means, covs, ll = [], [], 0.0
    for t in range(T):
        if t:
            kf.predict(F=model.param("A", t - 1), Q=model.param("Q", t - 1))
            Fs.append(model.param("A", t - 1))
            Qs.append(model.param("Q", t - 1))
        if np.any(np.isnan(y[t])):
            kf.update(None)
        else:
            kf.update(y[t] - e[t], R=model.param("R", t), H=model.param("C", t))
            ll += kf.log_likelihood
        means.append(kf.x.copy())
        covs.append(kf.P.copy())
    means, covs = np.array(means), np.array(covs)
    sm, sc, _, _ = kf.rts_smoother(means, covs, Fs=Fs, Qs=Qs)
    return means, covs, sm, sc, ll


@pytest.mark.parametrize("n,m,tv,whole", FILTERPY_CASES)
def test_against_filterpy(n, m, tv, whole):
    rng = np.random.default_rng(200 + 10 * n + m)
    T = 25
    model = random_model(rng, n, m, T, tv=tv, tv_noise=tv, offsets=False)
    model = model.replace(d=0.3 * rng.standard_normal(m))  # observation offsets: subtracted for filterpy
    y = data(rng, model, T, whole=whole)
    _check_against_filterpy(model, y, METHODS)


def _check_against_filterpy(model, y, methods):
    """Our filter and smoothers (``methods``) against filterpy's densities and likelihood."""
    fm, fc, sm, sc, ll = filterpy_run(model, y)
    kf = kalman_filter(model, y)
    assert_rel(kf.filtered_means, fm, what="filtered means")
    assert_rel(kf.filtered_covs, fc, what="filtered covs")
    assert_ll(kf.log_likelihood, ll)
    for method in methods:
        ks = kalman_smoother(model, y, method=method)
        assert_rel(ks.smoothed_means, sm, what=f"{method} smoothed means")
        assert_rel(ks.smoothed_covs, sc, what=f"{method} smoothed covs")
        assert_ll(ks.log_likelihood, ll)


@pytest.mark.parametrize("whole", [0.0, 0.2])
def test_a_long_time_varying_model_smoothed_block_by_block_matches_filterpy(whole):
    """Past two blocks of sections whose matrices change the engine smooths block by block (blocks of 16
    here): the same filtered and smoothed densities and likelihood as filterpy's."""
    rng = np.random.default_rng(7)
    T = 75
    model = random_model(rng, 3, 2, T, tv=True, tv_noise=True, offsets=False)
    y = data(rng, model, T, whole=whole)
    fm, fc, sm, sc, ll = filterpy_run(model, y)
    kf = kalman_filter(model, y, block=16)
    assert kf.plan.strategy == "blocked" and kf.plan.block == 16
    assert_rel(kf.filtered_means, fm, what="filtered means")
    assert_rel(kf.filtered_covs, fc, what="filtered covs")
    assert_ll(kf.log_likelihood, ll)
    for method in METHODS:
        ks = kalman_smoother(model, y, method=method, block=16)
        assert ks.plan.strategy == ("blocked" if method == "rts" else "sequential")
        assert_rel(ks.smoothed_means, sm, what=f"{method} smoothed means")
        assert_rel(ks.smoothed_covs, sc, what=f"{method} smoothed covs")
        assert_ll(ks.log_likelihood, ll)


def test_the_result_says_how_the_chain_ran():
    """A filter or smoother on the chain path carries the plan it ran by; a strategy that cannot run
    says so, and an unknown strategy is refused by name."""
    rng = np.random.default_rng(8)
    model = random_model(rng, 2, 1, 40, tv=True, tv_noise=True, offsets=False)
    y = data(rng, model, 40)
    seq = kalman_smoother(model, y, strategy="sequential")
    assert seq.plan.strategy == "sequential" and seq.plan.requested == "sequential"
    par = kalman_smoother(model, y, strategy="parallel")
    assert par.plan.strategy == "parallel" and par.plan.fallback is None
    np.testing.assert_allclose(par.smoothed_means, seq.smoothed_means, rtol=1e-9, atol=1e-9)
    steady = kalman_filter(model, y, strategy="steady-state")
    assert steady.plan.strategy != "steady-state" and "change" in steady.plan.fallback
    with pytest.raises(fg.ScheduleError, match="method must be one of"):
        kalman_filter(model, y, strategy="fastest")
    with pytest.raises(fg.ScheduleError, match="block"):
        kalman_smoother(model, y, block=0)


# ------------------------------------------------------------------------------- dense joint posterior
DENSE_CASES = [  # n, m, time-varying, fraction of whole rows missing, fraction of entries missing, inputs
    (1, 1, False, 0.0, 0.0, 0),
    (2, 2, True, 0.1, 0.2, 0),
    (3, 5, False, 0.0, 0.3, 2),
    (5, 3, True, 0.2, 0.25, 1),
    (8, 4, True, 0.1, 0.3, 0),
]


@pytest.mark.parametrize("n,m,tv,whole,partial,p", DENSE_CASES)
def test_against_dense_posterior(n, m, tv, whole, partial, p):
    rng = np.random.default_rng(300 + 10 * n + m)
    T = 15
    model = random_model(rng, n, m, T, tv=tv, tv_noise=tv, inputs=p)
    u = rng.standard_normal((T, p)) if p else None
    y = data(rng, model, T, whole=whole, partial=partial, u=u)
    ref = dense_precision(model, y, u)
    fm, fc, pm, pc = dense_filter(model, y, u)
    kf = kalman_filter(model, y, u)
    assert_rel(kf.filtered_means, fm, what="filtered means")
    assert_rel(kf.filtered_covs, fc, what="filtered covs")
    assert_rel(kf.predicted_means, pm, what="predicted means")
    assert_rel(kf.predicted_covs, pc, what="predicted covs")
    assert_ll(kf.log_likelihood, ref.loglik)
    for method in METHODS:
        ks = kalman_smoother(model, y, u, method=method)
        assert_rel(ks.smoothed_means, ref.mean, what=f"{method} smoothed means")
        assert_rel(ks.smoothed_covs, ref.covs(), what=f"{method} smoothed covs")
        assert_rel(ks.cross_covs, ref.crosses(), what=f"{method} cross covs")
        assert_ll(ks.log_likelihood, ref.loglik)


def test_dense_references_agree():
    """The precision- and covariance-form dense references agree."""
    rng = np.random.default_rng(7)
    model = random_model(rng, 3, 2, 10, tv=True, tv_noise=True, inputs=1)
    u = rng.standard_normal((10, 1))
    y = data(rng, model, 10, whole=0.2, partial=0.2, u=u)
    a, b = dense_precision(model, y, u), dense_covariance(model, y, u)
    assert_rel(a.mean, b.mean, 1e-10)
    assert_rel(a.cov, b.cov, 1e-10)
    assert_ll(a.loglik, b.loglik, 1e-12)


def test_singular_noise_and_unobservable_state():
    """Singular Q and an unobservable state: both smoothers agree.

    Rank-one Q (a constant-velocity model) plus an unobserved, uncoupled state, against the
    covariance-form dense reference."""
    dt = 0.5
    A = np.array([[1, dt, 0], [0, 1, 0], [0, 0, 0.7]])
    G = np.array([[0.5 * dt**2], [dt], [0.0]])
    Q = G @ G.T + np.diag([0, 0, 0.2])
    model = LGSSM(A=A, C=[[1.0, 0.0, 0.0]], Q=Q, R=[[0.3]], m0=np.zeros(3), P0=np.eye(3))
    rng = np.random.default_rng(3)
    y = data(rng, model, 20, whole=0.2)
    ref = dense_covariance(model, y)
    for method in METHODS:
        ks = kalman_smoother(model, y, method=method)
        assert_rel(ks.smoothed_means, ref.mean, what=method)
        assert_rel(ks.smoothed_covs, ref.covs(), what=method)
        assert_rel(ks.cross_covs, ref.crosses(), what=method)
        assert_ll(ks.log_likelihood, ref.loglik)


def test_singular_prior_point_mass():
    """A known initial state (P0 = 0, a point mass) passes exactly."""
    model = LGSSM(
        A=[[1.0, 1.0], [0.0, 1.0]],
        C=[[1.0, 0.0]],
        Q=0.1 * np.eye(2),
        R=[[0.5]],
        m0=[1.0, -1.0],
        P0=np.zeros((2, 2)),
    )
    y = data(np.random.default_rng(4), model, 12, whole=0.2)
    ref = dense_covariance(model, y)
    for method in METHODS:
        ks = kalman_smoother(model, y, method=method)
        assert_rel(ks.smoothed_means, ref.mean, what=method)
        assert_rel(ks.smoothed_covs[1:], ref.covs()[1:], what=method)
        assert np.max(np.abs(ks.smoothed_covs[0])) <= 1e-12
        assert_ll(ks.log_likelihood, ref.loglik)


LAYOUT_CASES = [  # n, m, time-varying, whole rows missing, entries missing, inputs, batch, last step missing
    (2, 1, False, 0.0, 0.0, 0, (), False),
    (3, 2, True, 0.2, 0.2, 0, (), False),
    (3, 3, True, 0.2, 0.25, 2, (), True),
    (2, 2, False, 0.1, 0.3, 1, (3,), False),
]


@pytest.mark.parametrize("n,m,tv,whole,partial,p,batch,last", LAYOUT_CASES)
def test_unrolled_graph_and_chain_give_the_same_posterior(n, m, tv, whole, partial, p, batch, last):
    """``build_graph`` (the unrolled chain, run on the graph engine and read from its Posterior) and
    ``build_chain`` (run as a chain, read from the ChainPosterior) agree to 1e-10 on the filtered, predicted
    and smoothed densities, the cross-covariances and the log-likelihood, with missing rows and entries,
    inputs and a batch of sequences; both against the dense joint posterior."""
    rng = np.random.default_rng(20 + n + 10 * m + p)
    T = 9
    model = random_model(rng, n, m, T, tv=tv, tv_noise=tv, inputs=p)
    u = rng.standard_normal(batch + (T, p)) if p else None
    ys = np.stack([data(rng, model, T, whole=whole, partial=partial, u=None if u is None else u[k] if batch
                        else u) for k in range(int(np.prod(batch)))]).reshape(batch + (T, m))
    if last:
        ys[..., T - 1, :] = np.nan
    for method in METHODS:
        via_chain = kalman_smoother(model, ys, u, method=method)
        via_graph = kalman_smoother(model, ys, u, method=method, chain=build_graph(model, ys, u))
        for field in ("smoothed_means", "smoothed_covs", "cross_covs", "log_likelihood"):
            a, b = getattr(via_graph, field), getattr(via_chain, field)
            assert a.shape == b.shape, field
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(b))), err_msg=field)
        for field in ("filtered_means", "filtered_covs", "predicted_means", "predicted_covs"):
            a, b = getattr(via_graph.filter, field), getattr(via_chain.filter, field)
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(b))), err_msg=field)
    for k in np.ndindex(batch):
        ref = dense_precision(model, ys[k], None if u is None else u[k])
        assert_rel(via_graph.smoothed_means[k], ref.mean)
        assert_rel(via_graph.cross_covs[k], ref.crosses())
        assert_ll(via_graph.log_likelihood[k], ref.loglik)


# ------------------------------------------------------------------------------- batches
def test_batch_of_sequences_equals_one_at_a_time():
    """A batch of sequences equals one sequence at a time.

    y of shape (B, T, m) with different missing entries per sequence: one graph, batched messages."""
    rng = np.random.default_rng(12)
    T, n, m, p = 10, 3, 3, 1
    model = random_model(rng, n, m, T, tv=True, inputs=p)
    u = rng.standard_normal((4, T, p))
    ys = np.stack([data(rng, model, T, whole=0.2, partial=0.25, u=u[k]) for k in range(4)])
    ys[:, 5] = np.nan  # a step missing in every sequence
    ys[:, 6, 1] = np.nan  # the same entry missing everywhere (rows dropped, not the precision form)
    for method in METHODS:
        batch = kalman_smoother(model, ys, u, method=method)
        assert batch.smoothed_means.shape == (4, T, n) and batch.log_likelihood.shape == (4,)
        for k in range(4):
            ref = dense_precision(model, ys[k], u[k])
            assert_rel(batch.smoothed_means[k], ref.mean, what=f"sequence {k}")
            assert_rel(batch.smoothed_covs[k], ref.covs(), what=f"sequence {k}")
            assert_rel(batch.cross_covs[k], ref.crosses(), what=f"sequence {k}")
            assert_ll(batch.log_likelihood[k], ref.loglik)
    kf = kalman_filter(model, ys, u)
    for k in range(4):
        fm, fc, _, _ = dense_filter(model, ys[k], u[k])
        assert_rel(kf.filtered_means[k], fm)
        assert_rel(kf.filtered_covs[k], fc)


def test_batch_broadcasts_shared_inputs():
    rng = np.random.default_rng(13)
    model = random_model(rng, 2, 1, 6, inputs=2)
    u = rng.standard_normal((6, 2))
    ys = np.stack([data(rng, model, 6, u=u) for _ in range(3)])
    res = kalman_smoother(model, ys, u)
    for k in range(3):
        assert_rel(res.smoothed_means[k], kalman_smoother(model, ys[k], u).smoothed_means)


# ------------------------------------------------------------------------------- small cases, samples
def test_horizon_one_and_all_missing():
    model = LGSSM(A=0.5, C=1.0, Q=1.0, R=1.0, m0=[2.0], P0=3.0)
    ks = kalman_smoother(model, [[np.nan]])
    assert ks.smoothed_means.shape == (1, 1) and ks.cross_covs.shape == (0, 1, 1)
    assert_rel(ks.smoothed_means, [[2.0]])
    assert_rel(ks.smoothed_covs, [[[3.0]]])
    assert float(ks.log_likelihood) == 0.0
    ks = kalman_smoother(model, [[np.nan], [np.nan], [np.nan]], method="dual")
    assert_rel(ks.smoothed_means[:, 0], [2.0, 1.0, 0.5])
    assert_rel(ks.smoothed_covs[:, 0, 0], [3.0, 1.75, 1.4375])


def test_schedules_are_the_filter_and_two_passes():
    """The filter is forward messages; smoothers add a backward pass.

    The backward messages are in canonical or dual form."""
    model = LGSSM(A=0.5, C=1.0, Q=1.0, R=1.0, m0=[0.0], P0=1.0)
    chain = build_graph(model, np.ones((4, 1)))
    filt = chain_schedule(chain, None)
    assert all(e.direction == "forward" for e in filt.entries if e.kind != "observation")
    rts = chain_schedule(chain, "rts")
    dual = chain_schedule(chain, "dual")
    # x[3] ends the graph (nothing comes back on it) and xp[0] holds only the prior
    edges = set(chain.state[:-1]) | set(chain.predicted[1:])
    back_rts = [e for e in rts.entries if e.direction == "backward" and e.edge in edges]
    back_dual = [e for e in dual.entries if e.direction == "backward" and e.edge in edges]
    assert len(back_rts) == len(back_dual) == 6  # one backward message into each of those edges
    assert all(e.form == "canonical" for e in back_rts)
    assert all(e.form == "dual" for e in back_dual)
    with pytest.raises(fg.ScheduleError, match="unknown smoother method"):
        chain_schedule(chain, "ukf")


def test_posterior_samples_have_the_smoothed_moments():
    """Sample moments agree with the dense posterior.

    20,000 trajectories, within 5 Monte Carlo standard errors."""
    rng = np.random.default_rng(14)
    T, n = 6, 2
    model = random_model(rng, n, 1, T)
    y = data(rng, model, T, whole=0.2)
    ref = dense_precision(model, y)
    N = 20000
    s = sample_posterior(model, y, N, seed=1)
    assert s.shape == (N, T, n)
    flat = s.reshape(N, T * n)
    sd = np.sqrt(np.diag(ref.cov))
    assert np.all(np.abs(flat.mean(0) - ref.mean.ravel()) <= 5 * sd / np.sqrt(N))
    emp = np.cov(flat, rowvar=False)
    # standard error of a sample covariance entry: sqrt((S_ii S_jj + S_ij^2) / N)
    se = np.sqrt((np.outer(sd**2, sd**2) + ref.cov**2) / N)
    assert np.all(np.abs(emp - ref.cov) <= 5 * se)
    again = sample_posterior(model, y, 3, seed=1)
    np.testing.assert_array_equal(again, sample_posterior(model, y, 3, seed=1))
    with pytest.raises(fg.ParameterError, match="positive integer"):
        sample_posterior(model, y, 0)


def test_samples_with_singular_predicted_covariances_have_the_smoothed_moments():
    """Where the chain's backward sampler cannot run (a known start and rank-one process noise make the
    predicted covariances singular), the forward draws from the unrolled graph's conditionals have the
    dense posterior's moments; a single step draws from the smoothed marginal."""
    dt = 0.5
    G = np.array([[0.5 * dt**2], [dt]])
    model = LGSSM(A=[[1.0, dt], [0.0, 1.0]], C=[[1.0, 0.0]], Q=G @ G.T, R=[[0.3]], m0=[0.0, 0.2],
                  P0=np.zeros((2, 2)))
    y = np.array([[0.1], [0.3], [np.nan], [0.8], [1.0]])
    ref = dense_covariance(model, y)
    N = 20000
    s = sample_posterior(model, y, N, seed=3)
    assert s.shape == (N, 5, 2)
    flat = s.reshape(N, -1)
    sd = np.sqrt(np.diag(ref.cov))
    assert np.all(np.abs(flat.mean(0) - ref.mean.ravel()) <= 5 * sd / np.sqrt(N) + 1e-12)
    se = np.sqrt((np.outer(sd**2, sd**2) + ref.cov**2) / N)
    assert np.all(np.abs(np.cov(flat, rowvar=False) - ref.cov) <= 5 * se + 1e-12)
    one = LGSSM(A=0.5, C=1.0, Q=1.0, R=1.0, m0=[2.0], P0=3.0)
    draws = sample_posterior(one, np.ones((3, 1, 1)), N, seed=4)  # a batch of three one-step sequences
    assert draws.shape == (N, 3, 1, 1)
    # N(2, 3) observed once as 1 with unit noise: N(2 - 3/4, 3/4)
    assert np.all(np.abs(draws.mean(0) - 1.25) <= 5 * np.sqrt(0.75 / N))
    assert np.all(np.abs(draws.var(0) - 0.75) <= 5 * 0.75 * np.sqrt(2 / N))


def test_samples_of_a_batch():
    rng = np.random.default_rng(15)
    model = random_model(rng, 2, 2, 5)
    ys = np.stack([data(rng, model, 5, partial=0.3) for _ in range(2)])
    s = sample_posterior(model, ys, 4000, seed=2)
    assert s.shape == (4000, 2, 5, 2)
    for k in range(2):
        ref = dense_precision(model, ys[k])
        sd = np.sqrt(np.diag(ref.cov)).reshape(5, 2)
        assert np.all(np.abs(s[:, k].mean(0) - ref.mean) <= 5 * sd / np.sqrt(4000))


def test_numpy_loop_reference_matches_pykalman():
    """The plain numpy RTS loop of the references is right."""
    rng = np.random.default_rng(16)
    model = random_model(rng, 4, 2, 30, offsets=False)
    y = data(rng, model, 30, whole=0.1)
    ms, Ps = numpy_rts(model.A, model.C, model.Q, model.R, model.m0, model.P0, y)
    sm, sc = pykalman_of(model, 30).smooth(np.ma.masked_invalid(y))
    assert_rel(ms, sm)
    assert_rel(Ps, sc)


@pytest.mark.xfail(
    strict=True,
    reason="engine: in dual mode the planner adds every forward interface of a node as an extra "
    "dependency of its dual rule, so each measurement block also computes its branch message "
    "(and converts the dual backward message to canonical form for it), unused by the smoother",
)
def test_dual_schedule_computes_no_unused_branch_messages():
    model = LGSSM(A=1.0, C=1.0, Q=1.0, R=1.0, m0=[0.0], P0=1.0)
    chain = build_graph(model, [[1.0], [2.0], [0.5]])
    dual = chain_schedule(chain, "dual")
    assert not [e for e in dual.entries if e.interface == "branch"], str(dual)


def _noise_free_sensor_model(r):
    """Three states, two sensors with noise ``diag(r)``: a zero entry is a sensor without noise."""
    rng = np.random.default_rng(0)
    A = 0.9 * np.linalg.qr(rng.standard_normal((3, 3)))[0]
    return LGSSM(A=A, C=rng.standard_normal((2, 3)), Q=0.1 * np.eye(3), R=np.diag(r), m0=np.zeros(3), P0=np.eye(3))


@pytest.mark.parametrize("r", [(0.0, 0.0), (0.0, 0.3)])
@pytest.mark.parametrize("missing", [False, True])
def test_noise_free_sensors_match_the_dense_reference(r, missing):
    """R = 0 and rank-deficient R, with and without missing entries: the states the sensors fix exactly
    have no canonical backward message, the dual one runs instead (the plan says so), and marginals,
    cross-covariances and log p(y) equal the covariance-form dense reference, on the chain and the graph."""
    model = _noise_free_sensor_model(r)
    y = simulate(model, 25, seed=1).y.copy()
    if missing:
        y[3, 0] = y[12, 1] = np.nan
        y[7] = np.nan
    ref = dense_covariance(model, y)
    for ks in (kalman_smoother(model, y), kalman_smoother(model, y, chain=build_graph(model, y))):
        assert_rel(ks.smoothed_means, ref.mean)
        assert_rel(ks.smoothed_covs, ref.covs())
        assert_rel(ks.cross_covs, ref.crosses())
        assert_ll(ks.log_likelihood, ref.loglik)
    chain_run = kalman_smoother(model, y)
    assert "dual" in chain_run.plan.fallback


def test_draws_of_a_noise_free_sensor_model_keep_its_exact_readings():
    """Sensor 0 without noise: every drawn trajectory reads exactly y[t, 0] on it, and the draws' mean is
    the dense posterior mean to within their sampling error."""
    model = _noise_free_sensor_model((0.0, 0.3))
    y = simulate(model, 15, seed=2).y
    x = sample_posterior(model, y, 3000, seed=0)
    np.testing.assert_allclose(x @ model.C[0], np.broadcast_to(y[:, 0], x.shape[:2]), atol=1e-9)
    ref = dense_covariance(model, y)
    sd = np.sqrt(np.einsum("tii->ti", ref.covs()))
    assert np.all(np.abs(x.mean(0) - ref.mean) <= 5 * sd / np.sqrt(3000) + 1e-12)
