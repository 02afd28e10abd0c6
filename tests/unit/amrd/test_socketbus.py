"""The stand-in cross-process CAN bus (amrd.testing.socketbus): both ways, the sender's time, no echo,
bounded waits, CAN FD frames, and the CAN link's fast path giving what recv gives."""
import time

import can
import pytest

from amrd.testing.socketbus import SocketBus, socket_pair


def _pair():
    a, b = socket_pair()
    return SocketBus(a), SocketBus(b)


def test_socket_bus_carries_frames_both_ways_with_the_senders_time_and_no_echo():
    x, y = _pair()
    try:
        t0 = time.time()
        x.send(can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False))
        y.send(can.Message(arbitration_id=0x80, is_error_frame=True, data=bytes(8), is_extended_id=False))
        m = y.recv(timeout=1.0)
        assert m.arbitration_id == 0x123 and bytes(m.data) == b"\x01\x02\x03" and not m.is_extended_id
        assert t0 <= m.timestamp <= time.time()
        e = x.recv(timeout=1.0)
        assert e.is_error_frame and e.arbitration_id == 0x80
        assert x.recv(timeout=0.0) is None and y.recv(timeout=0.0) is None  # nobody hears its own frames
        assert x.receive_own_messages is False
    finally:
        x.shutdown()
    with pytest.raises(can.CanOperationError, match="closed its end"):
        y.recv(timeout=1.0)
    y.shutdown()


def test_socket_bus_recv_waits_at_most_its_timeout():
    x, y = _pair()
    try:
        t0 = time.monotonic()
        assert y.recv(timeout=0.05) is None
        assert 0.04 <= time.monotonic() - t0 < 1.0
    finally:
        x.shutdown()
        y.shutdown()


_FIELDS = ("arbitration_id", "dlc", "is_fd", "is_error_frame", "is_remote_frame", "is_extended_id", "timestamp",
           "channel", "bitrate_switch", "error_state_indicator", "is_rx")


def test_socket_bus_carries_a_64_byte_fd_frame_and_a_classic_one():
    x, y = _pair()
    try:
        x.send(can.Message(arbitration_id=0x101, data=bytes(range(64)), is_fd=True, bitrate_switch=True,
                           is_extended_id=False))
        x.send(can.Message(arbitration_id=0x80, data=b"\x01\x02", is_extended_id=False))
        fd, classic = y.recv(timeout=1.0), y.recv(timeout=1.0)
        assert (fd.arbitration_id, bytes(fd.data), fd.is_fd, fd.bitrate_switch) == (0x101, bytes(range(64)), True, True)
        assert (classic.arbitration_id, bytes(classic.data), classic.is_fd) == (0x80, b"\x01\x02", False)
    finally:
        x.shutdown()
        y.shutdown()


def test_socket_bus_recv_nowait_gives_what_recv_gives():
    """The CAN link's fast path (amrd.io.can.fastrx) on this bus: the same fields as recv() for plain,
    FD (with and without BRS), error, extended and remote frames; a light RxFrame for the plain ones."""
    from amrd.io.can.fastrx import RxFrame, reader

    sent = [can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False),
            can.Message(arbitration_id=0x701, data=b"", is_extended_id=False),
            can.Message(arbitration_id=0x281, data=bytes(range(16)), is_fd=True, bitrate_switch=True, is_extended_id=False),
            can.Message(arbitration_id=0x281, data=bytes(12), is_fd=True, is_extended_id=False),
            can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8), is_extended_id=False),
            can.Message(arbitration_id=0x18FF1234, data=b"\x01", is_extended_id=True),
            can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=0, is_extended_id=False)]
    x, y = _pair()
    try:
        assert reader(y) == y.recv_nowait
        assert y.recv_nowait() is None  # nothing waiting: no wait either
        t0 = time.time()
        for m in sent:
            x.send(m)
            x.send(m)
        for m in sent:
            fast, slow = y.recv_nowait(), y.recv(timeout=1.0)
            assert t0 <= fast.timestamp <= slow.timestamp <= time.time()  # the sender's time of each copy
            fast.timestamp = slow.timestamp
            for f in _FIELDS:
                assert getattr(fast, f) == getattr(slow, f), (m, f)
            assert bytes(fast.data) == bytes(slow.data)
            assert isinstance(fast, RxFrame) == (not (m.is_error_frame or m.is_extended_id or m.is_remote_frame))
        assert y.recv_nowait() is None and y.received == 2 * len(sent)
    finally:
        x.shutdown()
    with pytest.raises(can.CanOperationError, match="closed its end"):
        y.recv_nowait()
    y.shutdown()
