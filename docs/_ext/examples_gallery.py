"""The examples gallery: run every ``examples/*.py`` as a user runs it and write a page for each.

Each script runs in its own interpreter (``runpy`` with ``run_name="__main__"``, so
``if __name__ == "__main__":`` blocks and process pools behave as under ``python script.py``),
with ``MPLBACKEND=Agg``; its printed output, its run time and every matplotlib figure still
open at the end go on its page beside its source. A script that fails is a build warning (an
error under ``-W``).

Why not sphinx-gallery (measured on the same two scripts: it runs them too, in 4.7 s for the
whole build): it parses each script's docstring as reST with a reST title, so the scripts would
have to change (``|δ|`` is a substitution reference to reST, a plain first line no title), and
it needs a header file inside ``examples/``. This runner takes the scripts as they are.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import time
from pathlib import Path

from sphinx.util import logging

logger = logging.getLogger(__name__)

# Runs in the child interpreter: argv = [script, figure prefix].
RUNNER = """
import runpy, sys
script, prefix = sys.argv[1], sys.argv[2]
sys.argv = [script]
sys.path[0] = __import__("os").path.dirname(script)
runpy.run_path(script, run_name="__main__")
if "matplotlib.pyplot" in sys.modules:
    plt = sys.modules["matplotlib.pyplot"]
    for i, num in enumerate(plt.get_fignums(), 1):
        plt.figure(num).savefig(f"{prefix}_{i}.png", dpi=80)
        print(f"{prefix}_{i}.png", file=sys.stderr)
"""
TIMEOUT_S = 600


def _title(text: str, char: str) -> str:
    return f"{text}\n{char * len(text)}\n"


def _indent(text: str) -> str:
    return "\n".join(f"   {line}" if line else "" for line in text.splitlines())


def run_example(script: Path, outdir: Path, root: Path) -> dict:
    """Run one script; return its output, figures, run time and return code."""
    prefix = outdir / script.stem
    for old in outdir.glob(f"{script.stem}_*.png"):
        old.unlink()
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join(
        [str(root), *filter(None, [os.environ.get("PYTHONPATH")])]))
    start = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", RUNNER, str(script), str(prefix)], cwd=root,
                         env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    wall = time.perf_counter() - start
    figures = sorted(outdir.glob(f"{script.stem}_*.png"))
    return {"stdout": res.stdout, "stderr": res.stderr, "returncode": res.returncode,
            "wall": wall, "figures": figures}


def example_page(script: Path, run: dict, root: Path) -> str:
    """The reST page of one example: docstring, command and output, figures, source."""
    source = script.read_text()
    module = ast.parse(source)
    doc = ast.get_docstring(module) or script.stem
    first, _, rest = doc.partition("\n")
    rel = script.relative_to(root).as_posix()
    body = [_title(first.strip().rstrip("."), "="), rest.strip().replace("|", r"\|"), "",
            f"``python {rel}`` (run while these pages were built, in {run['wall']:.1f} s):", "",
            ".. code-block:: text", "", _indent(run["stdout"].rstrip() or "(no output)"), ""]
    for fig in run["figures"]:
        body += [f".. image:: {fig.name}", f"   :alt: figure of {rel}", ""]
    # the source without its docstring (shown above)
    start = module.body[1].lineno if ast.get_docstring(module) and len(module.body) > 1 else 1
    body += [_title("Source", "-"), f":download:`{script.name} <../../{rel}>`", "",
             f".. literalinclude:: ../../{rel}", "   :language: python",
             f"   :lines: {start}-", ""]
    return "\n".join(body)


def build_gallery(app) -> None:
    """builder-inited: run the examples, write ``docs/gallery/*.rst``."""
    root = Path(app.srcdir).parent
    outdir = Path(app.srcdir) / "gallery"
    if app.builder.format != "html" and (outdir / "index.rst").exists():
        return          # e.g. the doctest builder after the HTML one: the scripts just ran
    outdir.mkdir(exist_ok=True)
    scripts = sorted((root / "examples").glob("*.py"))
    rows = []
    for script in scripts:
        logger.info(f"running {script.relative_to(root)}")
        run = run_example(script, outdir, root)
        if run["returncode"] != 0:
            logger.warning(f"example {script.name} failed (exit {run['returncode']}):\n"
                           f"{run['stderr'][-3000:]}")
        (outdir / f"{script.stem}.rst").write_text(example_page(script, run, root))
        rows.append((script, run))
    for stale in set(p.stem for p in outdir.glob("*.rst")) - {s.stem for s in scripts} - {"index"}:
        (outdir / f"{stale}.rst").unlink()
    index = [_title("Examples", "="),
             "Short scripts in ``examples/`` that use ntgpy on systems of their own, with no model "
             "module. Each page shows the script's source and what it printed when these pages "
             "were built; ``tests/test_examples.py`` runs them too and checks the numbers.", "",
             ".. list-table::", "   :header-rows: 1", "", "   * - example", "     - run time (s)"]
    for script, run in rows:
        index += [f"   * - :doc:`{script.stem}`", f"     - {run['wall']:.1f}"]
    index += ["", ".. toctree::", "   :hidden:", ""] + [f"   {s.stem}" for s in scripts] + [""]
    (outdir / "index.rst").write_text("\n".join(index))


def setup(app):
    app.connect("builder-inited", build_gallery)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
