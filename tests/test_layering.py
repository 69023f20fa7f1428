"""The architecture, checked: a module imports only from the layers below it; ``theory``
imports nothing else of ntgpy; the engine never imports a model; no private name crosses a
module (DEVELOPERS.md)."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / "ntgpy"

# rank of each top-level part of ntgpy (a module imports only from parts of lower rank, or
# from its own package)
RANK = {"bspline": 1, "quadrature": 1.2, "codegen": 1.5, "flat": 2, "coupled": 2.2,
        "trajectory": 2.5,
        "nlp_callbacks": 2.85, "nlp": 2.9, "transcription_cache": 2.95,
        "location_functions": 2.95, "ocp": 3,
        "solvers": 4, "results": 4.5, "integration": 4.6, "closed_loop": 5, "rhc": 5.1,
        "distributed": 6, "interop": 7, "plot": 7, "models": 8, "theory": None, "__init__": 9}
ENGINE = {k for k, r in RANK.items() if r is not None and r < 7}


def _modules():
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        yield rel, ast.parse(path.read_text(), str(path))


def _part(rel):
    return rel.parts[0].removesuffix(".py")


def _imports(rel, tree):
    """(imported ntgpy part, imported names) for each import of an ntgpy module."""
    pkg = ["ntgpy", *rel.parts[:-1]]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod == "ntgpy" or mod.startswith("ntgpy."):
                parts = mod.split(".")[1:]
                names = [a.name for a in node.names]
                if not parts:  # from ntgpy import x  /  from . import x
                    for n in names:
                        yield n, [], node.lineno
                else:
                    yield parts[0], names, node.lineno
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("ntgpy."):
                    yield a.name.split(".")[1], [], node.lineno


def test_every_part_has_a_rank():
    parts = {_part(rel) for rel, _ in _modules()}
    assert parts <= set(RANK), f"parts without a layer: {parts - set(RANK)}"


def test_modules_import_only_from_below():
    bad = []
    for rel, tree in _modules():
        me = _part(rel)
        for other, _, line in _imports(rel, tree):
            if other == me:
                continue
            if me == "theory" or RANK.get(other) is None and other != "theory":
                if me == "theory":
                    bad.append(f"{rel}:{line}: theory imports ntgpy.{other}")
                continue
            if other == "theory":
                continue  # theory is a leaf beside the stack: anyone may use it
            if RANK[other] >= RANK[me]:
                bad.append(f"{rel}:{line}: layer {me} ({RANK[me]}) imports {other} "
                           f"({RANK[other]})")
    assert not bad, "\n".join(bad)


def test_engine_never_imports_a_model():
    bad = [f"{rel}:{line}" for rel, tree in _modules() if _part(rel) in ENGINE
           for other, _, line in _imports(rel, tree) if other == "models"]
    assert not bad


def test_no_private_name_crosses_a_module():
    bad = []
    for rel, tree in _modules():
        for other, names, line in _imports(rel, tree):
            bad += [f"{rel}:{line}: {other}.{n}" for n in names
                    if n.startswith("_") and n != "__version__"]
        for node in ast.walk(tree):   # module._private attribute access on an ntgpy import
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                    and not node.attr.startswith("__") and isinstance(node.value, ast.Name)
                    and node.value.id in {"oc", "wr", "cr", "theory", "codegen", "flat"}):
                bad.append(f"{rel}:{node.lineno}: {node.value.id}.{node.attr}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("limit", [560])
def test_modules_stay_small(limit):
    # about 500 lines per module (DEVELOPERS.md); the few above carry long tables of data
    big = {str(rel): n for rel, _ in _modules()
           if (n := len((ROOT / rel).read_text().splitlines())) > limit}
    assert not big, big
