"""What reaches the nodes, whatever the protocol: one set-point pipeline (clamp to the DBC ranges, a non-finite
value -> 0, the calibration, the node slots) feeds the classic Command encoders and the FD SyncCommand /
CommandHigh alike; the calibration is undone on the feedback the same way for both."""
import can
import numpy as np
import pytest

import firmware_protocol as fp
from amrd.io.can.link import CanLink
from amrd.runtime.ports import ActuatorCommand
from amrd.testing.lockstep import standin_build as make_build


def drain(bus):
    out = []
    while (m := bus.recv(timeout=0.0)) is not None:
        out.append(m)
    return out


def nodes_for(b, proto):
    return [fp.NodeStateMachine(nid, sum(1 for j in b.wheel_axis if j == i), protocol=proto)
            for i, nid in enumerate(b.node_ids)]


@pytest.mark.parametrize("fd_on", [False, True], ids=["classic", "fd"])
def test_reversed_motor_and_wheel_are_driven_reversed_on_both_protocols(fd_on):
    """A build commissioned with yaw_motor_sign = wheel_sign = -1: a +0.1 rad/s joint and +1 rad/s wheel command
    reach every node as -0.1 / -1.0, on classic CAN and on CAN FD."""
    b0 = make_build("dual-n8", can={"fd": fd_on})
    cal = {"verified": True, "yaw_motor_sign": [-1] * b0.n, "wheel_sign": [-1] * b0.n_w}
    b = b0.with_changes(calibration=cal)
    ch = b.can.channel
    mine, peer = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    link = CanLink(b, bus=mine)
    link.open(0.0)
    nodes = nodes_for(b, 2 if fd_on else 1)
    try:
        for t in range(2):  # Sync 0: BOOT -> PRE_OPERATIONAL; 1: enabled -> OPERATIONAL
            c = ActuatorCommand(np.full(b.n, 0.1), np.full(b.n_w, 1.0), np.zeros(b.n, bool), True)
            link.write(c, t, 0.01 * t)
            for m in drain(peer):
                for nd in nodes:
                    nd.handle(m.arbitration_id, bytes(m.data), 0.01 * t)
        assert all(nd.state is fp.NodeState.OPERATIONAL for nd in nodes)
        yaw = [nd.actuators.yaw_rate for nd in nodes]
        wheels = [nd.actuators.wheel_rate[s] for nd in nodes for s in range(nd.n_wheels)]
        assert yaw == pytest.approx([-0.1] * b.n, abs=1e-3)
        assert wheels == pytest.approx([-1.0] * b.n_w, abs=1e-2)
    finally:
        link.close()
        mine.shutdown()
        peer.shutdown()


# ------------------------------------------------------------------ property: protocol x calibration x wiring
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

import socket  # noqa: E402
import struct  # noqa: E402

from amrd.build.calibration import wrap  # noqa: E402
from amrd.io.can import fasttx  # noqa: E402
from amrd.io.can.multi import MultiBus  # noqa: E402
from amrd.testing.buses import virtual_channel  # noqa: E402
from amrd.testing.socketbus import SocketBus, socket_pair  # noqa: E402
from firmware_protocol.routing import Router  # noqa: E402

N = 8
N_W = 16  # dual-n8: both wheels of every axis
YAW_LIM, WHEEL_LIM = fp.signal_range("Command", "YawRate"), fp.signal_range("Command", "WheelRate0")
sign = st.sampled_from([-1, 1])
setpoint = st.one_of(st.floats(-10.0, 10.0), st.floats(-100.0, 100.0), st.sampled_from([float("nan"), float("inf"),
                                                                                          -float("inf")]))


