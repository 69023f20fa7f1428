"""Tests of the back-end report and the cache's robustness (ntgpy.codegen, issue 13 item 4)."""

import json
import logging
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import sympy

from ntgpy import FlatSystem, codegen
from ntgpy.codegen import backend, cache
from ntgpy.flat import PointwiseMap

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
x, y = sympy.symbols("x y", real=True)
F = np.array([[1.0, 2.0], [3.0, 4.0]])


@pytest.fixture
def cache_root(tmp_path, monkeypatch):
    """A private cache; skips when no C compiler is found."""
    monkeypatch.setenv("NTGPY_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("NTGPY_CODEGEN", raising=False)
    monkeypatch.delenv("NTGPY_CACHE_MAX_MB", raising=False)
    if not codegen.c_available():
        pytest.skip("no C compiler")
    return tmp_path / "cache" / "cgen"


def _files(path, pattern=""):
    return sorted(f for f in os.listdir(path) if pattern in f) if os.path.isdir(path) else []


def test_backend_is_recorded(cache_root):
    m = PointwiseMap([x**2 * y], [x, y])
    assert m.backend == "c" and not m.cached
    vb, jb, hb = m.buffers(2)
    P = np.zeros((0, 2))
    np.testing.assert_array_equal(m.value_routine(F, P, vb), m.value(F))
    jout, hout = m.derivatives_routine(F, P, jb, hb)
    np.testing.assert_array_equal(jout, m.jacobian(F))
    np.testing.assert_array_equal(hout, m.hessian(F))
    assert PointwiseMap([x**2 * y], [x, y]).cached
    s = FlatSystem(states=lambda f, p: [f[0][0]], inputs=lambda f, p: [f[0][1]], nderivs=1,
                   codegen="numpy")
    assert s.backend == s.maps.backend == "numpy"
    fn = codegen.routine_generator("numpy")({"out": [x + y]}, [x, y], [], "plain")
    assert fn.backend == "numpy"


def test_fallback_warns_once_with_the_reason(tmp_path, monkeypatch, caplog):
    missing = tmp_path / "no-such-cc"
    monkeypatch.setenv("CC", str(missing))
    monkeypatch.setenv("NTGPY_CACHE_DIR", str(tmp_path / "cache"))
    backend.warn_fallback.cache_clear()
    with caplog.at_level(logging.WARNING, logger="ntgpy.codegen"):
        m1 = PointwiseMap([x * y], [x, y], codegen="auto")
        m2 = PointwiseMap([x + y], [x, y], codegen="auto")
    assert m1.backend == m2.backend == "numpy"
    warnings = [r for r in caplog.records if r.name == "ntgpy.codegen"]
    assert len(warnings) == 1 and str(missing) in warnings[0].getMessage()
    np.testing.assert_array_equal(m1.value(F), [[3.0, 8.0]])


def test_read_only_cache_is_used(cache_root, monkeypatch, caplog):
    """A complete cache where nothing can be written (simulated: the process may be root, for
    which permissions do not stop writes) is used as it is; a miss falls back to numpy."""
    m = PointwiseMap([sympy.sin(x) * y], [x, y])
    assert not m.cached

    def read_only(*args, **kwargs):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(cache.os, "utime", read_only)
    monkeypatch.setattr(cache, "_writable_dir", lambda: (_ for _ in ()).throw(
        codegen.CompilerUnavailable("the cache directory is not writable (read-only)")))
    before = {f: os.stat(cache_root / f).st_mtime_ns for f in _files(cache_root)}
    hit = PointwiseMap([sympy.sin(x) * y], [x, y])
    assert hit.cached and hit.backend == "c"
    np.testing.assert_array_equal(hit.value(F), m.value(F))
    assert {f: os.stat(cache_root / f).st_mtime_ns for f in _files(cache_root)} == before
    backend.warn_fallback.cache_clear()
    with caplog.at_level(logging.WARNING, logger="ntgpy.codegen"):
        miss = PointwiseMap([sympy.cos(x) * y], [x, y])
    assert miss.backend == "numpy" and "read-only" in caplog.text


@pytest.mark.parametrize("damage", ["library", "manifest"])
def test_corrupt_entry_is_detected_rebuilt_and_reported(cache_root, caplog, damage):
    exprs = [x**3 + sympy.exp(y)] if damage == "library" else [x**4 + sympy.exp(y)]
    good = PointwiseMap(exprs, [x, y]).value(F)
    (entry,) = {f.rsplit(".", 1)[0] for f in _files(cache_root, ".json")}
    path = cache_root / (entry + (".so" if damage == "library" else ".json"))
    # Replaced, not written in place: this process has the library mapped (as a crashed
    # writer or a disk error would leave it for the next process).
    (tmp := cache_root / "garbage").write_bytes(b"\x7fELF truncated")
    os.replace(tmp, path)
    with caplog.at_level(logging.WARNING, logger="ntgpy.codegen"):
        again = PointwiseMap(exprs, [x, y])
    assert not again.cached and "corrupt entry" in caplog.text and entry in caplog.text
    np.testing.assert_array_equal(again.value(F), good)
    assert PointwiseMap(exprs, [x, y]).cached   # repaired for later builds


def test_killed_compile_leaves_no_temporary_file(cache_root, tmp_path):
    """A build killed (SIGKILL) while its compiler runs leaves temporary files, which the next
    build on this host removes because their process is gone."""
    mark = tmp_path / "compiling"
    cc = tmp_path / "slow-cc"
    cc.write_text(f"#!/bin/sh\ntouch {mark}\nexec sleep 60\n")
    cc.chmod(0o755)
    code = textwrap.dedent("""
        import sympy
        from ntgpy.flat import PointwiseMap
        x = sympy.Symbol("x")
        PointwiseMap([sympy.tanh(x)], [x], codegen="c")
    """)
    env = dict(os.environ, CC=str(cc), PYTHONPATH=ROOT)
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not mark.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert mark.exists(), "the compiler never started"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)   # the build and its compiler (our own session)
        proc.wait()
    assert _files(cache_root, ".tmp.")          # what a killed build leaves ...
    PointwiseMap([sympy.cosh(x)], [x], codegen="c")
    assert not _files(cache_root, ".tmp.")      # ... is removed by the next build


