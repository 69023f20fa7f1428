"""The README's examples run as printed (their `# ...` comments are the expected output)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def _expected(block):
    out = []
    for line in block.splitlines():
        if line.startswith("print(") and "#" in line:
            out.append(line.split("#", 1)[1].strip())
    return out


@pytest.mark.parametrize("k", range(len(BLOCKS)))
def test_readme_example_runs_as_printed(k):
    block = BLOCKS[k]
    res = subprocess.run([sys.executable, "-c", block], capture_output=True, text=True,
                         timeout=600, cwd=README.parent)
    assert res.returncode == 0, res.stderr
    lines = [ln.strip() for ln in res.stdout.strip().splitlines()]
    assert lines == _expected(block)


def test_readme_has_examples():
    assert len(BLOCKS) >= 2
