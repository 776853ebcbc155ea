"""Sweeps: a grid of jobs gives the same numbers serially and on a Dask cluster, and writes one row per job."""

from __future__ import annotations

import csv
import importlib.util
import io
import json
import sys

import numpy as np
import pytest

import fgraph as fg
from i2c import envs
from i2c.experiments import main, parse_setting
from i2c.nonlinear import i2c_solve
from i2c.sweep import JOB_KINDS, Job, MissingExtraError, grid, register_job_kind, run_sweep, settings_product
from i2c.table2 import PlanRecord, plan_job, swung_up, table2_seeds

needs_dask = pytest.mark.skipif(importlib.util.find_spec("distributed") is None,
                                reason="the dask extra is not installed (pip install 'fgraph[dask]')")

#: A random initial input (as Table 2's), so that every seed plans differently.
SETTINGS = settings_product({"about": ["filtered", "posterior"], "init_noise": 0.01})


def _jobs(tasks=("pendulum", "cartpole"), seeds=3):
    """2 tasks x 2 settings x 3 seeds, with few iterations and trials so that it is quick (two iterations:
    the first linearises about the prior rollout whatever ``about`` says)."""
    return grid(tasks, ["i2c"], seeds=seeds, settings=SETTINGS, trials=2, iterations=2)


@pytest.fixture(scope="module")
def small():
    """4 jobs on the pendulum, run serially."""
    return run_sweep(_jobs(tasks="pendulum", seeds=2), progress=False)


def test_the_grid_is_tasks_by_settings_by_seeds_seeds_innermost():
    jobs = _jobs()
    assert len(jobs) == 12
    assert [(j.task, dict(j.settings)["about"], j.seed) for j in jobs[:4]] == [
        ("pendulum", "filtered", 0), ("pendulum", "filtered", 1), ("pendulum", "filtered", 2),
        ("pendulum", "posterior", 0)]
    assert all(dict(j.options) == {"trials": 2, "iterations": 2} for j in jobs)
    assert all(dict(j.settings)["init_noise"] == 0.01 for j in jobs)
    assert settings_product({"a": [1, 2], "b": "x"}) == ({"a": 1, "b": "x"}, {"a": 2, "b": "x"})
    assert settings_product() == ({},)


def test_a_plan_job_is_the_planner_and_the_noisy_rollouts_it_names(small):
    """One record against I2C and the simulator called directly with the job's parameters."""
    job, rec = small.jobs[3], small.records[3]
    assert (job.task, dict(job.settings)["about"], job.seed) == ("pendulum", "posterior", 1)
    env = envs.make("pendulum")
    r = i2c_solve(env, iterations=2, seed=1, about="posterior", init_noise=0.01, patience=10**9, progress=False)
    ro = env.rollout(r.K, r.k, trials=2, seed=1, noise=True)
    assert rec.predicted == r.final_cost
    assert rec.evaluated == np.mean(ro.costs) and rec.evaluated_std == np.std(ro.costs)
    assert rec.plan_up == bool(swung_up(env, r.x_mean)) and rec.rollouts_up == np.mean(swung_up(env, ro.xs))


def test_a_job_does_not_depend_on_the_jobs_run_before_it(small):
    backwards = run_sweep(small.jobs[::-1], progress=False)
    assert backwards.rows(timings=False) == small.rows(timings=False)[::-1]
    assert len({r.predicted for r in small.records}) == 4  # every job plans differently


