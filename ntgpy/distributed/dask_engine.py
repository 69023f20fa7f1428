"""Agent blocks on Dask workers (:class:`DaskBlocks`), their replies through shared memory.

One Dask actor per block (:class:`~ntgpy.distributed.engine.AgentBlock`), each pinned to a
worker. A block's reply is mostly its agents' new plans on the exchange grid (states,
derivatives, inputs: ≈ 3.7 MB for 150 agents of the chain), and Dask carries that over TCP at
~0.5 GB/s on this machine (a round of two actor calls returning 3.7 MB each: ~15 ms, against
~4 ms for 0.7 MB; ``bench/distributed_engine.py``). When a worker shares the driver's
``/dev/shm`` (checked once per block: the worker reads a token the driver wrote there), the block
writes those arrays into its own file there and the actor's reply carries only the records and
the arrays' shapes (:class:`SharedReply`); the driver reads the file back (one copy each way, the
same numbers). Otherwise, or if a write fails, the arrays travel in the reply as before.
Such a block's requests and replies also skip Dask's comm layer: they go over a Unix socket in a
private directory beside the files (:mod:`ntgpy.distributed.block_channel`; ~5 ms of Dask
round trip per update saved); the actor stays, for the blocks on other hosts and to hold the
block. Over the socket a block also fits its rows of the control segment after replying, while
the driver reads the reply (:mod:`ntgpy.distributed.shared_reply`).
"""

from __future__ import annotations

import logging
import math
import os
import queue
import secrets
import select
import selectors
import shutil
import socket
import tempfile
import time
import weakref
from concurrent.futures import TimeoutError as FuturesTimeout
from dataclasses import replace
from functools import partial


from .block_channel import connect, recv_message, send_message
from .engine import BlockEngine, BlockReply
from .shared_reply import ReplyMapping, SharedReply, SharedReplyBlock, read_shared_reply
from .worker_memory import worker_malloc_settings

__all__ = ["DaskBlocks", "SharedReply", "SharedReplyBlock"]

logger = logging.getLogger("ntgpy.distributed")

_SHM = "/dev/shm"


async def _deliver(arrived, b, fut, wake):
    """On the client's event loop: put block ``b``'s reply (or what its call raised) into
    ``arrived`` when it comes, and wake the driver (a byte on ``wake``)."""
    try:
        arrived.put((b, await fut))
    except BaseException as exc:  # noqa: BLE001 - handed to the driver, which falls back
        arrived.put((b, exc))
    try:
        wake.send(b"x")
    except OSError:  # the engine was closed meanwhile
        pass


def _close_all(channels, wake, folder):
    """Close the sockets and remove the channels' directory (at close, or when collected)."""
    for s in [*channels, *wake]:
        if s is not None:
            s.close()
    if folder:
        shutil.rmtree(folder.pop(), ignore_errors=True)


def _unlink(paths):
    for p in paths:
        if p is not None:
            try:
                os.unlink(p)
            except OSError:
                pass



#: Seconds a message that has begun to arrive may still take after the update's deadline
#: (a local socket delivers a whole small message at once; only a stalled worker needs it)
_MESSAGE_GRACE_S = 1.0


def _recv_by(ch, deadline):
    """:func:`recv_message` on ``ch``, given up (``TimeoutError``: the stream is then cut
    mid-message, so the caller drops the channel) :data:`_MESSAGE_GRACE_S` after
    ``deadline`` (``time.monotonic``; None waits as long as the worker lives): a worker
    stopped inside a message cannot hang the update."""
    ch.settimeout(None if deadline is None
                  else max(0.0, deadline - time.monotonic()) + _MESSAGE_GRACE_S)
    try:
        return recv_message(ch)
    finally:
        ch.settimeout(None)


