"""Table 2 over planning seeds: the swing-up criterion on constructed trajectories, and the table itself."""

from __future__ import annotations

import json

import numpy as np
import pytest

import fgraph as fg
from i2c import envs
from i2c.experiments import PAPER_TABLE2
from i2c.table2 import SwingUp, swung_up, table2_seeds


def _trajectory(env, final, H=None):
    H = env.horizon if H is None else H
    xs = np.tile(np.asarray(env.x0, float), (H + 1, 1))
    xs[-(H // 5):] = final
    return xs


def test_a_trajectory_that_ends_upright_swings_up_and_one_that_hangs_does_not():
    env = envs.make("pendulum")
    assert swung_up(env, _trajectory(env, [2 * np.pi + 0.05, 0.0]))  # upright, one turn later
    assert not swung_up(env, _trajectory(env, [np.pi, 0.0]))
    assert not swung_up(env, _trajectory(env, [0.5, 0.0]))  # 29 degrees off
    assert swung_up(env, _trajectory(env, [0.5, 0.0]), SwingUp(angle_tol=0.6))


def test_the_cartpoles_need_every_pole_up_and_the_cart_home():
    env = envs.make("double_cartpole")
    up = np.zeros(6)
    assert swung_up(env, _trajectory(env, up))
    one_down = up.copy()
    one_down[2] = np.pi
    assert not swung_up(env, _trajectory(env, one_down))
    away = up.copy()
    away[0] = 3.3  # the cart drifting off, poles upright
    assert not swung_up(env, _trajectory(env, away))
    batch = np.stack([_trajectory(env, up), _trajectory(env, away)])
    np.testing.assert_array_equal(swung_up(env, batch), [True, False])


def test_bad_criteria_are_refused():
    with pytest.raises(fg.ParameterError, match="angle_tol"):
        SwingUp(angle_tol=0.0)
    with pytest.raises(fg.ParameterError, match="fraction"):
        SwingUp(fraction=2.0)


def test_the_misprinted_double_cartpole_values_are_corrected():
    assert PAPER_TABLE2[("double_cartpole", "ilqr")][1] == 1.75e8
    assert PAPER_TABLE2[("double_cartpole", "gps")][1] == 2.08e7


def test_the_table_over_seeds_aggregates_every_seed(tmp_path):
    res = table2_seeds(tmp_path, tasks=("pendulum",), algorithms=("i2c",), seeds=3, trials=2, iterations=3,
                       progress=False)
    (row,) = res["rows"]
    runs = res["runs"]
    assert [r["seed"] for r in runs] == [0, 1, 2]
    assert row["predicted_median"] == pytest.approx(np.median([r["predicted"] for r in runs]))
    assert row["plan_success"] == np.mean([r["plan_up"] for r in runs])
    assert 0.0 <= row["rollout_success"] <= 1.0
    md = (tmp_path / "table2_seeds.md").read_text()
    assert "| pendulum | i2c |" in md and "over 3 planning seeds" in md
    assert json.loads((tmp_path / "table2_seeds.json").read_text())["rows"][0]["seeds"] == 3


def test_an_i2c_variant_is_i2c_with_that_inference_method(tmp_path):
    from i2c.envs import make
    from i2c.nonlinear import i2c_solve
    from i2c.table2 import plan_job

    rec = plan_job("pendulum", "i2c-cubature", 4, {"init_noise": 0.01}, trials=2, iterations=3)
    env = make("pendulum")
    ref = i2c_solve(env, iterations=3, seed=4, init_noise=0.01, inference="cubature", patience=10**9,
                    progress=False)
    assert rec.predicted == pytest.approx(ref.final_cost, rel=1e-12)
    ro = env.rollout(ref.K, ref.k, trials=2, seed=4, noise=True)
    assert rec.evaluated == pytest.approx(float(np.mean(ro.costs)), rel=1e-12)
    lin = plan_job("pendulum", "i2c", 4, {"init_noise": 0.01}, trials=2, iterations=3)
    assert lin.predicted != rec.predicted  # another method, another plan
    res = table2_seeds(tmp_path, tasks=("pendulum",), algorithms=("i2c", "i2c-gauss-hermite"), seeds=1, trials=2,
                       iterations=2, progress=False)
    assert [r["algorithm"] for r in res["rows"]] == ["i2c", "i2c-gauss-hermite"]
    with pytest.raises(fg.ParameterError, match="unknown algorithm"):
        table2_seeds(tmp_path, tasks=("pendulum",), algorithms=("i2c-magic",), seeds=1, progress=False)


def test_restarts_plan_every_i2c_seed_from_that_many_starts_and_are_recorded(tmp_path):
    from i2c.envs import make
    from i2c.nonlinear import i2c_solve

    res = table2_seeds(tmp_path, tasks=("pendulum",), algorithms=("i2c", "ilqr"), seeds=2, first_seed=4, trials=2,
                       iterations=3, restarts=2, progress=False)
    env = make("pendulum")
    for run in (r for r in res["runs"] if r["algorithm"] == "i2c"):
        starts = [i2c_solve(env, iterations=3, seed=s, init_noise=1e-2, patience=10**9, progress=False).final_cost
                  for s in (run["seed"], [run["seed"], 1])]
        assert run["predicted"] == min(starts)  # the cheaper of the two starts, not the first
    assert [r["restarts"] for r in res["rows"]] == [2, 1]  # iLQR plans once
    assert "I2C the cheapest of 2 starts per seed" in (tmp_path / "table2_seeds.md").read_text()
    assert (tmp_path / "table2_seeds.csv").read_text().splitlines()[1].startswith("pendulum,i2c,2,2,")
    assert json.loads((tmp_path / "table2_seeds.json").read_text())["rows"][0]["restarts"] == 2
    with pytest.raises(fg.ParameterError, match="restarts must be an integer >= 1, got 0"):
        table2_seeds(tmp_path, tasks=("pendulum",), algorithms=("i2c",), seeds=1, restarts=0, progress=False)


def test_the_single_seed_table_takes_restarts_too(tmp_path):
    from i2c.experiments import table2
    from i2c.envs import make
    from i2c.nonlinear import i2c_solve

    (row,) = table2(tmp_path, tasks=("pendulum",), algorithms=("i2c",), trials=2, iterations=3, seed=4, restarts=2,
                    progress=False)
    ref = i2c_solve(make("pendulum"), iterations=3, seed=4, init_noise=1e-2, restarts=2, patience=10**9,
                    progress=False)
    assert row["restarts"] == 2 and row["predicted_cost"] == ref.final_cost
    assert "I2C the cheapest of 2 starts" in (tmp_path / "table2.md").read_text().splitlines()[0]
    with pytest.raises(fg.ParameterError, match="restarts"):
        table2(tmp_path, tasks=("pendulum",), algorithms=("i2c",), restarts=True, progress=False)
