"""Hardening of the CAN side: a second master, a flooded bus, send failures, the trace file and a kernel
without SocketCAN. Each case in lock-step on python-can's virtual bus (the daemon, the stand-in plant's
reference nodes, a third bus as the adversary); every flood is a fixed number of frames per tick."""
import errno
import math

import can
import numpy as np
import pytest

import firmware_protocol as fp
from amrd.cli import run as cli_run
from amrd.io.can.link import CanLink, CanSetupError, open_bus
from amrd.runtime.clock import SteppedClock
from amrd.runtime.daemon import Daemon
from amrd.io.links import make_daemon
from amrd.runtime.ports import ActuatorCommand, NullNet
from amrd.testing.buses import FlakyBus, drain
from amrd.testing.lockstep import LockStep, pose_doc, standin_build as make_build
from amrd.testing.standin import StandInPlant

FLOOD_PER_TICK = 200  # 20k frames/s at the builds' 100 Hz


def running(h, speed=0.02):
    h.step(3)
    assert h.cmd("trajectory", {"type": "line", "speed": speed})["ok"]
    r = h.apply("start")
    assert r["ok"], r
    assert h.d.state == "RUNNING"
    return h


def msg(m: fp.Message) -> can.Message:
    return fp.to_can_message(m)


def ticks_until(h, pred, limit, each=None):
    """Steps until pred() holds; returns how many (bounded by `limit`), or None."""
    for i in range(1, limit + 1):
        if each is not None:
            each(i)
        h.step()
        if pred():
            return i
    return None


@pytest.fixture
def ls():
    h = LockStep(make_build())
    h.adv = can.Bus(interface="virtual", channel=h.build.can.channel)
    h.sniff = can.Bus(interface="virtual", channel=h.build.can.channel)
    yield h
    h.close()
    h.adv.shutdown()
    h.sniff.shutdown()


# ------------------------------------------------------------------ a second master (the bus side)

def test_foreign_sync_while_running_faults_can_foreign_master_and_commands_nodes_off(ls):
    running(ls)
    ls.step(10)
    drain(ls.sniff)
    n = ticks_until(ls, lambda: ls.d.state == "FAULT", 5, each=lambda i: ls.adv.send(msg(fp.Sync(40000 + i))))
    assert n == 1  # the tick that read it
    assert "can_foreign_master" in ls.d.fault_reason
    assert any(e["kind"] == "can_foreign_master" for e in ls.d.events)
    drain(ls.sniff)
    ls.step(3)
    cmds = [fp.from_can_message(m) for m in drain(ls.sniff) if fp.frame_kind(m.arbitration_id)[0] == "Command"]
    assert len(cmds) >= 3 * ls.build.n and not any(c.enable for c in cmds)  # our nodes commanded off
    assert all(c.yaw_rate == 0.0 and c.wheel_rate == (0.0, 0.0) for c in cmds)
    assert all(not nd.actuators.enabled for nd in ls.plant.nodes)


@pytest.mark.parametrize("frame, fault", [
    (fp.Command(3, 0.5, (1.0, 0.0), False, True, 7), "can_foreign_master"),
    (fp.EStop(False), "can_foreign_master"),
    (fp.Reset(0), "can_foreign_master"),
    (fp.EStop(True), "can_foreign_estop"),
])
def test_foreign_command_reset_estop_frames_are_named_faults(ls, frame, fault):
    running(ls)
    ls.step(5)
    ls.adv.send(msg(frame))
    ls.step()
    assert ls.d.state == "FAULT" and fault in ls.d.fault_reason


def test_malformed_sync_is_a_bad_frame_not_a_master(ls):
    running(ls)
    for _ in range(10):
        ls.adv.send(can.Message(arbitration_id=fp.SYNC_ID, data=b"", is_extended_id=False))  # the nodes reject it
        ls.step()
    assert ls.d.state == "RUNNING"
    assert ls.d.reading.counters["short_frames"] == 10 and ls.d.reading.counters["foreign_master_frames"] == 0


def test_malformed_frame_on_the_estop_id_is_a_foreign_estop(ls):
    running(ls)
    ls.adv.send(can.Message(arbitration_id=fp.ESTOP_ID, data=b"", is_extended_id=False))  # dlc 0 on id 0
    ls.step()
    assert ls.d.state == "FAULT" and "can_foreign_estop" in ls.d.fault_reason
    assert {nd.state.name for nd in ls.plant.nodes} == {"ESTOP"}  # what the nodes made of it


