"""The assembled transcription cached next to the compiled maps (ntgpy.transcription_cache,
issue 13): bit-identical NLPs from the cache, keys that change with every input, the cache's
guarantees (corrupt entry rebuilt and reported, read-only cache used, a new process hits)."""

import dataclasses
import json
import logging
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import scipy.sparse as sp

from ntgpy import BSplineBasis, Constraint, OptimalControlProblem, codegen
from ntgpy.codegen import cache, products
from ntgpy.nlp import Transcription

from conftest import vdp_problem, vdp_system

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def cache_root(tmp_path, monkeypatch):
    monkeypatch.setenv("NTGPY_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("NTGPY_CACHE_MAX_MB", raising=False)
    return tmp_path / "cache" / "cgen"


def _same(a, b, what):
    """Equal bit for bit: arrays (dtype too), sparse matrices part by part, ClassProducts."""
    if sp.issparse(a):
        assert a.format == b.format and a.shape == b.shape, what
        for part in ("data", "indices", "indptr"):
            x, y = getattr(a, part), getattr(b, part)
            assert x.dtype == y.dtype and np.array_equal(x, y), (what, part)
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b), what
    elif isinstance(a, products.ClassProducts):
        assert a.shape == b.shape, what
        _same(a.sum_matrix, b.sum_matrix, what)
        for c, d in zip(a.classes, b.classes, strict=True):
            assert c[:3] == d[:3], what
            _same(c[3], d[3], what)
            _same(c[4], d[4], what)
    else:
        assert a == b, what


def assert_same_transcription(tr, ref):
    for f in dataclasses.fields(Transcription):
        if f.name != "blocks":
            _same(getattr(tr, f.name), getattr(ref, f.name), f.name)
    for b, c in zip(tr.blocks, ref.blocks, strict=True):
        _same(b.flag_matrix, c.flag_matrix, f"block {b.name} flag_matrix")
        assert b.first_row == c.first_row and b.has_cost == c.has_cost
        _same(b.cost_weights, c.cost_weights, "cost_weights")


def callback_outputs(problem, rng):
    """Every callback's output and both patterns at three points (one IPOPT iteration's)."""
    params = (rng.normal(size=(problem.system.nparams, problem.timepts.size))
              if problem.system.nparams else None)
    nlp = problem.nlp(params=params)
    out = [*nlp.jacobianstructure(), *nlp.hessianstructure()]
    for _ in range(3):
        x, lam = 0.3 * rng.normal(size=nlp.n), rng.normal(size=nlp.m)
        out += [np.array(nlp.objective(x)), nlp.constraints(x), nlp.gradient(x),
                nlp.jacobian(x), nlp.hessian(x, lam, 0.7)]
    return out


def test_cached_transcription_is_bit_identical(cache_root):
    cold = vdp_problem()
    warm = vdp_problem()
    assert not cold.transcription_cached and warm.transcription_cached
    assert_same_transcription(warm.transcription, cold.transcription)
    assert_same_transcription(warm.transcription,
                              Transcription.build(cold.transcription.blocks, cold.nvars))
    for a, b in zip(callback_outputs(cold, np.random.default_rng(1)),
                    callback_outputs(warm, np.random.default_rng(1)), strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)


def test_class_products_are_stored_too(cache_root, monkeypatch):
    """The per-class Hessian products of large problems (forced here on the paper's
    centralized problem) come back from the cache bit for bit, callbacks equal."""
    from ntgpy.models import chain_rhc

    monkeypatch.setattr(products, "CLASS_PRODUCTS_MIN", 0)
    cold, warm = chain_rhc.centralized_problem(), chain_rhc.centralized_problem()
    assert isinstance(warm.transcription.hessian_products, products.ClassProducts)
    assert not cold.transcription_cached and warm.transcription_cached
    assert_same_transcription(warm.transcription, cold.transcription)
    for a, b in zip(callback_outputs(cold, np.random.default_rng(2)),
                    callback_outputs(warm, np.random.default_rng(2)), strict=True):
        assert np.array_equal(a, b)


def _problem(cost=lambda x, u, p: 3 * x[0]**2 + 0.1 * u[0]**2, ntimepts=21, smoothness=2,
             quadrature="trapezoid", u_max=1.0):
    return OptimalControlProblem(
        vdp_system(0), BSplineBasis.uniform(0, 6, 8, 5, smoothness),
        np.linspace(0, 6, ntimepts), integral_cost=cost, quadrature=quadrature,
        initial=[Constraint.equality(lambda x, u, p: x, [1, 0], name="x0")],
        trajectory=[Constraint(lambda x, u, p: [u[0]], -u_max, u_max, name="u")])


