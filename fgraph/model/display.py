"""Notebook display of graphs and schedules, drawn by whichever renderer the view layer registers.

The model and inference layers sit below the drawings, so they do not import them: :mod:`fgraph.view`
registers its SVG renderer here when it is imported (``import fgraph`` does that).
"""

from __future__ import annotations

from typing import Callable

from fgraph.exceptions import FGraphError

__all__ = ["register_svg", "svg"]

_RENDERER: list = []


def register_svg(render: Callable) -> None:
    """Make ``render(graph, schedule=None) -> str`` the SVG renderer of graphs and schedules."""
    _RENDERER[:] = [render]


def svg(graph, schedule=None) -> str:
    """``graph`` (with ``schedule`` overlaid) drawn as SVG by the registered renderer."""
    if not _RENDERER:
        raise FGraphError("no renderer is registered: import fgraph.view to draw graphs")
    return _RENDERER[0](graph, schedule)
