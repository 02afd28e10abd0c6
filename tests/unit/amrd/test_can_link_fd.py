"""CanLink with `can.fd: true` (protocol 2, CAN FD): one SyncCommand per tick (CommandHigh before it for
nodes above 8), one Feedback per node, FD frames with bit-rate switching; the build file selects it."""
import can
import numpy as np
import pytest

import firmware_protocol as fp
from amrd.cli.check import runnable_problems
from amrd.io.can.link import CanLink, open_bus
from firmware_protocol import codec_fd as fd
from amrd.testing.buses import command as cmd, drain
from amrd.testing.lockstep import standin_build as make_build


def pair(node_ids=None, fd_on=True):
    b = make_build("dual-n8", can={"fd": fd_on, "node_ids": node_ids})
    ch = b.can.channel
    mine, peer = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    link = CanLink(b, bus=mine)
    link.open(0.0)
    return b, link, mine, peer


@pytest.fixture
def fd_pair():
    b, link, mine, peer = pair()
    yield b, link, peer
    link.close()
    mine.shutdown()
    peer.shutdown()


def test_build_file_selects_can_fd():
    b = make_build("dual-n8")
    assert b.can.fd is False and b.can.data_bitrate == 5_000_000
    assert CanLink(b, bus=None).proto is fp.protocol(1)  # classic stays the default
    f = make_build("dual-n8", can={"fd": True, "data_bitrate": 8_000_000})
    assert CanLink(f, bus=None).proto is fd


def test_fd_one_sync_command_per_tick_carries_every_node(fd_pair):
    b, link, peer = fd_pair
    c = cmd(b, yaw=0.1, lift=True)
    c.wheel_rate[:] = np.arange(b.n_w, dtype=float)
    link.write(c, tick=70000, now=0.0)
    msgs = drain(peer)
    assert len(msgs) == 1 and msgs[0].is_fd and msgs[0].bitrate_switch and msgs[0].dlc == 64
    s = fd.from_can_message(msgs[0])
    assert isinstance(s, fp.SyncCommand) and s.tick == 70000 & 0xFFFF
    assert all(sp.enable and sp.lift and sp.yaw_rate == pytest.approx(0.1, abs=2e-4) for sp in s.setpoints)
    used = {}
    for k, j in enumerate(b.wheel_axis):  # wheel k on axis j_k is slot 0/1 of node j_k+1 in order of appearance
        slot = used.get(j, 0)
        used[j] = slot + 1
        assert s.setpoints[j].wheel_rate[slot] == pytest.approx(float(k), abs=0.002)
    assert link.counters["tx_frames"] == 1 and link.ledger.count == 1


def test_fd_nodes_above_8_get_command_high_first():
    ids = [1, 2, 3, 4, 9, 10, 11, 16]
    b, link, mine, peer = pair(node_ids=ids)
    try:
        c = cmd(b, yaw=-0.2)
        c.yaw_rate[7] = 99.0  # clamped to the DBC range, never raised
        link.write(c, tick=5, now=0.0)
        msgs = [fd.from_can_message(m) for m in drain(peer)]
        assert [type(m).__name__ for m in msgs] == ["CommandHigh", "SyncCommand"]
        high, sync = msgs
        assert high.counter == 5 and sync.tick == 5
        assert [sp.enable for sp in sync.setpoints] == [True] * 4 + [False] * 4  # nodes 5..8 are not in the build
        assert [sp.enable for sp in high.setpoints] == [True, True, True, False, False, False, False, True]
        assert high.setpoints[16 - 9].yaw_rate == pytest.approx(fd.signal_range("SyncCommand", "YawRate")[1])
    finally:
        link.close()
        mine.shutdown()
        peer.shutdown()


def _nodes(b, ids):
    return [fp.NodeStateMachine(nid, sum(1 for j in b.wheel_axis if j == i), protocol=2) for i, nid in enumerate(ids)]


def test_fd_feedback_decoded_into_state_and_nodes_follow(fd_pair):
    b, link, peer = fd_pair
    nodes = _nodes(b, range(1, b.n + 1))
    for t in range(2):  # SyncCommand 0: BOOT -> PRE_OPERATIONAL; 1: enabled -> OPERATIONAL
        link.write(cmd(b, yaw=0.3, wheel=1.5), t, 0.01 * t)
        for m in drain(peer):
            for nd in nodes:
                nd.handle(m.arbitration_id, bytes(m.data), 0.01 * t)
    assert all(nd.state is fp.NodeState.OPERATIONAL for nd in nodes)
    assert all(nd.actuators.yaw_rate == pytest.approx(0.3, abs=2e-4) for nd in nodes)
    for i, nd in enumerate(nodes):
        frames = nd.feedback_frames(0.01 * (i + 1), -0.02, (1.0, 2.0), (0.5, -0.5), fp.PitchState.LIFTED)
        frames.append(nd.heartbeat_frame())
        for arb, data in frames:
            peer.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=True, bitrate_switch=True))
    r = link.read(0.02)
    assert np.allclose(r.phi, 0.01 * np.arange(1, b.n + 1), atol=1e-4)
    assert np.allclose(r.rho_dot, [0.5 if s == 0 else -0.5 for _, s in link.wheel_slots], atol=0.002)
    assert np.allclose(r.rho, [1.0 if s == 0 else 2.0 for _, s in link.wheel_slots], atol=1e-4)
    assert r.pitch == ["lifted"] * b.n and r.node_state == ["OPERATIONAL"] * b.n
    assert r.faults == [] and r.counters["decode_errors"] == 0


