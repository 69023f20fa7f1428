"""The NLP callbacks of one IPOPT iteration, timed (shared by ``bench/run.py`` and
``bench/build.py``)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def callback_seconds(nlp, draw: Callable[[], np.ndarray], lam: np.ndarray,
                     repeats: int = 5) -> tuple[float, float]:
    """Wall and CPU seconds of objective, constraints, gradient, Jacobian and Hessian of the
    Lagrangian at a new point (what IPOPT asks for per iteration): the medians over
    ``repeats`` of the mean over the points ``draw()`` returns, shape ``(points, nlp.n)``."""
    walls, cpus = [], []
    for _ in range(repeats):
        X = draw()
        w0, c0 = time.perf_counter(), time.process_time()
        for x in X:
            nlp.objective(x)
            nlp.constraints(x)
            nlp.gradient(x)
            nlp.jacobian(x)
            nlp.hessian(x, lam, 1.0)
        walls.append((time.perf_counter() - w0) / len(X))
        cpus.append((time.process_time() - c0) / len(X))
    return float(np.median(walls)), float(np.median(cpus))