def test_foreign_master_fault_holds_then_clears_so_reset_and_start_work(ls):
    running(ls)
    ls.adv.send(msg(fp.Sync(123)))
    ls.step()
    assert ls.d.state == "FAULT"
    hold = ls.build.can.foreign_master_hold_s
    ls.step(int(hold / ls.d.period) + 2)
    assert "can_foreign_master" not in ls.d.faults
    assert ls.apply("reset")["ok"] and ls.apply("start")["ok"] and ls.d.state == "RUNNING"


def test_two_daemons_on_one_bus_both_fault_can_foreign_master():
    b = make_build()
    h = LockStep(b)
    other_bus = can.Bus(interface="virtual", channel=b.can.channel)
    other_net = NullNet()
    other = make_daemon(b, clock=h.clock, can_bus=other_bus, net_port=other_net)
    try:
        running(h)
        other.open()
        other_net.put_pose(pose_doc(h.plant.w, 1))
        for _ in range(3):
            other.tick()
            h.step()
        assert h.d.state == "FAULT" and "can_foreign_master" in h.d.fault_reason
        assert "can_foreign_master" in other.faults
    finally:
        other.close()
        h.close()
        other_bus.shutdown()


def test_own_echo_is_not_a_foreign_master():
    b = make_build()
    h = LockStep(b)
    h.dbus.shutdown()
    h.dbus = can.Bus(interface="virtual", channel=b.can.channel, receive_own_messages=True)
    h.d.bus._bus = h.dbus
    h.d.bus._echo = True
    try:
        running(h)
        h.step(50)
        assert h.d.state == "RUNNING" and not h.d.faults
        assert h.d.reading.counters["own_echo_frames"] >= 50 * (b.n + 1)
    finally:
        h.close()


class EchoBus(can.BusABC):
    """A backend that returns every sent frame to its own receive queue without marking it
    (is_rx stays True), as some drivers do: only the record of what was sent tells it apart."""

    def __init__(self):
        self.q = []
        super().__init__(channel="echo")

    def send(self, m, timeout=None):
        self.q.append(can.Message(arbitration_id=m.arbitration_id, data=bytes(m.data), is_extended_id=False,
                                  timestamp=0.0))

    def _recv_internal(self, timeout):
        return (self.q.pop(0), False) if self.q else (None, False)


def test_own_echo_without_an_rx_flag_is_recognised_but_an_equal_foreign_frame_is_not():
    b = make_build()
    bus = EchoBus()
    link = CanLink(b, bus=bus)
    link.open(0.0)
    cmd = ActuatorCommand(np.zeros(b.n), np.zeros(b.n_w), np.zeros(b.n, dtype=bool), False)
    for t in range(5):
        link.write(cmd, t, 0.01 * t)
        r = link.read(0.01 * t)
        assert "can_foreign_master" not in r.faults
    assert r.counters["own_echo_frames"] == 5 * (b.n + 1)
    bus.q.append(msg(fp.Sync(4)))  # the same Sync as our last one, but we sent it once and it was echoed once
    assert "can_foreign_master" in link.read(0.06).faults
    link.close()


# ------------------------------------------------------------------ a flooded bus

def flood(bus, count, arb=0x7F0):
    for _ in range(count):
        bus.send(can.Message(arbitration_id=arb, data=bytes(8), is_extended_id=False))


@pytest.mark.realtime  # the drain's wall-time budget under a flood: alone, not beside another test
def test_spoofed_out_of_limit_feedback_under_flood_is_acted_on_within_a_few_ticks(ls):
    running(ls)
    ls.step(5)
    lim = ls.build.joint_angle_max
    spoof = msg(fp.Feedback(3, lim + 0.3, 0.0, fp.PitchState.GROUNDED, fp.Fault.NONE, 0))

    def each(i):
        flood(ls.adv, FLOOD_PER_TICK)
        if i == 30:
            ls.adv.send(spoof)  # behind this tick's flood and the real feedback

    for i in range(1, 30):
        each(i)
        ls.step()
    assert ls.d.state == "RUNNING"  # the flood alone, drained every tick, stops nothing
    # nothing piles up (a preempted tick may leave part of one tick's flood to the next; a bound of 128 frames
    # a tick would leave 29 x 72 behind)
    assert ls.d.reading.counters["unknown_frames"] >= 28 * FLOOD_PER_TICK
    cut0 = ls.d.reading.counters["rx_behind_budget"]
    n = ticks_until(ls, lambda: ls.d.state != "RUNNING", 10, each=lambda j: each(29 + j))
    # acted on at the tick that read it or the next; each tick whose wall-time budget ran out first (a preempted
    # drain on a loaded host: can.rx_budget) leaves the rest of the flood, and the spoof behind it, to the next
    cut = ls.d.reading.counters["rx_behind_budget"] - cut0
    assert n is not None and n <= 2 + cut, (n, cut)
    assert ls.d.state == "STOPPED" and "joint 3 (node 3)" in ls.d.stop_reason and "beyond the limit" in ls.d.stop_reason


