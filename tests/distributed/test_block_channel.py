"""The direct channel to a block (ntgpy.distributed.block_channel): requests served in order,
each reply tagged with its request's round, an exception as a reply, and the server's threads
end when the driver closes the socket or never connects."""

import os
import select
import threading
import time

import pytest

from ntgpy.distributed.block_channel import BlockServer, connect, recv_message, send_message


def _address(tmp_path, name="b0"):
    return str(tmp_path / name)


def _threads():
    return {t for t in threading.enumerate() if t.name.startswith("ntgpy-block")}


def test_requests_are_served_in_order_with_their_rounds(tmp_path):
    before = _threads()
    seen = []

    def step(x):
        seen.append(x)
        if x == "boom":
            raise FloatingPointError("injected")
        return 2 * x

    addr = _address(tmp_path)
    BlockServer(step, addr)
    sock = connect(addr, timeout=5.0)
    for rnd, x in enumerate([1, "boom", 3], start=1):  # sent before any reply is read
        send_message(sock, (rnd, x))
    assert recv_message(sock) == (1, 2)
    rnd, exc = recv_message(sock)
    assert rnd == 2 and isinstance(exc, FloatingPointError) and "injected" in str(exc)
    assert recv_message(sock) == (3, 6)
    assert seen == [1, "boom", 3]
    assert not os.path.exists(addr)  # the socket's name goes once the driver is connected
    sock.close()  # the server's threads end
    deadline = time.monotonic() + 5.0
    while _threads() - before and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not _threads() - before


def test_a_busy_block_still_reads_requests(tmp_path):
    # the driver's send never waits for the step: a late block's next request is read (and
    # queued) while it still computes; its late reply comes first, with its own round
    release = threading.Event()

    def step(x):
        if x == "slow":
            release.wait(10.0)
        return x

    addr = _address(tmp_path)
    BlockServer(step, addr)
    sock = connect(addr, timeout=5.0)
    send_message(sock, (1, "slow"))
    sock.settimeout(2.0)
    send_message(sock, (2, b"x" * 4_000_000))  # larger than the socket's buffer
    assert select.select([sock], [], [], 0.2)[0] == []  # nothing yet: the block is busy
    release.set()
    sock.settimeout(None)
    assert recv_message(sock) == (1, "slow")
    assert recv_message(sock) == (2, b"x" * 4_000_000)
    sock.close()


def test_reply_that_cannot_be_pickled_becomes_an_error(tmp_path):
    addr = _address(tmp_path)
    BlockServer(lambda x: (lambda: x), addr)  # a local function does not pickle
    sock = connect(addr, timeout=5.0)
    send_message(sock, (7, 1))
    rnd, exc = recv_message(sock)
    assert rnd == 7 and isinstance(exc, RuntimeError) and "pickled" in str(exc)
    sock.close()


def test_closed_server_side_is_eof(tmp_path):
    addr = _address(tmp_path)
    BlockServer(lambda x: x, addr)
    sock = connect(addr, timeout=5.0)
    send_message(sock, (1, None))
    assert recv_message(sock) == (1, None)
    sock.shutdown(1)  # the driver stops sending: the server closes its end
    sock.settimeout(5.0)
    with pytest.raises(EOFError):
        recv_message(sock)
    sock.close()


def test_server_without_driver_closes_after_the_accept_timeout(tmp_path):
    before = _threads()
    addr = _address(tmp_path)
    BlockServer(lambda x: x, addr, accept_timeout=0.2)
    assert os.path.exists(addr)
    deadline = time.monotonic() + 5.0
    while (os.path.exists(addr) or _threads() - before) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not os.path.exists(addr) and not _threads() - before
    with pytest.raises(OSError):
        connect(addr, timeout=1.0)


def test_follow_up_message_after_the_reply(tmp_path):
    # ``follow`` runs after the reply is sent; its result is a second message of the same
    # round, None sends none, and an exception is sent as the second message
    def follow(out):
        if out == 3:
            raise ValueError("no fit")
        return None if out == 2 else ("fit", out)

    addr = _address(tmp_path)
    BlockServer(lambda x: x, addr, follow=follow)
    sock = connect(addr, timeout=5.0)
    for rnd in (1, 2, 3):
        send_message(sock, (rnd, rnd))
    assert recv_message(sock) == (1, 1)
    assert recv_message(sock) == (1, ("fit", 1))
    assert recv_message(sock) == (2, 2)
    assert recv_message(sock) == (3, 3)
    rnd, exc = recv_message(sock)
    assert rnd == 3 and isinstance(exc, ValueError)
    sock.close()


def test_a_message_cut_short_does_not_hang_the_driver():
    # A worker stopped inside a message (its header sent, not all of its bytes): the driver's
    # read gives up _MESSAGE_GRACE_S after the update's deadline instead of waiting for ever.
    import socket
    import struct

    from ntgpy.distributed import dask_engine

    a, b = socket.socketpair()
    try:
        a.sendall(struct.pack("!Q", 100) + b"x" * 10)
        t0 = time.monotonic()
        with pytest.raises(TimeoutError):
            dask_engine._recv_by(b, t0)
        assert time.monotonic() - t0 < dask_engine._MESSAGE_GRACE_S + 1.0
        assert b.gettimeout() is None  # the channel is back to blocking (the caller drops it)
    finally:
        a.close()
        b.close()
