"""The journal's native protocol: entries with structured fields (AMRD_KIND, AMRD_NODE, ...) as datagrams to a
unix socket (bound here in a temp dir in journald's place), the binary form for multi-line values, the
fallback to stderr lines, and the timer's report of the lines the rate limit dropped."""
from __future__ import annotations

import io
import logging
import socket
import struct
import time

import pytest

from amrd.runtime import journal


def decode(data: bytes) -> dict[str, str]:
    """The native protocol parsed back (as journald reads it)."""
    out, i = {}, 0
    while i < len(data):
        nl = data.index(b"\n", i)
        line = data[i:nl]
        if b"=" in line:
            k, v = line.split(b"=", 1)
            out[k.decode()] = v.decode()
            i = nl + 1
        else:
            (n,) = struct.unpack("<Q", data[nl + 1:nl + 9])
            out[line.decode()] = data[nl + 9:nl + 9 + n].decode()
            assert data[nl + 9 + n:nl + 10 + n] == b"\n"
            i = nl + 10 + n
    return out


@pytest.fixture
def journald(tmp_path):
    path = str(tmp_path / "journal.socket")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(2.0)
    yield path, s
    s.close()
    journal.unconfigure()


def entries(sock, n: int) -> list[dict]:
    return [decode(sock.recv(65536)) for _ in range(n)]


def test_encode_fields_text_and_binary():
    b = journal.encode_fields({"MESSAGE": "two\nlines", "PRIORITY": "4", "AMRD_NODE": "3"})
    assert b"PRIORITY=4\n" in b and b"AMRD_NODE=3\n" in b
    assert b"MESSAGE\n" + struct.pack("<Q", 9) + b"two\nlines\n" in b
    assert decode(b) == {"MESSAGE": "two\nlines", "PRIORITY": "4", "AMRD_NODE": "3"}


def test_field_names():
    assert journal.field_name("joint") == "JOINT"
    assert journal.field_name("_x-y.z") == "X_Y_Z"
    assert journal.field_name("3d") == "X3D"


def test_events_reach_the_socket_with_fields(journald):
    path, sock = journald
    journal.configure("debug", stream=io.StringIO(), journal=True, socket_path=path)
    journal.log_event("guard", "joint angle 1.571 rad beyond the limit 1.57 rad", "RUNNING",
                      {"guard": "joint_limit", "joint": 4, "node": 4, "value": 1.571, "lifted": True,
                       "nested": {"x": 1}})
    journal.log_event("state", "RUNNING -> FAULT: x", "FAULT", {"to": "FAULT"})
    g, st = entries(sock, 2)
    assert g["AMRD_KIND"] == "guard" and g["AMRD_GUARD"] == "joint_limit" and g["AMRD_NODE"] == "4"
    assert g["AMRD_JOINT"] == "4" and g["AMRD_VALUE"] == "1.571" and g["AMRD_LIFTED"] == "1"
    assert g["AMRD_STATE"] == "RUNNING" and "AMRD_NESTED" not in g
    assert g["PRIORITY"] == "4" and g["SYSLOG_IDENTIFIER"] == "amrd"
    assert g["MESSAGE"].startswith("guard: joint angle 1.571 rad")
    assert st["PRIORITY"] == "3" and st["AMRD_KIND"] == "state" and st["AMRD_TO"] == "FAULT"


def test_socket_gone_falls_back_to_priority_lines(journald, tmp_path):
    path, sock = journald
    err = io.StringIO()
    log = journal.configure("info", stream=err, journal=True, socket_path=path)
    sock.close()
    (tmp_path / "journal.socket").unlink()  # journald went away after we started
    journal.log_event("fault", "bus off", "FAULT", {})
    assert err.getvalue() == "<3>fault: bus off [FAULT]\n"
    assert [h.failed for h in log.handlers if getattr(h, "_amrd", False)] == [1]


def test_no_socket_at_start_writes_priority_lines(tmp_path):
    err = io.StringIO()
    journal.configure("info", stream=err, journal=True, socket_path=str(tmp_path / "none"))
    journal.log_event("guard", "pose_stale", "RUNNING", {"guard": "pose_stale"})
    assert err.getvalue() == "<4>guard: pose_stale [RUNNING]\n"
    journal.unconfigure()


def test_not_under_journal_plain_lines_with_time_and_level(tmp_path):
    err = io.StringIO()
    journal.configure("info", stream=err, journal=False, socket_path=str(tmp_path / "none"))
    journal.log_event("guard", "pose_stale", "RUNNING", {"guard": "pose_stale"})
    line = err.getvalue()
    assert line.endswith("Z WARNING guard: pose_stale [RUNNING]\n") and line[:4].isdigit()
    journal.unconfigure()


def test_flush_counts_then_resets():
    t = [0.0]
    rl = journal.RateLimit(burst=2, interval_s=10.0, clock=lambda: t[0])
    rec = logging.LogRecord("amrd", logging.WARNING, __file__, 1, "x", None, None)
    rec.kind = "guard:pose"
    assert [rl.filter(rec) for _ in range(5)] == [True, True, False, False, False]
    t[0] = 3.0
    assert rl.flush() == [("guard:pose", 3, 3.0)]
    assert rl.flush() == []


def test_suppressed_lines_reported_on_a_timer(journald):
    path, sock = journald
    limit = journal.RateLimit(burst=3, interval_s=0.5)
    journal.configure("info", stream=io.StringIO(), journal=True, socket_path=path, rate_limit=limit)
    for i in range(20):
        journal.log_event("bad_input", f"malformed pose #{i}", "RUNNING", {})
    got = entries(sock, 3)
    assert [e["MESSAGE"] for e in got] == [f"bad_input: malformed pose #{i} [RUNNING]" for i in range(3)]
    t0 = time.monotonic()
    report = entries(sock, 1)[0]  # nothing else is logged: the timer reports on its own
    assert time.monotonic() - t0 < 2.0
    assert report["AMRD_KIND"] == "journal_suppressed" and report["AMRD_SUPPRESSED"] == "17"
    assert report["AMRD_SUPPRESSED_KIND"] == "bad_input" and "17 'bad_input' lines suppressed" in report["MESSAGE"]
    assert report["PRIORITY"] == "4"
