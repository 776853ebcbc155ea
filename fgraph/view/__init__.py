"""Views of factor graphs and their results: figures (:mod:`fgraph.view.plot`).

This package only re-exports the public names of its modules.
"""

from .plot import PALETTE, plot_costs, plot_gains, plot_trajectory, save_figure

__all__ = ["plot_trajectory", "plot_gains", "plot_costs", "save_figure", "PALETTE"]