@st.composite
def robots(draw):
    """(build, calibration, bus kind): the protocol, the node ids and their wiring to one or two buses, a calibration
    with every field the build file has (node_ids measured per segment, yaw_sign, yaw_offset_rad,
    yaw_motor_sign, wheel_sign), and the kind of bus, each with its own way to send (amrd.io.can.fasttx):
    python-can's virtual bus (python-can's send of a Message), the hil's cross-process SocketBus (its send_raw)
    and python-can's SocketcanBus (the frame written on its raw socket; a datagram socket stands in)."""
    fd_on = draw(st.booleans())
    ids = draw(st.sampled_from([list(range(1, 9)), [1, 2, 3, 4, 9, 10, 11, 16]])) if fd_on else list(range(1, 9))
    two = draw(st.booleans())
    can_sec = {"fd": fd_on, "node_ids": ids}
    if two:
        cut = draw(st.integers(1, N - 1))
        shuffled = draw(st.permutations(ids))
        can_sec["buses"] = [{"channel": virtual_channel("amrd-sp"), "nodes": sorted(shuffled[:cut])},
                            {"channel": virtual_channel("amrd-sp"), "nodes": sorted(shuffled[cut:])}]
    cal = {"verified": True, "node_ids": draw(st.permutations(ids)),
           "yaw_sign": draw(st.lists(sign, min_size=N, max_size=N)),
           "yaw_offset_rad": draw(st.lists(st.floats(-3.0, 3.0), min_size=N, max_size=N)),
           "yaw_motor_sign": draw(st.lists(sign, min_size=N, max_size=N)),
           "wheel_sign": draw(st.lists(sign, min_size=N_W, max_size=N_W))}
    return make_build("dual-n8", can=can_sec, calibration=cal), cal, draw(st.sampled_from(BUS_KINDS))


BUS_KINDS = ("virtual", "socketbus", "socketcan")
_SO_TIMESTAMPNS = 35
_CAN_HEADER = struct.Struct("=IBB1xB")


def socketcan_standin(sock):
    """python-can's own SocketcanBus (its send and recv as on the robot) on a datagram socket standing in for its raw
    CAN socket."""
    from can.interfaces.socketcan import SocketcanBus

    bus = SocketcanBus.__new__(SocketcanBus)
    bus.socket, bus.channel, bus._bcm_sockets, bus._is_filtered = sock, "can0", {}, False
    bus._can_protocol = can.CanProtocol.CAN_FD
    bus._periodic_tasks, bus._filters, bus._is_shutdown = [], None, False
    return bus


