"""Log lines for the journal: levels by event kind, the syslog priority prefix under systemd
($JOURNAL_STREAM), rate limiting, and the daemon's own events (an e-stop, a guard stop) as lines."""
import io
import logging
import os
import sys
import threading

import pytest

from amrd.runtime import journal
from amrd.testing.lockstep import LockStep, standin_build as make_build


pytestmark = pytest.mark.usefixtures("journal_logger_restored")  # tests/conftest.py


def test_event_levels():
    assert journal.event_level("state", {"to": "FAULT"}) == logging.ERROR
    assert journal.event_level("state", {"to": "ESTOP"}) == logging.ERROR
    assert journal.event_level("state", {"to": "STOPPED"}) == logging.WARNING
    assert journal.event_level("state", {"to": "RUNNING"}) == journal.NOTICE
    assert journal.event_level("guard", {"guard": "pose"}) == logging.WARNING
    assert journal.event_level("can_tx_error") == logging.WARNING
    assert journal.event_level("internal_error") == logging.ERROR
    assert journal.event_level("mode_switch") == logging.DEBUG
    assert journal.event_level("command", {"ok": True}) == logging.INFO
    assert journal.event_level("command", {"ok": False}) == logging.WARNING


def test_journal_prefix_and_plain_format():
    s = io.StringIO()
    journal.configure("debug", stream=s, journal=True)
    journal.log_event("state", "RUNNING -> ESTOP: e-stop command", "ESTOP", {"to": "ESTOP"})
    journal.log_event("mode_switch", "t_3: grounded -> lift{2,3}", "RUNNING", {})
    lines = s.getvalue().splitlines()
    assert lines[0] == "<3>state: RUNNING -> ESTOP: e-stop command"
    assert lines[1].startswith("<7>mode_switch: t_3")
    s = io.StringIO()
    journal.configure("info", stream=s, journal=False)
    journal.log_event("guard", "pose_stale: no new pose", "RUNNING", {"guard": "pose_stale"})
    journal.log_event("mode_switch", "hidden at info", "RUNNING", {})
    lines = s.getvalue().splitlines()
    assert len(lines) == 1
    assert "WARNING guard: pose_stale" in lines[0] and lines[0][:4].isdigit() and "Z " in lines[0]


def test_rate_limit_bounds_a_flood():
    t = [0.0]
    s = io.StringIO()
    journal.configure("info", stream=s, journal=True, rate_limit=journal.RateLimit(burst=5, interval_s=10.0,
                                                                                      clock=lambda: t[0]))
    for i in range(10000):
        journal.log_event("bad_input", f"malformed pose #{i}")
    journal.log_event("state", "RUNNING -> STOPPED: x", "STOPPED", {"to": "STOPPED"})  # another kind passes
    lines = s.getvalue().splitlines()
    assert len(lines) == 6 and lines[-1].startswith("<4>state")
    t[0] = 11.0
    journal.log_event("bad_input", "malformed pose again")
    last = s.getvalue().splitlines()[-1]
    assert "9995 similar lines suppressed" in last


def test_under_journal_matches_the_stream(tmp_path, monkeypatch):
    f = open(tmp_path / "err", "w")
    st = os.fstat(f.fileno())
    monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")
    assert journal.under_journal(f)
    assert not journal.under_journal(io.StringIO())
    monkeypatch.setenv("JOURNAL_STREAM", "garbage")
    assert not journal.under_journal(f)
    f.close()


def test_daemon_estop_and_guard_reach_the_log(tmp_path):
    s = io.StringIO()
    journal.configure("info", stream=s, journal=True, socket_path=str(tmp_path / "no-journald"))
    h = LockStep(make_build())
    try:
        h.step(3)
        assert h.apply("start")["ok"]
        h.step(5)
        h.pose_paused = True  # the pose stream stops: the stale-pose guard stops the robot
        h.step(int(2.0 * h.d.build.rate_hz))
        assert h.d.state == "STOPPED"
        assert h.apply("estop")["ok"]
        h.step(2)
    finally:
        h.close()
    lines = s.getvalue().splitlines()
    assert any(ln.startswith("<5>state: IDLE -> RUNNING") for ln in lines), lines
    assert any(ln.startswith("<4>guard: pose_stale") for ln in lines), lines
    assert any(ln.startswith("<3>state: STOPPED -> ESTOP") for ln in lines), lines
    assert any(ln.startswith("<6>command: start") for ln in lines), lines