def _hits(problem):
    maps = all(b.functions.cached for b in problem.transcription.blocks)
    return maps, problem.transcription_cached


@pytest.mark.parametrize("change, maps_hit, transcription_hit", [
    ({}, True, True),
    # a changed expression: new maps; the same structure, so the same chain rule
    ({"cost": lambda x, u, p: 3 * x[0]**3 + 0.1 * u[0]**2}, False, True),
    # ... and one with another structure (reads y only, not its derivatives): both new
    ({"cost": lambda x, u, p: 3 * x[0]**2}, False, False),
    # a changed numeric parameter, in the last bit: new maps
    ({"cost": lambda x, u, p: float(np.nextafter(3.0, 4.0)) * x[0]**2 + 0.1 * u[0]**2},
     False, True),
    # options: timepts, basis, quadrature change the transcription, not the maps
    ({"ntimepts": 22}, True, False),
    ({"smoothness": 3}, True, False),
    ({"quadrature": "simpson"}, True, False),
    # a bound is not part of either (set per solve)
    ({"u_max": 2.0}, True, True),
])
def test_each_input_changes_its_key(cache_root, change, maps_hit, transcription_hit):
    _problem()
    assert _hits(_problem(**change)) == (maps_hit, transcription_hit)


def test_key_covers_ntgpys_code(cache_root, monkeypatch, tmp_path):
    """Another version of the assembling code (here: nlp.py's bytes) is another entry; the
    digests are of the files as imported (CODE_DIGESTS, taken once: not re-read per build)."""
    from ntgpy import nlp, transcription_cache

    assert transcription_cache.CODE_DIGESTS == transcription_cache.code_digests()
    assert len(transcription_cache.CODE_DIGESTS) >= 3   # nlp, the bspline package, products
    p = vdp_problem()
    blocks = [(b.name, b.times, b.functions, b.has_cost, b.cost_weights, b.first_row)
              for b in p.transcription.blocks]
    key = transcription_cache.transcription_key(p.basis, p.system, blocks, p.nvars)
    assert transcription_cache.transcription_key(p.basis, p.system, blocks, p.nvars) == key
    edited = tmp_path / "nlp.py"
    edited.write_bytes(open(nlp.__file__, "rb").read() + b"\n# edited\n")
    monkeypatch.setattr(nlp, "__file__", str(edited))
    assert transcription_cache.code_digests() != transcription_cache.CODE_DIGESTS
    # what a process importing the edited code keys on
    monkeypatch.setattr(transcription_cache, "CODE_DIGESTS", transcription_cache.code_digests())
    assert transcription_cache.transcription_key(p.basis, p.system, blocks, p.nvars) != key


