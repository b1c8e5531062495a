"""Sphinx configuration of the granchaos docs site (bash scripts/docs.sh; docs/docs-site.md)."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import granchaos

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS.parent / "src"))
os.environ.setdefault("MPLBACKEND", "Agg")

project = "granchaos"
author = "the granchaos developers"
copyright = "2026, the granchaos developers"
release = granchaos.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "myst_parser",             # the existing docs/*.md pages as they are
    "sphinx.ext.autodoc",      # API reference from the docstrings
    "sphinx.ext.napoleon",     # ... which are written in plain prose / NumPy style
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx_gallery.gen_gallery",  # tutorial and examples: scripts run at build time
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "reproduction/**", "friction-ensembles/**", "figures/**",
                    "rotation-speed/**", "rotation-fast/**", "tangential-damping/**", "events/**",
                    "tutorial/README.rst", "examples/README.rst", "**/sg_execution_times.rst",
                    "sg_execution_times.rst"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
# The markdown pages link to source files and data (../src/..., *.h5, *.py) that are not pages
# of the site; those links stay plain links instead of failing the -W build.
suppress_warnings = ["myst.xref_missing", "myst.header", "image.not_readable", "config.cache"]

autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_typehints = "description"
autodoc_member_order = "bysource"
napoleon_numpy_docstring = True
napoleon_google_docstring = True

sphinx_gallery_conf = {
    "examples_dirs": ["tutorial", "examples"],
    "gallery_dirs": ["auto_tutorial", "auto_examples"],
    "filename_pattern": r"/plot_",   # every plot_*.py runs at build time
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "abort_on_example_error": True,
    "show_memory": False,
}

html_theme = "alabaster"
html_title = f"granchaos {release}"
html_static_path: list[str] = []


def _verbatim(app, what, name, obj, options, lines):
    """Show a docstring as written: granchaos's docstrings are plain prose with ASCII formulas
    (|v_i|, sum_j, x*y) and aligned layouts, not reStructuredText, so the API pages render them
    verbatim (a literal block) instead of letting docutils misread them.  Runs before napoleon
    (priority 100 < 500), which then finds no section to rewrite."""
    if lines:
        lines[:] = ["::", ""] + ["    " + line for line in lines] + [""]


def setup(app):
    app.connect("autodoc-process-docstring", _verbatim, priority=100)