def test_flood_beyond_the_drain_budget_faults_can_rx_overload():
    b = make_build(can={"rx_budget": 0.01, "rx_overload_ticks": 5})  # 0.1 ms a tick
    h = LockStep(b)
    adv = can.Bus(interface="virtual", channel=b.can.channel)
    try:
        running(h)
        n = ticks_until(h, lambda: h.d.state == "FAULT", 20, each=lambda i: flood(adv, 5000))
        assert n is not None and n <= 5 + 1, n
        assert "can_rx_overload" in h.d.fault_reason
        assert h.d.reading.counters["rx_overflow"] >= 5
    finally:
        h.close()
        adv.shutdown()


class StampedBus(can.BusABC):
    """Frames handed to the link with the timestamps a test chooses (a queue that held them)."""

    def __init__(self):
        self.q = []
        super().__init__(channel="stamped")

    def send(self, m, timeout=None):
        pass

    def _recv_internal(self, timeout):
        return (self.q.pop(0), False) if self.q else (None, False)


def stamped_link():
    """A build's CanLink open on a StampedBus and an all-idle command: (build, bus, link, command)."""
    b = make_build()
    bus = StampedBus()
    link = CanLink(b, bus=bus)
    link.open(0.0)
    return b, bus, link, ActuatorCommand(np.zeros(b.n), np.zeros(b.n_w), np.zeros(b.n, dtype=bool), False)


def feedback(node, ts):
    m = msg(fp.Feedback(node, 0.1, 0.0, fp.PitchState.GROUNDED, fp.Fault.NONE, 0))
    m.timestamp = ts
    return m


def test_feedback_that_waited_in_the_queue_is_stale_by_its_own_timestamp():
    import time

    b, bus, link, cmd = stamped_link()
    t_before = time.time()
    k = link.fb_syncs
    for t in range(k + 2):
        link.write(cmd, t, 0.01 * t)
    # every node's Feedback read now, but stamped before all those Syncs: it answers none of them
    bus.q += [feedback(nid, t_before - 0.001) for nid in link.node_ids]
    r = link.read(0.2)
    assert np.isfinite(r.phi).all()
    assert "can_bus_silent" in r.faults  # every node stale at once: one bus fault
    # stamped now: answers the last Sync
    bus.q += [feedback(nid, time.time()) for nid in link.node_ids]
    assert not [f for f in link.read(0.21).faults if f.endswith("_feedback") or f == "can_bus_silent"]
    link.close()


def test_feedback_without_a_timestamp_counts_at_its_read_time():
    b, bus, link, cmd = stamped_link()
    for t in range(link.fb_syncs + 2):
        link.write(cmd, t, 0.01 * t)
    bus.q += [feedback(nid, 0.0) for nid in link.node_ids]
    assert not [f for f in link.read(0.2).faults if f.endswith("_feedback") or f == "can_bus_silent"]
    link.close()


def test_backend_clock_offset_is_mapped_to_the_host_clock():
    """Stamps on another clock (e.g. a controller's time since power-on) are mapped through the
    offset: a fresh frame answers the last Sync, one 0.5 s older on the same clock does not."""
    import time

    b, bus, link, cmd = stamped_link()
    hw0 = 1000.0 - time.time()  # the device clock = wall - hw0... in device seconds: wall + (1000 - t0)
    link.write(cmd, 0, 0.0)
    bus.q += [feedback(nid, time.time() + hw0) for nid in link.node_ids]
    assert not [f for f in link.read(0.01).faults if f.endswith("_feedback") or f == "can_bus_silent"]
    for t in range(1, link.fb_syncs + 3):
        link.write(cmd, t, 0.01 * t)
    bus.q += [feedback(nid, time.time() + hw0 - 0.5) for nid in link.node_ids]
    assert "can_bus_silent" in link.read(0.2).faults
    link.close()


