"""Sphinx configuration: MyST Markdown pages, API from the docstrings (as in SB3's docs)."""

from __future__ import annotations

import sb3_bdpi

project = "sb3-bdpi"
author = "sb3-bdpi contributors"
copyright = "2026, sb3-bdpi contributors"
version = release = sb3_bdpi.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
# Files starting with "_" are fragments that other pages include (e.g. _bench_env.md)
exclude_patterns = ["_build", "_*.md", "Thumbs.db", ".DS_Store"]

myst_enable_extensions = ["colon_fence", "dollarmath", "deflist"]
myst_heading_anchors = 3

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"show-inheritance": True}
# SB3's inherited docstrings are reST with Google-style sections here and there
napoleon_google_docstring = False
napoleon_numpy_docstring = False

html_theme = "sphinx_rtd_theme"
html_static_path = ["_static"]
html_title = f"sb3-bdpi {release}"
