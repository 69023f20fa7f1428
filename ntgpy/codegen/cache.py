"""Compiler discovery and the on-disk cache of generated code (layer 2, :mod:`ntgpy.codegen`).

Entries
    An entry is ``<cache_dir()>/cgen/<stem>-<digest>.json`` (the *manifest*: metadata such as
    the sparsity structure of a :class:`ntgpy.flat.PointwiseMap`, generated numpy source, and
    the size and SHA-256 of the library) and, for C, ``<stem>-<digest>.so`` (plus its source,
    ``.c``, kept for reading) and, for an entry of arrays (:func:`build_entry` with
    ``arrays``, :func:`load_arrays`), ``<stem>-<digest>.arrays``: the arrays' bytes, each
    array's dtype, shape and offset in the manifest (with its size and CRC-32). The digest is
    a SHA-256 of the caller's key text, the generator version, the platform and, for C, the
    compiler command and flags.
    The manifest is published last, so an entry is complete exactly when its manifest exists;
    a manifest that does not parse or a library or arrays file whose size or hash differs from
    it is *corrupt*: it is reported (logger ``ntgpy.codegen``, warning) and rebuilt.

Directory
    ``$NTGPY_CACHE_DIR``, else ``$XDG_CACHE_HOME/ntgpy``, else ``~/.cache/ntgpy`` (the XDG base
    directory specification's default). Reading needs no write access: a complete cache on a
    read-only file system is used as it is; only a miss needs a writable directory.

Builds
    Every build writes to temporary names carrying the host, the process id and a random
    token, and publishes with :func:`os.replace`, so processes building one entry at once do
    not collide. Temporary files of a build that was interrupted are removed by its ``finally``;
    those of a process that was killed (SIGKILL, power loss) are removed by the next build on
    the same host, which deletes temporary files whose process no longer exists.

Size cap
    After each build the cache is pruned to ``$NTGPY_CACHE_MAX_MB`` megabytes (default 1024),
    least recently used entries first (a hit refreshes an entry's manifest time where the file
    system allows). :func:`clear_cache` removes every entry.

Compiler
    ``$CC`` (split like a shell command line, so ``"ccache gcc"`` works), else the compiler
    Python was built with (``sysconfig``), ``cc``, ``gcc`` or ``clang``, whichever is found
    first; flags ``-O1 -std=c99 -fPIC -shared -fno-fast-math -fno-math-errno
    -ffp-contract=off`` (no reassociation and no fused multiply-adds, so results match numpy to
    a few ulp; ``-fno-math-errno`` only stops libm from setting ``errno``, which lets ``sqrt``
    compile to one instruction) plus ``$NTGPY_CFLAGS``; a large source compiles at ``-Og``, in
    translation units at once, linked into one library (:mod:`ntgpy.codegen.units`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import platform
import re
import secrets
import shlex
import shutil
import socket
import subprocess
import sys
import sysconfig
import time
import zlib
from typing import cast

import numpy as np

from .arrays_file import arrays_bytes, read_arrays
from .units import compile_units

__all__ = ["CodegenError", "CompilerUnavailable", "UnsupportedExpression", "build_entry",
           "c_available", "cache_dir", "cflags", "clear_cache", "compile_library",
           "compiler_command", "entry_name", "load_arrays", "load_entry"]

log = logging.getLogger("ntgpy.codegen")
build_log = logging.getLogger("ntgpy.build")  # INFO: each compiler run and its time

# Bump when the generated code, its interface or the build changes: it is part of every key.
GENERATOR_VERSION = "5"
# -O1: generated loops run as fast as at -O2 (bench: 19.9 vs 20.0 µs per derivatives call on the
# paper's map) and compile ~40 % faster (0.19 vs 0.33 s for that map).
_BASE_CFLAGS = ("-O1", "-std=c99", "-fPIC", "-shared",
                # -fno-fast-math re-enables errno handling, so -fno-math-errno must follow it.
                "-fno-fast-math", "-fno-math-errno", "-ffp-contract=off")
_DEFAULT_MAX_MB = 1024
_TMP = re.compile(r"\.(?P<host>[^.]+)-(?P<pid>\d+)-[0-9a-f]+\.tmp\.")


class CompilerUnavailable(RuntimeError):
    """The C back end cannot build here: no working C compiler, or no writable cache directory."""


class UnsupportedExpression(ValueError):
    """An expression has no C translation (SymPy's C99 printer does not support it)."""


class CodegenError(RuntimeError):
    """A working C compiler rejected the generated source (a bug in :mod:`ntgpy.codegen`)."""


# -- compiler -----------------------------------------------------------------------------------
def compiler_command() -> list[str]:
    """The C compiler command line, as a list of strings.

    ``$CC`` if set (split like a shell command), else the first of the compiler Python was built
    with, ``cc``, ``gcc`` and ``clang`` that is on ``PATH``.

    Raises
    ------
    CompilerUnavailable
        If ``$CC`` names a program that is not found, or no candidate is found.
    """
    env = os.environ.get("CC", "").strip()
    if env:
        cmd = shlex.split(env)
        if shutil.which(cmd[0]) is None:
            raise CompilerUnavailable(f"CC={env!r}: {cmd[0]!r} not found")
        return cmd
    candidates = []
    sys_cc = sysconfig.get_config_var("CC")
    if sys_cc and sys_cc.split():
        candidates.append(sys_cc.split()[0])  # a program name: no quoting to undo
    candidates += ["cc", "gcc", "clang"]
    for c in candidates:
        if shutil.which(c) is not None:
            return [c]
    raise CompilerUnavailable(f"no C compiler found (tried $CC, {', '.join(candidates)})")


def cflags() -> list[str]:
    """The compiler flags: the fixed ones of the module docstring, then ``$NTGPY_CFLAGS``."""
    extra = os.environ.get("NTGPY_CFLAGS", "").strip()
    return list(_BASE_CFLAGS) + (shlex.split(extra) if extra else [])


def c_available() -> bool:
    """Whether a C compiler is on ``PATH`` (a cheap check; nothing is run).

    A compiler that is found but does not work (say, no C library headers) is only detected
    when a build runs it, which then raises :class:`CompilerUnavailable`.
    """
    try:
        compiler_command()
    except CompilerUnavailable:
        return False
    return True


def _run(cmd):
    try:
        return subprocess.run(cmd, capture_output=True, text=True, check=False)
    except OSError as exc:  # not found, not executable
        raise CompilerUnavailable(f"cannot run the C compiler {cmd[0]!r}: {exc}") from exc


def _check_compiler_works(cmd, flags, directory):
    """Raise CompilerUnavailable if the compiler cannot build a trivial libm-using library."""
    src, out = _tmp_name(os.path.join(directory, "probe"), "c"), None
    out = src[:-2] + ".so"
    try:
        with open(src, "w") as fh:
            fh.write("#include <math.h>\ndouble ntgpy_probe(double x) { return sin(x); }\n")
        res = _run(cmd + flags + ["-o", out, src, "-lm"])
    finally:
        _remove(src, out)
    if res.returncode != 0:
        raise CompilerUnavailable(f"the C compiler {shlex.join(cmd)!r} does not work:\n"
                                  f"{res.stderr[-2000:]}")


# -- directory ----------------------------------------------------------------------------------
def cache_dir() -> str:
    """The cache root: ``$NTGPY_CACHE_DIR``, ``$XDG_CACHE_HOME/ntgpy`` or ``~/.cache/ntgpy``.

    Entries live in its ``cgen`` subdirectory. Nothing is created here.
    """
    root = os.environ.get("NTGPY_CACHE_DIR")
    if not root:
        xdg = os.environ.get("XDG_CACHE_HOME")
        base = xdg if xdg and os.path.isabs(xdg) else os.path.join(os.path.expanduser("~"),
                                                                   ".cache")
        root = os.path.join(base, "ntgpy")
    return root


def _entries_dir():
    return os.path.join(cache_dir(), "cgen")


def _writable_dir():
    path = _entries_dir()
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as exc:
        raise CompilerUnavailable(
            f"cannot create the cache directory {path!r} ({exc}); set NTGPY_CACHE_DIR or "
            f"XDG_CACHE_HOME to a writable directory") from exc
    if not os.access(path, os.W_OK | os.X_OK):
        raise CompilerUnavailable(f"the cache directory {path!r} is not writable; set "
                                  f"NTGPY_CACHE_DIR or XDG_CACHE_HOME")
    return path


def clear_cache() -> int:
    """Remove every cache entry (and leftover temporary files).

    Returns
    -------
    int
        The number of files removed.
    """
    path = _entries_dir()
    try:
        names = os.listdir(path)
    except FileNotFoundError:
        return 0
    for n in names:
        _remove(os.path.join(path, n))
    return len(names)


def _max_bytes():
    raw = os.environ.get("NTGPY_CACHE_MAX_MB", "").strip()
    if not raw:
        return _DEFAULT_MAX_MB * 2**20
    try:
        mb = float(raw)
    except ValueError:
        raise ValueError(f"NTGPY_CACHE_MAX_MB must be a number of megabytes, got {raw!r}") from None
    if not mb > 0:
        raise ValueError(f"NTGPY_CACHE_MAX_MB must be positive, got {raw!r}")
    return int(mb * 2**20)


def _prune(directory, keep):
    """Delete least recently used entries until the directory holds at most the size cap.

    An entry's age is its manifest's modification time (refreshed on hits); ``keep`` (the
    entry just built) is never deleted.
    """
    limit = _max_bytes()
    groups = {}
    with os.scandir(directory) as it:
        for e in it:
            if _TMP.search(e.name) or "." not in e.name:
                continue
            try:
                st = e.stat()
            except FileNotFoundError:
                continue
            g = groups.setdefault(e.name.split(".", 1)[0], [0, 0.0, []])
            g[0] += st.st_size
            g[2].append(e.path)
            if e.name.endswith(".json"):
                g[1] = st.st_mtime
    total = sum(g[0] for g in groups.values())
    for name, (size, _, paths) in sorted(groups.items(), key=lambda kv: kv[1][1]):
        if total <= limit:
            break
        if name == keep:
            continue
        _remove(*paths)
        total -= size
        log.info("ntgpy.codegen cache: removed %s (%d bytes) to stay under %d bytes",
                 name, size, limit)


# -- temporary files ----------------------------------------------------------------------------
def _tmp_name(base, suffix):
    host = re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname()) or "host"
    return f"{base}.{host}-{os.getpid()}-{secrets.token_hex(6)}.tmp.{suffix}"


