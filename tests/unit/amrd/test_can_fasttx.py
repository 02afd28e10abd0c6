"""The CAN link's send fast path (amrd.io.can.fasttx + amrd.io.can.txframes) puts on every kind of bus the bytes
python-can's `bus.send(can.Message(...))` of the protocol's own encoding would have put there, in the same order,
for both protocols, with a calibration, on one bus and on two; a send the interface refuses (ENOBUFS, a full
socket buffer) is counted and reported, never raised."""
import errno
import os
import socket

import can
import numpy as np
import pytest
from can.interfaces.socketcan import SocketcanBus

import firmware_protocol as fp
from amrd.io.can import fasttx
from amrd.io.can.link import CanLink
from amrd.io.can.multi import MultiBus
from amrd.runtime.ports import ActuatorCommand
from amrd.testing.lockstep import standin_build
from amrd.testing.socketbus import SocketBus, socket_pair
from firmware_protocol.routing import Router


def socketcan_standin(sock):
    """python-can's own SocketcanBus (its send as on the robot) over a datagram socket standing in for its raw CAN
    socket: what it writes is the struct can_frame / canfd_frame it would write to the kernel."""
    bus = SocketcanBus.__new__(SocketcanBus)
    bus.socket, bus.channel, bus._bcm_sockets, bus._is_filtered = sock, "can0", {}, False
    bus._can_protocol = can.CanProtocol.CAN_FD
    bus._periodic_tasks, bus._filters, bus._is_shutdown = [], None, False
    return bus


@pytest.fixture
def raw_socketcan(monkeypatch):
    """The stand-in SocketcanBus taken for python-can's SocketcanBus on a raw CAN socket (its socket is a datagram
    socket, not AF_CAN): the link's transmitter choice sees the robot's bus."""
    monkeypatch.setattr(fasttx, "socketcan_socket", lambda bus: bus.socket if isinstance(bus, SocketcanBus) else None)


class Wire:
    """`kind` buses of a build (one, or one per can.buses entry as a MultiBus routed as the build): the link's
    side (`bus`) and what each bus carried (`frames()`: per bus the frames' records, the SocketBus's send stamp cut,
    one per frame whether a datagram carried one or several)."""

    def __init__(self, b, kind: str):
        groups = b.can.buses or [{"channel": "can0", "nodes": list(b.node_ids)}]
        self.kind, self.ends, self.peers = kind, [], []
        for _ in groups:
            if kind == "socketbus":
                mine, peer = socket_pair()
                self.ends.append(SocketBus(mine))
            else:
                mine, peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
                self.ends.append(socketcan_standin(mine))
            self.peers.append(peer)
        if b.can.buses:
            router = Router(fp.protocol(2 if b.can.fd else 1), [g["nodes"] for g in groups])
            self.bus = MultiBus([(g["channel"], e) for g, e in zip(groups, self.ends)], router, fd=bool(b.can.fd))
        else:
            self.bus = self.ends[0]

    def frames(self) -> list:
        out = []
        for p in self.peers:
            got = []
            while True:
                try:
                    rec = p.recv(256, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    break
                if self.kind != "socketbus":
                    got.append(rec)
                    continue
                off = 0
                while off < len(rec):  # stamp (8 bytes), id (4), flags (1), length (1), data
                    end = off + 14 + rec[off + 13]
                    got.append(rec[off + 8:end])
                    off = end
            out.append(got)
        return out

    def forbid_python_can_send(self):
        """Any python-can send on these buses fails the test: the fast path must not take it."""
        def boom(*a, **k):
            raise AssertionError("the fast path called python-can's send")
        for e in self.ends:
            e.send = boom

    def close(self):
        for e in self.ends:
            e.shutdown()
        for p in self.peers:
            p.close()


def robot(fd: bool, two: bool):
    """dual-n8 (both wheels on every axis) with every calibration field, nodes 1..4 and 9..12 on FD (CommandHigh and
    SyncCommand both sent), the segments driven by a permutation of them."""
    ids = [1, 2, 3, 4, 9, 10, 11, 12] if fd else list(range(1, 9))
    can_sec = {"fd": fd, "node_ids": ids}
    if two:
        can_sec["buses"] = [{"channel": "can0", "nodes": [ids[0], ids[3], ids[5]]},
                            {"channel": "can1", "nodes": [ids[1], ids[2], ids[4], ids[6], ids[7]]}]
    rng = np.random.default_rng(7)
    cal = {"verified": True, "node_ids": [ids[k] for k in rng.permutation(8)],
           "yaw_sign": [1, -1] * 4, "yaw_offset_rad": [0.1] * 8, "yaw_motor_sign": [-1, 1, 1, -1] * 2,
           "wheel_sign": [1, -1, -1, 1] * 4}
    return standin_build("dual-n8", can=can_sec, calibration=cal)


def python_can_frames(link, cmd, tick, counters):
    """The tick's frames as the protocol's own encoder makes them (fp.encode of Command / Sync; codec_fd.encode_tick
    of the SyncCommand / CommandHigh) from the set-point pipeline's values: (arbitration id, data) in wire order."""
    sp = link.setpoints.command(cmd)
    yaw, wheels, lift = sp.yaw, sp.wheels, sp.lift
    if link.fd:
        p = link.proto
        slots = {nid: p.Setpoint(yaw[i], tuple(wheels[i]), lift[i], sp.enable) for i, nid in enumerate(link.node_ids)}
        return p.encode_tick(tick & 0xFFFF, slots)
    out = [fp.encode(fp.Command(nid, yaw[i], tuple(wheels[i]), lift[i], sp.enable, counters[i]))
           for i, nid in enumerate(link.node_ids)]
    return out + [fp.encode(fp.Sync(tick & 0xFFFF))]


@pytest.mark.parametrize("two", [False, True], ids=["one_bus", "two_buses"])
@pytest.mark.parametrize("kind", ["socketcan", "socketbus"])
@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_the_fast_path_puts_the_bytes_python_can_would(fd, kind, two, raw_socketcan):
    b = robot(fd, two)
    fast, ref = Wire(b, kind), Wire(b, kind)
    fast.forbid_python_can_send()
    link = CanLink(b, bus=fast.bus)
    link.open(0.0)
    rng = np.random.default_rng(11)
    try:
        for t in range(40):
            c = ActuatorCommand(rng.uniform(-8, 8, b.n), rng.uniform(-70, 70, b.n_w), rng.random(b.n) < 0.5, t % 4 > 0)
            c.yaw_rate[t % b.n] = (np.nan, np.inf, -np.inf)[t % 3]
            c.wheel_rate[t % b.n_w] = 1e-4 * (t - 20)  # values near and at the LSB's rounding points
            tick = 65530 + t  # the Tick / Counter roll over
            link.write(c, tick, 0.01 * t)
            for arb, data in python_can_frames(link, c, tick, [(t + 1) & 0xFF] * b.n):
                ref.bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=fd,
                                         bitrate_switch=fd), timeout=0.0)
            got, want = fast.frames(), ref.frames()
            assert got == want and sum(map(len, got)) >= 2
        assert link.counters["tx_errors"] == 0 and link.counters["encode_errors"] == 0
        assert link.ledger.count == 40  # every Sync / SyncCommand went into the ledger
    finally:
        link.close()
        fast.close()
        ref.close()


