"""The arrays file of a cache entry (:mod:`ntgpy.codegen.cache`): its bytes and their reading.

One file of aligned arrays per entry, described by the entry's manifest (each array's dtype,
shape, offset and stored dtype; the file's size and CRC-32): ``arrays_bytes`` writes it,
``read_arrays`` gives the arrays back bit for bit, read-only, from a mapping of the file where
that is safe (``mapped_file``).
"""

from __future__ import annotations

import mmap
import os
import sys
import zlib

import numpy as np

if os.name == "posix":
    import resource

__all__ = ["ALIGN", "MAP_MIN_OPEN_FILES", "arrays_bytes", "mapped_file", "read_arrays"]

#: bytes: every array of an arrays file starts at a multiple
ALIGN = 64


def read_arrays(path, record):
    """The arrays of an arrays file, read-only, checked against ``record``.

    The file's check is its size and CRC-32 (zlib; 2.6x faster than SHA-256 here: 0.8 against
    2.1 ms for the paper's centralized problem's 2 MB): accidental damage, a torn write or a
    disk error, is what it guards against, as the libraries' hashes do (whoever can write the
    directory can rewrite a manifest too).

    On POSIX the file is mapped (:func:`mapped_file`), not read: its pages come from the page
    cache as they are, where ``read`` copied them into new memory (1.3-2 ms of the paper's
    centralized warm build in a new process, against ~0.1). The arrays held in their stored
    dtype are views of the mapping (read-only), which lives as long as they do. That is safe
    because an entry's files are never written in place: they are published by ``rename``
    and removed by ``unlink`` (the size cap, :func:`ntgpy.codegen.clear_cache`), neither of
    which changes a mapped file's pages; a file truncated in place by something else would
    fault.
    """
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        mapped = mapped_file(fh) if size > 0 and size == record["size"] else None
        buf: bytes | mmap.mmap = fh.read() if mapped is None else mapped
    if len(buf) != record["size"] or zlib.crc32(buf) != record["crc32"]:
        raise ValueError(f"{os.path.basename(path)} differs from its manifest (size or CRC-32)")
    out = {}
    for key, (dtype, shape, offset, stored) in record["arrays"].items():
        a = np.frombuffer(buf, stored, int(np.prod(shape, dtype=np.int64)), offset)
        if stored != dtype:   # an integer array held in 32 bits
            a = a.astype(dtype)
            a.setflags(write=False)
        out[key] = a.reshape(shape)
    return out


#: Below this soft limit of open files (``RLIMIT_NOFILE``) an arrays file is read, not mapped,
#: on Pythons before 3.13: their mappings hold a file descriptor each (:func:`mapped_file`).
MAP_MIN_OPEN_FILES = 8192


def mapped_file(fh):
    """The open file ``fh`` mapped read-only, or None where it is better read.

    A mapping holds no file descriptor with Python >= 3.13 (``trackfd=False``); before, it
    holds one as long as arrays viewing it live (one per loaded transcription), so it is
    used only where the soft limit of open files is at least :data:`MAP_MIN_OPEN_FILES`
    (a process holding thousands of problems must not run out of descriptors). Not on other
    systems: there a mapped file cannot be replaced or removed.
    """
    if os.name != "posix":
        return None
    kw: dict = {}
    if sys.version_info >= (3, 13):
        kw["trackfd"] = False
    elif resource.getrlimit(resource.RLIMIT_NOFILE)[0] < MAP_MIN_OPEN_FILES:
        return None
    return mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ, **kw)


def arrays_bytes(arrays):
    """The bytes of an arrays file and its manifest record (without size and check).

    64-bit integers that fit in 32 bits are held in 32 (the Hessian products' indices: a
    fifth of the paper's centralized problem's entry) and given back in 64.
    """
    parts, table, offset = [], {}, 0
    for key, a in arrays.items():
        a = np.ascontiguousarray(a)
        if a.dtype.hasobject:
            raise TypeError(f"array {key!r} has dtype object; only plain numbers are stored")
        dtype = a.dtype.str
        if (a.dtype.kind in "iu" and a.itemsize > 4 and a.size
                and a.min() >= -2**31 and a.max() < 2**31):
            a = a.astype(np.int32)
        pad = -offset % ALIGN
        parts += [b"\0" * pad, a.tobytes()]
        offset += pad
        table[key] = [dtype, list(a.shape), offset, a.dtype.str]
        offset += a.nbytes
    return b"".join(parts), {"arrays": table}
