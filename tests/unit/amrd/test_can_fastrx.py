"""The CAN link's receive fast path (amrd/io/can/fastrx.py): the SocketCAN frame parser gives the fields
python-can's own socketcan capture_message gives for the same bytes and kernel stamp (classic, FD with
BRS / ESI, remote, extended, error frames, raw DLCs above 8, odd FD lengths, local frames, short reads),
the reader is chosen once per bus by what the bus offers, MultiBus's fast path keeps its round-robin, echo
filter and channel names, and the link reads the same state through either path."""
import functools
import socket
import struct
import time

import can
import pytest
from can.interfaces.socketcan import SocketcanBus
from can.interfaces.socketcan.socketcan import capture_message

import firmware_protocol as fp
from amrd.io.can import fastrx
from amrd.io.can.fastrx import RxFrame, reader, socketcan_frame, socketcan_reader
from amrd.io.can.link import CanLink
from amrd.io.can.multi import MultiBus
from amrd.testing.buses import virtual_channel
from amrd.testing.lockstep import standin_build
from firmware_protocol.routing import Router

EFF, RTR, ERR = 0x80000000, 0x40000000, 0x20000000
FIELDS = ("arbitration_id", "dlc", "is_fd", "is_error_frame", "is_remote_frame", "is_extended_id", "timestamp",
          "channel", "bitrate_switch", "error_state_indicator", "is_rx")


def classic(can_id: int, data: bytes, len8: int = 0) -> bytes:
    return struct.pack("=IBB1xB", can_id, len(data), 0, len8) + data.ljust(8, b"\x00")


def canfd(can_id: int, data: bytes, flags: int = 0, length: int | None = None) -> bytes:
    n = len(data) if length is None else length
    return struct.pack("=IBB1xB", can_id, n, flags, 0) + data.ljust(64, b"\x00")


class FakeSocket:
    """What recvmsg returns, one record at a time: (frame bytes, ancillary, msg flags, address)."""

    def __init__(self, records):
        self.records = list(records)
        self.calls = []

    def recvmsg(self, bufsize, ancbufsize, flags=0):
        self.calls.append((bufsize, ancbufsize, flags))
        if not self.records:
            raise BlockingIOError
        r = self.records.pop(0)
        if isinstance(r, BaseException):
            raise r
        return r


def stamp(sec: int, nsec: int):
    return [(socket.SOL_SOCKET, 35, struct.pack("@ll", sec, nsec))]


CASES = {
    "classic 8": classic(0x181, bytes(range(1, 9))),
    "classic empty": classic(0x701, b""),
    "classic 3": classic(0x123, b"\x01\x02\x03"),
    "classic raw dlc 12": classic(0x181, bytes(8), len8=12),
    "classic len8 ignored below 8": classic(0x181, b"\x01", len8=12),
    "remote": classic(0x181 | RTR, b""),
    "extended": classic(0x18FF1234 | EFF, b"\xAA\xBB"),
    "extended remote": classic(0x1234 | EFF | RTR, b""),
    "error bus-off": classic(0x040 | ERR, bytes([0, 0x10, 0, 0, 0, 0, 0, 0])),
    "fd 16 brs": canfd(0x281, bytes(range(16)), 0x01),
    "fd 12 esi": canfd(0x281, bytes(range(12)), 0x02),
    "fd 64 brs esi": canfd(0x281, bytes(range(64)), 0x03),
    "fd 8 no brs": canfd(0x281, bytes(8)),
    "fd length 10 (not a DLC length)": canfd(0x281, bytes(range(10)), 0x01),
    "fd extended": canfd(0x1ABCDE | EFF, bytes(12), 0x01),
    "fd error": canfd(0x004 | ERR, bytes(8)),
}


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("channel, addr", [("can0", ("can0", 0x0)), ("", ("can3", 0x0))])
def test_socketcan_frame_has_the_fields_python_can_gives(name, channel, addr):
    cf = CASES[name]
    anc = stamp(1_798_000_000, 123_456_789)
    want = capture_message(FakeSocket([(cf, anc, 0, addr)]), get_channel=channel == "")
    if not want.channel and channel:
        want.channel = channel
    got = socketcan_reader(FakeSocket([(cf, anc, 0, addr)]), channel)()
    for f in FIELDS:
        assert getattr(got, f) == getattr(want, f), (name, f)
    assert bytes(got.data) == bytes(want.data)
    plain = not (want.is_error_frame or want.is_remote_frame or want.is_extended_id)
    assert isinstance(got, RxFrame) == (plain and name not in ("classic raw dlc 12", "fd length 10 (not a DLC length)"))


