"""End to end on loopback: the daemon's own run() loop on python-can's virtual bus with the
protocol's reference nodes and the stand-in plant, poses published over zenoh, commands as zenoh
queries; then hypothesis fuzzing of zenoh payloads and CAN frames against the running loop."""
import json
import threading
import time

import can
import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import firmware_protocol as fp
from amrd import payloads as pl
from amrd.io.zenoh.config import free_port, loopback
from amrd.runtime.clock import SteppedClock
from amrd.runtime.daemon import Daemon
from amrd.io.links import make_daemon
from amrd.runtime.ports import NullNet
from amrd.testing.standin import StandInPlant
from amrd.testing.lockstep import standin_build as make_build


class Rig:
    """Daemon.run() in a thread + plant thread + a zenoh client publishing poses at 100 Hz."""

    def __init__(self, build, worker="process"):
        self.port = free_port()
        self.build = build
        ch = build.can.channel
        self.dbus = can.Bus(interface="virtual", channel=ch)
        self.pbus = can.Bus(interface="virtual", channel=ch)
        self.plant = StandInPlant(build, self.pbus)
        self.d = make_daemon(build, can_bus=self.dbus, zenoh_config=loopback(self.port, listen=True))
        self.d.open()
        self.plant.heartbeats()
        self.plant.start_thread()
        self.s = zenoh.open(loopback(self.port, listen=False))
        self.robot = build.zenoh.robot
        self.states = []
        self.sub = self.s.declare_subscriber(f"amr/{self.robot}/state",
                                             lambda smp: self.states.append(json.loads(smp.payload.to_bytes())))
        self._stop = threading.Event()
        self.loop = threading.Thread(target=self.d.run, kwargs={"until": self.d.clock.now() + 60.0}, daemon=True)
        self.loop.start()
        self.pub = threading.Thread(target=self._publish, daemon=True)
        self.pub.start()

    def _publish(self):
        i = 0
        while not self._stop.is_set():
            i += 1
            self.s.put(f"amr/{self.robot}/pose", pl.pose_payload(self.plant.w, i, time.time()))
            time.sleep(0.01)

    def q(self, verb, body=b"", timeout=3.0):
        replies = [json.loads(r.ok.payload.to_bytes()) for r in
                   self.s.get(f"amr/{self.robot}/cmd/{verb}", payload=body, timeout=timeout) if r.ok]
        assert len(replies) == 1, (verb, body, replies)
        return replies[0]

    def close(self):
        self._stop.set()
        self.pub.join(2)
        self.d.request_shutdown()
        self.loop.join(10)
        assert not self.loop.is_alive()
        self.d.close()
        self.plant.stop_thread()
        self.sub.undeclare()
        self.s.close()
        self.pbus.shutdown()
        self.dbus.shutdown()


def test_head_follows_commanded_line_over_zenoh():
    # timeouts widened: this VM's host steals the CPU for up to ~160 ms at a time (docs/design.md §Time)
    rig = Rig(make_build(worker="process", safety={"pose_timeout_s": 0.5, "feedback_timeout_s": 0.4,
                                                   "heartbeat_timeout_s": 1.5}))
    try:
        time.sleep(0.4)
        st0 = rig.q("status")
        assert st0["ok"] and st0["result"]["state"] == "IDLE"
        assert rig.q("trajectory", b'{"type":"line","speed":0.05}')["ok"]
        r = rig.q("start")
        assert r["ok"] and r["result"]["state"] == "RUNNING", r
        x0 = rig.plant.w[0]
        time.sleep(3.0)
        w = rig.plant.w.copy()
        wd = rig.d.w_d.copy()
        evs = [e["msg"] for e in rig.d.events if e["kind"] in ("state", "guard", "selection_late")]
        assert w[0] - x0 > 0.1, evs  # 0.05 m/s head-first toward +x for ~3 s
        assert np.hypot(*(w[:2] - wd[:2])) < 0.02
        assert abs(w[1]) < 0.01
        # telemetry flowing, from CAN feedback and the pose stream
        assert rig.states and rig.states[-1]["state"] == "RUNNING"
        assert rig.states[-1]["pose_age_s"] < 0.2
        assert rig.d.stats["pose_to_can_us"]["n"] > 50
        assert rig.d.selector_worker == "process"
        assert rig.q("stop")["result"]["state"] == "STOPPED"
        bad = rig.q("start", b'{"oops":1}')
        assert not bad["ok"] and rig.d.state == "STOPPED"
        cfg = rig.q("config")
        assert cfg["ok"] and cfg["result"]["name"] == "paper-n8"
    finally:
        rig.close()


# ------------------------------------------------------------------ fuzzing: zenoh payloads
json_leaf = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70),
                      st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=10))
json_doc = st.recursive(json_leaf, lambda c: st.one_of(st.lists(c, max_size=4),
                                                       st.dictionaries(st.text(max_size=8), c, max_size=4)), max_leaves=12)


def to_bytes(doc):
    try:
        return json.dumps(doc).encode()
    except (ValueError, RecursionError):
        return b"{"