def _remove(*paths):
    for p in paths:
        try:
            os.remove(p)
        except FileNotFoundError:
            pass
        except OSError as exc:
            log.debug("cannot remove %s: %s", p, exc)


def _sweep(directory):
    """Remove temporary files left by processes of this host that no longer exist."""
    host = re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname()) or "host"
    for n in os.listdir(directory):
        m = _TMP.search(n)
        if m is None or m["host"] != host:
            continue
        pid = int(m["pid"])
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            _remove(os.path.join(directory, n))
        except PermissionError:  # another user's live process
            pass


# -- entries ------------------------------------------------------------------------------------
def entry_name(stem: str, key: str, compiled: bool = True) -> str:
    """File-name stem ``<stem>-<digest>`` of the entry for ``key`` (a str).

    The digest covers ``key``, the generator version, the platform and, when ``compiled``,
    the compiler command and flags (so another compiler or ``$NTGPY_CFLAGS`` is another
    entry).

    Raises
    ------
    CompilerUnavailable
        ``compiled`` and no C compiler is found.
    """
    parts = [GENERATOR_VERSION, sys.platform, platform.machine()]
    if compiled:
        parts += [shlex.join(compiler_command()), shlex.join(cflags())]
    digest = hashlib.sha256("\0".join(parts + [key]).encode()).hexdigest()[:32]
    return f"{re.sub(r'[^A-Za-z0-9_]', '_', stem)}-{digest}"


