"""CanLink: frames per tick, wheel mapping, decoding, and every CAN failure as a counted fault/event."""
import errno

import can
import numpy as np
import pytest

import firmware_protocol as fp
from amrd.io.can.link import CanLink, open_bus
from amrd.io.can.txframes import TickFrames
from amrd.runtime.ports import ActuatorCommand
from amrd.testing.buses import command as cmd, drain, opened_link
from amrd.testing.lockstep import standin_build as make_build


@pytest.fixture
def link_pair():
    b = make_build("dual-n8")
    with opened_link(b, b.can.channel) as (link, peer):
        yield b, link, peer


def test_one_command_per_node_then_sync(link_pair):
    b, link, peer = link_pair
    c = cmd(b, yaw=0.1)
    c.wheel_rate[:] = np.arange(b.n_w, dtype=float)
    link.write(c, tick=7, now=0.0)
    frames = [fp.from_can_message(m) for m in drain(peer)]
    assert [type(f).__name__ for f in frames] == ["Command"] * b.n + ["Sync"]
    assert [f.node for f in frames[:-1]] == list(range(1, b.n + 1))
    assert frames[-1].tick == 7
    # wheel k on axis j_k is slot 0/1 of node j_k+1 in order of appearance
    used = {}
    for k, j in enumerate(b.wheel_axis):
        slot = used.get(j, 0)
        used[j] = slot + 1
        assert frames[j].wheel_rate[slot] == pytest.approx(float(k), abs=0.002)
    # counters roll per node
    link.write(c, tick=8, now=0.0)
    f2 = [fp.from_can_message(m) for m in drain(peer)]
    assert all((b2.counter - a.counter) % 256 == 1 for a, b2 in zip(frames[:-1], f2[:-1]))


def test_out_of_range_and_nan_commands_are_clamped_not_raised(link_pair):
    b, link, peer = link_pair
    c = cmd(b, yaw=100.0, wheel=float("nan"))
    link.write(c, 0, 0.0)
    frames = [fp.from_can_message(m) for m in drain(peer)]
    lo, hi = fp.signal_range("Command", "YawRate")
    assert all(f.yaw_rate == pytest.approx(hi) for f in frames[:-1])
    assert all(f.wheel_rate == (0.0, 0.0) for f in frames[:-1])


def test_feedback_decoded_into_state(link_pair):
    b, link, peer = link_pair
    nodes = [fp.NodeStateMachine(i + 1, 2 if i in (0, 7) else 1 if False else sum(1 for j in b.wheel_axis if j == i))
             for i in range(b.n)]
    for nd in nodes:
        nd.handle(*fp.encode(fp.Sync(0)))
    for i, nd in enumerate(nodes):
        for arb, data in nd.feedback_frames(0.01 * (i + 1), -0.02, (1.0, 2.0), (0.5, -0.5), fp.PitchState.LIFTED):
            peer.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
        arb, data = nd.heartbeat_frame()
        peer.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
    r = link.read(0.01)
    assert np.allclose(r.phi, 0.01 * np.arange(1, b.n + 1), atol=1e-4)
    assert np.allclose(r.phi_dot, -0.02, atol=2e-4)
    assert np.isfinite(r.rho).all() and np.allclose(r.rho_dot, [0.5 if s == 0 else -0.5 for _, s in link.wheel_slots], atol=0.002)
    assert r.pitch == ["lifted"] * b.n
    assert r.node_state == ["PRE_OPERATIONAL"] * b.n
    assert r.faults == []


def test_missing_heartbeat_and_feedback_become_faults(link_pair):
    """Heartbeats by time; feedback by the Syncs sent and not answered (one Sync per tick, as the daemon)."""
    b, link, peer = link_pair
    r = link.read(0.05)
    assert r.faults == []
    for t in range(link.fb_syncs + 1):
        link.write(cmd(b), t, 0.05 + 0.01 * t)
    r = link.read(1.0)
    # every node silent at once: one cause, one bus fault (not a feedback and a heartbeat fault per node)
    assert r.faults == ["can_bus_silent"]
    ev = [e for e in r.events if e[0] == "can_bus_silent"]
    assert len(ev) == 1 and ev[0][1] == (f"no feedback from any node on {b.can.channel} for 1000 ms: "
                                                   f"bus, cable, power or the host")