bad_body = st.one_of(st.binary(max_size=64), json_doc.map(to_bytes),
                     st.dictionaries(st.sampled_from(["v", "type", "speed", "radius", "x"]), json_leaf, max_size=4)
                     .map(lambda d: {**d, "zz_unknown": 1}).map(to_bytes))
def _harmless(body: bytes) -> bool:
    """True if the body is NOT a valid argument-less command body ({} or {"v":1})."""
    try:
        d = pl.loads(body, "x")
    except pl.PayloadError:
        return True
    return not (set(d) <= {"v"} and d.get("v", 1) == 1 and type(d.get("v", 1)) is int)


bad_body = bad_body.filter(_harmless)
verbs = st.one_of(st.sampled_from(["start", "stop", "estop", "reset", "trajectory", "status", "config"]),
                  st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12))
pose_like = st.one_of(
    st.binary(max_size=80), json_doc.map(to_bytes),
    st.fixed_dictionaries({"v": st.sampled_from([1, 2, "1"]), "seq": json_leaf,
                           "w": st.lists(json_leaf, max_size=4)}).map(to_bytes),
)


def test_fuzz_zenoh_payloads_against_running_loop():
    rig = Rig(make_build(worker="inline"))
    try:
        time.sleep(0.3)
        c0 = rig.d.net.counters()
        sent = {"pose": 0, "obstacles": 0}

        @settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        @given(verb=verbs, body=bad_body, pose=pose_like, obs=pose_like)
        def one(verb, body, pose, obs):
            rig.s.put(f"amr/{rig.robot}/pose", pose)
            rig.s.put(f"amr/{rig.robot}/obstacles", obs)
            sent["pose"] += 1
            sent["obstacles"] += 1
            r = rig.q(verb, body)  # exactly one reply, always
            assert r["v"] == 1 and isinstance(r["ok"], bool)
            if verb not in ("status", "config"):
                assert r["ok"] is False and r["error"]
            assert rig.d.state == "IDLE"
            assert rig.loop.is_alive()

        one()
        time.sleep(0.3)
        c = rig.d.net.counters()
        # every sample was either accepted or counted as bad
        got = (c["pose_ok"] - c0["pose_ok"]) + (c["pose_bad"] - c0["pose_bad"])
        assert got >= sent["pose"]
        assert (c["obstacles_ok"] - c0["obstacles_ok"]) + (c["obstacles_bad"] - c0["obstacles_bad"]) == sent["obstacles"]
        assert c["replies"] == c["queries"]
        assert rig.d.counters["commands_rejected"] >= 1
        assert all(n.state.name != "OPERATIONAL" for n in rig.plant.nodes)  # no motion
        assert rig.d.counters["internal_errors"] == 0
    finally:
        rig.close()


# ------------------------------------------------------------------ fuzzing: CAN frames
frame = st.one_of(
    st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8), st.just(False)),
    st.tuples(st.sampled_from([fp.frame_id("Feedback", 1), fp.frame_id("WheelFeedback", 2), fp.frame_id("Heartbeat", 3),
                               fp.SYNC_ID, fp.ESTOP_ID, fp.frame_id("Command", 4)]), st.binary(max_size=8), st.just(False)),
    st.tuples(st.integers(0, 0x1FF), st.just(bytes(8)), st.just(True)),  # error frames
)


def test_fuzz_can_frames_against_running_loop():
    b = make_build(worker="inline")
    ch = b.can.channel
    dbus = can.Bus(interface="virtual", channel=ch)
    inj = can.Bus(interface="virtual", channel=ch)
    sniff = can.Bus(interface="virtual", channel=ch)
    net = NullNet()
    clock = SteppedClock(0.0)
    d = make_daemon(b, clock=clock, can_bus=dbus, net_port=net)
    d.open()
    try:
        injected = [0]

        @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        @given(frames=st.lists(frame, min_size=1, max_size=6), body=bad_body)
        def one(frames, body):
            for arb, data, err in frames:
                inj.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_error_frame=err))
                injected[0] += 1
            net.put_pose({"seq": 1, "stamp": 0.0, "w": [0.0, 0.0, 3.14]})
            json.loads(d.handle_command("start", body))
            d.tick()
            clock.advance(d.period)
            # the daemon never commands motion in response to garbage
            while (m := sniff.recv(timeout=0.0)) is not None:
                if m.arbitration_id == fp.SYNC_ID or m.is_error_frame:
                    continue
                try:
                    msg = fp.decode(m.arbitration_id, bytes(m.data))
                except fp.ProtocolError:
                    continue  # an injected frame
                if isinstance(msg, fp.Command) and m.arbitration_id not in [a for a, _, _ in frames]:
                    assert not msg.enable and msg.yaw_rate == 0.0 and msg.wheel_rate == (0.0, 0.0)
            assert d.state in ("IDLE", "FAULT", "ESTOP")

        one()
        c = d.reading.counters
        assert c["rx_frames"] == injected[0]  # every frame read and accounted for
        assert c["decode_errors"] + c["error_frames"] > 0
        assert d.counters["internal_errors"] == 0
    finally:
        d.close()
        for x in (dbus, inj, sniff):
            x.shutdown()