def _sha256(path):
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def load_entry(name: str) -> tuple[str | None, dict] | None:
    """The complete entry ``name``: ``(library path or None, metadata dict)``, or None.

    None when there is no manifest (a miss). A corrupt entry (manifest that does not parse, a
    library or arrays file missing or of another size or hash than recorded) is reported as a
    warning on the ``ntgpy.codegen`` logger and also gives None, so that the caller rebuilds
    it. Never writes, except to refresh the manifest's time for the size cap where that is
    allowed.
    """
    hit = _load(name)
    return None if hit is None else hit[:2]


def load_arrays(name: str) -> tuple[dict, dict[str, np.ndarray]] | None:
    """The complete entry ``name`` of arrays: ``(metadata, {key: read-only array})``, or None.

    As :func:`load_entry` (a miss or a corrupt entry, reported, give None); the arrays are
    those given to :func:`build_entry`, bit for bit (the file checked by its size and CRC-32).
    """
    hit = _load(name)
    if hit is None:
        return None
    if hit[2] is None:
        log.warning("ntgpy.codegen cache: corrupt entry %s (no arrays recorded); rebuilding it",
                    name)
        return None
    return hit[1], hit[2]


def _load(name):
    """``(library path, metadata, arrays or None)`` of a complete entry, or None."""
    directory = _entries_dir()
    manifest = os.path.join(directory, name + ".json")
    try:
        with open(manifest) as fh:
            text = fh.read()
    except FileNotFoundError:
        return None
    except OSError as exc:
        log.warning("ntgpy.codegen cache: cannot read %s (%s); rebuilding", manifest, exc)
        return None
    except UnicodeDecodeError:   # a damaged manifest
        text = None
    try:
        if text is None:
            raise ValueError("the manifest is not UTF-8 text")
        record = json.loads(text)
        meta, lib, data = record["metadata"], record.get("library"), record.get("data")
        if lib is not None:
            path = os.path.join(directory, lib["file"])
            if os.path.getsize(path) != lib["size"] or _sha256(path) != lib["sha256"]:
                raise ValueError(f"{lib['file']} differs from its manifest (size or SHA-256)")
            lib = path
        if data is not None:
            data = read_arrays(os.path.join(directory, data["file"]), data)
    except (ValueError, KeyError, TypeError, OSError) as exc:
        log.warning("ntgpy.codegen cache: corrupt entry %s (%s); rebuilding it", name,
                    f"{type(exc).__name__}: {exc}")
        return None
    try:
        os.utime(manifest)
    except OSError:  # read-only cache: used as it is
        pass
    return lib, meta, data


