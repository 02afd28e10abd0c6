"""Virtual segment nodes on python-can's virtual bus, driven by a minimal host written with the protocol's codec."""
import math
import uuid

import can
import firmware_protocol as fp
import numpy as np
import pytest

from amrd.build.config import load_build
from hil.world.nodes import VirtualNodes
from hil.world.plant import Plant

pytestmark = pytest.mark.hil


class Host:
    """Just enough of a host: Command per node + SYNC, collect what comes back."""

    def __init__(self, build, bus):
        self.b, self.bus = build, bus
        self.ids = build.node_ids
        self.slots = build.wheels_on_axis
        self.counter = [0] * build.n
        self.tick = 0

    def send(self, yaw, wheel, lift=None, enable=True, skip=()):
        for i, nid in enumerate(self.ids):
            if i in skip:
                continue
            wr = [0.0, 0.0]
            for s, k in enumerate(self.slots[i]):
                wr[s] = float(wheel[k])
            self.counter[i] = (self.counter[i] + 1) & 0xFF
            cmd = fp.Command(nid, float(yaw[i]), tuple(wr), bool(lift[i]) if lift is not None else False, enable,
                             self.counter[i])
            self.bus.send(fp.to_can_message(cmd))
        self.bus.send(fp.to_can_message(fp.Sync(self.tick & 0xFFFF)))
        self.tick += 1

    def sync_only(self):
        self.bus.send(fp.to_can_message(fp.Sync(self.tick & 0xFFFF)))
        self.tick += 1

    def drain(self):
        out = []
        while (m := self.bus.recv(timeout=0.0)) is not None:
            out.append(fp.from_can_message(m))
        return out


@pytest.fixture
def rig(paper):
    ch = f"test-hil-{uuid.uuid4().hex[:8]}"
    a, b = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    plant = Plant(paper)
    nodes = VirtualNodes(paper, plant, b, timeout_ticks=5)
    nodes.step_plant_on_sync()
    host = Host(paper, a)
    t = [0.0]

    def step(n=1, **kw):
        for _ in range(n):
            if kw.get("sync_only"):
                host.sync_only()
            elif kw.get("silent_host"):
                pass
            else:
                host.send(kw.get("yaw", np.zeros(paper.n)), kw.get("wheel", np.zeros(paper.n_w)), kw.get("lift"),
                          kw.get("enable", True))
            nodes.pump(t[0])
            t[0] += 0.01

    yield paper, plant, nodes, host, step
    a.shutdown()
    b.shutdown()


def test_boot_heartbeat_enable_and_commands_reach_the_plant(rig):
    b, plant, nodes, host, step = rig
    nodes.pump(0.0)
    hb = [m for m in host.drain() if isinstance(m, fp.Heartbeat)]
    assert sorted(m.node for m in hb) == list(b.node_ids)  # power-on heartbeats
    step(1, enable=False)  # first SYNC: BOOT -> PRE_OPERATIONAL
    assert all(s is fp.NodeState.PRE_OPERATIONAL for s in nodes.states())
    host.drain()
    yaw = np.linspace(-0.2, 0.2, b.n)
    wheel = np.full(b.n_w, 0.8)
    step(1, yaw=yaw, wheel=wheel)
    assert all(s is fp.NodeState.OPERATIONAL for s in nodes.states())
    np.testing.assert_allclose(plant.yaw_cmd, yaw, atol=2e-4)
    np.testing.assert_allclose(plant.wheel_cmd, wheel, atol=2e-3)
    # feedback: one Feedback and one WheelFeedback per node (paper-n8: one wheel per axis) after each SYNC
    fb = host.drain()
    assert sum(isinstance(m, fp.Feedback) for m in fb) == b.n
    assert sum(isinstance(m, fp.WheelFeedback) for m in fb) == b.n


def test_feedback_reports_the_plant_encoders(rig):
    b, plant, nodes, host, step = rig
    step(1, enable=False)
    yaw = np.zeros(b.n)
    yaw[7] = 0.5
    step(30, yaw=yaw)
    host.drain()
    step(1, yaw=yaw)
    fb = {m.node: m for m in host.drain() if isinstance(m, fp.Feedback)}
    phi = plant.phi()
    for i, nid in enumerate(b.node_ids):
        # what the servo's encoder reads (quantised, a feedback latency old), within the CAN scaling
        assert fb[nid].yaw == pytest.approx(plant.encoders(i)[0], abs=2e-4)
        assert abs(fb[nid].yaw - phi[i]) < 2e-4 + 2 * math.pi / 4096 + 0.002 * 0.5
        assert fb[nid].pitch is fp.PitchState.GROUNDED
    assert phi[7] > 0.1


