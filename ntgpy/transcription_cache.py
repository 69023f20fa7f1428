"""The assembled transcription of a problem, cached next to its compiled maps (layer 3).

Assembling :class:`ntgpy.nlp.Transcription` (the flag collocation matrices and the sparse
chain rule) was most of a warm build: 18 of the 50 ms of the paper's centralized problem, 8-17
of the car's 16-29 ms. It is a deterministic function of

* each block's flag collocation matrix, itself a function of the basis's output spaces
  (degree, smoothness, breakpoints of each), the system's ``flag_index``, ``noutputs`` and the
  block's times (:func:`ntgpy.nlp.flag_collocation_matrix`);
* each block's name, points, ``has_cost``, ``cost_weights``, ``first_row`` and the structure of
  its pointwise map (``jac_fun``, ``jac_var``, ``hess_fun``, ``hess_var``, ``hess_var2``, its
  numbers of variables and functions), and ``nvars``;
* the code that computes it: :mod:`ntgpy.nlp`, :mod:`ntgpy.bspline` and
  :mod:`ntgpy.codegen.products` (their files' bytes, every file of a package, as imported:
  :data:`CODE_DIGESTS`), numpy's and scipy's versions.

Cache key
    A SHA-256 of exactly those (the arrays' dtypes, shapes and bytes: exact numbers), so any
    change of the basis, the timepts, the quadrature weights, the costs' and constraints'
    structure or of that code is another entry; :func:`ntgpy.codegen.cache.entry_name` adds
    the generator version and the platform. Nothing of the user's code is trusted.

Entry
    The transcription's arrays, bit for bit (:func:`ntgpy.codegen.cache.load_arrays`; the
    sparse matrices as their ``data``, ``indices`` and ``indptr``), with the cache's
    guarantees: atomic publication, a corrupt entry reported and rebuilt, a read-only cache
    used as it is, the size cap and :func:`ntgpy.codegen.clear_cache`.
"""

from __future__ import annotations

import hashlib
import logging
import os
import sys
from collections.abc import Sequence
from dataclasses import fields
from typing import cast

import numpy as np
import scipy
import scipy.sparse as sp

from . import bspline, nlp
from .bspline import BSplineBasis, BSplineProduct
from .codegen import products
from .codegen.cache import build_entry, entry_name, load_arrays
from .codegen.products import ClassProducts
from .flat import FlatSystem
from .nlp import CollocationBlock, Transcription, flag_collocation_matrix

__all__ = ["CODE_DIGESTS", "cached_transcription", "code_digests", "transcription_key"]

log = logging.getLogger("ntgpy.build")

_STRUCTURE = ("jac_fun", "jac_var", "hess_fun", "hess_var", "hess_var2")
# the Transcription's fields held in an entry (blocks, nvars and ncons are rebuilt/checked)
_FIELDS = tuple(f.name for f in fields(Transcription) if f.name not in ("blocks", "nvars",
                                                                       "ncons"))


def transcription_key(basis: BSplineBasis | BSplineProduct, system: FlatSystem,
                      locations: Sequence[tuple], nvars: int) -> str:
    """Text (a SHA-256 in hex) identifying the transcription of ``locations`` (module doc).

    Parameters are those of :func:`cached_transcription`.
    """
    h = hashlib.sha256()

    def add(*items):
        for it in items:
            if isinstance(it, np.ndarray):
                a = np.ascontiguousarray(it)
                h.update(f"<{a.dtype.str}{a.shape}>".encode())
                h.update(a.tobytes())
            else:
                h.update(f"<{it!r}>".encode())

    add("transcription", np.__version__, scipy.__version__, sys.version_info[:2])
    for digest in CODE_DIGESTS:   # the code computing the arrays
        h.update(digest)
    noutputs = cast(int, system.noutputs)     # an int once the FlatSystem is built
    for b in basis.output_bases(noutputs):
        add(type(b).__name__, b.degree, b.smoothness, b.breakpoints)
    add(tuple(system.flag_index), noutputs, int(nvars))
    for name, times, fun, has_cost, weights, first_row in locations:
        add(str(name), np.asarray(times, dtype=float), bool(has_cost),
            np.asarray(weights, dtype=float), int(first_row), len(fun.variables), int(fun.nfun),
            *(np.asarray(getattr(fun, k)) for k in _STRUCTURE))
    return h.hexdigest()


def code_digests(modules=None) -> tuple[bytes, ...]:
    """SHA-256 of each source file of ``modules`` (default: those computing a transcription,
    :mod:`ntgpy.nlp`, :mod:`ntgpy.bspline` and :mod:`ntgpy.codegen.products`), in order."""
    out = []
    for path in _code_files((nlp, bspline, products) if modules is None else modules):
        with open(path, "rb") as fh:
            out.append(hashlib.sha256(fh.read()).digest())
    return tuple(out)


def _code_files(modules):
    """The source files of ``modules``: a module's file, or every file of a package."""
    for mod in modules:
        path = str(mod.__file__)
        if os.path.basename(path).startswith("__init__."):
            folder = os.path.dirname(path)
            yield from sorted(os.path.join(folder, f) for f in os.listdir(folder)
                              if f.endswith(".py"))
        else:
            yield path


#: :func:`code_digests` of the code computing a transcription, taken once, as this module is
#: imported (after those modules): the code that runs, where reading the files at each build
#: (0.3 ms of the paper's centralized warm build) could key code edited since on disk.
CODE_DIGESTS = code_digests()