def build_entry(name: str, metadata: object, source: str | None = None,
                arrays: dict[str, np.ndarray] | None = None) -> str | None:
    """Publish the entry ``name``, compiling ``source`` (C) first when given; its library path.

    ``metadata`` (JSON-serialisable) goes into the manifest, which is written last; ``arrays``
    (numpy arrays of numbers, by key) into the entry's arrays file, read back by
    :func:`load_arrays`. Prunes the cache to its size cap afterwards.

    Returns
    -------
    str or None
        The shared library (None without ``source``).

    Raises
    ------
    CompilerUnavailable
        No working compiler, or the cache directory is not writable (for ``source``; without
        it an unwritable cache only skips caching).
    CodegenError
        A working compiler rejected ``source``.
    """
    try:
        directory = _writable_dir()
    except CompilerUnavailable:
        if source is not None:
            raise
        log.debug("ntgpy.codegen cache: not writable; %s not cached", name)
        return None
    _sweep(directory)
    base = os.path.join(directory, name)
    record = {"metadata": metadata, "library": None}
    tmp_c = _tmp_name(base, "c")
    tmp_lib, tmp_json = tmp_c[:-2] + ".so", tmp_c[:-2] + ".json"
    tmp_arrays = tmp_c[:-2] + ".arrays"
    lib = None
    try:
        if source is not None:
            cmd, flags = compiler_command(), cflags()
            with open(tmp_c, "w") as fh:
                fh.write(source)
            w0 = time.perf_counter()
            res = compile_units(cmd, flags, source, tmp_c, tmp_lib, _run)
            build_log.info("compiled %s (%d bytes of C) in %.3g s: %s", name, len(source),
                           time.perf_counter() - w0, "ok" if res.returncode == 0 else "failed")
            if res.returncode != 0:
                _check_compiler_works(cmd, flags, directory)
                failed = base + ".failed.c"
                os.replace(tmp_c, failed)
                raise CodegenError(
                    f"the C compiler rejected the generated source (kept in {failed}):\n"
                    f"{shlex.join(res.args)}\n{res.stderr[-4000:]}")
            record["library"] = {"file": name + ".so", "size": os.path.getsize(tmp_lib),
                                 "sha256": _sha256(tmp_lib)}
            os.replace(tmp_c, base + ".c")  # kept for reading; the library is what counts
            os.replace(tmp_lib, base + ".so")
            lib = base + ".so"
        if arrays is not None:
            blob, data = arrays_bytes(arrays)
            with open(tmp_arrays, "wb") as fh:
                fh.write(blob)
            data.update(file=name + ".arrays", size=len(blob),
                        crc32=zlib.crc32(blob))
            record["data"] = data
            os.replace(tmp_arrays, base + ".arrays")
        with open(tmp_json, "w") as fh:
            json.dump(record, fh)
        os.replace(tmp_json, base + ".json")
    except OSError as exc:
        raise CompilerUnavailable(f"cannot write to the cache directory {directory!r}: "
                                  f"{exc}") from exc
    finally:
        _remove(tmp_c, tmp_lib, tmp_json, tmp_arrays)
    _prune(directory, keep=name)
    return lib


def compile_library(source: str, stem: str) -> tuple[str, bool]:
    """Build (or find in the cache) the shared library of a C ``source``.

    Parameters
    ----------
    source : str
        Complete C source (include ``ntgpy.codegen.cprint.C_HEADER`` for ``<math.h>`` and the
        ``M_*`` constants).
    stem : str
        File-name prefix in the cache.

    Returns
    -------
    path : str
        The shared library, to load with :class:`ctypes.CDLL`.
    compiled : bool
        Whether this call ran the compiler (False: found in the cache).

    Raises
    ------
    CompilerUnavailable, CodegenError
        As :func:`build_entry`.
    """
    name = entry_name(stem, source)
    hit = load_entry(name)
    if hit is not None and hit[0] is not None:
        return hit[0], False
    return cast(str, build_entry(name, {}, source)), True  # a library: a source was given
