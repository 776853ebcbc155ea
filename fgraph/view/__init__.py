"""Views of factor graphs and their results: drawings, step-throughs of schedules, figures.

This package only re-exports the public names of its modules:

* :mod:`fgraph.view.draw`: :func:`to_dot` (DOT text of a graph and a schedule overlay, in Forney's
  conventions) and its rendering with Graphviz (:func:`render`, :func:`to_svg`, :func:`render_many`);
  :mod:`fgraph.view.dot` holds the drawing model behind it (:func:`find_sections`).
* :mod:`fgraph.view.values`: :func:`summarize`, a message described for display, and the colours.
* :mod:`fgraph.view.animate`: a schedule stepped through one message at a time (:func:`frames`,
  :func:`frames_svg`, :func:`save_frames`), with :func:`chart_svg` from :mod:`fgraph.view.charts` and the
  exports :func:`save_gif` and :func:`save_html` from :mod:`fgraph.view.export`.
* :mod:`fgraph.view.plot`: trajectories with bands, gains and costs (matplotlib).
"""

from fgraph.view.animate import Frame, frames, frames_svg, save_frames
from fgraph.view.charts import chart_svg
from fgraph.view.dot import find_sections
from fgraph.view.draw import (
    FORMATS,
    GraphvizError,
    GraphvizNotFoundError,
    MessageOrder,
    dot_available,
    render,
    render_many,
    to_dot,
    to_svg,
)
from fgraph.view.export import save_gif, save_html
from fgraph.view.plot import PALETTE, plot_costs, plot_gains, plot_trajectory, save_figure
from fgraph.view.values import (
    BACKWARD_COLOR,
    CONSUMED_COLOR,
    CURRENT_FILL,
    FORWARD_COLOR,
    PENDING_COLOR,
    MessageValue,
    summarize,
)

__all__ = [
    # drawings (formerly fgraph.draw)
    "to_dot",
    "render",
    "render_many",
    "to_svg",
    "find_sections",
    "dot_available",
    "MessageOrder",
    "GraphvizError",
    "GraphvizNotFoundError",
    "FORWARD_COLOR",
    "BACKWARD_COLOR",
    "CONSUMED_COLOR",
    "CURRENT_FILL",
    "PENDING_COLOR",
    "FORMATS",
    # step-through (formerly fgraph.animate)
    "MessageValue",
    "Frame",
    "summarize",
    "frames",
    "frames_svg",
    "save_frames",
    "save_gif",
    "save_html",
    "chart_svg",
    # figures (formerly fgraph.plot)
    "plot_trajectory",
    "plot_gains",
    "plot_costs",
    "save_figure",
    "PALETTE",
]
