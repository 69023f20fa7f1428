"""Generated code for the pointwise maps and the RK4 kernel: the numpy / C back end (layer 2).

:mod:`ntgpy.flat` writes its maps as SymPy expressions; this package turns expressions into
routines that fill preallocated ``(n, T)`` arrays, in generated numpy or compiled C, and keeps
the compiled code in a disk cache.

* :func:`routine_generator` -- the one choice of back end (``codegen`` = ``"auto"``, ``"c"``,
  ``"numpy"`` or None for ``$NTGPY_CODEGEN``), :mod:`ntgpy.codegen.backend`;
* :mod:`ntgpy.codegen.c` -- the C generator (library sources in translation units compiled in
  parallel, ctypes entry points); :mod:`ntgpy.codegen.cprint` -- its C printer;
* :mod:`ntgpy.codegen.numpy_gen` -- the numpy generator;
* :mod:`ntgpy.codegen.arrays` -- numpy's array struct read from C (fast entry points);
* :mod:`ntgpy.codegen.pointwise` / :mod:`ntgpy.codegen.symbolic` -- the cached build of a map
  with exact derivatives (cache key before any symbolic work; symengine on a miss);
* :mod:`ntgpy.codegen.units` -- large sources compiled as translation units in parallel;
* :mod:`ntgpy.codegen.cache` -- compiler discovery and the cache (:func:`cache_dir`,
  :func:`clear_cache`);
* :func:`compile_rk4` / :class:`RK4` -- the compiled RK4 loop of eq. (6),
  :mod:`ntgpy.codegen.rk4`.
"""

from .backend import routine_generator
from .cache import (CodegenError, CompilerUnavailable, UnsupportedExpression, c_available,
                    cache_dir, clear_cache)
from .rk4 import RK4, compile_rk4

__all__ = ["RK4", "CodegenError", "CompilerUnavailable", "UnsupportedExpression", "c_available",
           "cache_dir", "clear_cache", "compile_rk4", "routine_generator"]
