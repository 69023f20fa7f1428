"""Sphinx configuration of the ntgpy documentation (``make docs``)."""

import re
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(DOCS.parent))   # document this tree's ntgpy, not an installed one

import ntgpy  # noqa: E402

project = "ntgpy"
author = "the ntgpy developers"
copyright = "the ntgpy developers, BSD-3-Clause"
release = version = ntgpy.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.doctest",   # `sphinx -b doctest`: the testcode blocks of the guide pages
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",          # the Markdown pages of the repository (paper map, DEVELOPERS.md)
    "ntgpy_api",            # docs/_ext: API pages from __all__, references through re-exports
    "examples_gallery",     # docs/_ext: runs examples/*.py, one page each
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build"]
root_doc = "index"

# the files of the repository included by these pages may link to each other as on GitHub
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]

# docstrings' own doctests are run by the test suite; here only the pages' testcode blocks
doctest_test_doctest_blocks = ""

autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_default_options = {"undoc-members": True, "special-members": "__call__",
                           "exclude-members": "__init__, __new__"}
autosummary_generate = False          # the API pages are written by docs/_ext/ntgpy_api.py
numpydoc_show_class_members = False   # autodoc's :members: lists them (no stub pages)
numpydoc_class_members_toctree = False
# attributes get targets (``Transcription.hessian_products``)
numpydoc_attributes_as_param_list = False

html_theme = "alabaster"              # Sphinx's own theme: no extra dependency
html_theme_options = {"description": "NTG-style optimal control and distributed RHC",
                      "fixed_sidebar": True}
html_static_path = []

nitpicky = True
nitpick_ignore_regex = [
    # No intersphinx: the build is offline (CI has no route to other projects' inventories),
    # so names of other libraries cannot resolve; they stay plain text.
    ("py:.*", r"(numpy|np|scipy|sympy|symengine|matplotlib|pandas|dask|distributed|casadi|"
              r"control|cyipopt|concurrent|collections|typing|pathlib|os|logging|ctypes|"
              r"threading|multiprocessing|numbers|types|enum|dataclasses|io)(\..*)?"),
    ("py:.*", r"(ArrayLike|NDArray|Callable|Sequence|Mapping|Iterable|Iterator|Path|"
              r"Executor|Future|Logger|Number|Real|Integral|ndarray|array_like|Axes|Figure)"),
]
# References in docstrings of files that other parts of the project own, to names that are
# not described (no such method; an instance attribute without a description; a name in
# another module). Listed in the report of the docs work; delete each line once fixed.
nitpick_ignore = [
    ("py:meth", "plant_from_agents"),                    # ntgpy/distributed/agents.py
    ("py:attr", "OptimalControlProblem.functions"),      # ntgpy/interop/casadi.py
    ("py:attr", "OptimalControlProblem.state_symbols"),  # ntgpy/ocp.py
    ("py:data", "ntgpy.models.walking_robot.PAPER"),     # ntgpy/models/oscillator_chain.py
    ("py:attr", "PointwiseMap.jac_fun"),                 # ntgpy/nlp.py
    # on the branches of this session's other work, seen in a trial merge of all of them:
    ("py:class", "ntgpy.flat.CoupledFlatSystem"),        # codegen/stacked.py, models/chain_*.py
    ("py:func", "drift"),                                # ntgpy/models/chain_systems.py
    ("py:data", "FALLBACK_STYLE"),                       # ntgpy/plot.py
    ("py:attr", "PlanRecorder.history"),                 # ntgpy/plot.py
    ("py:attr", "history"),                              # ntgpy/plot.py
    # a public method of a private base class (ntgpy/bspline.py's _OutputSpaces), which
    # autodoc does not show on the public subclasses; referenced by ntgpy/nlp.py
    ("py:meth", "ntgpy.bspline.BSplineBasis.flag_collocation"),
]
# Private names are not described (by design); they reach the pages only through base classes
# and type hints, never through a reference a docstring makes on purpose.
nitpick_ignore_regex.append(("py:.*", r"ntgpy(\.\w+)*\._\w+"))


def drop_absent_pages(app, docname, source):
    """source-read: index.rst lists docs/python_control.rst (written by another part of the
    project) by name; while the page is absent its line is dropped, so the site builds with
    or without it (a toctree glob that matches nothing is a warning that cannot be silenced)."""
    if docname == "index" and not (DOCS / "python_control.rst").exists():
        source[0] = source[0].replace("\n   python_control\n", "\n")


REPO_LINK = re.compile(r"(?<!!)\[([^\]]+)\]\((?![a-z]+:|#)([^)]+)\)")


def repository_links(app, relative_path, parent_docname, content):
    """include-read: in figures/REPORT.md (generated by paper/report.py for reading in the
    repository), a link to the paper map points at its section on the same page; a link to
    any other file of the repository is left as its text (the file path, in code)."""
    if relative_path.as_posix().endswith("figures/REPORT.md"):
        content[0] = REPO_LINK.sub(
            lambda m: (f"[{m[1]}](#paper-map)" if m[2].endswith("paper/README.md") else m[1]),
            content[0])


def setup(app):
    app.connect("source-read", drop_absent_pages)
    app.connect("include-read", repository_links)
