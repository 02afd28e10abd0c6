"""Attribution of every trip out of RUNNING (hil.results.attribution): the host's stalls seen by cyclictest or the
canary thread against the daemon's own reasons."""
import sys
import threading
import time

import pytest

from hil.results.attribution import (HOST_STALL, RIG_BEHIND, Canary, Stall, TripLog, attribute, by_cause, canary_cpus,
                                     canary_period,
                                     host_only, lookback_s, stalls_from_wakes, witness_threshold)


def trip(t, guard="loop_stall", reason="loop stalled 150 ms"):
    return {"t": t, "t_s": t, "state": "STOPPED", "reason": reason, "guard": guard}


def test_stalls_from_wakes_keeps_only_the_late_ones():
    s = stalls_from_wakes([1.0, 1.01, 1.2], [0.001, 0.07, 0.03], 0.05, "cyclictest")
    assert s == [Stall(pytest.approx(0.94), 1.01, "cyclictest")]
    assert s[0].ms == pytest.approx(70.0)


def test_trip_overlapping_a_cyclictest_stall_is_host_stall():
    stalls = [Stall(9.85, 10.0, "cyclictest")]
    out = attribute([trip(10.0)], stalls, lookback=0.22, cyclictest_ran=True)
    assert out[0]["cause"] == HOST_STALL and out[0]["daemon_cause"] == "loop_stall"
    assert out[0]["witness"] == ["cyclictest"] and out[0]["stall_ms"] == pytest.approx(150.0)


def test_trip_without_a_stall_in_its_window_keeps_the_daemons_reason():
    stalls = [Stall(5.0, 5.2, "cyclictest"), Stall(10.3, 10.4, "cyclictest")]  # long before / after the window
    out = attribute([trip(10.0, guard=None, reason="CAN fault: node3_feedback")], stalls, lookback=0.22,
                    cyclictest_ran=True)
    assert out[0]["cause"] == "CAN fault: node3_feedback" and out[0]["witness"] == []
    assert by_cause(out) == {"CAN fault: node3_feedback": 1} and not host_only(out)


@pytest.mark.parametrize("reason", ["CAN fault: can_bus_silent", "CAN fault: node3_feedback"])
def test_a_feedback_fault_while_the_rigs_nodes_were_behind_is_the_rigs(reason):
    """The daemon named its nodes answering old Syncs; the rig's nodes were acting on Syncs 300 ms old then."""
    lag = [Stall(9.7, 10.0, "nodes")]
    out = attribute([trip(10.0, guard=None, reason=reason)], lag, lookback=0.22, cyclictest_ran=True)
    assert out[0]["cause"] == RIG_BEHIND and out[0]["daemon_cause"] == reason and out[0]["witness"] == ["nodes"]
    # not when the nodes were on time in the trip's window, nor for another reason, nor over a host stall
    assert attribute([trip(10.0, guard=None, reason=reason)], [Stall(5.0, 5.3, "nodes")], lookback=0.22,
                     cyclictest_ran=True)[0]["cause"] == reason
    assert attribute([trip(10.0, guard="joint_limit", reason="joint 3 at 1.6 rad")], lag, lookback=0.22,
                     cyclictest_ran=True)[0]["cause"] == "joint_limit"
    both = attribute([trip(10.0, guard=None, reason=reason)], lag + [Stall(9.8, 9.95, "cyclictest")], lookback=0.22,
                     cyclictest_ran=True)[0]
    assert both["cause"] == HOST_STALL and both["witness"] == ["cyclictest", "nodes"]


def test_the_nodes_lag_spans_merge_and_clear():
    from hil.world.servo_timing import TimedNodes

    nodes = TimedNodes.__new__(TimedNodes)  # the lag record alone, without a bus
    nodes.lag_s, nodes.lags = 0.02, []
    nodes._lagged(0.05)
    nodes._lagged(0.06)  # sent while the first span was open: the same span
    assert len(nodes.lags) == 1 and nodes.lags[0][1] - nodes.lags[0][0] >= 0.05
    nodes.lags[0] = [nodes.lags[0][0] - 10.0, nodes.lags[0][1] - 10.0]  # long ago
    nodes._lagged(0.03)
    assert len(nodes.lags) == 2