def test_cache_honours_xdg_cache_home(tmp_path, monkeypatch):
    monkeypatch.delenv("NTGPY_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert codegen.cache_dir() == str(tmp_path / "xdg" / "ntgpy")
    PointwiseMap([x * y + 1], [x, y], codegen="numpy")
    assert _files(tmp_path / "xdg" / "ntgpy" / "cgen", ".json")
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")   # the spec: absolute paths only
    assert codegen.cache_dir() == os.path.join(os.path.expanduser("~"), ".cache", "ntgpy")


def test_clear_cache_and_size_cap(cache_root, monkeypatch):
    PointwiseMap([x * y], [x, y])
    assert _files(cache_root) and codegen.clear_cache() > 0 and not _files(cache_root)
    assert codegen.clear_cache() == 0
    # A cap of about one entry: older entries go first, the newest stays.
    maps = []
    for k in range(3):
        maps.append(PointwiseMap([x**(k + 2) * y], [x, y]))
        time.sleep(0.02)   # distinct manifest times
    one = sum(os.path.getsize(cache_root / f) for f in _files(cache_root)) / 3
    monkeypatch.setenv("NTGPY_CACHE_MAX_MB", str(1.5 * one / 2**20))
    newest = PointwiseMap([x**9 * y], [x, y])
    entries = {f.rsplit(".", 1)[0] for f in _files(cache_root)}
    assert len(entries) == 1
    assert sum(os.path.getsize(cache_root / f) for f in _files(cache_root)) <= 1.5 * one
    np.testing.assert_array_equal(newest.value(F), [F[0]**9 * F[1]])
    monkeypatch.setenv("NTGPY_CACHE_MAX_MB", "-1")
    with pytest.raises(ValueError, match="NTGPY_CACHE_MAX_MB"):
        PointwiseMap([x**10 * y], [x, y])


def test_manifest_records_the_library_hash(cache_root):
    PointwiseMap([x - y], [x, y])
    (manifest,) = _files(cache_root, ".json")
    record = json.loads((cache_root / manifest).read_text())
    lib = record["library"]
    assert os.path.getsize(cache_root / lib["file"]) == lib["size"]
    assert set(record["metadata"]["maps"][0]["structure"]) >= {"jac_fun", "hess_var2", "linear"}
