"""Every example runs as a script, without a display, and writes its figures.

Examples are discovered from ``examples/*.py`` (files starting with ``_`` are helpers), so examples added
later are picked up without editing this file; each must also have its line in ``examples/README.md``.
Every figure they and the demo write is at most 2,000 px wide, with legible text (:mod:`tests.figures`).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.figures import figure_problems

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SCRIPTS = sorted(p for p in EXAMPLES.glob("*.py") if not p.name.startswith("_"))
FIGURES = {".png", ".svg", ".pdf", ".gif", ".html"}


def test_examples_are_found():
    assert SCRIPTS, f"no examples in {EXAMPLES}"


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_example_runs_and_writes_figures(script, tmp_path):
    out = tmp_path / script.stem
    env = dict(os.environ, MPLBACKEND="Agg")
    env.pop("DISPLAY", None)
    proc = subprocess.run([sys.executable, str(script), "--out", str(out)], check=False, cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"{script.name} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    figures = [p for p in out.rglob("*") if p.suffix.lower() in FIGURES and p.stat().st_size > 0]
    assert figures, f"{script.name} wrote no figure into {out}"
    assert [p for f in figures for p in figure_problems(f)] == []


@pytest.mark.parametrize("task", ["pendulum", "lqr"])
def test_demo_figures_fit(task, tmp_path):
    out = tmp_path / task
    env = dict(os.environ, MPLBACKEND="Agg")
    env.pop("DISPLAY", None)
    cmd = [sys.executable, "-m", "i2c", "demo", "--task", task, "--out", str(out)]
    if task == "pendulum":  # the figures, not the plan: two iterations, no baseline
        cmd += ["--iterations", "2", "--trials", "2", "--no-baseline"]
    proc = subprocess.run(cmd, check=False, cwd=EXAMPLES.parent, env=env, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, f"demo --task {task} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    figures = [p for p in out.rglob("*") if p.suffix.lower() in FIGURES]
    assert figures
    assert [p for f in figures for p in figure_problems(f)] == []


def test_figure_rules_catch_wide_and_squeezed_figures(tmp_path):
    from PIL import Image

    Image.new("RGB", (2001, 10), "white").save(tmp_path / "wide.png")
    Image.new("RGB", (2000, 10), "white").save(tmp_path / "ok.png")
    text = '<svg width="{w}pt" height="100pt" viewBox="0 0 {v} 100"><text font-size="9.00">x</text></svg>'
    (tmp_path / "wide.svg").write_text(text.format(w=1501, v=1501))  # 2001 px at 96 dpi
    (tmp_path / "squeezed.svg").write_text(text.format(w=1000, v=2000))  # 9 pt text shown at 6 px
    (tmp_path / "ok.svg").write_text(text.format(w=1500, v=1500))
    assert figure_problems(tmp_path / "ok.png") == figure_problems(tmp_path / "ok.svg") == []
    assert figure_problems(tmp_path / "wide.png") == ["wide.png: 2001 px wide (at most 2000)"]
    assert figure_problems(tmp_path / "wide.svg") == ["wide.svg: 2001 px wide (at most 2000)"]
    assert figure_problems(tmp_path / "squeezed.svg") == ["squeezed.svg: text 6.0 px high (at least 9)"]


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_example_is_documented(script):
    text = script.read_text(encoding="utf-8")
    assert text.lstrip().startswith('"""'), f"{script.name} needs a module docstring with a title"
    assert f"`{script.name}`" in (EXAMPLES / "README.md").read_text(encoding="utf-8"), (
        f"add a line for {script.name} to examples/README.md: script — what it shows — figures it writes"
    )
