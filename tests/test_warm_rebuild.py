"""What a warm rebuild (issue 13) reads and makes, made cheaper without changing a number: the
cached arrays mapped rather than read, the Hessian products' 32-bit indices, the compiled
routines' wrappers as closures."""

import mmap
import os
import sys

import numpy as np
import pytest
import scipy.sparse as sp

from ntgpy.codegen import arrays_file, cache, products

from conftest import vdp_problem


@pytest.fixture
def cache_root(tmp_path, monkeypatch):
    monkeypatch.setenv("NTGPY_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("NTGPY_CACHE_MAX_MB", raising=False)
    return tmp_path / "cache" / "cgen"


def test_mapped_arrays_outlive_their_files_being_replaced_and_removed(cache_root):
    """Arrays loaded from an entry (views of the mapped file on POSIX) keep their values when
    the entry is published again (rename over it) and when the cache is cleared (unlink):
    ntgpy never writes an entry's files in place."""
    a = {"x": np.arange(1000.0), "i": np.arange(50, dtype=np.int64)}
    name = cache.entry_name("test", "mapped", compiled=False)
    cache.build_entry(name, {}, arrays=a)
    _, got = cache.load_arrays(name)
    assert not got["x"].flags.writeable and not got["i"].flags.writeable
    cache.build_entry(name, {}, arrays={"x": -np.arange(1000.0), "i": np.zeros(50, np.int64)})
    assert np.array_equal(cache.load_arrays(name)[1]["x"], -np.arange(1000.0))
    assert cache.clear_cache() > 0 and not os.listdir(cache_root)
    assert np.array_equal(got["x"], np.arange(1000.0))   # the first entry's, as loaded
    assert got["i"].dtype == np.int64 and np.array_equal(got["i"], np.arange(50))


@pytest.mark.skipif(os.name != "posix" or sys.version_info >= (3, 13),
                    reason="the open-files guard is for POSIX Pythons before 3.13")
def test_a_low_open_files_limit_reads_instead_of_mapping(cache_root, monkeypatch):
    """Mappings hold a descriptor each before Python 3.13: below MAP_MIN_OPEN_FILES the
    file is read; the same arrays either way."""
    import resource

    a = {"x": np.linspace(0.0, 1.0, 300), "i": np.arange(40, dtype=np.int32)}
    name = cache.entry_name("test", "limit", compiled=False)
    cache.build_entry(name, {}, arrays=a)
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    got = {}
    for limit, base in ((arrays_file.MAP_MIN_OPEN_FILES, mmap.mmap),
                        (arrays_file.MAP_MIN_OPEN_FILES - 1, bytes)):
        monkeypatch.setattr(resource, "getrlimit", lambda which, limit=limit: (limit, hard))
        got[base] = cache.load_arrays(name)[1]
        owner = got[base]["x"]
        while isinstance(owner, np.ndarray):   # the memory the array views
            owner = owner.base
        assert isinstance(owner.obj if isinstance(owner, memoryview) else owner, base)
    for k, v in a.items():
        assert got[mmap.mmap][k].tobytes() == got[bytes][k].tobytes() == v.tobytes()


def test_truncated_arrays_file_is_corrupt_not_mapped(cache_root, caplog):
    """A file of another size than recorded is reported and rebuilt (not mapped, so a short
    file cannot fault on access)."""
    name = cache.entry_name("test", "short", compiled=False)
    cache.build_entry(name, {}, arrays={"x": np.arange(100.0)})
    (path,) = [p for p in cache_root.iterdir() if p.suffix == ".arrays"]
    path.write_bytes(path.read_bytes()[:-8])
    assert cache.load_arrays(name) is None
    assert "corrupt entry" in caplog.text


def test_hessian_products_have_32_bit_indices_and_the_same_products(cache_root):
    """B's indices are 32-bit where they fit; B r is bit for bit the product with 64-bit
    indices (scipy's loop is the same, in the same order: tolerance 0)."""
    tr = vdp_problem().transcription
    B = tr.hessian_products
    assert isinstance(B, sp.csc_array)
    assert B.indices.dtype == np.int32 and B.indptr.dtype == np.int32
    B64 = sp.csc_array((B.data, B.indices.astype(np.int64), B.indptr.astype(np.int64)),
                       shape=B.shape)
    r = np.random.default_rng(3).normal(size=B.shape[1])
    assert (B @ r).tobytes() == (B64 @ r).tobytes()
    warm = vdp_problem()   # loaded from the cache: the indices as stored
    assert warm.transcription_cached
    assert warm.transcription.hessian_products.indices.dtype == np.int32
    assert products.CLASS_PRODUCTS_MIN < 2**31


def test_routine_wrappers_check_their_outputs(cache_root):
    """The compiled routines (closures, no text compiled per routine) take exactly their
    outputs, fill and return them, and are named after their C routine."""
    m = vdp_problem().transcription.blocks[1].functions
    F = np.linspace(-1.0, 1.0, 4 * len(m.variables)).reshape(len(m.variables), 4)
    P = np.ones((len(m.params), 4))
    value = m.value_routine
    assert value.backend == "c" and value.__name__.endswith("_value")
    out = value.new_buffer(4)
    assert value(F, P, out) is out
    with pytest.raises(TypeError):
        value(F, P)
    with pytest.raises(TypeError):
        value(F, P, out, out)
    deriv = m.derivatives_routine
    jout, hout = deriv.new_buffer(4)
    res = deriv(F, P, jout, hout)
    assert res[0] is jout and res[1] is hout
    # the slow path (a non-contiguous F, converted) agrees
    assert np.array_equal(value(np.asfortranarray(F), P, value.new_buffer(4)), out)
