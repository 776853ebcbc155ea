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


def _red_band(png) -> int:
    """Pixels of matplotlib's C3 red in the top eighth of a figure (where a suptitle goes)."""
    from PIL import Image

    with Image.open(png) as im:
        a = np.asarray(im.convert("RGB"), dtype=int)
    top = a[: a.shape[0] // 8]
    return int(np.sum(np.abs(top - np.array([214, 39, 40])).sum(axis=-1) < 60))


def test_the_figure_says_not_lqr_where_the_setting_breaks_the_equivalence(tmp_path, capsys, monkeypatch):
    from i2c import experiments

    # the sweep figure is tested above; here a 2 x 2 grid keeps the three runs fast
    monkeypatch.setattr(experiments, "gap_sweep", lambda prob: gap_sweep(prob, alphas=[1e2, 1e3], sigmas=[1.0, 10.0]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EquivalenceWarning)
        plain = lqr_equivalence(tmp_path / "plain", horizon=20)
        noisy = lqr_equivalence(tmp_path / "noisy", horizon=20, sigma_eta=0.1)
    assert _red_band(plain["figure"]) == 0 and _red_band(noisy["figure"]) > 200
    assert main(["lqr-equivalence", "--out", str(tmp_path / "em"), "--horizon", "20", "--em-iters", "3"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert any("EM's last estimate" in line for line in out)  # the alpha EM ended with, beside the start
    assert all(len(line) <= 100 for line in out[:-1] if "/" not in line)  # the report (not paths, not JSON)
