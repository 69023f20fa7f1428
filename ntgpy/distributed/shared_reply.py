"""A block's replies through a file in ``/dev/shm`` (:class:`SharedReplyBlock`), for
:class:`~ntgpy.distributed.dask_engine.DaskBlocks` (whose docstring says when and why).

The block writes its reply's arrays (states, derivatives, inputs, the plans' coefficients)
into its file through a mapping it keeps, and its reply (:class:`SharedReply`) carries only the
records and the shapes; the driver copies them back through its own kept mapping
(:class:`ReplyMapping`, :func:`read_shared_reply`): a memcpy each way, the same numbers. Over
the direct channel the block also fits its inputs' spline (the control segment's rows) into
the file after replying, while the driver reads the reply.
"""

from __future__ import annotations

import logging
import math
import mmap
import os
from dataclasses import dataclass, replace

import numpy as np

from ..trajectory import CubicSplineFit
from .block_channel import BlockServer
from .engine import AgentBlock, BlockReply, BlockRequest, BlockSpec
from .exchange import input_spline

__all__ = ["SharedReply", "SharedReplyBlock", "ReplyMapping", "read_shared_reply"]

logger = logging.getLogger("ntgpy.distributed")


@dataclass(frozen=True, eq=False)
class SharedReply:
    """A :class:`~ntgpy.distributed.engine.BlockReply` whose arrays ``X``, ``Xdot``, ``U``
    (empty in ``reply``) are in the block's shared-memory file, contiguous, in that order, with
    the shapes ``shapes``; then, when ``coef_sizes`` is not None, the new plans' coefficients
    (``reply.coefs`` empty), one after another, of those sizes (−1: None)."""

    reply: BlockReply
    shapes: tuple
    coef_sizes: tuple | None = None
    #: where in the file (in numbers) the block writes its inputs' spline coefficients
    #: (:func:`~ntgpy.distributed.exchange.input_spline`'s, ``(len(time), rows of U)``) after
    #: this reply, announcing them by a second message; −1: it does not
    fit_offset: int = -1


def _stackable(coefs):
    return all(c is None or (type(c) is np.ndarray and c.ndim == 1 and c.dtype == np.float64)
               for c in coefs)