def test_stalled_host_that_sent_no_sync_makes_no_node_missing(ls):
    """A stalled host: a stepped clock that jumps 150 ms with no frames in between is the daemon's loop_stall
    (a controlled stop, 'loop stalled 150 ms'), not a node fault."""
    running(ls)
    ls.step(10)
    ls.publish_pose()
    ls.d.tick()  # a Sync sent, then the whole host stalls: the nodes do not run either
    ls.clock.advance(ls.d.period + 0.15)
    ls.publish_pose()
    ls.d.tick()  # wakes: no frame since the tick before the stall
    assert ls.d.reading.feedback_age.min() > 0.15  # by wall-clock age every node would be stale
    assert not [f for f in ls.d.faults if f.startswith("node")], ls.d.faults
    assert ls.d.state == "STOPPED" and ls.d.stop_reason.startswith("loop stalled 150 ms"), ls.d.stop_reason
    assert ls.d.counters["guard_loop_stall"] == 1 and ls.d.counters["loop_stalls"] == 1
    guard = [e for e in ls.d.events if e["kind"] == "guard" and e["detail"].get("guard") == "loop_stall"]
    assert len(guard) == 1 and guard[0]["detail"]["stall_ms"] == pytest.approx(150.0, abs=0.5)
    ls.plant.pump()
    ls.clock.advance(ls.d.period)
    ls.step(5)
    assert not [f for f in ls.d.faults if f.startswith("node")]
    assert ls.d.state == "STOPPED" and not ls.d.fault_reason  # latched as a stop, never a CAN FAULT


def test_stall_within_loop_stall_s_rides_through(ls):
    """A wake-up 60 ms late (under safety.loop_stall_s, 100 ms by default) is no trip and no node fault."""
    running(ls)
    ls.step(10)
    ls.publish_pose()
    ls.d.tick()
    ls.clock.advance(ls.d.period + 0.06)
    ls.step(10)
    assert ls.d.state == "RUNNING", ls.d.stop_reason or ls.d.fault_reason
    assert ls.d.counters["loop_stalls"] == 0 and ls.d.stats["loop_stall_max_ms"] == pytest.approx(60.0, abs=0.5)


def test_silent_node_with_syncs_flowing_faults_within_k_syncs_even_after_a_stall(ls):
    """After a stall (stopped, not faulted) a node that stops answering while Syncs keep flowing is still
    nodeK_feedback within k + 2 ticks: the stall did not blunt the node check."""
    running(ls)
    ls.step(5)
    ls.publish_pose()
    ls.d.tick()
    ls.clock.advance(ls.d.period + 0.15)
    ls.step(3)
    assert ls.d.state == "STOPPED" and ls.d.stop_reason.startswith("loop stalled")
    ls.plant.silent.add(2)
    k = ls.d.bus.fb_syncs
    n = ticks_until(ls, lambda: ls.d.state == "FAULT", k + 10)
    assert n is not None and n <= k + 2, n
    assert ls.d.fault_reason == "CAN fault: node3_feedback"


@pytest.mark.parametrize("k", [None, 3])
def test_silent_node_faults_after_k_unanswered_syncs(k):
    b = make_build(safety={"feedback_missed_syncs": k} if k else {})
    h = LockStep(b)
    try:
        running(h)
        kk = h.d.bus.fb_syncs
        assert kk == (k or round(b.safety.feedback_timeout_s * b.rate_hz))
        h.plant.silent.add(3)
        n = ticks_until(h, lambda: h.d.state == "FAULT", kk + 10)
        # the tick before the silence was answered; the fault is the first read with k + 1 Syncs unanswered
        assert n == kk + 2, n
        assert h.d.fault_reason == "CAN fault: node4_feedback"
    finally:
        h.close()


# ------------------------------------------------------------------ send failures

class FlakyRig(LockStep):
    def __init__(self, build):
        super().__init__(build, dbus=FlakyBus(build.can.channel))


def test_every_second_send_failing_faults_can_tx_rate_with_rate_limited_events():
    b = make_build()
    h = FlakyRig(b)
    try:
        h.step(int(1.0 / h.d.period) + 1)  # a whole window open, no failure
        running(h)
        h.dbus.every = 2
        n = ticks_until(h, lambda: h.d.state == "FAULT", 200)
        assert n is not None and n * h.d.period <= 0.5, n  # > 20 % of the last 1 s after 0.4 s at 50 %
        assert "can_tx_rate" in h.d.fault_reason and "can_tx," not in h.d.fault_reason + ","
        ev = [e for e in h.d.events if e["kind"] == "can_tx_error"]
        assert 1 <= len(ev) <= math.ceil(n * h.d.period) + 1  # at most one a second
        assert h.d.counters["write_errors"] == 0  # nothing escaped the link
    finally:
        h.close()