class Peer:
    """The nodes' end of one bus of `kind`: recv() -> (arbitration id, data) of every frame waiting; send(msg)."""

    def __init__(self, kind: str, channel: str):
        self.kind = kind
        if kind == "virtual":  # the link's side: the bus the link opens on the channel
            self.mine, self.end = None, can.Bus(interface="virtual", channel=channel)
        elif kind == "socketbus":
            a, b = socket_pair()
            self.mine, self.end = SocketBus(a), SocketBus(b)
        else:
            a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
            a.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)  # the link's side reads kernel stamps, as on CAN
            self.mine, self.end = socketcan_standin(a), b

    def recv(self) -> list:
        if self.kind != "socketcan":
            return [(m.arbitration_id, bytes(m.data)) for m in drain(self.end)]
        out = []
        while True:
            try:
                rec = self.end.recv(128, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return out
            arb, n, _, _ = _CAN_HEADER.unpack_from(rec)
            out.append((arb, rec[8:8 + n]))

    def send(self, m) -> None:
        if self.kind != "socketcan":
            self.end.send(m)
        else:
            from can.interfaces.socketcan.socketcan import build_can_frame

            self.end.send(build_can_frame(m))

    def close(self) -> None:
        if self.mine is not None:
            self.mine.shutdown()
        if self.kind != "socketcan":
            self.end.shutdown()
        else:
            self.end.close()


class Robot:
    """The link on its bus(es) and the reference nodes on theirs: segment i is driven by node
    calibration.node_ids[i] (the robot as commissioning measured it), each node on the bus can.buses puts it."""

    def __init__(self, b, cal, kind="virtual"):
        self.b = b
        proto = 2 if b.can.fd else 1
        chans = [x["channel"] for x in b.can.buses] if b.can.buses else [b.can.channel]
        self.peers = {c: Peer(kind, c) for c in chans}
        if kind == "virtual":
            bus = None  # the link opens its bus(es) from the build's can section (a MultiBus with can.buses)
        elif b.can.buses:
            router = Router(fp.protocol(proto), [x["nodes"] for x in b.can.buses])
            bus = MultiBus([(c, self.peers[c].mine) for c in chans], router, fd=bool(b.can.fd))
        else:
            bus = self.peers[chans[0]].mine
        self.link = CanLink(b, bus=bus)
        self.link.open(0.0)
        on = {k: x["channel"] for x in (b.can.buses or []) for k in x["nodes"]}
        self.slots = b.wheels_on_axis
        self.nodes = [fp.NodeStateMachine(nid, len(self.slots[i]), protocol=proto) for i, nid in enumerate(cal["node_ids"])]
        self.chan = [on.get(nid, chans[0]) for nid in cal["node_ids"]]

    def tick(self, c, t):
        self.link.write(c, t, 0.01 * t)
        for ch, peer in self.peers.items():
            for arb, data in peer.recv():
                for nd, nch in zip(self.nodes, self.chan):
                    if nch == ch:
                        nd.handle(arb, data, 0.01 * t)

    def answer(self, yaw, yaw_rate, wheel_angle, wheel_rate):
        """Every node reports raw values: segment i's yaw / yaw rate, the wheels of its axis by slot."""
        for i, (nd, ch) in enumerate(zip(self.nodes, self.chan)):
            wa, wr = [0.0, 0.0], [0.0, 0.0]
            for s, k in enumerate(self.slots[i]):
                wa[s], wr[s] = wheel_angle[k], wheel_rate[k]
            for arb, data in nd.feedback_frames(yaw[i], yaw_rate[i], tuple(wa), tuple(wr)):
                self.peers[ch].send(can.Message(arbitration_id=arb, data=data, is_extended_id=False,
                                                is_fd=bool(self.b.can.fd), bitrate_switch=bool(self.b.can.fd)))

    def close(self):
        self.link.close()
        for p in self.peers.values():
            p.close()


def clamp(v, lim):
    return min(max(v, lim[0]), lim[1]) if np.isfinite(v) else 0.0


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(robot=robots(), yaw=st.lists(setpoint, min_size=N, max_size=N), wheel=st.lists(setpoint, min_size=N_W, max_size=N_W),
       raw_yaw=st.lists(st.floats(-3.1, 3.1), min_size=N, max_size=N),
       raw_rate=st.lists(st.floats(-5.0, 5.0), min_size=N, max_size=N),
       raw_wa=st.lists(st.floats(0.0, 6.28), min_size=N_W, max_size=N_W),
       raw_wr=st.lists(st.floats(-50.0, 50.0), min_size=N_W, max_size=N_W))
def test_what_reaches_the_nodes_and_what_comes_back_is_calibrated_the_same_on_every_protocol_and_wiring(
        robot, yaw, wheel, raw_yaw, raw_rate, raw_wa, raw_wr):
    b, cal, kind = robot
    with pytest.MonkeyPatch.context() as mp:  # the stand-in SocketcanBus taken for one on a raw CAN socket
        mp.setattr(fasttx, "socketcan_socket", lambda bus: getattr(bus, "socket", None) if kind == "socketcan" else None)
        r = Robot(b, cal, kind)
        try:
            _what_reaches_the_nodes(r, b, cal, yaw, wheel, raw_yaw, raw_rate, raw_wa, raw_wr)
        finally:
            r.close()


def _what_reaches_the_nodes(r, b, cal, yaw, wheel, raw_yaw, raw_rate, raw_wa, raw_wr):
    c = ActuatorCommand(np.array(yaw), np.array(wheel), np.zeros(N, bool), True)
    r.tick(c, 0)  # BOOT -> PRE_OPERATIONAL
    r.tick(c, 1)  # the set-points applied: OPERATIONAL
    assert [nd.state for nd in r.nodes] == [fp.NodeState.OPERATIONAL] * N
    for i, nd in enumerate(r.nodes):  # out: raw = motor sign x command, clamped, non-finite -> 0
        assert nd.actuators.yaw_rate == pytest.approx(clamp(cal["yaw_motor_sign"][i] * yaw[i], YAW_LIM), abs=2e-4)
        for s, k in enumerate(r.slots[i]):
            assert nd.actuators.wheel_rate[s] == pytest.approx(clamp(cal["wheel_sign"][k] * wheel[k], WHEEL_LIM),
                                                               abs=2e-3)
    r.answer(raw_yaw, raw_rate, raw_wa, raw_wr)
    got = r.link.read(0.02)
    assert got.faults == []  # every node answered on its own bus
    ys, wsg = np.array(cal["yaw_sign"]), np.array(cal["wheel_sign"])
    d = wrap(got.phi - ys * wrap(np.array(raw_yaw) - np.array(cal["yaw_offset_rad"])))  # back: phi (angle)
    assert np.abs(d).max() < 2e-4
    assert np.allclose(got.phi_dot, ys * np.array(raw_rate), atol=2e-4)
    assert np.allclose(got.rho_dot, wsg * np.array(raw_wr), atol=2e-3)
    da = wrap(got.rho - wsg * np.array(raw_wa))  # wheel angles travel wrapped to [0, 2 pi)
    assert np.abs(d).max() < 2e-4 and np.abs(da).max() < 2e-4