class SharedReplyBlock(AgentBlock):
    """An :class:`~ntgpy.distributed.engine.AgentBlock` that writes its replies' arrays into
    the file ``path`` (in ``/dev/shm``) when it can read ``token`` there (the driver wrote it:
    the worker and the driver share the file), else replies as the plain block.

    One file, rewritten at every reply (its pages stay: a fresh file per reply, mapped by the
    driver without a copy, measured slower: its pages are allocated, zeroed and freed every
    time, ~9 + 15 ms for 12 MB against ~5 + 4 ms to rewrite and copy)."""

    def __init__(self, spec: BlockSpec, path: str | None = None, token: bytes = b""):
        super().__init__(spec)
        self._fd = None
        self._map: mmap.mmap | None = None
        self._fit_u: tuple | None = None
        if path is not None and token:
            try:
                fd = os.open(path, os.O_RDWR)
            except OSError:
                return
            if os.pread(fd, len(token), 0) == token:
                self._fd = fd
            else:
                os.close(fd)

    def serve(self, address: str) -> bool:
        """Serve this block's steps on a Unix socket at ``address``
        (:class:`~ntgpy.distributed.block_channel.BlockServer`) if the driver shares this
        worker's ``/dev/shm`` (the token was read); whether it does."""
        if self._fd is None:
            return False
        self._server = BlockServer(lambda r: self._reply(r, True), address,
                                   follow=self._fit)
        return True

    def __del__(self):
        if getattr(self, "_fd", None) is not None:
            os.close(self._fd)
            self._fd = None

    def step(self, request: BlockRequest):
        """:meth:`AgentBlock.step`, its reply's arrays written to the file when shared."""
        return self._reply(request, False)

    def _reply(self, request, fit):
        """:meth:`step`; with ``fit`` (over the socket, where a second message can follow),
        room for the control segment's coefficients that :meth:`_fit` writes after it."""
        rep = AgentBlock.step(self, request)
        if self._fd is None:
            return rep
        arrays = [np.ascontiguousarray(a, dtype=float) for a in (rep.X, rep.Xdot, rep.U)]
        sizes = None
        if _stackable(rep.coefs):  # one array, not one pickled array per agent
            sizes = tuple(-1 if c is None else c.size for c in rep.coefs)
            arrays += [c for c in rep.coefs if c is not None]
        n = sum(a.size for a in arrays)
        fit = fit and all(rep.new) and rep.U.shape[0] > 0
        try:
            out = self._mapped(n + (self.tau.size * rep.U.shape[0] if fit else 0))
            off = 0
            for a in arrays:
                out[off:off + a.size] = a.ravel()
                off += a.size
        except (OSError, ValueError) as exc:  # e.g. /dev/shm full: this reply inline
            logger.warning("block reply through shared memory failed (%s); sent inline", exc)
            return rep
        self._fit_u = (rep.t, arrays[2], n) if fit else None
        empty = np.empty(0)
        return SharedReply(replace(rep, X=empty, Xdot=empty, U=empty,
                                   coefs=rep.coefs if sizes is None else ()),
                           tuple(a.shape for a in arrays[:3]), sizes, n if fit else -1)

    def _fit(self, reply):
        """After a reply with ``fit_offset``: its inputs' spline coefficients written into the
        file (the numbers the driver's fit would give: the same function on the same samples
        and grid, rows fitted apart as together), while the driver reads the reply; the
        second message, ``"fit"``."""
        job, self._fit_u = self._fit_u, None
        if job is None or not isinstance(reply, SharedReply) or reply.fit_offset < 0:
            return None
        t, U, off = job
        tg = t + self.tau  # SampledTrajectory.time of the new plans
        out = self._mapped(off + tg.size * U.shape[0])[off:].reshape(tg.size, U.shape[0])
        spl = input_spline(tg, U, CubicSplineFit(tg))  # kept for the next step (the file is
        out[:] = spl.c  # rewritten at the next reply): U is the block's once committed
        self.input_fit = (U, spl)
        return "fit"

    def _mapped(self, n):
        """The file's first ``n`` numbers as an array on a mapping of it (kept: its pages are
        mapped once, not written through ``pwrite`` page by page every reply), the file
        grown first when it is shorter."""
        if self._map is None or len(self._map) < 8 * n:
            if os.fstat(self._fd).st_size < 8 * n:
                os.ftruncate(self._fd, 8 * n)
            self._map = mmap.mmap(self._fd, 8 * n)
        return np.frombuffer(self._map, dtype=float, count=n)


class ReplyMapping:
    """The driver's read-only mapping of a block's reply file, kept from reply to reply (its
    pages mapped once) and remapped when the file has grown."""

    def __init__(self, path):
        self.path, self.map = path, None

    def numbers(self, n, offset=0):
        """A copy of the file's ``n`` numbers from ``offset`` (the block rewrites the file at
        its next reply)."""
        n += offset
        if self.map is None or len(self.map) < 8 * n:
            with open(self.path, "rb") as f:
                size = os.fstat(f.fileno()).st_size
                if size < 8 * n:
                    raise RuntimeError(f"the block's reply file {self.path} holds "
                                       f"{size // 8} of {n} numbers")
                self.close()
                self.map = mmap.mmap(f.fileno(), size, prot=mmap.PROT_READ)
        return np.frombuffer(self.map, dtype=float, count=n - offset, offset=8 * offset).copy()

    def close(self):
        if self.map is not None:
            self.map.close()
            self.map = None


def read_shared_reply(mapping: ReplyMapping, r: SharedReply) -> BlockReply:
    """The reply ``r`` with its arrays copied from its block's file (``mapping``)."""
    sizes = [math.prod(s) for s in r.shapes]
    csizes = [] if r.coef_sizes is None else [max(c, 0) for c in r.coef_sizes]
    buf = mapping.numbers(sum(sizes) + sum(csizes))
    ends = np.cumsum([0] + sizes + csizes)
    X, Xd, U = (buf[a:b].reshape(s) for a, b, s in zip(ends[:3], ends[1:4], r.shapes))
    if r.coef_sizes is None:
        return replace(r.reply, X=X, Xdot=Xd, U=U)
    parts = iter(zip(ends[3:-1], ends[4:]))
    coefs: list = []
    for c in r.coef_sizes:
        if c < 0:
            coefs.append(None)
        else:
            a, b = next(parts)
            coefs.append(buf[a:b])
    return replace(r.reply, X=X, Xdot=Xd, U=U, coefs=tuple(coefs))
