"""When I2C is LQR: the gap to the Riccati controller follows 1 / (alpha Sigma_u), and the settings that break
the equivalence (process noise, EM) are warned about."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from i2c.equivalence import EquivalenceWarning, gain_gap, gap_sweep
from i2c.experiments import appendix_c1_problem, lqr_equivalence, main


def test_the_gap_to_lqr_is_first_order_in_one_over_alpha_sigma_u():
    prob = appendix_c1_problem(30)
    sweep = gap_sweep(prob, alphas=[1e2, 1e3, 1e4], sigmas=[1.0, 10.0])
    gap = sweep["gap"]
    # tenfold alpha or tenfold Sigma_u: a tenfold smaller gap (first order), the same for either
    np.testing.assert_allclose(gap[:-1] / gap[1:], 10.0, rtol=0.05)
    np.testing.assert_allclose(gap[:, 0] / gap[:, 1], 10.0, rtol=0.05)
    np.testing.assert_allclose(gap[1, 0], gap[0, 1], rtol=0.05)


def test_process_noise_and_em_are_warned_about_and_the_default_is_not(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("error", EquivalenceWarning)
        r = lqr_equivalence(tmp_path, figure=False)
    assert r["warnings"] == [] and r["max_abs_diff_K"] < 1e-5
    with pytest.warns(EquivalenceWarning, match="process noise"):
        noisy = lqr_equivalence(tmp_path, sigma_eta=0.1, figure=False)
    assert noisy["max_abs_diff_K"] > 100 * r["max_abs_diff_K"]
    with pytest.warns(EquivalenceWarning, match="E-steps"):
        lqr_equivalence(tmp_path, em_iters=3, figure=False)


def test_the_command_writes_the_sweep_figure_and_prints_the_warning(tmp_path, capsys):
    assert main(["lqr-equivalence", "--out", str(tmp_path), "--horizon", "20", "--sigma-eta", "0.1"]) == 0
    out = capsys.readouterr().out
    assert "warning: process noise" in out and "posterior (smoothed) means" in " ".join(out.split())
    r = json.loads(out.strip().splitlines()[-1])
    assert (tmp_path / "lqr_equivalence_sweep.png").stat().st_size > 10_000
    assert r["sweep_figure"].endswith("lqr_equivalence_sweep.png")


def test_gain_gap_is_zero_only_in_the_limit():
    prob = appendix_c1_problem(10)
    assert 0 < gain_gap(prob, 1e9, 1e4) < 1e-10 < gain_gap(prob, 10.0, 1.0)
