"""Sphinx configuration of the sb3-bae documentation (``python -m sphinx -W -b html docs docs/_build/html``)."""

import os
import sys

sys.path.insert(0, os.path.abspath(".."))

import sb3_bae

project = "sb3-bae"
author = "sb3-bae contributors"
copyright = "2026, sb3-bae contributors"
release = sb3_bae.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "myst_parser",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "results/stream", "**/runs.jsonl", "results/maze_calibration/*.py", "results/*.py"]

autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_inherit_docstrings = False
# Heavy optional imports that the pages do not need to execute
autodoc_mock_imports = ["ray"]
napoleon_google_docstring = False
napoleon_numpy_docstring = False

# The results pages are Markdown files that also render on GitHub; their links to source files and to the
# README leave the documentation tree
myst_heading_anchors = 3
suppress_warnings = ["myst.xref_missing", "myst.header"]

html_theme = "sphinx_rtd_theme"
html_title = f"sb3-bae {release}"
html_static_path: list[str] = []