def test_a_stall_only_the_canary_saw_is_the_process_own_when_cyclictest_ran():
    stalls = [Stall(9.8, 9.99, "canary")]
    ran = attribute([trip(10.0)], stalls, lookback=0.22, cyclictest_ran=True)
    assert ran[0]["cause"] == "process_stall" and ran[0]["witness"] == ["canary"]
    assert ran[0]["daemon_cause"] == "loop_stall" and not host_only(ran)
    alone = attribute([trip(10.0)], stalls, lookback=0.22, cyclictest_ran=False)
    assert alone[0]["cause"] == HOST_STALL and host_only(alone)


def test_window_follows_the_builds_guards():
    from amrd.build.config import load_build

    b = load_build("paper-n8")
    assert lookback_s(b) == pytest.approx(0.2 + 2 / b.rate_hz)  # pose_timeout_s is the longest silence
    assert witness_threshold(b) == pytest.approx(0.05)
    b2 = b.with_changes(safety={"loop_stall_s": 0.5})
    assert lookback_s(b2) == pytest.approx(0.5 + 2 / b.rate_hz) and witness_threshold(b2) == pytest.approx(0.25)


def test_canary_period_is_a_tenth_of_the_witness_threshold_never_under_the_control_period():
    """The canary witnesses stalls of the threshold (half loop_stall_s), not the loop's period: at 1 kHz it wakes
    every 5 ms, not every 1 ms; at 100 Hz (10 ms > 5 ms) and with a threshold of 5 ms the control period is the floor."""
    from amrd.build.config import load_build

    b = load_build("paper-n8")
    fast = b.with_changes(control={"rate_hz": 1000.0})
    assert canary_period(fast) == pytest.approx(0.1 * witness_threshold(fast)) == pytest.approx(0.005)
    assert canary_period(fast.with_changes(safety={"loop_stall_s": 0.5})) == pytest.approx(0.025)
    assert canary_period(fast.with_changes(safety={"loop_stall_s": None})) == pytest.approx(0.005)  # 50 ms threshold
    assert canary_period(fast.with_changes(safety={"loop_stall_s": 0.01})) == pytest.approx(0.001)
    assert canary_period(b) == pytest.approx(0.01)


def test_canary_wakes_at_its_own_period():
    """Absolute deadlines `period_s` apart: never more wake-ups than the deadlines that passed."""
    c = Canary(0.02, 0.05)
    c.start()
    try:
        time.sleep(0.3)
    finally:
        c.stop()
    assert 3 <= c.wakes <= 0.3 / 0.02 + 2, c.wakes


def test_canary_runs_where_the_daemon_puts_its_own_lock_taking_threads():
    """helper_cpus: loop puts the canary on the loop's CPUs (it takes the interpreter lock at every wake-up, like
    the daemon's helpers); otherwise it stays where it was started."""
    import os

    from amrd.build.config import load_build

    cpus = sorted(os.sched_getaffinity(0))
    b = load_build("paper-n8")
    assert canary_cpus(b.with_changes(realtime={"cpu_affinity": [cpus[0]], "helper_cpus": "any"})) is None
    assert canary_cpus(b.with_changes(realtime={"helper_cpus": "loop"})) is None  # no loop CPU named
    placed = canary_cpus(b.with_changes(realtime={"cpu_affinity": [cpus[0]], "helper_cpus": "loop"}))
    assert placed == [cpus[0]]
    c = Canary(0.01, 0.05, cpus=placed)
    c.start()
    try:
        deadline = time.monotonic() + 2.0
        while c.wakes < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert os.sched_getaffinity(c._thread.native_id) == {cpus[0]}
        assert os.sched_getaffinity(0) == set(cpus)  # the calling thread untouched
    finally:
        c.stop()


