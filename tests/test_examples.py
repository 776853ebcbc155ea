"""Every example runs as a script, without a display, and writes its figures.

Examples are discovered from ``examples/*.py`` (files starting with ``_`` are helpers), so examples added
later are picked up without editing this file; each must also have its line in ``examples/README.md``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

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


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_example_is_documented(script):
    text = script.read_text(encoding="utf-8")
    assert text.lstrip().startswith('"""'), f"{script.name} needs a module docstring with a title"
    assert f"`{script.name}`" in (EXAMPLES / "README.md").read_text(encoding="utf-8"), (
        f"add a line for {script.name} to examples/README.md: script — what it shows — figures it writes"
    )