def test_socketcan_frame_of_a_local_frame_is_not_rx_as_python_can_says():
    cf = CASES["classic 8"]
    got = socketcan_frame(cf, stamp(5, 0), socket.MSG_DONTROUTE, "can0")
    want = capture_message(FakeSocket([(cf, stamp(5, 0), socket.MSG_DONTROUTE, ("can0", 0))]))
    assert got.is_rx is False and want.is_rx is False and got.timestamp == 5.0


def test_socketcan_reader_reads_non_blocking_and_says_none_when_empty():
    sock = FakeSocket([(CASES["classic 3"], stamp(1, 500_000_000), 0, ("can0", 0))])
    take = socketcan_reader(sock, "can0")
    m = take()
    assert (m.arbitration_id, m.data, m.dlc, m.timestamp) == (0x123, b"\x01\x02\x03", 3, 1.5)
    assert take() is None
    assert all(flags & socket.MSG_DONTWAIT and size == 72 for size, _, flags in sock.calls)


def test_socketcan_reader_errors_are_python_cans():
    take = socketcan_reader(FakeSocket([OSError(100, "Network is down")]), "can0")
    with pytest.raises(can.CanOperationError, match="Network is down"):
        take()
    with pytest.raises(can.CanOperationError, match="out of range"):
        socketcan_frame(CASES["classic 8"], stamp(1, 1_000_000_000), 0, "can0")
    for short in (b"", b"\x81\x01\x00", bytes(7)):  # a read shorter than the frame header
        with pytest.raises(can.CanOperationError, match="short CAN frame"):
            socketcan_frame(short, stamp(1, 0), 0, "can0")


def test_socketcan_frame_without_a_stamp_has_none():
    assert socketcan_frame(CASES["classic 3"], [], 0, "can0").timestamp == 0.0  # the link counts it at read time


def test_socketcan_frame_short_data_read_is_what_python_can_makes_of_it():
    cf = classic(0x181, bytes(range(8)))[:12]  # the header says 8 bytes, 4 arrived
    want = capture_message(FakeSocket([(cf, stamp(1, 0), 0, ("can0", 0))]))
    got = socketcan_frame(cf, stamp(1, 0), 0, "can0")
    assert (got.dlc, bytes(got.data)) == (want.dlc, bytes(want.data)) == (8, bytes(range(4)))


