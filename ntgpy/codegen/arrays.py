"""Reading numpy arrays from generated C: the array struct layout, verified (layer 2).

The C entry points of :mod:`ntgpy.codegen.c` and :mod:`ntgpy.codegen.rk4` take the arrays
themselves (``ctypes.py_object``) and read numpy's ABI-stable array struct, checking type,
dtype, shape, contiguity and writability in a few nanoseconds, instead of ~1.5 µs per array for
``arr.ctypes.data``. The layout is verified on probe arrays first; where it does not match (an
unusual Python or numpy build) callers pass ``arr.ctypes.data`` instead.
"""

from __future__ import annotations

import ctypes
import sys

import numpy as np

__all__ = ["array_access_c", "array_layout", "array_layout_known", "struct_access_c"]


def array_layout():
    """Offsets of numpy's array struct fields, verified on probe arrays; None if they differ.

    ``PyArrayObject_fields`` is ``PyObject_HEAD; char *data; int nd; npy_intp *dimensions;
    npy_intp *strides; PyObject *base; PyArray_Descr *descr; int flags; ...`` and
    ``PyArray_Descr`` starts ``PyObject_HEAD; PyTypeObject *typeobj; char kind, type,
    byteorder, _; int type_num`` (numpy 1.x and 2.x). ``PyObject_HEAD`` is
    ``object.__basicsize__`` bytes and ends with ``ob_type``.
    """
    head = object.__basicsize__
    word = ctypes.sizeof(ctypes.c_void_p)
    if ctypes.sizeof(ctypes.c_int) != 4 or ctypes.sizeof(ctypes.c_ssize_t) != word:
        return None
    little = sys.byteorder == "little"
    swapped = ">" if little else "<"
    layout = {"head": head, "word": word, "swapped": swapped,
              "double": np.dtype(np.float64).num}

    def ptr(addr):
        return ctypes.c_void_p.from_address(addr).value or 0

    def cint(addr):
        return ctypes.c_int.from_address(addr).value

    ro = np.zeros((3, 2))
    ro.flags.writeable = False
    probes = [np.zeros((3, 5)), np.zeros((4, 6)).T, np.zeros((2, 7))[:, ::2], ro,
              np.zeros((2, 3), dtype=swapped + "f8"), np.zeros((2, 2), dtype=np.float32),
              np.zeros(4), np.zeros((1, 1, 2))]
    try:
        for a in probes:
            o = id(a)
            if ptr(o + head - word) != id(np.ndarray) or ptr(o + head) != a.ctypes.data:
                return None
            if cint(o + head + word) != a.ndim:
                return None
            dims = ptr(o + head + 2 * word)
            if tuple(ctypes.c_ssize_t.from_address(dims + word * k).value
                     for k in range(a.ndim)) != a.shape:
                return None
            flags = cint(o + head + 6 * word)
            if (bool(flags & 0x1) != a.flags.c_contiguous or bool(flags & 0x100) != a.flags.aligned
                    or bool(flags & 0x400) != a.flags.writeable):
                return None
            d = ptr(o + head + 5 * word)
            if d != id(a.dtype) or cint(d + head + word + 4) != a.dtype.num:
                return None
            if ctypes.c_char.from_address(d + head + word + 2).value.decode() != a.dtype.byteorder:
                return None
    except (ValueError, OverflowError, UnicodeDecodeError):
        return None
    return layout


def struct_access_c(layout):
    """C macros reading numpy arrays passed as ``PyObject *`` (see :func:`array_layout`)."""
    h, w = layout["head"], layout["word"]
    return f"""
/* numpy array struct, layout verified at generation time (ntgpy.codegen.c) */
#define NTG_TYPE(o) (*(const void *const *)((o) + {h - w}))
#define NTG_DATA(o) (*(char *const *)((o) + {h}))
#define NTG_ND(o) (*(const int *)((o) + {h + w}))
#define NTG_DIMS(o) (*(const intptr_t *const *)((o) + {h + 2 * w}))
#define NTG_DESCR(o) (*(const char *const *)((o) + {h + 5 * w}))
#define NTG_FLAGS(o) (*(const int *)((o) + {h + 6 * w}))
#define NTG_TYPENUM(d) (*(const int *)((d) + {h + w + 4}))
#define NTG_BYTEORDER(d) (*(const char *)((d) + {h + w + 2}))
#define NTG_IN_FLAGS 0x101  /* C_CONTIGUOUS | ALIGNED */
#define NTG_OUT_FLAGS 0x501 /* C_CONTIGUOUS | ALIGNED | WRITEABLE */

/* 1 if o is an exact ndarray of native float64, 2-D, (rows, T) (T < 0: any), with flags. */
static int ntg_ok(const char *o, const void *ndarray, long rows, long T, int flags)
{{
    const intptr_t *d;
    const char *descr;
    if (NTG_TYPE(o) != ndarray || NTG_ND(o) != 2) return 0;
    d = NTG_DIMS(o);
    if (d[0] != rows || (T >= 0 && d[1] != T)) return 0;
    if ((NTG_FLAGS(o) & flags) != flags) return 0;
    descr = NTG_DESCR(o);
    return NTG_TYPENUM(descr) == {layout["double"]}
        && NTG_BYTEORDER(descr) != '{layout["swapped"]}';
}}
"""


def array_access_c():
    """C helpers reading numpy arrays passed as ``PyObject *`` (``ctypes.py_object``).

    The ``NTG_*`` field macros and ``ntg_ok(o, ndarray, rows, T, flags)`` (exact ndarray,
    native float64, 2-D of shape ``(rows, T)``, ``T < 0``: any) used by the entry points of
    :func:`ntgpy.codegen.c.generate_c`, plus ``ntg_ok1(o, ndarray, len, typenum)`` for 1-D
    arrays of any native type number (``len < 0``: any length; flags ``NTG_IN_FLAGS``).

    Returns
    -------
    str or None
        The C text, or None when the array struct layout could not be verified on probe arrays
        (an unusual Python or numpy build): callers then pass ``arr.ctypes.data`` instead.
    """
    layout = array_layout()
    if layout is None:
        return None
    return struct_access_c(layout) + f"""
/* 1 if o is an exact 1-D ndarray of length len (len < 0: any) of native type number typenum,
   C-contiguous and aligned. */
static int ntg_ok1(const char *o, const void *ndarray, long len, int typenum)
{{
    const char *descr;
    if (NTG_TYPE(o) != ndarray || NTG_ND(o) != 1) return 0;
    if (len >= 0 && NTG_DIMS(o)[0] != len) return 0;
    if ((NTG_FLAGS(o) & NTG_IN_FLAGS) != NTG_IN_FLAGS) return 0;
    descr = NTG_DESCR(o);
    return NTG_TYPENUM(descr) == typenum && NTG_BYTEORDER(descr) != '{layout["swapped"]}';
}}
"""


def array_layout_known():
    """Whether numpy's array struct layout was verified here (the fast entry points exist)."""
    return array_layout() is not None