def test_the_transmitter_is_chosen_by_what_the_bus_offers(raw_socketcan):
    a, b = socket_pair()
    sb = SocketBus(a)
    assert fasttx.transmitter(sb) == sb.send_raw
    s1, s2 = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    sc = socketcan_standin(s1)
    assert fasttx.transmitter(sc).__qualname__.startswith("socketcan_sender")
    sc.channel = ""  # every interface: python-can addresses each frame (sendto): its own send
    assert fasttx.transmitter(sc).__qualname__.startswith("message_sender")
    v = can.Bus(interface="virtual", channel="amrd-fasttx-choice")
    assert fasttx.transmitter(v).__qualname__.startswith("message_sender")
    for x in (sb, sc, v):
        x.shutdown()
    for s in (b, s2):
        s.close()


class FullSocket(socket.socket):
    """A socket whose every send fails as a raw CAN socket's does when the interface's queue is full (ENOBUFS) or
    its buffer is (EAGAIN)."""

    err = errno.ENOBUFS

    def send(self, *a, **k):
        if self.err == errno.EAGAIN:
            raise BlockingIOError(errno.EAGAIN, os.strerror(errno.EAGAIN))
        raise OSError(self.err, os.strerror(self.err))


@pytest.mark.parametrize("err", [errno.ENOBUFS, errno.EAGAIN], ids=["ENOBUFS", "EAGAIN"])
def test_a_refused_send_is_counted_with_python_cans_message_and_never_raised(err, raw_socketcan):
    b = robot(False, False)
    sock = FullSocket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.err = err
    bus = socketcan_standin(sock)
    link = CanLink(b, bus=bus)
    link.open(0.0)
    try:
        link.write(ActuatorCommand(np.zeros(b.n), np.zeros(b.n_w), np.zeros(b.n, bool), True), 0, 0.0)
        r = link.read(0.0)
        assert r.counters["tx_errors"] == b.n + 1 and r.counters["tx_frames"] == 0
        assert link.ledger.count == 0  # a Sync that did not go out is not waited for
        ev = [e for e in r.events if e[0] == "can_tx_error"]
        assert len(ev) == 1
        if err == errno.ENOBUFS:  # python-can's own words for the same refusal
            with pytest.raises(can.CanOperationError) as pc:
                bus.send(can.Message(arbitration_id=1, data=b"\x00", is_extended_id=False), timeout=0.0)
            assert str(pc.value).split(" [Error")[0] in ev[0][1]
        else:
            assert "Transmit buffer full" in ev[0][1]
        link.write(ActuatorCommand(np.zeros(b.n), np.zeros(b.n_w), np.zeros(b.n, bool), True), 1, 0.01)
        assert "can_tx" in link.read(0.01).faults  # consecutive failures past the limit: the fault, as before
    finally:
        link.close()
        sock.close()


def test_a_trace_logs_python_can_messages_and_the_frames_are_the_same(tmp_path):
    """While a trace is written every frame is a python-can Message through bus.send (the trace logs it): the
    same bytes as the fast path's."""
    b = robot(True, False)
    fast, traced = Wire(b, "socketbus"), Wire(b, "socketbus")
    la, lb = CanLink(b, bus=fast.bus), CanLink(b, bus=traced.bus, trace=str(tmp_path / "t.log"))
    sent = []
    orig = traced.ends[0].send
    traced.ends[0].send = lambda m, timeout=None: (sent.append(m), orig(m, timeout))
    for lk in (la, lb):
        lk.open(0.0)
    try:
        c = ActuatorCommand(np.full(b.n, 0.3), np.full(b.n_w, -2.0), np.zeros(b.n, bool), True)
        for t in range(3):
            la.write(c, t, 0.0)
            lb.write(c, t, 0.0)
            assert fast.frames() == traced.frames()
        assert len(sent) == 6 and all(isinstance(m, can.Message) for m in sent)
    finally:
        for lk in (la, lb):
            lk.close()
        fast.close()
        traced.close()
    text = (tmp_path / "t.log").read_text()
    assert text.count("#") >= 6  # candump lines, one per frame sent