def test_socketcan_reader_on_a_kernel_stamped_socket_matches_python_can():
    """Datagrams with the kernel's SO_TIMESTAMPNS stamp (an AF_UNIX pair; no vcan here): the fast reader and
    python-can's capture_message read the same fields from the same sequence of frames."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    c, d = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        for s in (b, d):
            s.setsockopt(socket.SOL_SOCKET, 35, 1)
        for cf in CASES.values():
            a.send(cf)
            c.send(cf)
        t0 = time.time()
        take = socketcan_reader(b, "can0")
        for name in CASES:
            got = take()
            want = capture_message(d)
            want.channel = "can0"
            assert abs(got.timestamp - t0) < 5.0, name
            got.timestamp = want.timestamp = 0.0  # two sockets, two stamps
            for f in FIELDS:
                assert getattr(got, f) == getattr(want, f), (name, f)
            assert bytes(got.data) == bytes(want.data)
        assert take() is None
    finally:
        for s in (a, b, c, d):
            s.close()


# ------------------------------------------------------------------ which reader

def test_reader_of_a_python_can_virtual_bus_is_its_recv():
    ch = virtual_channel("fastrx")
    x, y = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    try:
        take = reader(x)
        assert isinstance(take, functools.partial) and take.func == x.recv and take.args == (0.0,)
        y.send(can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False))
        m = take()
        assert isinstance(m, can.Message) and m.arbitration_id == 0x181
        assert take() is None
    finally:
        x.shutdown()
        y.shutdown()


class Offers:
    filters = None

    def __init__(self):
        self.frames = [RxFrame(1.0, 0x181, 1, b"\x01")]

    def recv_nowait(self):
        return self.frames.pop() if self.frames else None

    recv_calls = 0

    def recv(self, timeout=None):  # python-can's path: counted, nothing waiting
        self.recv_calls += 1
        return None


def test_reader_takes_recv_nowait_where_the_bus_offers_it_unless_filtered_or_traced():
    bus = Offers()
    assert reader(bus) == bus.recv_nowait
    assert reader(bus, traced=True).func == bus.recv  # the trace logs python-can Messages
    bus.filters = [{"can_id": 0x181, "can_mask": 0x7FF}]  # python-can filters in recv
    assert reader(bus).func == bus.recv


def test_reader_of_socketcan_is_the_raw_socket_parser(monkeypatch):
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        bus = SocketcanBus.__new__(SocketcanBus)  # no vcan here: python-can's bus object over a stand-in socket
        bus.socket, bus.channel = b, "can0"
        assert isinstance(reader(bus), functools.partial)  # not an AF_CAN socket: python-can's recv
        monkeypatch.setattr(socket, "AF_CAN", socket.AF_UNIX, raising=False)
        take = reader(bus)
        assert not isinstance(take, functools.partial)
        a.send(CASES["classic 3"])
        m = take()
        assert isinstance(m, RxFrame) and (m.arbitration_id, m.data, m.channel) == (0x123, b"\x01\x02\x03", "can0")
        assert take() is None
    finally:
        a.close()
        b.close()


# ------------------------------------------------------------------ MultiBus

def test_multibus_recv_nowait_keeps_round_robin_channels_and_echo_filter():
    groups = [[1, 2], [3, 4]]
    chans = [virtual_channel("fastrx-multi") for _ in groups]
    mine = [can.Bus(interface="virtual", channel=c, receive_own_messages=True) for c in chans]
    peers = [can.Bus(interface="virtual", channel=c) for c in chans]
    bus = MultiBus(list(zip(("can0", "can1"), mine)), Router(fp, groups))
    try:
        bus.send(fp.to_can_message(fp.Sync(7)))  # on both buses: both echo it
        for k in range(3):
            for p, base in zip(peers, (0x180, 0x190)):
                p.send(can.Message(arbitration_id=base + k, data=bytes([k]), is_extended_id=False))
        got = [bus.recv_nowait() for _ in range(6)]
        assert bus.recv_nowait() is None
        assert [m.channel for m in got] == ["can0", "can1"] * 3  # round-robin, named
        assert [m.arbitration_id for m in got] == [0x180, 0x190, 0x181, 0x191, 0x182, 0x192]
        assert bus.own_echo_frames == 2
    finally:
        bus.shutdown()
        for p in peers:
            p.shutdown()


# ------------------------------------------------------------------ the link

def _tick_frames(b):
    out = []
    for k, nid in enumerate(b.node_ids):
        out.append(fp.to_can_message(fp.Feedback(nid, 0.1 * k, -0.2, fp.PitchState.LIFTED, fp.Fault.NONE, 3)))
        out.append(fp.to_can_message(fp.WheelFeedback(nid, (1.0, 2.0 + k), (0.5, -0.5))))
        out.append(fp.to_can_message(fp.Heartbeat(nid, fp.NodeState.OPERATIONAL, 0, fp.PROTOCOL_VERSION)))
    out.append(can.Message(arbitration_id=0x7AB, data=b"\x00", is_extended_id=False))  # not the protocol's
    out.append(can.Message(arbitration_id=0x181, data=b"\x00", is_extended_id=True))  # extended
    return out


def test_link_reads_the_same_state_through_the_fast_path_as_through_recv():
    """A link whose reader is the fast path (a bus offering recv_nowait with RxFrames) ends a read in the
    state a link reading the same frames through python-can's recv ends in."""
    b = standin_build()
    frames = _tick_frames(b)

    class Fast(Offers):
        def __init__(self, frames):
            self.frames = [m if m.is_extended_id else RxFrame(m.timestamp, m.arbitration_id, m.dlc, bytes(m.data))
                           for m in reversed(frames)]

    ch = virtual_channel("fastrx-link")
    slow, peer = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    try:
        links = []
        for bus in (Fast(frames), slow):
            link = CanLink(b, bus=bus)
            link.open(100.0)
            if bus is slow:
                for m in frames:
                    peer.send(m)
            links.append((link, link.read(100.01)))
        (fast_link, r1), (slow_link, r2) = links
        assert fast_link._take == fast_link._bus.recv_nowait and slow_link._take.func == slow.recv
        for f in ("phi", "phi_dot", "rho", "rho_dot"):
            assert list(getattr(r1, f)) == pytest.approx(list(getattr(r2, f)), nan_ok=True), f
        assert r1.pitch == r2.pitch == ["lifted"] * len(b.node_ids) and r1.node_state == r2.node_state
        keys = ("rx_frames", "decode_errors", "unknown_frames", "foreign_frames")
        assert {k: r1.counters[k] for k in keys} == {k: r2.counters[k] for k in keys}
        assert r1.counters["rx_frames"] == len(frames)
    finally:
        slow.shutdown()
        peer.shutdown()


