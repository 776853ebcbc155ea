"""A tiny progress bar on stderr for long loops (EM iterations, sweeps).

On a terminal it redraws one line; otherwise (logs, pipes, captured output) it writes one line when it
starts and one when it finishes, so that logs stay short.

Examples
--------
>>> import io
>>> out = io.StringIO()
>>> with Progress(3, "EM", stream=out) as bar:
...     for i in range(3):
...         bar.update(i + 1, cost=1.0 / (i + 1))
>>> out.getvalue().splitlines()[-1]
'EM [##############################] 3/3 cost=0.3333'
"""

from __future__ import annotations

import sys

__all__ = ["Progress"]


class Progress:
    """A progress bar for ``total`` steps, written to ``stream`` (default ``sys.stderr``).

    Parameters
    ----------
    total : int
    desc : str
        Text before the bar.
    enabled : bool
        Write nothing when false.
    stream : file-like, optional
    width : int
        Number of characters of the bar.
    unit : str
        What is counted, in the header written when the stream is not a terminal (default EM or solver
        iterations).
    """

    def __init__(self, total: int, desc: str = "", *, enabled: bool = True, stream=None, width: int = 30,
                 unit: str = "iterations"):
        self.total = max(int(total), 1)
        self.desc = desc
        self.enabled = bool(enabled)
        self.stream = sys.stderr if stream is None else stream
        self.width = int(width)
        self.unit = unit
        self.done = 0
        self.info = ""
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty()) if callable(isatty) else False

    def _line(self) -> str:
        filled = round(self.width * min(self.done, self.total) / self.total)
        bar = "#" * filled + " " * (self.width - filled)
        text = f"{self.desc} [{bar}] {self.done}/{self.total}"
        return f"{text} {self.info}" if self.info else text

    def update(self, done: int, **info) -> None:
        """Set the number of completed steps and the numbers shown after the bar."""
        self.done = int(done)
        self.info = " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in info.items())
        if self.enabled and self.tty:
            self.stream.write("\r" + self._line())
            self.stream.flush()

    def close(self) -> None:
        """Finish the line."""
        if not self.enabled:
            return
        self.stream.write(("\r" if self.tty else "") + self._line() + "\n")
        self.stream.flush()

    def __enter__(self):
        if self.enabled and not self.tty:
            self.stream.write(f"{self.desc}: {self.total} {self.unit}\n")
        return self

    def __exit__(self, *exc) -> None:
        self.close()