def test_runtime_error_on_every_send_faults_can_tx_within_two_ticks():
    b = make_build()
    h = FlakyRig(b)
    try:
        running(h)
        h.dbus.every = 1
        n = ticks_until(h, lambda: h.d.state == "FAULT", 10)
        assert n is not None and n <= 3, n  # 9 sends a tick; the limit is 10 in a row
        assert "can_tx" in h.d.faults
        assert len([e for e in h.d.events if e["kind"] == "can_tx_error"]) == 1
    finally:
        h.close()


def test_occasional_send_failure_is_ridden_through():
    b = make_build()
    h = FlakyRig(b)
    try:
        h.step(int(1.0 / h.d.period) + 1)
        running(h)
        h.dbus.every = 20  # 5 % of the sends
        h.step(150)
        assert h.d.state == "RUNNING", h.d.fault_reason
        assert h.d.reading.counters["tx_errors"] > 50
    finally:
        h.close()


# ------------------------------------------------------------------ the trace file

@pytest.fixture(scope="module")
def thread_build(tmp_path_factory):
    """paper-n8 with its selection on a thread (realtime.selection_worker): `amrd run` in the test's process starts
    no selection worker process (~1 s of a fresh interpreter importing the kernel), which these tests do not look at."""
    import copy

    import yaml
    from amrd.build.config import load_build

    doc = copy.deepcopy(load_build("paper-n8").raw)
    doc["realtime"]["selection_worker"] = "thread"
    f = tmp_path_factory.mktemp("build") / "paper-n8-thread.yaml"
    f.write_text(yaml.safe_dump(doc))
    return str(f)


def run_cli(build, argv):
    from amrd.io.zenoh.config import free_port

    # a port of its own: the default one (7447) may be another daemon's on this host
    return cli_run.main(["run", "--config", build, "--can-interface", "virtual", "--can-channel",
                         "hardening-can-cli", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--max-seconds",
                         "0.05", *argv])


@pytest.mark.parametrize("name", ["trace.xyz", "trace"])
def test_can_trace_unknown_extension_refused_at_start_exit_2(tmp_path, capsys, name, thread_build):
    path = tmp_path / name
    assert run_cli(thread_build, ["--can-trace", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and ".blf" in err and ".asc" in err
    assert not path.exists()


def test_can_trace_unwritable_path_refused_at_start_exit_2(tmp_path, capsys, thread_build):
    path = tmp_path / "missing-dir" / "trace.blf"
    assert run_cli(thread_build, ["--can-trace", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and "No such file" in err and ".log" in err
    assert not path.exists()


def test_can_trace_unknown_extension_refused_by_check_config(tmp_path, capsys):
    from amrd.cli import main as cli
    from amrd.build.config import load_build

    import yaml

    doc = load_build("paper-n8").raw
    doc["can"]["trace"] = str(tmp_path / "t.pcap")
    f = tmp_path / "b.yaml"
    f.write_text(yaml.safe_dump(doc))
    assert cli.main(["check-config", str(f)]) != 0
    assert "can.trace" in capsys.readouterr().err


def test_can_trace_written_when_usable(tmp_path, thread_build):
    path = tmp_path / "trace.log"
    assert run_cli(thread_build, ["--can-trace", str(path)]) == 0
    assert len(list(can.LogReader(str(path)))) > 0


# ------------------------------------------------------------------ SocketCAN missing

@pytest.mark.parametrize("code, words", [
    (errno.EAFNOSUPPORT, ("SocketCAN", "modprobe can-raw", "--can-interface virtual")),
    (errno.ENODEV, ("no CAN network interface 'can7'", "ip link add dev can7 type vcan", "--can-interface virtual")),
    (errno.ENETDOWN, ("is down", "ip link set can7 up")),
])
def test_socketcan_open_errors_are_one_line_naming_the_fix(monkeypatch, code, words):
    def fail(**kw):
        raise OSError(code, __import__("os").strerror(code))

    monkeypatch.setattr(can, "Bus", fail)
    with pytest.raises(CanSetupError) as ei:
        open_bus({"interface": "socketcan", "channel": "can7", "bitrate": 1_000_000})
    text = str(ei.value)
    assert len(text.splitlines()) == 1 and "socketcan:can7" in text
    for w in words:
        assert w in text


def test_socketcan_missing_exits_2_with_one_line(monkeypatch, capsys, thread_build):
    def fail(**kw):
        raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")

    monkeypatch.setattr(can, "Bus", fail)
    assert cli_run.main(["run", "--config", thread_build, "--max-seconds", "0.05"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "SocketCAN" in err and "can0" in err and "modprobe" in err
    assert "Traceback" not in err and "OSError" not in err
