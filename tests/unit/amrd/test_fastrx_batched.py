"""The SocketCAN reader's batched receive (amrd.io.can.fastrx.batched_reader over heldio.HeldBatch, one recvmmsg for
the frames waiting): the frames, stamps, channel names, python-can Messages and errors of the one-recvmsg-a-frame
reader, in its order, across batches and across drains that stop with frames still in the batch; and the drain's
node state after either way. No vcan here: an AF_UNIX datagram pair stands in for the raw CAN socket (the kernel
stamps each datagram, SO_TIMESTAMPNS, as it stamps CAN frames)."""
from __future__ import annotations

import socket
import struct
import time

import can
import numpy as np
import pytest

from amrd.bench.rx import standin_socketcan_bus, tick_records
from amrd.build.config import load_build
from amrd.io.can import heldio
from amrd.io.can.fastrx import RxFrame, batched_reader, socketcan_reader
from amrd.io.can.link import CanLink
from test_can_fastrx import CASES, FIELDS, FakeSocket, classic, stamp

pytestmark = pytest.mark.skipif(not heldio.batch_available(), reason="no held recvmmsg here")


def _pairs(n: int):
    pairs = [socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM) for _ in range(n)]
    for _, rx in pairs:
        rx.setsockopt(socket.SOL_SOCKET, 35, 1)
    return pairs


def _close(pairs):
    for a, b in pairs:
        a.close()
        b.close()


def _key(m) -> tuple:
    """A frame's fields but its stamp (two sockets, two stamps), its data as bytes and its class."""
    return tuple(getattr(m, f) for f in FIELDS if f != "timestamp") + (bytes(m.data), type(m))


def _take_all(take, limit: int = 10_000) -> list:
    out = []
    for _ in range(limit):
        m = take()
        if m is None:
            return out
        out.append(m)
    raise AssertionError("the reader never ran dry")


#: every kind of record the parser knows, over two batches and a part of a third
RECORDS = [cf for _ in range(5) for cf in CASES.values()]


def test_batched_reader_gives_the_frames_the_one_by_one_reader_gives_in_its_order():
    """Classic and FD records, error, remote and extended frames, raw DLCs above 8 and odd FD lengths, more than
    one batch holds: the same frames (a python-can Message where the one-by-one reader gives one), the same
    order, each stamped by the kernel at its sending."""
    (a, b), (c, d) = _pairs(2)
    try:
        one, batched = socketcan_reader(b, "can0", batched=False), socketcan_reader(d, "can0")
        assert not hasattr(one, "waiting") and hasattr(batched, "waiting")  # which reader each is
        assert len(RECORDS) > 2 * heldio.BATCH
        t0 = time.time()
        for cf in RECORDS:
            a.send(cf)
            c.send(cf)
        t1 = time.time()
        want, got = _take_all(one), _take_all(batched)
        assert [_key(m) for m in got] == [_key(m) for m in want] and len(got) == len(RECORDS)
        assert {m.channel for m in got} == {"can0"} and any(isinstance(m, RxFrame) for m in got)
        assert any(isinstance(m, can.Message) and m.is_error_frame for m in got)
        # the kernel stamps at the send; each record went to the one-by-one reader's socket just before the
        # batched reader's, so the stamps interleave: each frame has its own record's stamp
        mine, ref = [m.timestamp for m in got], [m.timestamp for m in want]
        assert t0 - 1e-6 <= ref[0] and mine[-1] <= t1 + 1e-6
        assert all(r < g < r_next for r, g, r_next in zip(ref, mine, ref[1:] + [t1 + 1.0]))
    finally:
        _close([(a, b), (c, d)])


def test_a_batch_left_half_read_comes_first_at_the_next_read():
    """A drain stops after a few frames with the rest of the batch taken from the socket: the next reads give
    those first, then the frames still in the socket, then what came since: nothing lost, the order kept."""
    (a, b), = _pairs(1)
    try:
        take = socketcan_reader(b, "can0")
        frames = [classic(0x100 + k, struct.pack("<H", k)) for k in range(heldio.BATCH + 8)]
        for cf in frames:
            a.send(cf)
        first = [take() for _ in range(5)]
        assert len(take.waiting) == heldio.BATCH - 5  # the rest of the first batch waits in the reader
        later = [classic(0x300 + k, b"\x01") for k in range(10)]
        for cf in later:
            a.send(cf)
        rest = _take_all(take)
        ids = [m.arbitration_id for m in first + rest]
        assert ids == [0x100 + k for k in range(heldio.BATCH + 8)] + [0x300 + k for k in range(10)]
        assert take() is None and not take.waiting
    finally:
        _close([(a, b)])


def test_a_bad_record_mid_batch_raises_at_its_turn_and_the_next_take_goes_on():
    """A read shorter than the frame header and a stamp out of range in the middle of a batch: python-can's
    CanOperationError at that frame, from both readers alike, and the frames after it follow."""
    good = [classic(0x181, bytes([k])) for k in range(6)]
    records = [(cf, stamp(10, 1000 * k), 0) for k, cf in enumerate(good)]
    records.insert(2, (bytes(7), stamp(10, 0), 0))  # short
    records.insert(5, (good[0], stamp(10, 1_000_000_000), 0))  # nanoseconds out of range

    class Batch:
        """HeldBatch's recvmmsg_stamped giving the records in two calls, then nothing."""

        def __init__(self):
            self.calls = [records[:4], records[4:]]

        def recvmmsg_stamped(self):
            return self.calls.pop(0) if self.calls else []

    readers = [socketcan_reader(FakeSocket([(*r, ("can0", 0)) for r in records]), "can0"),
               batched_reader(Batch(), "can0")]
    outcomes = []
    for take in readers:
        seen = []
        for _ in range(len(records) + 1):
            try:
                m = take()
            except can.CanOperationError as e:
                seen.append(str(e).split(":")[0])
                continue
            seen.append(None if m is None else (m.arbitration_id, bytes(m.data), m.timestamp))
        outcomes.append(seen)
    assert outcomes[0] == outcomes[1]
    assert outcomes[1][2] == "Error receiving" and outcomes[1][5].startswith("Timestamp nanoseconds")
    assert outcomes[1][-1] is None and sum(isinstance(x, tuple) for x in outcomes[1]) == 6