class FakeDaemon:
    def __init__(self):
        import collections

        self.events = collections.deque(maxlen=5)
        self.t_open = 100.0

    def ev(self, kind, t, msg="", **detail):
        self.events.append({"kind": kind, "t": t, "msg": msg, "detail": detail})


def test_trip_log_reads_each_transition_out_of_running_once_with_its_guard():
    d = FakeDaemon()
    log = TripLog(d)
    d.ev("state", 0.0, **{"from": "IDLE", "to": "RUNNING", "reason": "start command"})
    d.ev("guard", 1.5, "pose_stale: pose stale: 0.21 s", guard="pose_stale")
    d.ev("state", 1.5001, **{"from": "RUNNING", "to": "STOPPED", "reason": "pose stale: 0.21 s"})
    log.poll()
    log.poll()  # nothing new: nothing added
    assert log.trips == [{"t": pytest.approx(101.5001), "t_s": 1.5, "state": "STOPPED", "reason": "pose stale: 0.21 s",
                          "guard": "pose_stale"}]
    for i in range(7):  # more than the deque holds between two polls: the ones still there are read
        d.ev("mode_switch", 2.0 + i)
    d.ev("guard", 8.9, "stability: grounded every axis", guard="stability")  # not a stop: not the fault's cause
    d.ev("state", 9.0, **{"from": "RUNNING", "to": "FAULT", "reason": "CAN fault: node1_feedback"})
    log.poll()
    assert [t["reason"] for t in log.trips] == ["pose stale: 0.21 s", "CAN fault: node1_feedback"]
    assert log.trips[1]["guard"] is None


def hog_gil(seconds):
    """Hold the interpreter lock for `seconds` (a pure-Python spin with a long switch interval): every other
    thread of this process stalls as if the host had stopped it."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(10.0)
    try:
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            pass
    finally:
        sys.setswitchinterval(old)


def test_canary_sees_a_stall_of_its_process():
    c = Canary(0.005, 0.05)
    c.start()
    try:
        time.sleep(0.1)
        t = threading.Thread(target=hog_gil, args=(0.2,))
        t.start()
        t.join(timeout=5.0)
        time.sleep(0.1)
    finally:
        c.stop()
    assert c.wakes > 10
    assert c.stalls and max(s.ms for s in c.stalls) >= 150.0, (c.stalls, c.max_lateness_s)
    assert c.max_lateness_s >= 0.15


def test_soak_verdict_judges_only_trips_not_caused_by_the_host():
    from hil.cli import soak_verdict

    host = {"cause": HOST_STALL, "t_s": 3.0, "reason": "loop stalled 140 ms", "witness": ["cyclictest"]}
    own = {"cause": "pose_stale", "t_s": 7.0, "reason": "pose stale: 0.21 s"}
    v = soak_verdict({"trips": [host, host]})
    assert (v["pass"], v["judged_trips"], v["host_trips"]) == (True, 0, 2)
    assert v["criteria"]["trips"]["why"].startswith("no trip of the daemon's own; 2 host_stall trip(s) not counted")
    v = soak_verdict({"trips": [host, own]})
    assert not v["pass"] and v["judged_trips"] == 1 and "pose_stale at 7.0 s" in v["why"]


def test_trips_after_the_measured_run_are_the_teardowns_not_judged():
    from hil.results.attribution import split_at_end

    trips = [trip(10.0), trip(601.3, guard="pose_stale", reason="pose stale: 0.203 s")]
    during, after = split_at_end(trips, 600.5)
    assert [t["t"] for t in during] == [10.0] and [t["t"] for t in after] == [601.3]
    assert split_at_end(trips, None) == (trips, [])  # lock-step: the whole run