def test_fd_link_flags_a_protocol_1_node_and_classic_link_rejects_fd_frames(fd_pair):
    b, link, peer = fd_pair
    # a node that speaks protocol 1 on the FD bus: its heartbeat says version 1
    peer.send(fp.to_can_message(fp.Heartbeat(3, fp.NodeState.PRE_OPERATIONAL, 0, 1, 1)))
    # and its 8-byte Feedback does not fit protocol 2's 16-byte Feedback
    peer.send(fp.to_can_message(fp.Feedback(3, 0.0, 0.0, fp.PitchState.GROUNDED, fp.Fault.NONE, 0)))
    r = link.read(0.01)
    assert "node3_protocol_version" in r.faults and r.counters["short_frames"] == 1
    cb, classic, mine, cpeer = pair(fd_on=False)
    try:
        cpeer.send(fd.to_can_message(fp.FeedbackFD(1, 0.0, 0.0, fp.PitchState.GROUNDED, fp.Fault.NONE, 0)))
        r = classic.read(0.01)
        assert r.counters["decode_errors"] == 1 and np.isnan(r.phi[0])
    finally:
        classic.close()
        mine.shutdown()
        cpeer.shutdown()


def test_fd_fast_path_matches_the_general_path():
    rng = np.random.default_rng(5)
    b = make_build("dual-n8", can={"fd": True})
    ch = b.can.channel
    buses = [can.Bus(interface="virtual", channel=ch) for _ in range(3)]
    fast, slow = CanLink(b, bus=buses[0]), CanLink(b, bus=buses[1])
    slow.rx._rx = {}  # every received frame through the general path
    peer = buses[2]
    try:
        for lk in (fast, slow):
            lk.open(0.0)
        for t in range(12):
            frames = []
            for i, nid in enumerate(fast.node_ids):
                frames.append(fp.FeedbackFD(nid, float(rng.uniform(-1.5, 1.5)), float(rng.uniform(-3, 3)),
                                            fp.PitchState(int(rng.integers(0, 4))),
                                            fp.Fault(fp.Fault.ENCODER if t == 5 and i == 2 else 0), t,
                                            tuple(rng.uniform(0, 6, 2)), tuple(rng.uniform(-30, 30, 2))))
                if t % 4 == 0:
                    frames.append(fp.Heartbeat(nid, fp.NodeState.OPERATIONAL, 0, 2, 2, 10, 0, 0, 0))
            for f in frames:
                peer.send(fd.to_can_message(f))
            peer.send(can.Message(arbitration_id=fd.FEEDBACK_BASE | 1, data=b"\0" * 8, is_fd=True, is_extended_id=False))
            ra, rb = fast.read(0.01 * t), slow.read(0.01 * t)
            for k in ("phi", "phi_dot", "rho", "rho_dot", "feedback_age"):
                np.testing.assert_array_equal(getattr(ra, k), getattr(rb, k))
            assert (ra.pitch, ra.node_state, ra.faults, ra.counters) == (rb.pitch, rb.node_state, rb.faults, rb.counters)
            assert ("node3_faults:encoder" in ra.faults) == (t == 5)
        assert ra.counters["short_frames"] == 12  # the 8-byte frame on Feedback_1's id, once per round
    finally:
        for lk in (fast, slow):
            lk.close()
        for bus in buses:
            bus.shutdown()


def test_open_bus_with_fd_and_node_id_range_per_protocol():
    b = make_build("dual-n8", can={"fd": True})
    bus = open_bus(b.section("can"))
    try:
        assert bus.protocol == can.CanProtocol.CAN_FD
    finally:
        bus.shutdown()
    ids = [1, 2, 3, 4, 5, 6, 7, 16]
    assert runnable_problems(make_build("dual-n8", can={"fd": True, "node_ids": ids})) == []
    probs = runnable_problems(make_build("dual-n8", can={"node_ids": ids}))
    assert probs and probs[0][0] == "can.node_ids" and "1..15" in probs[0][1]
