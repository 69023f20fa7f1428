"""The memory allocator of the Dask workers that hold agent blocks
(:class:`~ntgpy.distributed.dask_engine.DaskBlocks`).

Dask's nanny starts every worker process with ``MALLOC_TRIM_THRESHOLD_=65536`` (its
configuration ``distributed.nanny.pre-spawn-environ``, to return freed memory to the OS).
Setting that threshold turns off glibc's dynamic mmap threshold (``mallopt(3)``: setting
``M_TRIM_THRESHOLD`` disables the dynamic adjustment of ``M_MMAP_THRESHOLD``), so every
allocation of 128 KiB or more is a fresh ``mmap``, page-faulted and zeroed on first use, and
unmapped when freed. A block's step allocates its stacked trajectories (a 150-agent block of the
chain: 300 rows × 601 samples, 1.4 MB) and their temporaries several times per update; measured
on the chain at N = 300 (in one process, the agents' steps only), the trim threshold alone
makes them ~25–45 % slower (CPU), and raising ``M_MMAP_THRESHOLD`` as well restores them.

:func:`block_worker_config` is the Dask configuration that starts workers with both variables
(it must be set before the workers are spawned: glibc reads them at process start);
:func:`worker_malloc_settings` reads them back from running workers.

:func:`quiet_cluster_config` turns off what a Dask cluster does in the background while the
blocks compute and that a block engine does not use: the workers' statistical profiler (it
samples every thread's stack every 10 ms, taking the GIL from the block's step), the event
loops' 20 ms tick monitor, the 0.5 s system monitor and work stealing (the blocks are actors
pinned to their workers). Measured on this machine (two workers spinning in actor calls, the
scheduler in the driver's process as with ``LocalCluster``): the driver's CPU while it waits
~50 → ~19 ms per second, the workers' threads' share of their cores ~0.93 → ~0.98.
"""

from __future__ import annotations

import os
from types import MappingProxyType

__all__ = ["BLOCK_WORKER_ENVIRONMENT", "block_worker_config", "worker_malloc_settings",
           "malloc_settings", "QUIET_CLUSTER_SETTINGS", "quiet_cluster_config"]

#: Environment of a worker process that holds agent blocks: allocations up to 32 MiB (glibc's
#: largest mmap threshold on 64-bit hosts) from the heap, freed memory at the heap's top still
#: returned to the OS above Dask's trim threshold.
BLOCK_WORKER_ENVIRONMENT = MappingProxyType({"MALLOC_MMAP_THRESHOLD_": str(32 * 2 ** 20)})

_VARIABLES = ("MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_")

#: Dask settings of a cluster that holds agent blocks, with less background work (the
#: module's docstring): what :func:`quiet_cluster_config` returns.
QUIET_CLUSTER_SETTINGS = MappingProxyType({
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.scheduler.work-stealing": False})


def quiet_cluster_config() -> dict:
    """Dask settings (for ``dask.config.set``, before the cluster is made, beside
    :func:`block_worker_config`) under which the scheduler and the workers do less in the
    background while the blocks compute: no worker profiler (Dask's dashboard then shows no
    profiles), a 1 s event-loop tick monitor, a 5 s system monitor, no work stealing.

    Examples
    --------
    >>> quiet_cluster_config()["distributed.worker.profile.enabled"]
    False
    """
    return dict(QUIET_CLUSTER_SETTINGS)


def block_worker_config(config=None) -> dict:
    """The Dask configuration under which a nanny spawns block workers (pass it to
    ``dask.config.set`` before creating the cluster): Dask's ``pre-spawn-environ`` with
    :data:`BLOCK_WORKER_ENVIRONMENT` added.

    Parameters
    ----------
    config : mapping, optional
        The current ``distributed.nanny.pre-spawn-environ`` (default: read from
        ``dask.config``).

    Examples
    --------
    >>> block_worker_config({"MALLOC_TRIM_THRESHOLD_": 65536})
    {'distributed.nanny.pre-spawn-environ': {'MALLOC_TRIM_THRESHOLD_': 65536, \
'MALLOC_MMAP_THRESHOLD_': '33554432'}}
    """
    if config is None:
        import dask

        config = dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {}
    if not hasattr(config, "items"):
        raise TypeError(f"config must be a mapping, got {type(config).__name__}")
    return {"distributed.nanny.pre-spawn-environ": {**dict(config),
                                                    **BLOCK_WORKER_ENVIRONMENT}}


def malloc_settings() -> dict:
    """This process's glibc malloc variables (``MALLOC_TRIM_THRESHOLD_``,
    ``MALLOC_MMAP_THRESHOLD_``; None when unset)."""
    return {k: os.environ.get(k) for k in _VARIABLES}


def worker_malloc_settings(client) -> dict:
    """:func:`malloc_settings` of every worker of a ``dask.distributed.Client`` (by address),
    and whether each has the trim threshold set without the mmap threshold (``"slow"``: its
    large allocations are fresh mappings)."""
    out = client.run(malloc_settings)
    return {w: {**s, "slow": s["MALLOC_TRIM_THRESHOLD_"] is not None
                and s["MALLOC_MMAP_THRESHOLD_"] is None} for w, s in out.items()}