def test_a_receive_error_is_python_cans_and_the_reader_goes_on():
    class Batch:
        def __init__(self):
            self.calls = [OSError(100, "Network is down"), [(classic(0x181, b"\x07"), stamp(3, 0), 0)]]

        def recvmmsg_stamped(self):
            r = self.calls.pop(0) if self.calls else []
            if isinstance(r, BaseException):
                raise r
            return r

    take = batched_reader(Batch(), "can1")
    with pytest.raises(can.CanOperationError, match="Error receiving: Network is down"):
        take()
    m = take()
    assert (m.arbitration_id, m.data, m.timestamp, m.channel) == (0x181, b"\x07", 3.0, "can1")
    assert take() is None


def test_without_recvmmsg_or_the_held_calls_the_reader_is_todays(monkeypatch):
    (a, b), = _pairs(1)
    try:
        calls = heldio._CALLS
        monkeypatch.setattr(heldio, "_CALLS", calls[:3] + (None,) + calls[4:])  # a C library without recvmmsg
        one = socketcan_reader(b, "can0")
        monkeypatch.setattr(heldio, "_CALLS", None)  # no held calls (AMRD_HELD_IO=0)
        py = socketcan_reader(b, "can0")
        for take in (one, py):
            assert not hasattr(take, "waiting")
            a.send(CASES["classic 3"])
            m = take()
            assert (m.arbitration_id, m.data, m.channel) == (0x123, b"\x01\x02\x03", "can0") and take() is None
    finally:
        _close([(a, b)])


def _node_state(link) -> dict:
    rx = link.rx
    vals = {k: [None if x != x else x for x in np.asarray(getattr(rx, k), float).tolist()]
            for k in ("phi", "phi_dot", "rho", "rho_dot")}
    return dict(vals, pitch=list(rx.pitch), node_state=list(rx.node_state), faults=[int(f) for f in rx.node_faults],
                version=list(rx.node_version), bad=list(rx.node_bad), answered=list(link.ledger.answered),
                counters={k: v for k, v in link.counters.items() if k != "tx_frames"}, off=sorted(map(str, rx.off)))


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
@pytest.mark.parametrize("budget", [False, True], ids=["whole", "budget_cut"])
def test_the_drain_ends_in_the_same_node_state_either_way(fd, budget):
    """CanLink drains over python-can's SocketcanBus stand-in, one reading one recvmsg a frame, one batched: ticks
    of paper-n8's node frames with an unknown id, an extended and an error frame among them give the same node
    state after every drain; `budget_cut`: every drain stops after a few frames (min_rx_per_read 3, no budget),
    leaving frames in the socket and in the batch, and the two ways still take the same frames each drain."""
    base = tick_records(fd)
    extra = [classic(0x7AB, b"\x00"), classic(0x181 | 0x80000000, b"\xAA\xBB"),
             classic(0x040 | 0x20000000, bytes([0, 0x10]) + bytes(6))]
    ticks = [base[:k] + extra[k % 3:k % 3 + 1] + base[k:] for k in (3, 10, 20)] + [base + base]
    pairs = _pairs(2)
    build = load_build("paper-n8").with_changes(can={"fd": fd})
    links, takes, buses = [], [], []
    try:
        for (a, b), batched in zip(pairs, (False, True)):
            bus = standin_socketcan_bus(b)
            link = CanLink(build, bus=bus)
            link.open(time.time())
            if budget:
                link.rx.min_rx_per_read, link.rx.rx_budget_s = 3, -1.0
            links.append(link)
            takes.append(socketcan_reader(b, "can0", batched=batched))
            buses.append(bus)
        now, left = 100.0, 0
        total = sum(len(t) for t in ticks)
        for frames in ticks + [[]] * (total // 4 + 1 if budget else 0):  # empty ticks: cut drains work off the rest
            now += 0.01
            for a, _ in pairs:
                for cf in frames:
                    a.send(cf)
            for link, bus, take in zip(links, buses, takes):
                link.rx.drain(bus, now, take)
            left = max(left, len(takes[1].waiting))
            s1, s2 = _node_state(links[0]), _node_state(links[1])
            if budget:  # whether a cut drain works a backlog off compares the newest stamp's age from one drain
                # to the next (CanReceiver._falling_behind, 0.1 ms): the host's timing of two sockets, not the reader's
                for s in (s1, s2):
                    s["counters"].pop("rx_overflow")
            assert s1 == s2, {k: (s1[k], s2[k]) for k in s1 if s1[k] != s2[k]}
        assert links[1].counters["rx_frames"] == total and links[1].counters["error_frames"] == 1
        assert links[1].counters["unknown_frames"] >= 1
        assert takes[1]() is None and not takes[1].waiting
        assert bool(left) == budget  # the cut drains did stop with frames in the batch
    finally:
        for bus in buses:
            bus.shutdown()
        _close(pairs)
