"""Bad input on the command lines ends in one line ``error: ...`` on stderr and exit status 2, no traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import fgraph as fg
from fgraph.__main__ import main as fgraph_main
from i2c import experiments
from i2c.__main__ import main as i2c_main

ROOT = Path(__file__).resolve().parents[2]


def _fails(main, argv, capsys) -> str:
    """Run ``main(argv)``, check it exits with status 2, and return its one stderr line."""
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    assert "Traceback" not in captured.err
    return lines[0]


@pytest.mark.parametrize(
    "argv, match",
    [
        (["demo", "--iterations", "0"], "argument --iterations: expected a positive integer, got '0'"),
        (["demo", "--trials", "0"], "argument --trials: expected a positive integer, got '0'"),
        (["demo", "--trials", "two"], "argument --trials: expected a positive integer, got 'two'"),
        (["demo", "--seed", "-1"], "argument --seed: expected a non-negative integer, got '-1'"),
        (["demo", "--alpha", "-1"], "unrecognized arguments: --alpha -1"),
        (["demo", "--task", "foo"], "argument --task: invalid choice: 'foo' (choose from 'pendulum'"),
        (["lqr-equivalence", "--horizon", "0"], "argument --horizon: expected a positive integer, got '0'"),
        (["lqr-equivalence", "--alpha", "-1"], "argument --alpha: expected a positive number, got '-1'"),
        (["lqr-equivalence", "--alpha", "nan"], "argument --alpha: expected a positive number, got 'nan'"),
        (["lqr-equivalence", "--sigma-u", "0"], "argument --sigma-u: expected a positive number, got '0'"),
        (["lqr-equivalence", "--sigma-eta", "-0.001"],
         "argument --sigma-eta: expected a non-negative number, got '-0.001'"),
        (["lqr-equivalence", "--em-iters", "0"], "argument --em-iters: expected a positive integer, got '0'"),
        (["table2", "--tasks", "foo"],
         "argument --tasks: unknown task 'foo'; expected a comma-separated list among pendulum, cartpole, "
         "double_cartpole"),
        (["table2", "--algorithms", "foo,i2c"],
         "argument --algorithms: unknown algorithm 'foo'; expected a comma-separated list among i2c, ilqr, gps, "
         "i2c-cubature, i2c-gauss-hermite, i2c-unscented, i2c-posterior-linearization"),
        (["table2", "--trials", "0"], "argument --trials: expected a positive integer, got '0'"),
        (["table2", "--restarts", "0"], "argument --restarts: expected a positive integer, got '0'"),
        (["table2", "--restarts", "1.5"], "argument --restarts: expected a positive integer, got '1.5'"),
        ([], "the following arguments are required: command"),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) else None,
)
def test_bad_option_values_are_one_error_line_and_status_2(argv, match, capsys):
    line = _fails(i2c_main, argv, capsys)
    assert match in line


@pytest.mark.parametrize("command", ["demo", "lqr-equivalence", "table2"])
def test_unwritable_output_folder_is_one_error_line(command, capsys):
    line = _fails(i2c_main, [command, "--out", "/proc/x/y"], capsys)
    assert "argument --out: cannot write into the folder '/proc/x/y'" in line


def test_experiments_module_and_fgraph_demo_use_the_same_convention(capsys):
    line = _fails(experiments.main, ["table2", "--algorithms", "foo"], capsys)
    assert "unknown algorithm 'foo'" in line and "(see python -m i2c.experiments table2 --help)" in line
    line = _fails(fgraph_main, ["--steps", "0"], capsys)
    assert "argument --steps: expected a positive integer, got '0'" in line


def test_toolkit_error_found_later_is_one_error_line(monkeypatch, tmp_path, capsys):
    def fails(*args, **kwargs):
        """Stands in for the experiment (the parser reads its docstring)."""
        raise fg.ParameterError("the problem's cost weights must be positive semidefinite")

    monkeypatch.setattr(experiments, "lqr_equivalence", fails)
    line = _fails(i2c_main, ["lqr-equivalence", "--out", str(tmp_path)], capsys)
    assert line == "error: the problem's cost weights must be positive semidefinite"


def test_a_genuine_bug_keeps_its_traceback(monkeypatch, tmp_path):
    def bug(*args, **kwargs):
        """Stands in for the experiment (the parser reads its docstring)."""
        raise RuntimeError("a bug")

    monkeypatch.setattr(experiments, "lqr_equivalence", bug)
    with pytest.raises(RuntimeError, match="a bug"):
        i2c_main(["lqr-equivalence", "--out", str(tmp_path)])


def test_table2_function_refuses_unknown_names_with_a_toolkit_error(tmp_path):
    with pytest.raises(fg.ParameterError, match=r"unknown algorithm\(s\) \['foo'\]; expected names among "
                                                r"\['i2c', 'ilqr', 'gps', 'i2c-cubature', "):
        experiments.table2(tmp_path, tasks=("pendulum",), algorithms=("foo",), progress=False)
    with pytest.raises(fg.ParameterError, match=r"unknown task\(s\) \['foo'\]"):
        experiments.table2(tmp_path, tasks="foo", progress=False)


def test_command_line_prints_no_traceback_as_a_program():
    proc = subprocess.run([sys.executable, "-m", "i2c", "table2", "--algorithms", "foo"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, check=False,
                          env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: argument --algorithms: unknown algorithm 'foo'; expected a comma-separated list among i2c, ilqr, "
        "gps, i2c-cubature, i2c-gauss-hermite, i2c-unscented, i2c-posterior-linearization (see python -m i2c table2 "
        "--help)"
    ]


def test_demo_help_lists_every_file_it_writes_and_says_what_the_seed_seeds(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "100")
    with pytest.raises(SystemExit) as info:
        i2c_main(["demo", "--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    for name in ("trajectory.png", "gains.png", "costs.png", "swingup.png", "section.svg", "controller.npz"):
        assert f"* {name}:" in text, name  # the list after "It writes into --out", one item per line
    assert "``" not in text
    seed = " ".join(text.split("\n  --seed SEED", 1)[1].split("\n  --out OUT", 1)[0].split())
    assert "initial input prior means" in seed and "iLQR's initial inputs" in seed and "rollouts" in seed


def test_table2_passes_restarts_on_to_the_seeds_table_and_to_the_single_seed_table(monkeypatch, tmp_path, capsys):
    seen = []

    def seeds_table(out, **kwargs):
        seen.append(("seeds", kwargs["restarts"]))
        (Path(out) / "table2_seeds.md").write_text("")
        return {"rows": []}

    def single_table(out, **kwargs):
        """Stands in for the single-seed table (the parser reads its docstring)."""
        seen.append(("single", kwargs["restarts"]))
        return []

    monkeypatch.setattr(experiments, "table2_seeds", seeds_table)
    monkeypatch.setattr(experiments, "table2", single_table)
    assert i2c_main(["table2", "--restarts", "3", "--out", str(tmp_path)]) == 0
    assert i2c_main(["table2", "--seeds", "1", "--restarts", "2", "--out", str(tmp_path)]) == 0
    assert i2c_main(["table2", "--out", str(tmp_path)]) == 0
    assert seen == [("seeds", 3), ("single", 2), ("seeds", 1)]  # default: one start
