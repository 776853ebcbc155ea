"""The command line of the experiments: ``python -m i2c.experiments lqr-equivalence``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from i2c.experiments import appendix_c1_problem, build_parser, lqr_equivalence, main

ROOT = Path(__file__).resolve().parents[2]
KEYS = {"max_abs_diff_K", "max_abs_diff_k", "max_abs_diff_x", "K0", "k0", "cost_i2c", "cost_lqr"}


def test_lqr_equivalence_command_line(tmp_path):
    """Runs the module as a program: the last stdout line is the JSON object, the figure is written."""
    out = tmp_path / "fig3"
    proc = subprocess.run([sys.executable, "-m", "i2c.experiments", "lqr-equivalence", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300, check=False,
                          env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    res = json.loads(lines[-1])
    assert KEYS <= set(res)
    assert "max |K_i2c - K_lqr|" in proc.stdout
    assert res["max_abs_diff_K"] < 1e-5 and res["max_abs_diff_k"] < 1e-4 and res["max_abs_diff_x"] < 1e-5
    assert np.shape(res["K0"]) == (1, 2) and np.shape(res["k0"]) == (1,)
    assert res["cost_i2c"] == pytest.approx(res["cost_lqr"], rel=1e-9)
    png = out / "lqr_equivalence.png"
    assert png.stat().st_size > 10_000
    from PIL import Image

    with Image.open(png) as im:
        assert im.width > 500 and im.height > 300


def test_lqr_equivalence_function_and_options(tmp_path, capsys):
    r = lqr_equivalence(tmp_path, alpha=10.0, sigma_u=10.0, horizon=20, figure=False)
    assert "figure" not in r and r["horizon"] == 20
    assert r["max_abs_diff_K"] > 1e-3  # alpha Sigma_u = 100: visibly off LQR
    assert main(["lqr-equivalence", "--out", str(tmp_path), "--horizon", "10", "--sigma-eta", "1e-20",
                 "--sigma-x0", "1e-20"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert KEYS <= set(json.loads(last))


def test_parser_has_subcommands():
    parser = build_parser()
    with pytest.raises(SystemExit):
        parser.parse_args([])
    args = parser.parse_args(["lqr-equivalence"])
    assert args.out == "out/lqr-equivalence" and args.alpha == 1e5 and args.sigma_u == 100.0
    p = appendix_c1_problem()
    np.testing.assert_array_equal(p.a[0], p.x_goal[0] - p.A[0] @ p.x_goal[0])
