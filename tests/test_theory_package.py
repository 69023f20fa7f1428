"""The layout of ntgpy.theory: a leaf package of small modules with public names only.

* it imports nothing else of ntgpy (only its own modules, the standard library, numpy, scipy);
* no private name (leading underscore) is imported from a sibling module;
* every ``theory.<name>`` used anywhere in the repository resolves on the package;
* modules stay under about 500 lines;
* the hand-checkable docstring examples run (as ``pytest --doctest-modules ntgpy/theory``
  does, so that the default test run covers them too).
"""

import ast
import doctest
import importlib
import pathlib
import re

import pytest

from ntgpy import theory

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ntgpy" / "theory"
MODULES = sorted(PACKAGE.glob("*.py"))
ALLOWED_TOP = {"__future__", "collections", "dataclasses", "math", "numbers", "typing", "numpy",
               "scipy"}


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_module_imports_only_its_siblings_and_numerics(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                assert a.name.split(".")[0] in ALLOWED_TOP, (path.name, a.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                assert node.module.split(".")[0] in ALLOWED_TOP, (path.name, node.module)
            else:
                assert node.level == 1, (path.name, node.module)
                for a in node.names:
                    assert not a.name.startswith("_"), (path.name, node.module, a.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            # no sibling._private access either
            assert not (node.value.id in {p.stem for p in MODULES}
                        and node.attr.startswith("_")), (path.name, node.attr)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_module_is_small(path):
    assert len(path.read_text().splitlines()) <= 500, path.name


def test_every_name_used_in_the_repository_is_exported():
    used = set()
    for top in ("paper", "bench", "tests", "ntgpy", "examples"):
        for f in (ROOT / top).rglob("*.py"):
            if PACKAGE in f.parents:
                continue
            used |= set(re.findall(r"\btheory\.([A-Za-z]\w*)", f.read_text()))
    used -= {"py", "md"}                      # file names in prose: theory.py, theory.md
    assert used, "the scan found no use of ntgpy.theory"
    modules = {p.stem for p in MODULES}       # ntgpy.theory.design in prose
    missing = sorted(n for n in used if n not in theory.__all__ and n not in modules)
    assert not missing
    for name in theory.__all__:
        assert getattr(theory, name) is not None


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_docstring_examples(path):
    name = "ntgpy.theory" if path.stem == "__init__" else f"ntgpy.theory.{path.stem}"
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
    assert result.attempted > 0, f"{name} has no docstring example"
