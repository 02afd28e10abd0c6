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


def _seen(m) -> tuple:
    return (m.arbitration_id, bytes(m.data), bool(m.is_fd), bool(m.bitrate_switch), m.is_error_frame)


def test_frames_sent_at_once_are_read_one_by_one_as_if_sent_one_by_one():
    """send_raw_many (one datagram per MAX_BATCH) against send_raw frame by frame: the same frames in the same order,
    through recv_nowait and recv alike, a batch longer than MAX_BATCH and single frames between batches too."""
    import random

    from amrd.testing.socketbus import MAX_BATCH

    rng = random.Random(5)
    batches = [[(rng.randrange(0x800), bytes(rng.randrange(256) for _ in range(rng.choice((0, 3, 8, 24, 64)))))
                for _ in range(n)] for n in (1, 4, MAX_BATCH, MAX_BATCH + 3)]
    got = {}
    for way in ("one by one", "at once"):
        x, y = _pair()
        try:
            for k, frames in enumerate(batches):
                fd = k % 2 == 0
                if way == "at once":
                    x.send_raw_many(frames, fd, fd)
                else:
                    for arb, data in frames:
                        x.send_raw(arb, data, fd, fd)
                x.send(can.Message(arbitration_id=0x80, is_error_frame=True, data=bytes(8), is_extended_id=False))
            out = []
            while True:  # recv_nowait and recv in turn (a datagram's records read by both)
                m = y.recv_nowait() if len(out) % 2 else y.recv(timeout=0.05)
                if m is None:
                    break
                out.append(_seen(m))
            got[way] = out
            assert y.received == len(out) == sum(len(f) + 1 for f in batches)
        finally:
            x.shutdown()
            y.shutdown()
    assert got["at once"] == got["one by one"]


def test_multibus_sender_of_a_nodes_frame_sends_what_send_raw_sends():
    """MultiBus.sender_of on the cross-process bus: a node's frame on its own bus, as send_raw routes it; a
    broadcast frame (the SyncCommand) gets send_raw itself."""
    import firmware_protocol as fp
    from amrd.io.can.multi import MultiBus
    from firmware_protocol.routing import Router

    proto = fp.protocol(2)
    pairs = [_pair(), _pair()]
    bus = MultiBus([("can0", pairs[0][0]), ("can1", pairs[1][0])], Router(proto, [[1, 2], [3, 4]]), fd=True)
    try:
        fb = [proto.frame_id("Feedback", k) for k in (1, 2, 3, 4)]
        assert bus.sender_of(proto.SYNC_ID) == bus.send_raw
        bus.sender_of(fb[2])(fb[2], b"\x03" * 16, True, True)
        bus.send_raw(fb[3], b"\x04" * 16, True, True)
        ends = [p[1] for p in pairs]
        seen = [[_seen(m) for m in iter(e.recv_nowait, None)] for e in ends]
        assert seen == [[], [(fb[2], b"\x03" * 16, True, True, False), (fb[3], b"\x04" * 16, True, True, False)]]
    finally:
        bus.shutdown()
        for _, e in pairs:
            e.shutdown()


def _count_puts(bus) -> list:
    """[datagrams the bus has written], counted from now on."""
    n, put = [0], bus._put

    def counted(rec):
        n[0] += 1
        return put(rec)

    bus._put = counted
    return n


class _Counts:
    tx = 0
    send_errors = 0


def test_the_nodes_sender_sends_a_calls_frames_at_once_per_bus_counted_as_one_by_one():
    """hil.world.node_tx.NodeSender: the Feedback of several nodes in one call go as one datagram per bus (the
    daemon's send_many, amrd.io.can.fasttx), each bus's frames in their order, every frame counted; one bus alike;
    a bus whose buffer is full counts its frames as failed."""
    import firmware_protocol as fp
    from amrd.io.can.multi import MultiBus
    from firmware_protocol.routing import Router
    from hil.world.node_tx import NodeSender

    proto = fp.protocol(2)
    fb = [proto.frame_id("Feedback", k) for k in (1, 2, 3, 4)]
    frames = [(fb[k], bytes([k + 1]) * 16) for k in (0, 2, 1, 3)]  # the buses' frames interleaved
    pairs = [_pair(), _pair()]
    puts = [_count_puts(p[0]) for p in pairs]
    bus = MultiBus([("can0", pairs[0][0]), ("can1", pairs[1][0])], Router(proto, [[1, 2], [3, 4]]), fd=True)
    try:
        c = _Counts()
        NodeSender(bus, True).send(frames, c)
        assert (c.tx, c.send_errors) == (4, 0)
        ends = [p[1] for p in pairs]
        seen = [[_seen(m) for m in iter(e.recv_nowait, None)] for e in ends]
        assert seen == [[(fb[0], b"\x01" * 16, True, True, False), (fb[1], b"\x02" * 16, True, True, False)],
                        [(fb[2], b"\x03" * 16, True, True, False), (fb[3], b"\x04" * 16, True, True, False)]]
        assert [p[0] for p in puts] == [1, 1]  # one datagram per bus
    finally:
        bus.shutdown()
        for _, e in pairs:
            e.shutdown()
    x, y = _pair()
    put = _count_puts(x)
    try:
        c = _Counts()
        NodeSender(x, True).send(frames, c)
        assert (c.tx, c.send_errors) == (4, 0)
        assert [m.arbitration_id for m in iter(y.recv_nowait, None)] == [a for a, _ in frames] and put == [1]
        sent = 0
        for _ in range(100_000):  # nobody reads y: the buffer fills, then every call's frames fail
            NodeSender(x, True).send(frames, c)
            if c.send_errors:
                break
            sent += 4
        assert c.send_errors == 4 and c.tx == 4 + sent
    finally:
        x.shutdown()
        y.shutdown()
