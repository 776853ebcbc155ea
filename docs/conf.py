"""Sphinx configuration of the documentation site (``make docs`` builds it into docs/_build/html)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
# the notebooks' kernels inherit this environment: without MPLBACKEND, ipykernel shows figures inline
# (make docs sets Agg for docs/check.py; headless matplotlib picks Agg by itself)
os.environ.pop("MPLBACKEND", None)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

project = "fgraph"
author = "the fgraph authors"
copyright = "the fgraph authors, MIT licence"
release = "0.1.0"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_nb",  # MyST markdown pages and MyST text notebooks, executed at build time
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb"}  # .rst first: autosummary writes rst
root_doc = "index"
exclude_patterns = ["_build", "check.py", "conf.py", "**/.ipynb_checkpoints"]
templates_path = ["_templates"]

# --- API reference: autosummary pages generated from the packages' __all__
autosummary_generate = True
autosummary_imported_members = True
autosummary_ignore_module_all = False
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "none"  # numpydoc's Parameters sections carry the types
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_validation_checks: set = set()
numpydoc_xref_param_type = False

# --- MyST and notebooks
myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
nb_execution_mode = "force"  # every tutorial runs during every build
nb_execution_raise_on_error = True
nb_execution_timeout = 120
nb_execution_show_tb = True
nb_merge_streams = True
nb_render_markdown_format = "myst"  # Markdown outputs (the duality table) with tables, as the pages

# --- output
html_theme = "furo"
html_title = "fgraph"
html_static_path: list = []


# --- the API pages, written from each package's public __all__ (so they cannot fall out of step with it)
def _write_api_pages() -> None:
    import importlib
    import inspect

    intro = {
        "fgraph": "The engine: messages, nodes, graphs, schedules, chains, the model front end and errors.",
        "kalman": "Kalman filtering and smoothing, EM and nonlinear smoothers on fgraph chains.",
        "i2c": "LQR, Input Inference for Control, its environments and baselines.",
    }
    extra = {"i2c": ["i2c.approximate", "i2c.duality", "i2c.duality_views", "i2c.equivalence", "i2c.mpc", "i2c.sweep"],
             "fgraph": ["fgraph.view"],
             "kalman": ["kalman.sigma"]}
    out = Path(__file__).resolve().parent / "api"
    out.mkdir(exist_ok=True)
    for pkg in ("fgraph", "kalman", "i2c"):
        mod = importlib.import_module(pkg)
        groups: dict = {"Classes": [], "Exceptions and warnings": [], "Functions": [], "Modules": [], "Data": []}
        for name in mod.__all__:
            obj = getattr(mod, name)
            if inspect.ismodule(obj):
                groups["Modules"].append(obj.__name__.removeprefix(pkg + "."))
            elif inspect.isclass(obj) and issubclass(obj, BaseException):
                groups["Exceptions and warnings"].append(name)
            elif inspect.isclass(obj):
                groups["Classes"].append(name)
            elif callable(obj):
                groups["Functions"].append(name)
            else:
                groups["Data"].append(name)
        groups["Modules"] += [m.removeprefix(pkg + ".") for m in extra[pkg]]
        lines = [f"# `{pkg}`", "", intro[pkg], "",
                 "<!-- written by docs/conf.py from the package's __all__; do not edit -->", ""]
        for title, names in groups.items():
            if not names:
                continue
            template = {"Modules": "module.rst", "Classes": "class.rst"}.get(title)
            lines += [f"## {title}", "", "```{eval-rst}", f".. currentmodule:: {pkg}", "",
                      ".. autosummary::", "   :toctree: generated", "   :nosignatures:"]
            if template:
                lines.append(f"   :template: {template}")
            lines += [""] + [f"   {n}" for n in names] + ["```", ""]
        (out / f"{pkg}.md").write_text("\n".join(lines))


_write_api_pages()
