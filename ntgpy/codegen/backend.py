"""The one choice of back end, numpy or C, for generated routines (layer 2).

``codegen`` everywhere in ntgpy is one of ``"auto"``, ``"c"``, ``"numpy"`` or None. None reads
``$NTGPY_CODEGEN`` (default ``"auto"``) each time routines are built, including on unpickling.
``"numpy"``: generated numpy (:mod:`ntgpy.codegen.numpy_gen`). ``"c"``: compiled C
(:mod:`ntgpy.codegen.c`); raises :class:`~ntgpy.codegen.CompilerUnavailable` without a working
compiler or writable cache and :class:`~ntgpy.codegen.UnsupportedExpression` for an expression
C cannot express. ``"auto"``: C when it works, else numpy, with a warning on the logger
``ntgpy.codegen`` giving the reason (once per process and reason). A compiler error on the
generated source (:class:`~ntgpy.codegen.CodegenError`, a bug) is raised in every mode.
"""

from __future__ import annotations

import functools
import logging
import os

from . import c as _c_backend
from .cache import CompilerUnavailable, UnsupportedExpression, c_available
from .numpy_gen import generate_numpy

__all__ = ["CODEGENS", "resolve_codegen", "routine_generator", "warn_fallback"]

CODEGENS = ("auto", "c", "numpy")
log = logging.getLogger("ntgpy.codegen")


def resolve_codegen(codegen):
    """``codegen`` checked, with None replaced by ``$NTGPY_CODEGEN`` (default ``"auto"``)."""
    if codegen not in (None, *CODEGENS):
        raise ValueError(f"codegen must be None or one of {CODEGENS}, got {codegen!r}")
    if codegen is None:
        codegen = os.environ.get("NTGPY_CODEGEN", "").strip().lower() or "auto"
        if codegen not in CODEGENS:
            raise ValueError(f"NTGPY_CODEGEN must be one of {CODEGENS}, got {codegen!r}")
    return codegen


@functools.cache
def warn_fallback(reason):
    """Log, once per process and reason, that ``"auto"`` fell back from C to numpy."""
    log.warning("ntgpy.codegen: using the numpy back end instead of C: %s", reason)


def routine_generator(codegen=None):
    """The routine generator for the back end ``codegen`` (see the module docstring).

    Returns
    -------
    callable
        ``generate(outputs, variables, params, name)`` with the contract of
        :func:`ntgpy.codegen.numpy_gen.generate_numpy`; the result's ``backend`` attribute is
        ``"c"`` or ``"numpy"``.
    """
    mode = resolve_codegen(codegen)

    def numpy_routine(outputs, variables, params, name):
        fn = generate_numpy(outputs, variables, params, name)
        fn.backend = "numpy"
        log.debug("routine %s: numpy back end", name)
        return fn

    def c_routine(outputs, variables, params, name):
        fn = _c_backend.generate_c(outputs, variables, params, name)
        fn.backend = "c"
        log.debug("routine %s: C back end", name)
        return fn

    if mode == "numpy":
        return numpy_routine
    if mode == "c":
        return c_routine
    use_c = [c_available()]
    if not use_c[0]:
        warn_fallback("no C compiler found")

    def generate(outputs, variables, params, name):
        if use_c[0]:
            try:
                return c_routine(outputs, variables, params, name)
            except CompilerUnavailable as exc:
                use_c[0] = False  # the compiler does not work: numpy for the remaining routines
                warn_fallback(str(exc))
            except UnsupportedExpression as exc:
                warn_fallback(str(exc))
        return numpy_routine(outputs, variables, params, name)

    return generate
