"""Helpers for the toolkit's command lines (``python -m fgraph``, ``python -m i2c``, ``python -m i2c.experiments``).

Bad input on a command line ends in one line ``error: <what was wrong and what is expected>`` on stderr and
exit status 2 (argparse's convention), never in a traceback:

* option values are checked by the ``type=`` validators here (:func:`positive_int`, :func:`positive_float`,
  :func:`nonnegative_float`, :func:`names_among`) as argparse parses them;
* an output folder is checked by :func:`check_out` once the options are parsed (creating it, as the command
  would anyway, and probing that it can be written);
* errors the toolkit finds later (an :class:`~fgraph.exceptions.FGraphError`) are caught by :func:`run`.

Any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

from fgraph.exceptions import FGraphError

__all__ = ["Parser", "positive_int", "nonnegative_int", "positive_float", "nonnegative_float", "names_among",
           "check_out", "run"]


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line ``error: ...`` on stderr, with exit status 2."""

    def error(self, message: str):
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")


def _number(text: str, convert, kind: str):
    try:
        value = convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {kind}, got {text!r}") from None
    if isinstance(value, float) and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected {kind}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An integer ``>= 1`` (argparse ``type=``)."""
    value = _number(text, int, "a positive integer")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def nonnegative_int(text: str) -> int:
    """An integer ``>= 0`` (argparse ``type=``)."""
    value = _number(text, int, "a non-negative integer")
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """A finite number ``> 0`` (argparse ``type=``)."""
    value = _number(text, float, "a positive number")
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def nonnegative_float(text: str) -> float:
    """A finite number ``>= 0`` (argparse ``type=``)."""
    value = _number(text, float, "a non-negative number")
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative number, got {text!r}")
    return value


def names_among(valid, what: str):
    """An argparse ``type=`` for a comma-separated list of names among ``valid``; returns a tuple."""
    valid = tuple(valid)

    def parse(text: str) -> tuple:
        names = tuple(s.strip() for s in text.split(","))
        bad = [s for s in names if s not in valid]
        if bad:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {', '.join(repr(s) for s in bad)}; expected a comma-separated list among "
                f"{', '.join(valid)}"
            )
        return names

    parse.__name__ = f"{what} list"
    return parse


def check_out(parser: argparse.ArgumentParser, out, option: str = "--out") -> Path:
    """The output folder ``out``, created and probed for writing; :meth:`parser.error` when it cannot be."""
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        parser.error(f"argument {option}: cannot write into the folder {str(out)!r} ({exc.strerror or exc})")
    return path


def run(parser: argparse.ArgumentParser, func, *args, **kwargs):
    """``func(*args, **kwargs)``, turning a toolkit error into ``error: ...`` on stderr and exit status 2."""
    try:
        return func(*args, **kwargs)
    except FGraphError as exc:
        sys.stderr.flush()
        parser.exit(2, f"error: {exc}\n")
