"""Sphinx configuration of the documentation site (``make docs``: ``docs/_build/html``)."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).parent / "_ext"))

project = "solver"
author = "the solver developers"
copyright = "2026, the solver developers"
extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon",
              "sphinx.ext.mathjax", "demo_pages"]
source_suffix = {".md": "markdown"}
exclude_patterns = ["_build", "_ext"]
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 3
napoleon_google_docstring = True
napoleon_numpy_docstring = False
autodoc_member_order = "bysource"
autodoc_typehints = "none"
html_theme = "furo"
html_title = "solver: hyperelastic elastodynamics and contact on FEniCSx"
html_static_path: list[str] = []

# Math without the network: Debian's MathJax (libjs-mathjax, installed by the set-up) when it
# is there, else Sphinx's default CDN.
_LOCAL_MATHJAX = Path("/usr/share/javascript/mathjax/MathJax.js")
if _LOCAL_MATHJAX.is_file():
    mathjax_path = f"file://{_LOCAL_MATHJAX}?config=TeX-AMS-MML_HTMLorMML"
    mathjax2_config = {"tex2jax": {"inlineMath": [["\\(", "\\)"]],
                                   "displayMath": [["\\[", "\\]"]], "processEscapes": True,
                                   "ignoreClass": "document", "processClass": "math|output_area"}}
