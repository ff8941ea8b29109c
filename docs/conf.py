"""Sphinx configuration of the sb3-branching documentation (``make docs``: warnings are errors).

Pages are Markdown (MyST) or reStructuredText; the API reference is generated from the docstrings (autodoc). The
build needs no network: intersphinx links to Python, SB3 and Gymnasium are only added with ``DOCS_INTERSPHINX=1``.
"""

import os
import sys

# the package from this checkout, also when it is not installed
sys.path.insert(0, os.path.abspath(".."))

import sb3_branching

project = "sb3-branching"
author = "sb3-branching contributors"
copyright = "sb3-branching contributors, MIT license"
version = release = sb3_branching.__version__

extensions = [
    "sphinx.ext.autodoc",
    "myst_parser",
]
if os.environ.get("DOCS_INTERSPHINX") == "1":  # needs the network: off by default
    extensions.append("sphinx.ext.intersphinx")
    intersphinx_mapping = {
        "python": ("https://docs.python.org/3", None),
        "sb3": ("https://stable-baselines3.readthedocs.io/en/master/", None),
        "gymnasium": ("https://gymnasium.farama.org/", None),
    }

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "figures"]
templates_path: list[str] = []

# MyST: `#section` links to headings down to level 3, ::: fences, $$ math (MathJax in the browser), field lists
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence", "dollarmath", "fieldlist"]

# autodoc: the docstrings use SB3's `:param x:` style
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented"
autoclass_content = "class"

html_theme = "sphinx_rtd_theme"
html_title = f"sb3-branching {release}"
html_static_path = ["_static"]
html_theme_options = {"navigation_depth": 3}