class DaskBlocks(BlockEngine):
    """One Dask actor per block, each on its own worker (round robin over the workers).

    Actors rather than worker-resident data reached by plain tasks: an actor call skips the
    scheduler (measured on this machine, two workers: ~3 ms for a round of two actor calls,
    ~10–18 ms for two pinned tasks; ``bench/distributed_engine.py``) and the actor is the state's
    natural owner. A worker runs its actors' calls one at a time (one actor thread), so a
    late block's next call waits for the late one, which it then drops. Start the workers
    under :func:`~ntgpy.distributed.worker_memory.block_worker_config` (with Dask's default
    allocator settings the blocks' steps are ~1.3× slower; :meth:`open` warns), and the
    cluster under :func:`~ntgpy.distributed.worker_memory.quiet_cluster_config` (less
    background work taking the cores from the blocks).

    Parameters
    ----------
    client : dask.distributed.Client
    n_blocks : int, optional
        Default: the number of workers when the engine is opened.
    timeout : float, optional
        Wall seconds to wait for one update's replies when the controller's options give none
        (``DistributedOptions.update_timeout``); None waits for ever (a dead worker is still
        noticed at once: its actor's call raises).
    shared_replies : bool
        Replies' arrays through ``/dev/shm`` for the workers that share it (the module's
        docstring); False: always in the reply.
    direct_calls : bool
        For those workers, requests and replies over a Unix socket
        (:mod:`~ntgpy.distributed.block_channel`) instead of actor calls; False: actor calls.
    """

    def __init__(self, client, n_blocks: int | None = None, timeout: float | None = None,
                 shared_replies: bool = True, direct_calls: bool = True):
        if not (hasattr(client, "submit") and hasattr(client, "scheduler_info")):
            raise TypeError(f"client must be a dask.distributed.Client, got "
                            f"{type(client).__name__}")
        if n_blocks is not None and (isinstance(n_blocks, bool) or not isinstance(n_blocks, int)
                                     or n_blocks < 1):
            raise ValueError(f"n_blocks must be None or a positive integer, got {n_blocks!r}")
        if timeout is not None and not (0 < timeout < math.inf):
            raise ValueError(f"timeout must be None or a positive number, got {timeout!r}")
        self.client = client
        self.timeout = timeout
        self._requested = n_blocks
        self.n_blocks = n_blocks or max(1, len(self._workers()))
        for name, v in (("shared_replies", shared_replies), ("direct_calls", direct_calls)):
            if not isinstance(v, bool):
                raise TypeError(f"{name} must be a bool, got {v!r}")
        self.shared_replies = shared_replies
        self.direct_calls = direct_calls
        self.actors: list = []
        self.workers: list[str] = []
        #: each block's reply file (None: replies inline); removed at close or when collected
        self.paths: list = []
        #: whether each block's last reply came through its file
        self.shared: list[bool] = []
        #: each block's socket (None: actor calls); closed at close or when collected
        self.channels: list = []
        self._folder: list = []  # the channels' private directory, once made
        self._maps: list = []  # the driver's mapping of each block's reply file
        self._wake = socket.socketpair()  # a Dask reply's arrival wakes the driver
        weakref.finalize(self, _unlink, self.paths)
        weakref.finalize(self, _close_all, self.channels, self._wake, self._folder)

    @property
    def direct(self) -> list:
        """Whether each block is reached over its socket (else by actor calls)."""
        return [c is not None for c in self.channels]

    def _new_path(self):
        """A fresh reply file holding a token (None when there is no /dev/shm)."""
        if not (self.shared_replies and os.path.isdir(_SHM)):
            return None, b""
        token = secrets.token_bytes(16)
        path = os.path.join(_SHM, f"ntgpy-block-{os.getpid()}-{token.hex()}")
        try:
            with open(path, "xb") as f:
                f.write(token)
        except OSError:
            return None, b""
        return path, token

    def _channel(self, b):
        """Block ``b``'s socket if its worker shares /dev/shm and serves one, else None."""
        if not (self.direct_calls and self.paths[b] is not None):
            return None
        try:
            if not self._folder:
                self._folder.append(tempfile.mkdtemp(prefix="ntgpy-blocks-", dir=_SHM))
            address = os.path.join(self._folder[0], f"b{b}-{secrets.token_hex(4)}")
            if not self.actors[b].serve(address).result(timeout=self.timeout or 60.0):
                return None
            return connect(address, timeout=10.0)
        except Exception as exc:  # noqa: BLE001 - actor calls instead
            logger.info("block %d: no direct channel (%s); actor calls", b, exc)
            return None

    def _workers(self):
        return sorted(self.client.scheduler_info()["workers"])

    def open(self, specs):
        ws = self._workers()
        if not ws:
            raise RuntimeError("the Dask cluster has no workers")
        self._close_channels()
        self.n_blocks = len(specs)
        self.workers = [ws[b % len(ws)] for b in range(len(specs))]
        _unlink(self.paths)
        files = [self._new_path() for _ in specs]
        self.paths[:] = [p for p, _ in files]
        self._close_maps()
        self._maps = [ReplyMapping(p) for p in self.paths]
        self.shared = [False] * len(specs)
        futs = [self.client.submit(SharedReplyBlock, s, p, tok, actor=True, workers=[w],
                                   pure=False)
                for s, w, (p, tok) in zip(specs, self.workers, files)]
        self.actors = [f.result() for f in futs]
        self.channels[:] = [self._channel(b) for b in range(len(specs))]
        try:  # a note, never a failure (a cluster may refuse client.run)
            slow = [w for w, s in worker_malloc_settings(self.client).items() if s["slow"]]
        except Exception:  # noqa: BLE001
            slow = []
        if slow:
            logger.warning("Dask workers %s: MALLOC_TRIM_THRESHOLD_ set without "
                           "MALLOC_MMAP_THRESHOLD_ (the blocks' steps ~1.3x slower); start them "
                           "under ntgpy.distributed.worker_memory.block_worker_config()", slow)

    def step(self, requests, timeout=None):
        out: list = [None] * len(requests)
        for b, r in self.arrivals(requests, timeout):
            out[b] = r
        return out

    def _send(self, b, req, timeout):
        """Send block ``b``'s request: over its socket, else as an actor call (its future)."""
        ch = self.channels[b]
        if ch is None:
            return self.actors[b].step(req)
        ch.settimeout(timeout)  # a worker that reads no more (stopped) fails the send
        send_message(ch, (req.round, req))
        ch.settimeout(None)
        return None

    def _drop_channel(self, b):
        ch, self.channels[b] = self.channels[b], None
        if ch is not None:
            ch.close()

    def arrivals(self, requests, timeout=None):
        """Each block's reply (or the exception its call raised, a ``TimeoutError`` when it
        missed the deadline, one for all the calls) as it arrives: the calls run in
        parallel, and each reply is handed over (its file read) while the others still
        run. A late reply is dropped when it comes (an actor's: it lands in this call's
        queue; a socket's: its round is not the current one)."""
        timeout = self.timeout if timeout is None else timeout
        arrived: queue.SimpleQueue = queue.SimpleQueue()
        failed, pending, rounds = [], set(), {}
        sel = selectors.DefaultSelector()
        sel.register(self._wake[0], selectors.EVENT_READ, None)
        try:
            for b, req in enumerate(requests):
                try:
                    fut = self._send(b, req, timeout)
                except Exception as exc:  # noqa: BLE001 - e.g. the block's worker is gone
                    self._drop_channel(b)
                    failed.append((b, exc))
                    continue
                pending.add(b)
                if fut is None:
                    rounds[b] = req.round
                    sel.register(self.channels[b], selectors.EVENT_READ, b)
                else:
                    self.client.loop.add_callback(_deliver, arrived, b, fut, self._wake[1])
            yield from failed
            deadline = None if timeout is None else time.monotonic() + timeout
            while pending:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    break
                for key, _ in sel.select(left):
                    b = key.data
                    if b is None:  # actor replies: in the queue
                        self._wake[0].recv(4096)
                        while True:
                            try:
                                b, r = arrived.get_nowait()
                            except queue.Empty:
                                break
                            pending.discard(b)
                            yield b, self._received(b, r)
                        continue
                    try:
                        rnd, r = _recv_by(key.fileobj, deadline)
                    except Exception as exc:  # noqa: BLE001 - the worker died (or stalled
                        # inside a message): rebuilt
                        sel.unregister(key.fileobj)
                        self._drop_channel(b)
                        pending.discard(b)
                        yield b, exc
                        continue
                    if rnd != rounds[b]:  # a late reply (or its fit) of an earlier round
                        continue
                    sel.unregister(key.fileobj)
                    pending.discard(b)
                    rep = self._received(b, r)
                    if isinstance(rep, BlockReply) and getattr(r, "fit_offset", -1) >= 0:
                        rep = replace(rep, input_coefs=partial(self._fitted, b, r, rnd,
                                                               deadline))
                    yield b, rep
            for b in sorted(pending):  # late: dropped when it comes
                yield b, FuturesTimeout(f"block {b} missed the update's deadline")
        finally:
            sel.close()

    def _fitted(self, b, r, rnd, deadline):
        """Block ``b``'s spline coefficients of its reply ``r`` (round ``rnd``), read from its
        file once its second message says they are written (by ``deadline``: else a
        ``TimeoutError``, and the message, when it comes, is dropped as a late one)."""
        ch = self.channels[b]
        if ch is None:
            raise RuntimeError(f"block {b}'s channel is closed")
        got, what = -1, None
        while got != rnd:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not select.select([ch], [], [], left)[0]:  # the stream is left whole
                raise FuturesTimeout(f"block {b}'s fit missed the update's deadline")
            try:
                got, what = _recv_by(ch, deadline)
            except Exception:  # noqa: BLE001 - the worker died (or stalled inside a
                # message): its next call fails
                self._drop_channel(b)
                raise
        if what != "fit":
            raise RuntimeError(f"block {b} did not fit its inputs: {what!r}")
        rows, n = r.shapes[2]
        return self._maps[b].numbers(n * rows, r.fit_offset).reshape(n, rows)

    def _received(self, b, r):
        if isinstance(r, BaseException):  # a lost worker, or the step raised
            return r
        self.shared[b] = isinstance(r, SharedReply)
        try:
            return read_shared_reply(self._maps[b], r) if self.shared[b] else r
        except Exception as exc:  # noqa: BLE001 - the reply's file could not be read: the
            return exc  # block is rebuilt

    def reopen(self, b, spec):
        """Rebuild block ``b`` on a live worker other than its last (the least used one)."""
        failed = self.workers[b]
        ws = [w for w in self._workers() if w != failed]
        if not ws:
            raise RuntimeError("no live Dask worker to rebuild the block on")
        worker = min(ws, key=self.workers.count)
        self._drop_channel(b)
        _unlink([self.paths[b]])
        self.paths[b], token = self._new_path()
        self._maps[b].close()
        self._maps[b] = ReplyMapping(self.paths[b])
        fut = self.client.submit(SharedReplyBlock, spec, self.paths[b], token, actor=True,
                                 workers=[worker], pure=False)
        self.actors[b] = fut.result(timeout=self.timeout or 60.0)
        self.workers[b] = worker
        self.channels[b] = self._channel(b)

    def _close_maps(self):
        for m in self._maps:
            m.close()
        self._maps = []

    def _close_channels(self):
        for b in range(len(self.channels)):
            self._drop_channel(b)

    def close(self):
        self._close_channels()
        if self._folder:
            shutil.rmtree(self._folder.pop(), ignore_errors=True)
        _unlink(self.paths)
        self.actors, self.workers, self.shared = [], [], []
        self.paths.clear()
        self._close_maps()
        self.channels.clear()