def test_error_frames_bus_off_unknown_and_short_frames_counted(link_pair):
    b, link, peer = link_pair
    peer.send(can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes(8)))  # controller problem
    peer.send(can.Message(arbitration_id=0x7FF, data=b"\x01\x02", is_extended_id=False))  # unknown id
    fb = fp.frame_id("Feedback", 1)
    peer.send(can.Message(arbitration_id=fb, data=b"\x01", is_extended_id=False))  # short
    peer.send(can.Message(arbitration_id=0x12345, data=b"", is_extended_id=True))  # extended id
    r = link.read(0.01)
    c = r.counters
    assert c["error_frames"] == 1 and c["unknown_frames"] == 1 and c["short_frames"] == 1
    assert c["decode_errors"] == 3
    assert not [f for f in r.faults if "bus_off" in f]
    kinds = [e[0] for e in r.events]
    assert "can_error_frame" in kinds and "can_bad_frame" in kinds
    peer.send(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
    r = link.read(0.02)
    assert "can_bus_off" in r.faults and r.counters["bus_off"] == 1
    link.reset(0.03)
    assert "can_bus_off" not in link.read(0.03).faults


class FailingBus(can.BusABC):
    """A bus whose send fails like a full SocketCAN queue (ENOBUFS)."""

    def __init__(self, exc):
        self.exc = exc
        self.sent = 0
        super().__init__(channel="fail")

    def send(self, msg, timeout=None):
        self.sent += 1
        raise self.exc

    def _recv_internal(self, timeout):
        return None, False


@pytest.mark.parametrize("exc", [OSError(errno.ENOBUFS, "No buffer space available"), can.CanOperationError("tx")])
def test_enobufs_send_failures_counted_then_fault(exc):
    b = make_build(safety={"can_tx_error_limit": 15})
    bus = FailingBus(exc)
    link = CanLink(b, bus=bus)
    link.open(0.0)
    link.write(cmd(b), 0, 0.0)  # 9 frames, all fail: counted, nothing raised
    r = link.read(0.0)
    assert r.counters["tx_errors"] == b.n + 1
    assert "can_tx" not in r.faults
    assert "can_tx_error" in [e[0] for e in r.events]
    link.write(cmd(b), 1, 0.01)
    assert "can_tx" in link.read(0.01).faults
    link.close()


def test_bus_from_configuration_only():
    b = make_build()
    bus = open_bus(b.section("can"))
    assert bus.channel_info and "virtual" in type(bus).__module__
    bus.shutdown()
    with pytest.raises(ValueError):
        open_bus({**b.section("can"), "interface": "udp_multicast"})


def test_fast_paths_match_the_general_codec_path():
    """The hot path (compiled encoder per node, compiled decoder per node id, no dataclasses) gives the
    same frames and the same node state as fp.encode / fp.from_can_message (the general path)."""
    rng = np.random.default_rng(3)
    b = make_build("dual-n8")
    ch = b.can.channel
    buses = [can.Bus(interface="virtual", channel=ch) for _ in range(3)]
    fast, slow = CanLink(b, bus=buses[0]), CanLink(b, bus=buses[1])
    slow.rx._rx = {}  # every frame received through the general path, every Command sent through fp.encode
    slow.tx.frames = TickFrames(slow.proto, False, slow.node_ids, [False] * b.n)
    peer = buses[2]
    try:
        for lk in (fast, slow):
            lk.open(0.0)
        for t in range(20):
            c = ActuatorCommand(rng.uniform(-9, 9, b.n), rng.uniform(-40, 40, b.n_w), rng.random(b.n) < 0.5, t % 3 > 0)
            c.yaw_rate[t % b.n] = np.nan
            fast.write(c, t, 0.0)
            slow.write(c, t, 0.0)
            got = drain(peer)
            half = len(got) // 2
            mine = [(m.arbitration_id, bytes(m.data), m.dlc) for m in got]
            assert sorted(mine[:half]) == sorted(mine[half:])  # both links sent the same frames
            frames = []
            for i, nid in enumerate(fast.node_ids):
                frames.append(fp.Feedback(nid, float(rng.uniform(-1.5, 1.5)), float(rng.uniform(-3, 3)),
                                          fp.PitchState(int(rng.integers(0, 4))),
                                          fp.Fault(fp.Fault.RANGE if t == 5 and i == 2 else 0), t & 0xFF))
                frames.append(fp.WheelFeedback(nid, tuple(rng.uniform(0, 6, 2)), tuple(rng.uniform(-30, 30, 2))))
                if t % 4 == 0:
                    frames.append(fp.Heartbeat(nid, fp.NodeState.FAULT if (t == 8 and i == 1) else fp.NodeState.OPERATIONAL,
                                               0, fp.PROTOCOL_VERSION, 2, 10, 0, 0, 0))
            for f in frames:
                peer.send(fp.to_can_message(f))
            peer.send(can.Message(arbitration_id=fp.FEEDBACK_BASE | 1, data=b"\x00" * 3, is_extended_id=False))  # short
            ra, rb = fast.read(0.01 * t), slow.read(0.01 * t)
            for k in ("phi", "phi_dot", "rho", "rho_dot", "feedback_age"):
                np.testing.assert_array_equal(getattr(ra, k), getattr(rb, k))
            assert (ra.pitch, ra.node_state, ra.faults, ra.counters) == (rb.pitch, rb.node_state, rb.faults, rb.counters)
            assert [e[:2] for e in ra.events] == [e[:2] for e in rb.events]
    finally:
        for lk in (fast, slow):
            lk.close()
        for bus in buses:
            bus.shutdown()


def _answer_all(b, link, peer, t, skip=()):
    """One tick: the link's Sync, every node but `skip` answers with Feedback (+ WheelFeedback) and a Heartbeat."""
    link.write(cmd(b), t, 0.01 * t)
    drain(peer)
    for i, nid in enumerate(link.node_ids):
        if nid in skip:
            continue
        peer.send(fp.to_can_message(fp.Feedback(nid, 0.0, 0.0, fp.PitchState.GROUNDED, fp.Fault.NONE, 0)))
        peer.send(fp.to_can_message(fp.Heartbeat(nid, fp.NodeState.PRE_OPERATIONAL, 0, 1, 2, 5)))
    return link.read(0.01 * t)


def test_some_nodes_silent_stay_node_faults_all_silent_is_one_bus_fault_then_clears(link_pair):
    b, link, peer = link_pair
    for t in range(3):
        assert _answer_all(b, link, peer, t).faults == []
    for t in range(3, 3 + link.fb_syncs + 2):
        r = _answer_all(b, link, peer, t, skip={2, 5})
    assert r.faults == ["node2_feedback", "node5_feedback"]  # two nodes: their own faults, no bus fault
    for t in range(t + 1, t + 1 + link.fb_syncs + 2):
        r = _answer_all(b, link, peer, t, skip=set(link.node_ids))
    assert r.faults == ["can_bus_silent"]
    assert [e[0] for e in r.events].count("can_bus_silent") <= 1
    r = _answer_all(b, link, peer, t + 1)
    assert r.faults == []


@pytest.mark.parametrize("how", ["error_frame", "bus_state"])
def test_error_passive_bus_is_one_bus_fault_and_error_active_clears_it(link_pair, how):
    b, link, peer = link_pair
    if how == "error_frame":  # SocketCAN: controller problem, data[1] = CAN_ERR_CRTL_RX_PASSIVE | _TX_PASSIVE
        peer.send(can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes([0, 0x30, 0, 0, 0, 0, 0, 0])))
    else:  # python-can's own bus state
        link._bus.__class__ = type("PassiveBus", (type(link._bus),), {"state": property(lambda s: can.BusState.PASSIVE)})
    r = link.read(0.01)
    assert r.faults == ["can_bus_passive"]
    assert "error-passive" in [e[1] for e in r.events if e[0] == "can_bus_passive"][0]
    for t in range(1, 2 + link.fb_syncs):  # the nodes go quiet on a passive bus: its fault, not theirs
        link.write(cmd(b), t, 0.01 * t)
    assert link.read(0.5).faults == ["can_bus_silent", "can_bus_passive"]
    if how == "error_frame":
        peer.send(can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes([0, 0x40, 0, 0, 0, 0, 0, 0])))
        assert link.read(0.51).faults == ["can_bus_silent"]  # error-active again; the nodes still silent
    else:
        link.reset(0.51)
        assert "can_bus_passive" in link.read(0.51).faults  # the backend still says passive: reported again


def test_backend_bus_state_is_polled_every_state_poll_s_not_every_tick(link_pair):
    from amrd.io.can.link import STATE_POLL_S

    b, link, peer = link_pair
    assert link.read(0.01).faults == []  # polled: ACTIVE
    link._bus.__class__ = type("PassiveBus", (type(link._bus),), {"state": property(lambda s: can.BusState.PASSIVE)})
    assert link.read(0.01 + 0.5 * STATE_POLL_S).faults == []  # not asked again yet
    assert link.read(0.01 + STATE_POLL_S).faults == ["can_bus_passive"]


def test_bus_off_takes_the_silence_of_its_nodes_on_itself(link_pair):
    b, link, peer = link_pair
    peer.send(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
    for t in range(1, 3 + link.fb_syncs):
        link.write(cmd(b), t, 0.01 * t)
    r = link.read(1.0)
    assert r.faults == ["can_bus_off", "can_bus_silent"]  # no per-node feedback / heartbeat faults