def test_command_timeout_stops_the_motors(rig):
    b, plant, nodes, host, step = rig
    step(1, enable=False)
    step(3, yaw=np.full(b.n, 0.1))
    assert plant.yaw_cmd.max() == pytest.approx(0.1, abs=1e-3)
    step(5, sync_only=True)  # SYNCs keep coming, commands stop: timeout after 5 ticks
    assert all(s is fp.NodeState.FAULT for s in nodes.states())
    assert all(f & fp.Fault.COMMAND_TIMEOUT for f in nodes.faults())
    assert np.all(plant.yaw_cmd == 0.0) and np.all(plant.wheel_cmd == 0.0) and not plant.lift_req.any()


def test_sync_timeout_on_the_given_clock(rig):
    b, plant, nodes, host, step = rig
    step(1, enable=False)
    step(2, yaw=np.full(b.n, 0.1))
    step(15, silent_host=True)  # 0.15 s of virtual time without anything
    assert all(s is fp.NodeState.FAULT for s in nodes.states())


def test_estop_frame_stops_at_once_and_latches(rig):
    b, plant, nodes, host, step = rig
    step(1, enable=False)
    step(2, yaw=np.full(b.n, 0.1), wheel=np.full(b.n_w, 1.0))
    host.bus.send(fp.to_can_message(fp.EStop(True)))
    nodes.pump(1.0)
    assert all(s is fp.NodeState.ESTOP for s in nodes.states())
    assert np.all(plant.yaw_cmd == 0.0) and np.all(plant.wheel_cmd == 0.0)
    step(3, yaw=np.full(b.n, 0.1))  # still latched
    assert all(s is fp.NodeState.ESTOP for s in nodes.states())


def test_lift_request_reaches_the_pitch_and_is_reported(rig):
    b, plant, nodes, host, step = rig
    step(1, enable=False)
    lift = np.zeros(b.n, dtype=bool)
    lift[[2, 3]] = True
    step(30, lift=lift)
    host.drain()
    step(1, lift=lift)
    fb = {m.node: m.pitch for m in host.drain() if isinstance(m, fp.Feedback)}
    assert fb[3] is fp.PitchState.LIFTED and fb[4] is fp.PitchState.LIFTED and fb[1] is fp.PitchState.GROUNDED


def test_frame_loss_and_silent_node_and_error_frames(rig):
    b, plant, nodes, host, step = rig
    step(1, enable=False)
    nodes.rx_loss = 0.5
    step(20, yaw=np.zeros(b.n))
    assert nodes.counters.rx_dropped > 0
    assert sum(n.stats.gaps for n in nodes.nodes) > 0
    nodes.rx_loss = 0.0
    host.drain()
    nodes.silent.add(2)
    step(2)
    got = {m.node for m in host.drain() if isinstance(m, (fp.Feedback, fp.Heartbeat))}
    assert b.node_ids[2] not in got and b.node_ids[1] in got
    nodes.inject_error_frames(3)
    errs = []
    while (m := host.bus.recv(timeout=0.0)) is not None:
        errs.append(m)
    assert sum(m.is_error_frame for m in errs) == 3


def test_wheel_slots_follow_the_build_order():
    b = load_build("dual-n8")
    assert b.wheels_on_axis[0] == (0, 1) and b.wheels_on_axis[7] == (14, 15)
    assert b.wheel_slots[:3] == ((0, 0), (0, 1), (1, 0))
    assert load_build("snake-n8").wheels_on_axis == ((),) * 8


def test_heartbeats_keep_their_period_while_a_drain_never_finds_the_queue_empty(paper):
    """A loaded host: each frame is handled just as the next arrives, so pump() never sees an empty queue. The
    heartbeats (the firmware's own timer) still go out every period: the daemon does not see the nodes silent
    (nodeK_heartbeat) while their Feedback flows."""

    class EndlessSyncs(can.BusABC):
        def __init__(self):
            self.tick, self.sent = 0, []
            super().__init__(channel="endless")

        def send(self, m, timeout=None):
            self.sent.append((self.t[0], m))

        def _recv_internal(self, timeout):
            self.tick += 1
            return fp.to_can_message(fp.Sync(self.tick & 0xFFFF)), False

    bus = EndlessSyncs()
    t = [0.0]
    bus.t = t

    def now_fn():
        t[0] += 0.01  # one frame per period, always one more waiting
        return t[0]

    nodes = VirtualNodes(paper, Plant(paper), bus, sync_timeout=None)
    nodes.pump(0.0, max_frames=300, now_fn=now_fn)  # 3 s of frames in one drain
    hb = [ts for ts, m in bus.sent if fp.frame_kind(m.arbitration_id)[0] == "Heartbeat" and
          fp.frame_kind(m.arbitration_id)[1] == paper.node_ids[0]]
    assert len(hb) >= 25, hb  # 10 Hz over 3 s (before: one, at the end of the drain)
    assert max(b - a for a, b in zip(hb, hb[1:])) <= 0.15
    bus.shutdown()