@pytest.mark.parametrize("damage", ["arrays", "manifest"])
def test_corrupt_entry_is_detected_rebuilt_and_reported(cache_root, caplog, damage):
    cold = vdp_problem()
    (entry,) = [f[:-5] for f in os.listdir(cache_root)
                if f.startswith("transcription-") and f.endswith(".json")]
    path = cache_root / (entry + (".arrays" if damage == "arrays" else ".json"))
    blob = bytearray(path.read_bytes())
    blob[len(blob) // 2] ^= 0xFF   # one flipped byte
    path.write_bytes(bytes(blob))
    with caplog.at_level(logging.WARNING, logger="ntgpy"):
        again = vdp_problem()
    assert not again.transcription_cached
    assert "corrupt entry" in caplog.text and entry in caplog.text
    assert_same_transcription(again.transcription, cold.transcription)
    assert vdp_problem().transcription_cached   # repaired


def test_read_only_cache_is_used_and_a_miss_still_builds(cache_root, monkeypatch):
    vdp_problem()
    monkeypatch.setattr(cache.os, "utime", lambda *a, **k: (_ for _ in ()).throw(
        OSError(30, "Read-only file system")))
    monkeypatch.setattr(cache, "_writable_dir", lambda: (_ for _ in ()).throw(
        codegen.CompilerUnavailable("the cache directory is not writable (read-only)")))
    before = {f: os.stat(cache_root / f).st_mtime_ns for f in os.listdir(cache_root)}
    assert vdp_problem().transcription_cached
    other = vdp_problem(ntimepts=17)   # a miss: assembled, not stored
    assert not other.transcription_cached and other.ncons > 0
    assert {f: os.stat(cache_root / f).st_mtime_ns for f in os.listdir(cache_root)} == before


def test_clear_cache_removes_the_arrays(cache_root):
    vdp_problem()
    assert any(f.endswith(".arrays") for f in os.listdir(cache_root))
    codegen.clear_cache()
    assert not os.listdir(cache_root)
    assert not vdp_problem().transcription_cached


def test_a_new_process_loads_it(tmp_path):
    """A second process builds nothing: no assembly, no flag matrix; its NLP is the first's."""
    code = textwrap.dedent("""
        import json, os, sys, numpy as np
        sys.path.insert(0, os.path.join(os.environ["ROOT"], "tests"))
        if os.environ.get("FORBID"):
            import ntgpy.nlp, ntgpy.transcription_cache as tc
            def forbidden(*a, **k):
                raise AssertionError("assembled on a cache hit")
            ntgpy.nlp.Transcription.build = tc.flag_collocation_matrix = forbidden
        from conftest import vdp_problem
        p = vdp_problem()
        nlp = p.nlp(params=np.linspace(0, 1, 31)[None])
        x = np.linspace(-0.5, 0.5, nlp.n); lam = np.linspace(-1, 1, nlp.m)
        print(json.dumps({"cached": p.transcription_cached, "g": nlp.gradient(x).tolist(),
                          "j": nlp.jacobian(x).tolist(), "h": nlp.hessian(x, lam, 0.5).tolist(),
                          "c": nlp.constraints(x).tolist()}))
    """)
    env = dict(os.environ, NTGPY_CACHE_DIR=str(tmp_path), PYTHONPATH=ROOT, ROOT=ROOT)
    runs = []
    for extra in ({}, {"FORBID": "1"}):
        out = subprocess.run([sys.executable, "-c", code], env=dict(env, **extra),
                             capture_output=True, text=True, check=False)
        assert out.returncode == 0, out.stderr
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    assert not runs[0].pop("cached") and runs[1].pop("cached")
    assert runs[0] == runs[1]   # floats through JSON's repr: bit for bit


def test_monolithic_coupled_maps_are_keyed_before_they_are_composed(cache_root):
    """A small coupled problem's monolithic maps (coupled.location_specs) are keyed on their
    parts: a cache hit never composes the N-agent expressions; they are composed when read,
    equal to a miss's; pickled with the key, so a worker's rebuild is a hit."""
    import pickle

    from ntgpy.codegen.pointwise import KeyedExpressions
    from ntgpy.models import chain_rhc, oscillator_chain

    cold = chain_rhc.centralized_problem()
    warm = chain_rhc.centralized_problem()
    keyed = [b.functions.exprs for b in warm.transcription.blocks]
    assert all(isinstance(e, KeyedExpressions) for e in keyed)
    assert all(e._values is None for e in keyed)   # not composed on the hit
    for b, c in zip(warm.transcription.blocks, cold.transcription.blocks, strict=True):
        assert b.functions.cached and tuple(b.functions.exprs) == tuple(c.functions.exprs)
    m = pickle.loads(pickle.dumps(warm.transcription.blocks[1].functions))
    assert m.cached and m.exprs.key == keyed[1].key
    # another coupling (the chain of 4) is another key
    other = chain_rhc.centralized_problem(oscillator_chain.ChainSetup(4))
    assert other.transcription.blocks[1].functions.exprs.key != keyed[1].key


def test_arrays_entries_round_trip(cache_root):
    """cache.build_entry(arrays=...) and load_arrays: every dtype and shape back bit for bit,
    read-only; an entry without arrays is not one of arrays."""
    arrays = {"f": np.array([0.1, -0.0, np.inf, np.nan]), "i": np.arange(7, dtype=np.int32),
              "b": np.array([[True, False], [False, True]]), "e": np.zeros((0, 3)),
              "t": np.arange(12.0).reshape(3, 4).T,   # not contiguous: stored as C order
              "n": np.arange(-3, 3, dtype=np.int64),  # held in 32 bits, given back in 64
              "w": np.array([1, 2**40], dtype=np.int64)}
    name = cache.entry_name("test", "round trip", compiled=False)
    assert cache.load_arrays(name) is None
    cache.build_entry(name, {"n": 5}, arrays=arrays)
    meta, got = cache.load_arrays(name)
    assert meta == {"n": 5} and set(got) == set(arrays)
    for k, a in arrays.items():
        assert got[k].dtype == a.dtype and got[k].shape == a.shape
        assert got[k].tobytes() == np.ascontiguousarray(a).tobytes()
        assert not got[k].flags.writeable
    plain = cache.entry_name("test", "no arrays", compiled=False)
    cache.build_entry(plain, {})
    assert cache.load_entry(plain) == (None, {}) and cache.load_arrays(plain) is None
    with pytest.raises(TypeError, match="dtype object"):
        cache.build_entry(cache.entry_name("test", "objects", compiled=False), {},
                          arrays={"o": np.array([None])})
