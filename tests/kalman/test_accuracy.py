"""Claims: in numerically hard regimes the default filter and smoother keep their accuracy against a
50-digit reference (:mod:`tests.precise`), and where the time-parallel scan cannot keep it the result's
plan says so; in ordinary regimes the scan runs."""

from __future__ import annotations

import numpy as np
import pytest

from kalman import LGSSM, kalman_filter, kalman_smoother, simulate
from tests.precise import kalman as precise_kalman


def hard_model(r: float, n: int = 3, m: int = 2, seed: int = 0) -> LGSSM:
    """A rotating, slightly damped state seen through ``m < n`` sensors of noise ``r I``."""
    rng = np.random.default_rng(seed)
    Qo, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return LGSSM(A=0.95 * Qo, C=rng.standard_normal((m, n)), Q=0.1 * np.eye(n), R=r * np.eye(m),
                 m0=np.zeros(n), P0=np.eye(n))


def rel(a, b) -> float:
    """Largest difference relative to the reference's scale (the done-when measure)."""
    return float(np.max(np.abs(np.asarray(a) - b)) / max(1.0, np.max(np.abs(b))))


def check_against_precise(model: LGSSM, T: int, seed: int = 1, tol: float = 1e-6):
    y = simulate(model, T, seed=seed).y
    ref = precise_kalman(model.A, model.C, model.Q, model.R, model.m0, model.P0, y)
    ks = kalman_smoother(model, y)
    kf = ks.filter
    assert rel(kf.filtered_means, ref["filtered_means"]) < tol
    assert rel(kf.filtered_covs, ref["filtered_covs"]) < tol
    assert rel(ks.smoothed_means, ref["smoothed_means"]) < tol
    assert rel(ks.smoothed_covs, ref["smoothed_covs"]) < tol
    assert abs(float(ks.log_likelihood) - ref["log_likelihood"]) < tol * max(1.0, abs(ref["log_likelihood"]))
    return ks


@pytest.mark.parametrize("r", [1e-6, 1e-9, 1e-12, 1e-14])
def test_near_singular_observation_noise_keeps_its_accuracy(r):
    """R down to 1e-14 I: filtered and smoothed moments and log p(y) within 1e-6 of their scale of the
    50-digit recursion, T = 2,000 by default (the scan checks itself and hands over when it misses)."""
    ks = check_against_precise(hard_model(r), 2000)
    assert ks.plan is not None
    if ks.plan.fallback is not None:
        assert "miss the section's own rules" in ks.plan.fallback or "failed" in ks.plan.fallback


@pytest.mark.slow
def test_ten_thousand_steps_with_near_singular_noise():
    ks = check_against_precise(hard_model(1e-12), 10_000)
    assert ks.plan.strategy == "sequential" and "dual form" in ks.plan.fallback


def test_near_singular_noise_filter_alone_is_exact():
    """The filter alone (no smoother): the forward scan's loss is caught the same way."""
    model = hard_model(1e-12)
    y = simulate(model, 500, seed=3).y
    ref = precise_kalman(model.A, model.C, model.Q, model.R, model.m0, model.P0, y)
    kf = kalman_filter(model, y)
    assert rel(kf.filtered_means, ref["filtered_means"]) < 1e-9
    assert rel(kf.filtered_covs, ref["filtered_covs"]) < 1e-9
    assert abs(float(kf.log_likelihood) - ref["log_likelihood"]) < 1e-9 * abs(ref["log_likelihood"])
    assert kf.plan.strategy == "sequential" and "miss the section's own rules" in kf.plan.fallback


@pytest.mark.parametrize("T", [300, 2000])
def test_ordinary_noise_runs_the_scan_and_matches_the_reference(T):
    """R = 0.5 I: the check passes, the time-parallel strategy runs, and agrees with 50 digits to 1e-9."""
    ks = check_against_precise(hard_model(0.5), T, tol=1e-9)
    assert ks.plan.strategy in ("parallel", "steady-state")
    assert ks.plan.fallback is None or "own rules" not in ks.plan.fallback


@pytest.mark.parametrize("r", [1e-12, 1e-14])
def test_the_sequential_sweep_asked_for_keeps_its_accuracy_with_a_sharp_sensor(r):
    """strategy="sequential" with canonical backward messages: a sensor 1e11 times sharper than its
    predicted measurement would cost them 4 to 6 digits in the backward rules (3e-6 and 1.5e-4 of the
    means' scale); the sweep sees it from its own messages, runs the dual ones and says so, and the
    smoother agrees with 50 digits to 1e-9."""
    model = hard_model(r)
    y = simulate(model, 300, seed=1).y
    ref = precise_kalman(model.A, model.C, model.Q, model.R, model.m0, model.P0, y)
    _check_sequential(model, y, ref["smoothed_means"], ref["smoothed_covs"])


def test_the_sequential_sweep_keeps_its_accuracy_with_a_sharp_sensor_and_missing_entries():
    """The same with missing entries, whose observations are precisions (the observed block's inverse):
    6.7e-6 off the dense covariance-form reference before, 1e-14 now."""
    from tests.kalman.test_smoother import dense_covariance

    model = hard_model(1e-12)
    y = simulate(model, 300, seed=1).y.copy()
    y[5, 0] = y[50, 1] = np.nan
    y[80] = np.nan
    ref = dense_covariance(model, y)
    _check_sequential(model, y, ref.mean, ref.covs())


def _check_sequential(model, y, means, covs):
    ks = kalman_smoother(model, y, strategy="sequential")
    assert ks.plan.strategy == "sequential" and "dual form" in ks.plan.fallback
    assert rel(ks.smoothed_means, means) < 1e-9
    assert rel(ks.smoothed_covs, covs) < 1e-9


def test_the_sequential_sweep_keeps_canonical_messages_where_they_lose_nothing():
    """R = 0.5 I: the same sweep keeps the canonical backward messages (no fallback)."""
    model = hard_model(0.5)
    ks = kalman_smoother(model, simulate(model, 50, seed=1).y, strategy="sequential")
    assert ks.plan.strategy == "sequential" and ks.plan.fallback is None
