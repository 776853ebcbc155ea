"""Shared command line of the examples: ``--out`` (the folder figures go to), and a note per written file."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")  # never open a window
_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(_ROOT))


def setup(name: str, doc: str, argv=None, *, extra=None) -> argparse.Namespace:
    """Parse ``--out`` (default ``out/examples/<name>``) and any extra options; create the folder.

    Parameters
    ----------
    name : str
        The example's name (its file name without ``.py``).
    doc : str
        The module docstring; its first line is the ``--help`` description.
    extra : callable, optional
        ``extra(parser)`` adds options.
    """
    title = doc.strip().splitlines()[0]
    parser = argparse.ArgumentParser(prog=f"examples/{name}.py", description=title)
    parser.add_argument("--out", type=Path, default=Path("out") / "examples" / name,
                        help=f"folder for the figures (default out/examples/{name})")
    if extra is not None:
        extra(parser)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    print(title)
    return args


def wrote(path) -> Path:
    """Report a written file and return its path."""
    print(f"  wrote {path}")
    return Path(path)
