"""Log lines for the journal: levels by event kind, the syslog priority prefix under systemd
($JOURNAL_STREAM), rate limiting, and the daemon's own events (an e-stop, a guard stop) as lines."""
import io
import logging
import os
import sys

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