def cached_transcription(basis: BSplineBasis | BSplineProduct, system: FlatSystem,
                         locations: Sequence[tuple], nvars: int) -> tuple[Transcription, bool]:
    """The :class:`~ntgpy.nlp.Transcription` of ``locations``, from the cache when there.

    Parameters
    ----------
    basis : BSplineBasis or BSplineProduct
    system : FlatSystem
        Its ``flag_index`` and ``noutputs`` give the flag collocation matrices.
    locations : sequence of (name, times, functions, has_cost, cost_weights, first_row)
        Each block's fields but its flag matrix (:class:`~ntgpy.nlp.CollocationBlock`).
    nvars : int

    Returns
    -------
    transcription : Transcription
        Equal, array for array and bit for bit, to ``Transcription.build`` of the blocks with
        their :func:`~ntgpy.nlp.flag_collocation_matrix`.
    cached : bool
        Whether it was loaded from the cache (no assembly).
    """
    locations = [tuple(loc) for loc in locations]
    name = entry_name("transcription", transcription_key(basis, system, locations, nvars),
                      compiled=False)
    hit = load_arrays(name)
    if hit is not None:
        try:
            return _decode_transcription(hit[0], hit[1], locations, nvars), True
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            log.warning("ntgpy.codegen cache: corrupt entry %s (%s: %s); rebuilding it", name,
                        type(exc).__name__, exc)
    blocks = [CollocationBlock(name=loc, times=times,
                               flag_matrix=flag_collocation_matrix(basis, system, times),
                               functions=fun, has_cost=has_cost, cost_weights=weights,
                               first_row=first_row)
              for loc, times, fun, has_cost, weights, first_row in locations]
    tr = Transcription.build(blocks, nvars)
    arrays: dict[str, np.ndarray] = {}
    meta: dict = {"ncons": tr.ncons, "fields": {}}
    for k in _FIELDS:
        meta["fields"][k] = _encode(getattr(tr, k), k, arrays)
    meta["blocks"] = [_encode(b.flag_matrix, f"block{i}", arrays) for i, b in enumerate(blocks)]
    build_entry(name, meta, arrays=arrays)
    return tr, False


def _decode_transcription(meta, arrays, locations, nvars):
    blocks = tuple(CollocationBlock(name=loc, times=times,
                                    flag_matrix=_decode(m, f"block{i}", arrays), functions=fun,
                                    has_cost=has_cost, cost_weights=weights, first_row=first_row)
                   for i, ((loc, times, fun, has_cost, weights, first_row), m)
                   in enumerate(zip(locations, meta["blocks"], strict=True)))
    ncons = sum(b.nrows for b in blocks)
    if ncons != meta["ncons"]:
        raise ValueError(f"{meta['ncons']} constraint rows recorded, {ncons} expected")
    return Transcription(blocks=blocks, nvars=int(nvars), ncons=ncons,
                         **{k: _decode(meta["fields"][k], k, arrays) for k in _FIELDS})


# -- values as (JSON metadata, arrays) ----------------------------------------------------------
def _encode(value, key, arrays):
    """Metadata of ``value`` (an array, a CSR/CSC matrix, ClassProducts or slices); its arrays
    go into ``arrays`` under keys starting with ``key``."""
    if isinstance(value, np.ndarray):
        arrays[key] = value
        return {"kind": "array"}
    if isinstance(value, (sp.csr_array, sp.csc_array)):
        for part in ("data", "indices", "indptr"):
            arrays[f"{key}.{part}"] = getattr(value, part)
        return {"kind": value.format, "shape": list(value.shape)}
    if isinstance(value, ClassProducts):
        classes = []
        for i, (o, n, T, rows, X) in enumerate(value.classes):
            arrays[f"{key}.{i}.rows"] = rows
            classes.append([o, n, T, _encode(X, f"{key}.{i}.X", arrays)])
        return {"kind": "classes", "shape": list(value.shape), "classes": classes,
                "sum": _encode(value.sum_matrix, f"{key}.sum", arrays)}
    if isinstance(value, tuple) and all(isinstance(s, slice) for s in value):
        return {"kind": "slices", "value": [[s.start, s.stop] for s in value]}
    raise TypeError(f"cannot store {key} of type {type(value).__name__}")


def _decode(meta, key, arrays):
    """The value :func:`_encode` described (arrays read-only, as the Transcription's)."""
    kind = meta["kind"]
    if kind == "array":
        return arrays[key]
    if kind in ("csr", "csc"):
        cls = sp.csr_array if kind == "csr" else sp.csc_array
        m = cls(tuple(arrays[f"{key}.{p}"] for p in ("data", "indices", "indptr")),
                shape=tuple(meta["shape"]))
        for part in (m.data, m.indices, m.indptr):
            part.setflags(write=False)
        return m
    if kind == "classes":
        classes = [(o, n, T, arrays[f"{key}.{i}.rows"], _decode(x, f"{key}.{i}.X", arrays))
                   for i, (o, n, T, x) in enumerate(meta["classes"])]
        return ClassProducts(tuple(meta["shape"]), classes,
                             _decode(meta["sum"], f"{key}.sum", arrays))
    if kind == "slices":
        return tuple(slice(a, b) for a, b in meta["value"])
    raise ValueError(f"unknown stored kind {kind!r} of {key}")
