"""Generated C compiled as translation units in parallel, linked into one library (layer 2).

Cold builds of rich maps (a planar VTOL's 4th derivatives, a car with trailer's nested
atan/atan2) are mostly the C compiler, and gcc's time on these routines is mostly register
allocation, linear in their size (``-ftime-report``). So :mod:`ntgpy.codegen.c` writes a
large library as translation units of balanced size (joined by :data:`UNIT_SEPARATOR`, one
per core, :func:`parallel_jobs`), :func:`compile_units` compiles them at once and links them
into one library, and a large source compiles at ``-Og`` (:data:`QUICK_COMPILE_BYTES`).
:mod:`ntgpy.codegen.cache` calls :func:`compile_units` for every library it builds.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

__all__ = ["QUICK_COMPILE_BYTES", "UNIT_SEPARATOR", "compile_units", "parallel_jobs"]

#: Separates the translation units of one generated source, each a complete C file.
UNIT_SEPARATOR = "\n/* ntgpy.codegen: next translation unit */\n"

#: Sources of more C than this (bytes) compile at -Og (-O1 without a few passes) instead of
#: -O1. Measured (bench/build_cold.py and interleaved compiles of the same sources, 2-core
#: machine at load 4-5, compiler CPU seconds): -Og with the register-allocation pragma of
#: ntgpy.codegen.c takes 0.54-0.65x of -O1's time on a planar VTOL's, a car with trailer's and
#: the paper's centralized maps, and their routines run 5-10 % slower per call (min of 15:
#: 101.5 -> 109.4 µs, 112.9 -> 119.1 µs, 15.2 -> 16.8 µs). Below it (the paper's problems, a
#: kinematic car: ~0.1-0.2 s of compiler) the routines' speed wins.
QUICK_COMPILE_BYTES = 32_000


def parallel_jobs() -> int:
    """How many compilers to run at once: the cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:   # not on Linux
        return max(1, os.cpu_count() or 1)


def compile_units(cmd: Sequence[str], flags: Sequence[str], source: str, tmp_c: str,
                  tmp_lib: str, run: Callable[[list[str]], subprocess.CompletedProcess]
                  ) -> subprocess.CompletedProcess:
    """Compile ``source`` (already written to ``tmp_c``) into the shared library ``tmp_lib``.

    Parameters
    ----------
    cmd, flags : sequence of str
        The compiler command and its flags (``-O1`` becomes ``-Og`` for a source of more than
        :data:`QUICK_COMPILE_BYTES`; flags after it, such as ``$NTGPY_CFLAGS``, still win).
    source : str
        One translation unit, or several joined by :data:`UNIT_SEPARATOR`: those are written
        next to ``tmp_c`` (``<tmp_c stem>.u<k>.c``, temporary names of the cache, swept like
        ``tmp_c`` after a kill), compiled to object files, :func:`parallel_jobs` at once, then
        linked; the units' files are removed here.
    tmp_c, tmp_lib : str
    run : callable
        Runs one command line and returns its :class:`subprocess.CompletedProcess` (raising
        the caller's error when the compiler cannot be started).

    Returns
    -------
    subprocess.CompletedProcess
        The first compiler run that failed, else the last one.
    """
    cmd = list(cmd)
    flags = ["-Og" if f == "-O1" and len(source) > QUICK_COMPILE_BYTES else f for f in flags]
    units = source.split(UNIT_SEPARATOR)
    if len(units) == 1:
        return run(cmd + flags + ["-o", tmp_lib, tmp_c, "-lm"])
    stem = tmp_c[:-2]
    files = [(f"{stem}.u{k}.c", f"{stem}.u{k}.o") for k in range(len(units))]
    try:
        for (c, _), text in zip(files, units):
            with open(c, "w") as fh:
                fh.write(text)
        # threads waiting on the compilers; leaving the block waits for every one of them,
        # so no compiler is still writing when the files are removed
        with ThreadPoolExecutor(min(len(files), parallel_jobs())) as pool:
            results = list(pool.map(lambda f: run(cmd + flags + ["-c", "-o", f[1], f[0]]),
                                    files))
        failed = [r for r in results if r.returncode != 0]
        if failed:
            return failed[0]
        return run(cmd + flags + ["-o", tmp_lib, *(o for _, o in files), "-lm"])
    finally:
        for path in (p for pair in files for p in pair):
            try:
                os.remove(path)
            except FileNotFoundError:
                pass