def _written_by(monkeypatch):
    """The threads journal.emit wrote each line on, with the line's kind and record time."""
    seen = []
    orig = journal.emit

    def spy(log, t, lvl, kind, *rest):
        seen.append((threading.current_thread().name, kind, t))
        orig(log, t, lvl, kind, *rest)

    monkeypatch.setattr(journal, "emit", spy)
    return seen


def test_threaded_lines_are_written_off_the_reporting_thread_in_order_with_their_time(monkeypatch):
    import time

    s = io.StringIO()
    journal.configure("info", stream=s, journal=False, threaded=True)
    seen = _written_by(monkeypatch)
    t0 = time.time()
    for i in range(20):
        journal.log_event("guard", f"pose_stale: line {i}", "RUNNING", {"guard": "pose_stale"})
    journal.log_event("mode_switch", "t_3: below the level", "RUNNING", {})  # debug at info: not even queued
    assert journal.drain(2.0)
    assert [name for name, _, _ in seen] == ["amrd-journal"] * 20
    assert all(t0 <= t <= t0 + 1.0 for _, _, t in seen) and [t for *_, t in seen] == sorted(t for *_, t in seen)
    lines = s.getvalue().splitlines()
    assert [int(line.split("line ")[1].split()[0]) for line in lines] == list(range(10))  # order; the rate limit's 10
    journal.unconfigure()
    assert not [t for t in threading.enumerate() if t.name == "amrd-journal"]


def test_threaded_writer_is_bounded_and_says_what_it_dropped():
    gate = threading.Event()

    class Slow(logging.Handler):  # a journal that does not read: the writer waits on the first line
        def __init__(self):
            super().__init__()
            self.lines = []

        def emit(self, record):
            gate.wait(2.0)
            self.lines.append(record.getMessage())

    log = logging.getLogger(journal.LOGGER)
    h = Slow()
    log.addHandler(h)
    log.setLevel(logging.INFO)
    w = journal.LineWriter(log, max_pending=5)
    try:
        for i in range(12):  # the first is taken at once; 5 wait; the rest is dropped
            w.put((0.0, logging.WARNING, "guard", f"line {i}", "RUNNING", {}))
        assert w.dropped_total >= 6
        gate.set()
        assert w.drain(2.0)
        w.put((0.0, logging.WARNING, "guard", "after", "RUNNING", {}))
        assert w.drain(2.0)
        dropped = [m for m in h.lines if "lines dropped" in m]
        assert len(dropped) == 1 and f"journal: {w.dropped_total} lines dropped" in dropped[0]
        written = [m for m in h.lines if "lines dropped" not in m]
        assert written[0].endswith("line 0 [RUNNING]") and written[-1].endswith("after [RUNNING]")
        assert len(written) == 12 - w.dropped_total + 1  # every line kept, in order, then the one after
    finally:
        gate.set()
        w.close()
        log.removeHandler(h)


def test_unconfigure_writes_what_is_queued():
    s = io.StringIO()
    journal.configure("info", stream=s, journal=False, threaded=True)
    for i in range(5):
        journal.log_event("command", f"start {i}", "IDLE", {"ok": True})
    journal.unconfigure()
    assert len(s.getvalue().splitlines()) == 5


def test_daemon_places_the_journal_writer_among_its_helpers():
    """The writer takes the interpreter lock for every line: the daemon gives it the helpers' policy and CPUs
    (realtime.helper_cpus 'loop': the loop's CPU, where it runs only while the loop sleeps)."""
    import can

    from amrd.io.links import make_daemon
    from amrd.runtime.clock import MonotonicClock
    from amrd.runtime.ports import NullNet
    from amrd.testing.inprocess import run_daemon_ticks

    cpus = sorted(os.sched_getaffinity(0))
    journal.configure("info", stream=io.StringIO(), journal=False, threaded=True)
    (name, tid), = journal.helper_threads()
    assert name == "amrd-journal"
    b = make_build().with_changes(realtime={"cpu_affinity": [cpus[0]], "helper_cpus": "loop"})
    bus = can.Bus(interface="virtual", channel=b.can.channel)
    d = make_daemon(b, clock=MonotonicClock(), can_bus=bus, net_port=NullNet())
    assert run_daemon_ticks(d, bus, 10)
    assert os.sched_getaffinity(tid) == {cpus[0]}
    rep = [r for r in d.realtime_report if r["knob"] == "helper_cpus" and r.get("thread") == "amrd-journal"]
    assert len(rep) == 1 and rep[0]["applied"], rep
