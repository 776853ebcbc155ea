"""Command-line entry point: ``python -m i2c demo``."""

from __future__ import annotations

import sys


def main(argv=None) -> None:
    from fgraph.__main__ import main as engine_demo

    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["demo"]:
        argv = [a for a in argv[1:] if not a.startswith("--out")]
    engine_demo([a for a in argv if not a.startswith("out/")])


if __name__ == "__main__":
    main()
