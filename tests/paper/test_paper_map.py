"""paper/README.md's map points at tests and code that exist."""

import importlib
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[2]
MAP = (ROOT / "paper" / "README.md").read_text()
ROWS = [ln for ln in MAP.splitlines() if ln.startswith("| ") and not ln.startswith("| paper")
        and not ln.startswith("|---")]


def _tests_of(cell):
    """(file, test name) for every ``path::name`` / ``::name`` reference, in order."""
    out, current = [], None
    for ref in re.findall(r"`([^`]+)`", cell):
        m = re.match(r"(?:(tests/)?([\w/]+\.py))?(?:::(\w+))?$", ref)
        if not m or not (m.group(2) or m.group(3)):
            continue
        if m.group(2):
            path = m.group(2) if m.group(1) or m.group(2).startswith("tests/") else None
            if path is None:  # a bare "test_x.py::..." name: find it under tests/
                hits = list((ROOT / "tests").rglob(m.group(2)))
                path = str(hits[0].relative_to(ROOT)) if hits else m.group(2)
            current = path if path.startswith("tests/") else "tests/" + path \
                if not (ROOT / path).exists() else path
        if m.group(3) and current:
            out.append((current, m.group(3)))
    return out


def test_every_named_test_exists():
    missing = []
    for row in ROWS:
        cells = row.split(" | ")
        for path, name in _tests_of(cells[-1]):
            f = ROOT / path
            if not f.exists() or not re.search(rf"def {name}\b", f.read_text()):
                missing.append(f"{path}::{name}")
    assert not missing, missing


def test_every_named_test_file_exists():
    files = {p for row in ROWS for p in re.findall(r"`(tests/[\w/]+\.py)", row)}
    assert files and all((ROOT / p).exists() for p in files), \
        [p for p in files if not (ROOT / p).exists()]


def test_code_names_import():
    bad = []
    for row in ROWS:
        for ref in re.findall(r"`(ntgpy(?:\.\w+)+)`", row.split(" | ")[1]):
            parts = ref.split(".")
            for k in range(len(parts), 0, -1):
                try:
                    obj = importlib.import_module(".".join(parts[:k]))
                except ImportError:
                    continue
                try:
                    for attr in parts[k:]:
                        obj = getattr(obj, attr)
                except AttributeError:
                    bad.append(ref)
                break
            else:
                bad.append(ref)
    assert not bad, bad
