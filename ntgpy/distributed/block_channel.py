"""A direct channel to an agent block on a worker of the same host: a Unix socket.

A Dask actor call from the client goes client → scheduler → worker → the actor's thread and
back the same way, each hop through Dask's comm layer on an event loop: ~5 ms for a round of
two empty calls on this machine, ~9 ms of every update at N = 3 (``bench/distributed.json``).
When the block's worker shares the driver's ``/dev/shm`` (:mod:`ntgpy.distributed.dask_engine`
checks it), the driver and the block talk over a Unix socket instead, in a private directory
there (mode 0700: only the driver's user can connect), with length-prefixed pickles
(:func:`send_message`, :func:`recv_message`): the request from the driver's thread straight
into the worker, the reply straight back, no scheduler, no event loop in between.

On the worker, :class:`BlockServer` reads requests in one thread (so the driver's send never
waits for a busy block) and runs them one at a time, in order, in another, replying
``(round, reply)`` with the round of the request, or ``(round, exception)`` when the step
raised: a late reply is told apart from the current one by its round and dropped. The block
serves until the driver closes the socket (or its process ends); a socket the driver never
connects to is closed after ``accept_timeout`` seconds.
"""

from __future__ import annotations

import logging
import os
import pickle
import queue
import socket
import struct
import threading

__all__ = ["BlockServer", "connect", "send_message", "recv_message"]

logger = logging.getLogger("ntgpy.distributed")

_HEADER = struct.Struct("!Q")


def send_message(sock: socket.socket, obj) -> None:
    """Pickle ``obj`` and send it with its length in front (``sock.sendall``)."""
    payload = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    sock.sendall(_HEADER.pack(len(payload)) + payload)


def _recv_exactly(sock, n):
    buf = bytearray(n)
    view = memoryview(buf)
    while view.nbytes:
        k = sock.recv_into(view)
        if k == 0:
            raise EOFError("the block's channel was closed (its worker is gone)")
        view = view[k:]
    return buf


def recv_message(sock: socket.socket):
    """The next object :func:`send_message` sent on ``sock`` (``EOFError`` when it closed)."""
    (n,) = _HEADER.unpack(_recv_exactly(sock, _HEADER.size))
    return pickle.loads(_recv_exactly(sock, n))


def connect(address: str, timeout: float | None = None) -> socket.socket:
    """The driver's end of a :class:`BlockServer` listening on ``address``."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.settimeout(timeout)
        sock.connect(address)
    except OSError:
        sock.close()
        raise
    return sock


class BlockServer:
    """Serve ``step(request)`` on a Unix socket at ``address`` for one driver connection.

    Listens at once (the driver can connect when the constructor returns); one thread
    accepts the driver and reads its ``(round, request)`` messages into a queue, another runs
    them in order and sends ``(round, step(request))`` back (the exception when it raised),
    then, with ``follow``, ``(round, follow(reply))`` unless that is None: work the driver
    takes after the reply, done while the driver reads the reply. Both threads end when the
    driver closes the socket.
    """

    def __init__(self, step, address: str, accept_timeout: float = 60.0, follow=None):
        self._step, self._follow = step, follow
        self.address = address
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._listener.bind(address)
            self._listener.listen(1)
            self._listener.settimeout(accept_timeout)
        except OSError:
            self._listener.close()
            raise
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        threading.Thread(target=self._read, name="ntgpy-block-reader", daemon=True).start()

    def _read(self):
        try:
            try:
                conn, _ = self._listener.accept()
            finally:
                self._listener.close()
                try:
                    os.unlink(self.address)
                except OSError:
                    pass
        except OSError as exc:  # the driver never came (timeout): nothing to serve
            logger.info("block channel %s: no driver connected (%s)", self.address, exc)
            return
        conn.settimeout(None)
        threading.Thread(target=self._serve, args=(conn,), name="ntgpy-block-step",
                         daemon=True).start()
        try:
            while True:
                self._inbox.put(recv_message(conn))
        except Exception:  # noqa: BLE001 - EOF: the driver closed the channel
            self._inbox.put(None)

    def _serve(self, conn):
        try:
            while True:
                msg = self._inbox.get()
                if msg is None:
                    return
                rnd, request = msg
                try:
                    out = self._step(request)
                except Exception as exc:  # noqa: BLE001 - the driver falls back per agent
                    out = exc
                self._send(conn, rnd, out)
                if self._follow is not None and not isinstance(out, BaseException):
                    try:
                        more = self._follow(out)
                    except Exception as exc:  # noqa: BLE001 - the driver does it itself
                        more = exc
                    if more is not None:
                        self._send(conn, rnd, more)
        except OSError:  # the driver is gone
            return
        finally:
            conn.close()

    @staticmethod
    def _send(conn, rnd, out):
        try:
            send_message(conn, (rnd, out))
        except (pickle.PicklingError, TypeError, AttributeError) as exc:
            send_message(conn, (rnd, RuntimeError(
                f"the block's reply could not be pickled ({exc}): {type(out).__name__}: {out}")))
