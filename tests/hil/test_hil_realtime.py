"""A real-time run: the daemon's own fixed-rate loop on the monotonic clock, timing reported next to cyclictest."""
import shutil
import threading
import time

import pytest

from hil.run.runner import HilRun, RunOptions

pytestmark = pytest.mark.hil


def test_realtime_run_reports_timing(monkeypatch):
    from amrd.bench.cyclictest import Cyclictest

    loop_alive_at_parse = []
    orig_stop = Cyclictest.stop

    def stop(self, *a, **k):  # the rig parses cyclictest's output after the window: the loop must be gone by then
        loop_alive_at_parse.append(any(t.name == "amrd-loop" and t.is_alive() for t in threading.enumerate()))
        return orig_stop(self, *a, **k)
    monkeypatch.setattr(Cyclictest, "stop", stop)
    run = HilRun("paper", RunOptions(clock="realtime", duration=4.0, progress=False))
    m = run.run()
    # the loop's figures end with the window: none of the rig's teardown work lands in its missed periods
    assert loop_alive_at_parse in ([False], []), loop_alive_at_parse
    rate = run.build.rate_hz
    # the loop ran at its rate (missed periods are skipped, never bunched)
    assert m["ticks"] >= 0.6 * 4.0 * rate
    assert m["ticks"] + m["skipped"] <= (4.0 + 3.0) * rate
    lat = m["lateness_us"]
    assert 0.0 <= lat["p50"] <= lat["p99"] <= lat["max"]
    assert lat["p50"] > 0.0  # wall-clock lateness, not the stepped clock's zero
    assert m["pose_to_can_us"]["p50"] > 0.0
    assert m["tick_us"]["p50"] > 0.0
    # the feedback age is the daemon's CAN link's own, one sample per read: the feedback of Sync k read at tick k + 1
    fb, period_us = m["feedback_age_us"], 1e6 / rate
    assert 100 < fb["n"] <= m["ticks"] + m["skipped"] and 0.2 * period_us < fb["p50"] < 1.5 * period_us, fb
    if shutil.which("cyclictest"):
        c = m["cyclictest_us"]
        assert 0.0 < c["p50"] <= c["p99"] <= c["max"]
        assert m["cyclictest"]["samples"] > 0.5 * 4.0 * rate
    else:
        assert "cyclictest_error" in m
    assert_trips_are_the_hosts(m)
    if m["final_state"] == "RUNNING":
        assert m["collisions"] == 0 and m["head_error_max_m"] < 0.02


def assert_trips_are_the_hosts(m):
    """On this VM the host steals the CPU for up to ~160 ms, which may trip the daemon: a trip out of
    RUNNING is allowed only when a witness saw the host stall in its window (the trip attribution), or when the
    rig's own nodes were behind (acting on Syncs more than two periods old) and the daemon named it as the
    feedback fault it is (`rig_behind`); any other trip is the daemon's own and fails."""
    assert m["final_state"] in ("RUNNING", "STOPPED", "FAULT")
    assert sum(m["trips_by_cause"].values()) == len(m["trips"])
    if m["final_state"] != "RUNNING":
        assert m["trips"] and (m["stop_reason"] or m["fault_reason"])
    own = [t for t in m["trips"] if t["cause"] not in ("host_stall", "rig_behind")]
    assert not own, (own, m["stall_witnesses"])
    for t in m["trips"]:
        if t["cause"] == "rig_behind":
            assert "nodes" in t["witness"] and ("can_bus_silent" in t["reason"] or "_feedback" in t["reason"]), t
            continue
        assert t["witness"] and t["stall_ms"] >= m["stall_witnesses"]["threshold_ms"]
        assert "_feedback" not in t["reason"], t  # a stalled host never makes a node missing


@pytest.mark.parametrize("with_cyclictest", [False, True])
def test_realtime_stall_of_the_process_is_a_loop_stall_attributed_by_its_witnesses(with_cyclictest):
    """The daemon's interpreter held for 250 ms mid-run: the loop wakes 250 ms late -> 'loop stalled' stop,
    never a node fault. Without cyclictest the canary (same process) is the witness: host_stall. With
    cyclictest (another process, which did not stall), the stall is the process's own: process_stall."""
    import threading

    from test_hil_attribution import hog_gil

    if with_cyclictest and not shutil.which("cyclictest"):
        pytest.skip("cyclictest not on PATH (rt-tests)")
    run = HilRun("paper", RunOptions(clock="realtime", duration=3.0, progress=False, cyclictest=with_cyclictest,
                                     keep_series=False))
    done = threading.Event()

    def hog_once_running():
        end = time.monotonic() + 60.0
        while not done.is_set() and time.monotonic() < end:
            rig = run.rig
            if rig is not None and rig.daemon is not None and rig.daemon.state == "RUNNING":
                time.sleep(0.5)
                hog_gil(0.25)
                return
            time.sleep(0.02)

    hog = threading.Thread(target=hog_once_running, daemon=True)
    hog.start()
    try:
        m = run.run()
    finally:
        done.set()
        hog.join(timeout=5.0)
    stall_trips = [t for t in m["trips"] if t["daemon_cause"] == "loop_stall"]
    assert stall_trips, m["trips"]
    t = stall_trips[0]
    assert t["state"] == "STOPPED" and t["reason"].startswith("loop stalled") and "_feedback" not in m["fault_reason"]
    assert m["daemon_counters"]["guard_loop_stall"] >= 1 and m["loop_stall_max_ms"] >= 200.0
    assert "canary" in t["witness"]
    assert t["cause"] == ("process_stall" if with_cyclictest else "host_stall"), (t, m["stall_witnesses"])