@needs_dask
def test_a_local_cluster_of_two_workers_gives_the_serial_numbers(tmp_path):
    jobs = _jobs()
    serial = run_sweep(jobs, progress=False)
    on_dask = run_sweep(jobs, workers=2, progress=False)
    assert on_dask.where == "LocalCluster of 2 workers" and on_dask.jobs == serial.jobs == jobs
    assert on_dask.rows(timings=False) == serial.rows(timings=False)  # exact equality of every number
    assert len({r.predicted for r in serial.records}) == 12  # the jobs differ: not one number twelve times
    # the grid's files: one row per job, the numbers in full
    paths = on_dask.write(tmp_path)
    with open(paths["csv"], newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 12
    for row, job, rec in zip(rows, serial.jobs, serial.records):
        assert (row["task"], row["about"], int(row["seed"])) == (job.task, dict(job.settings)["about"], job.seed)
        assert float(row["predicted"]) == rec.predicted and float(row["evaluated"]) == rec.evaluated
    table = [ln for ln in paths["md"].read_text().splitlines() if ln.startswith("| ") and not ln.startswith("| task")]
    assert len(table) == 12


@needs_dask
def test_a_sweep_runs_on_the_cluster_of_a_given_scheduler(small):
    from distributed import LocalCluster

    jobs = small.jobs[1:3]
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        res = run_sweep(jobs, scheduler=cluster.scheduler_address, progress=False)
    assert res.where == cluster.scheduler_address
    assert res.rows(timings=False) == small.rows(timings=False)[1:3]


def test_the_csv_and_the_markdown_table_have_one_row_per_job(small, tmp_path):
    paths = small.write(tmp_path)
    with open(paths["csv"], newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(small.jobs) == 4
    for row, job, rec in zip(rows, small.jobs, small.records):
        assert (row["task"], row["about"], int(row["seed"])) == (job.task, dict(job.settings)["about"], job.seed)
        assert float(row["predicted"]) == rec.predicted and float(row["evaluated"]) == rec.evaluated  # in full
    lines = paths["md"].read_text().splitlines()
    header = [i for i, ln in enumerate(lines) if ln.startswith("| task")]
    table = [ln for ln in lines if ln.startswith("| ") and not ln.startswith("| task")]
    assert len(header) == 1 and len(table) == 4 and "Options: iterations=2, trials=2" in lines
    assert lines[header[0]].split(" | ")[:5] == ["| task", "algorithm", "about", "init_noise", "seed"]


def test_table2_over_seeds_is_the_sweep_of_plan_jobs(tmp_path):
    res = table2_seeds(tmp_path, tasks=("pendulum",), algorithms=("i2c", "ilqr"), seeds=1, first_seed=3, trials=2,
                       iterations=2, progress=False)
    for run in res["runs"]:
        settings = {"init_noise": 1e-2, "about": None} if run["algorithm"] == "i2c" else {}
        rec = plan_job("pendulum", run["algorithm"], run["seed"], settings, trials=2, iterations=2)
        assert (run["predicted"], run["evaluated"], run["plan_up"], run["rollouts_up"]) == (
            rec.predicted, rec.evaluated, rec.plan_up, rec.rollouts_up)


def _toy(task, algorithm, seed, settings, *, scale=1.0):
    return PlanRecord(predicted=scale * seed, evaluated=float(np.random.default_rng(seed).normal()),
                      evaluated_std=0.0, plan_up=False, rollouts_up=0.0, seconds=0.0)


def test_a_new_job_kind_runs_through_the_sweep(monkeypatch):
    monkeypatch.setitem(JOB_KINDS, "toy", JOB_KINDS["plan"])
    register_job_kind("toy", _toy)
    bar = io.StringIO()
    res = run_sweep(grid("anything", "any", seeds=[3, 5], kind="toy", scale=2.0), stream=bar)
    assert [r.predicted for r in res.records] == [6.0, 10.0]
    assert bar.getvalue().splitlines()[-1].endswith("2/2 last=anything/any seed 5")  # the progress bar
    assert res.records[1].evaluated == np.random.default_rng(5).normal()
    with pytest.raises(fg.ParameterError, match=r"unknown option\(s\) \['scal'\]"):
        run_sweep(grid("anything", "any", seeds=1, kind="toy", scal=2.0), progress=False)


@pytest.mark.parametrize("jobs, match", [
    (lambda: grid("pendulum", "i2c", 1, kind="nope"), "unknown job kind 'nope'"),
    (lambda: grid("pendel", "i2c", 1), "unknown task"),
    (lambda: grid("pendulum", "i2c", 1, trails=2), r"unknown option\(s\) \['trails'\]"),
    (lambda: grid("pendulum", "i2c", 1, trials=0), "trials must be a positive integer"),
    (lambda: grid("pendulum", "i2c", 1, variant="new"), "variant must be"),
    (lambda: grid("pendulum", "ilqr", 1, [{"about": "posterior"}]), r"ilqr takes no setting\(s\) \['about'\]"),
    (lambda: grid("pendulum", "i2c", 1, [{"inferense": "cubature"}]), r"i2c takes no setting\(s\) \['inferense'\]"),
    (lambda: [], "no jobs given"),
])
def test_bad_jobs_are_refused_before_any_runs(jobs, match):
    with pytest.raises(fg.ParameterError, match=match):
        run_sweep(jobs(), progress=False)


def test_bad_grids_and_runners_are_refused():
    with pytest.raises(fg.ParameterError, match="set by the job itself"):
        Job("plan", "pendulum", "i2c", 0, settings={"seed": 3})
    with pytest.raises(fg.ParameterError, match="seed must be a non-negative integer"):
        Job("plan", "pendulum", "i2c", -1)
    with pytest.raises(fg.ParameterError, match="seeds must be a positive number"):
        grid("pendulum", "i2c", 0)
    with pytest.raises(fg.ParameterError, match="the axis 'about' has no values"):
        settings_product({"about": []})
    jobs = grid("pendulum", "i2c", 1, trials=1, iterations=1)
    with pytest.raises(fg.ParameterError, match="workers must be a positive integer"):
        run_sweep(jobs, workers=0)
    with pytest.raises(fg.ParameterError, match="not both"):
        run_sweep(jobs, workers=2, scheduler="tcp://127.0.0.1:8786")


def test_a_missing_dask_extra_is_a_named_error_saying_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed now raises ImportError
    jobs = grid("pendulum", "i2c", 1, trials=1, iterations=1)
    with pytest.raises(MissingExtraError, match=r"pip install 'fgraph\[dask\]'") as info:
        run_sweep(jobs, workers=2, progress=False)
    assert isinstance(info.value, ImportError) and isinstance(info.value, fg.FGraphError)


def test_the_sweep_command_writes_the_grid_and_ends_with_json(tmp_path, capsys):
    assert main(["sweep", "--serial", "--tasks", "pendulum", "--seeds", "2", "--set", "about=filtered,posterior",
                 "--trials", "1", "--iterations", "1", "--out", str(tmp_path)]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["jobs"] == 4 and res["where"] == "serial"
    assert [(r["about"], r["seed"]) for r in res["rows"]] == [("filtered", 0), ("filtered", 1), ("posterior", 0),
                                                              ("posterior", 1)]
    assert (tmp_path / "sweep.csv").read_text().count("\n") == 5


def test_set_values_are_python_literals_or_text():
    assert parse_setting("inference=cubature,gauss-hermite") == ("inference", ["cubature", "gauss-hermite"])
    assert parse_setting("init_noise=0.1,1e-2") == ("init_noise", [0.1, 0.01])
    assert parse_setting("about=None") == ("about", [None])
    with pytest.raises(fg.ParameterError, match="--set: expected key=value"):
        parse_setting("about")


@pytest.mark.parametrize("argv, message", [
    (["sweep", "--set", "about"], "--set: expected key=value"),
    (["sweep", "--set", "about=filtered", "--set", "about=posterior"], "'about' given twice"),
    (["sweep", "--serial", "--workers", "2"], "not allowed with argument"),
    (["sweep", "--serial", "--tasks", "pendel"], "unknown task"),
    (["table2", "--seeds", "1", "--workers", "2"], "run the seeds of --seeds N > 1 on Dask"),
])
def test_bad_sweep_command_lines_end_in_one_error_line(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as info:
        main(argv + ["--out", str(tmp_path)])
    assert info.value.code == 2
    assert message in capsys.readouterr().err


def test_an_mpc_job_through_the_sweep_is_the_receding_horizon_loop_called_directly():
    from i2c.envs import make
    from i2c.mpc import I2CPlanner, closed_loop
    from i2c.sweep import Job, run_sweep

    settings = {"offline_iterations": 4, "replan_every": 50}
    (rec,) = run_sweep([Job("mpc", "pendulum", "i2c", 2, settings=settings, options={"trials": 2})],
                       progress=False).records
    env = make("pendulum")
    planner = I2CPlanner(env, seed=2, offline_iterations=4)
    first = planner.plan()
    run = closed_loop(env, planner, episodes=2, seed=2, first_plan=first, replan_every=50)
    assert rec.closed_loop == float(np.mean(run.costs))
    assert rec.open_loop == float(np.mean(env.rollout(first.K, first.k, trials=2, seed=2).costs))
    with pytest.raises(fg.ParameterError, match="takes no setting"):
        run_sweep([Job("mpc", "pendulum", "i2c", 0, settings={"inference": "cubature"})], progress=False)
