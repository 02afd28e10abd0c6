"""The bus visible in IDLE: a throttled journal warning naming the silent or faulted nodes (the pure
decision of amrd.runtime.bus_watch, and the daemon on a bus nobody answers)."""
import io

import can
import pytest

from amrd.io.links import make_daemon
from amrd.runtime import bus_watch as bw, journal
from amrd.runtime.clock import SteppedClock, TiedWallClock
from amrd.runtime.ports import NullNet
from amrd.testing.lockstep import standin_build as make_build

ALL_SILENT = tuple(f"node{k}_{w}" for k in range(1, 9) for w in ("heartbeat", "feedback"))


pytestmark = pytest.mark.usefixtures("journal_logger_restored")  # tests/conftest.py


def test_describe_groups_nodes_with_the_same_faults():
    assert bw.describe(ALL_SILENT) == "nodes 1-8: heartbeat, feedback"
    assert bw.describe(("node3_fault", "node5_heartbeat", "node6_heartbeat", "can_bus_off")) == \
        "node 3: fault; nodes 5-6: heartbeat; can_bus_off"


def test_idle_warning_is_throttled_repeated_and_cleared():
    w, ev = bw.idle_warning(bw.BusWatch(), "IDLE", ALL_SILENT, 0.0)
    assert ev is not None and "nodes 1-8: heartbeat, feedback" in ev[0] and ev[1]["nodes"] == list(range(1, 9))
    w, ev = bw.idle_warning(w, "IDLE", ALL_SILENT, 5.0)
    assert ev is None  # the same set within REPEAT_S
    w, ev = bw.idle_warning(w, "IDLE", ALL_SILENT[:2], 5.5)
    assert ev is not None and ev[1]["nodes"] == [1]  # a changed set, told at once
    w, ev = bw.idle_warning(w, "IDLE", ALL_SILENT[:2], 6.0)
    assert ev is None
    w, ev = bw.idle_warning(w, "IDLE", ALL_SILENT[:2], 5.5 + bw.REPEAT_S)
    assert ev is not None  # repeated while it lasts
    w, ev = bw.idle_warning(w, "IDLE", (), 20.0)
    assert ev is not None and "answers again" in ev[0]
    w, ev = bw.idle_warning(w, "IDLE", (), 21.0)
    assert ev is None
    _, ev = bw.idle_warning(bw.BusWatch(), "FAULT", ALL_SILENT, 0.0)
    assert ev is None  # FAULT names its own reason


def test_daemon_warns_in_the_journal_while_every_node_is_silent():
    buf = io.StringIO()
    journal.configure("info", stream=buf, journal=False)
    build = make_build()
    bus = can.Bus(interface="virtual", channel=build.can.channel)  # nobody answers on this channel
    clock = SteppedClock(100.0)
    d = make_daemon(build, clock=clock, can_bus=bus, net_port=NullNet(), wall_clock=TiedWallClock(clock))
    try:
        d.open()
        for _ in range(int(25.0 * build.rate_hz)):  # 25 s of virtual time
            d.tick()
            clock.advance(1.0 / build.rate_hz)
        assert d.state == "IDLE"
    finally:
        d.close()
        bus.shutdown()
    lines = [x for x in buf.getvalue().splitlines() if "can_nodes" in x or "start would be refused" in x]
    assert lines and all(" WARNING " in x for x in lines), buf.getvalue()[-2000:]
    # every node silent at once is one bus fault (can_bus_silent), named as such, not eight node faults
    assert "no node answers on the bus (can_bus_silent)" in lines[-1], lines[-1]
    assert 2 <= len(lines) <= 5  # repeated every REPEAT_S, not every tick
    evs = [e for e in d.events if e["kind"] == "can_nodes"]
    assert evs and "can_bus_silent" in evs[-1]["detail"]["faults"] and "t_wall" in evs[-1]


def test_nodes_rows_from_the_can_link_and_amrctl_table():
    from amrd.ctl.nodes import healthy, rows_text
    from amrd.testing.lockstep import LockStep

    h = LockStep(make_build())
    try:
        h.step(20)
        rows = h.d.status()["nodes"]
        assert [r["node"] for r in rows] == list(range(1, 9)) and [r["segment"] for r in rows] == list(range(1, 9))
        r = rows[2]
        assert r["state"] == "PRE_OPERATIONAL" and r["protocol_version"] == 1 and r["bus"] == h.build.can.channel
        assert 0 <= r["feedback_age_s"] < 0.05 and r["heartbeat_age_s"] is not None and r["error_code"] == 0
        assert all(healthy(x) for x in rows)
        text = rows_text(rows)
        assert text[0].split() == ["node", "seg", "bus", "state", "proto", "heartbeat", "feedback", "error", "fb_rx",
                                   "missed", "bad", "hb_gaps", "fault_rpt", "err_rpt", "faults"]
        assert r["feedback_frames"] > 0 and r["bad_frames"] == 0 and r["heartbeat_gaps"] == 0
        assert len(text) == 9 and "PRE_OPERATIONAL" in text[3]
    finally:
        h.close()


def test_nodes_of_a_silent_bus_say_never():
    from amrd.ctl.nodes import healthy, rows_text

    build = make_build()
    bus = can.Bus(interface="virtual", channel=build.can.channel)
    clock = SteppedClock(100.0)
    d = make_daemon(build, clock=clock, can_bus=bus, net_port=NullNet(), wall_clock=TiedWallClock(clock))
    try:
        d.open()
        for _ in range(50):
            d.tick()
            clock.advance(0.01)
        rows = d.status()["nodes"]
    finally:
        d.close()
        bus.shutdown()
    assert all(r["heartbeat_age_s"] is None and r["feedback_age_s"] is None and r["state"] == "unknown" for r in rows), rows[0]
    assert not any(healthy(r) for r in rows)
    assert rows_text(rows)[1].split()[3:7] == ["unknown", "-", "never", "never"]