def test_link_chooses_the_reader_once_per_bus():
    b = standin_build()
    one, two = Offers(), Offers()
    link = CanLink(b, bus=one)
    link.open(0.0)
    link.read(0.01)
    first = link._take
    link.read(0.02)
    assert link._take is first and link._take == one.recv_nowait
    link._bus = two  # another bus (a test's swap, a reopen): its own reader
    link.read(0.03)
    assert link._take == two.recv_nowait
    assert one.recv_calls == two.recv_calls == 0 and link.counters["rx_frames"] == 2


@pytest.mark.parametrize("fd", [False, True])
def test_fast_path_reads_every_fault_flag_and_their_clearing(fd):
    """The hot path skips assembling the faults when no flag is set: each flag alone, all of them, and none
    again come out as the node reported them."""
    b = standin_build(can={"fd": fd, "data_bitrate": 8_000_000} if fd else {})
    p = fp.protocol(2 if fd else 1)
    nid = b.node_ids[0]
    bus = Offers()
    link = CanLink(b, bus=bus)
    link.open(0.0)
    every = fp.Fault(0)
    for f in fp.Fault:
        every |= f
    for k, f in enumerate([*fp.Fault, every, fp.Fault.NONE]):
        if fd:
            msg = fp.FeedbackFD(nid, 0.1, 0.0, fp.PitchState.GROUNDED, f, k & 0xFF)
        else:
            msg = fp.Feedback(nid, 0.1, 0.0, fp.PitchState.GROUNDED, f, k & 0xFF)
        m = p.to_can_message(msg)
        bus.frames = [RxFrame(0.0, m.arbitration_id, m.dlc, bytes(m.data), None, fd)]
        link.read(0.01 * (k + 1))
        assert link.rx.node_faults[0] == f, f
        assert link.counters["rx_frames"] == k + 1 and link.counters["decode_errors"] == 0


def test_bench_rx_measures_every_way_on_python_cans_socketcan_bus():
    """`amrd bench`'s rx_us_per_frame: python-can's SocketcanBus recv and the fast reader (one recvmsg a frame,
    and batched) take and drain the same tick of frames (every one decoded, or it raises)."""
    from amrd.bench.rx import bench_rx

    res = bench_rx(quick=True)
    assert set(res) == {"classic", "fd"} and res["classic"]["frames"] == 24 and res["fd"]["frames"] == 16
    for r in res.values():
        for what in ("take", "drain"):
            assert r[what]["recv"] > 0 and r[what]["fast"] > 0 and r[what]["batched"] > 0
            assert r[what]["ratio"] == pytest.approx(r[what]["fast"] / r[what]["recv"], rel=0.01)
            assert r[what]["batch_ratio"] == pytest.approx(r[what]["batched"] / r[what]["fast"], rel=0.01)


def test_link_with_a_trace_reads_python_can_messages(tmp_path):
    """A trace logs python-can Messages: a traced link takes python-can's recv even where a fast path is offered."""
    b = standin_build()
    bus = Offers()
    link = CanLink(b, bus=bus, trace=str(tmp_path / "t.log"))
    link.read(0.0)  # read before open: the reader is chosen again at open
    link.open(0.0)
    link.read(0.01)
    assert isinstance(link._take, functools.partial) and link._take.func == bus.recv and bus.recv_calls == 1
    link.close()
