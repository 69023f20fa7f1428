"""Where the agents' updates run: any ``concurrent.futures.Executor``, and the per-process
cache of built local problems.

The default :class:`InProcessExecutor` runs the agents one after another in the calling
thread (deterministic). A ``ProcessPoolExecutor`` or a ``dask.distributed`` client's
``client.get_executor()`` run them in parallel, unchanged: only plain data crosses to a worker
(:class:`ntgpy.distributed.records.AgentTask`), and each worker process builds an agent's local
problem once and keeps it.
One task per agent and update suits solves that take far longer than a task's overhead (IPOPT:
10–25 ms per agent); for millisecond solves (SQP) :mod:`ntgpy.distributed.engine` keeps the
agents on long-lived workers and sends one call per worker and update.
"""

from __future__ import annotations

import pickle
from collections import OrderedDict
from concurrent.futures import Executor, Future

__all__ = ["InProcessExecutor", "LocalProblemCache", "WORKER_CACHE"]


class InProcessExecutor(Executor):
    """Run tasks one after another in the calling thread (deterministic; the default)."""

    def submit(self, fn, /, *args, **kwargs):
        fut = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - delivered through the future
            if isinstance(exc, KeyboardInterrupt):
                raise
            fut.set_exception(exc)
        return fut

    def map(self, fn, *iterables, timeout=None, chunksize=1):
        return [fn(*args) for args in zip(*iterables)]


class LocalProblemCache:
    """Built local problems of one process, by agent key (least recently used first out).

    Building Problem 1 (symbolic derivatives, sparse assembly, the compiled RK4) costs far more
    than a solve, and a worker sees the same agents at every update; a process pool offers no
    other per-worker state, hence this one process-wide instance (:data:`WORKER_CACHE`). The
    cached objects are never mutated (every solve makes its own NLP).
    """

    def __init__(self, maxsize: int = 128):
        self.maxsize = int(maxsize)
        self._items = OrderedDict()

    def get(self, key, payload, build):
        """``build(agent)`` for the agent ``payload`` (the agent or its pickle), once per key."""
        hit = self._items.get(key)
        if hit is None:
            hit = build(pickle.loads(payload) if isinstance(payload, bytes) else payload)
            self._items[key] = hit
            while len(self._items) > self.maxsize:
                self._items.popitem(last=False)
        else:
            self._items.move_to_end(key)
        return hit

    def clear(self):
        self._items.clear()


#: This process's cache (one per worker process).
WORKER_CACHE = LocalProblemCache()
