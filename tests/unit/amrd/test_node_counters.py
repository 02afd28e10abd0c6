"""Per-node error counters of the CAN link (amrd.io.can.shared.NODE_COUNTER_NAMES): a short Feedback and a
Sync left unanswered, a heartbeat gap, a raised fault bit and an error code each count on the node they
belong to and on no other; `amrctl nodes` shows them as columns and in --json."""
import io
import json
import re
import time

import pytest

import firmware_protocol as fp
from amrd.ctl.nodes import COUNTERS, rows_text, run_nodes
from amrd.io.can.link import CanLink
from amrd.io.can.shared import NODE_COUNTER_NAMES
from amrd.testing.buses import ScriptedBus, command as cmd
from amrd.testing.lockstep import standin_build as make_build


def deliver(bus, nodes, now):
    """The frames the link sent, to every node (as the bus would)."""
    for m in bus.sent:
        for nd in nodes:
            nd.handle(m.arbitration_id, bytes(m.data), now)
    bus.sent.clear()


def cells(line):
    return re.split(r"\s{2,}", line.strip())


def answer(bus, nodes, wall, short=(), silent=(), hb_t=None, fd=False):
    """Every node's Feedback (+ WheelFeedback) stamped at `wall` and a Heartbeat; node ids in `short` send a
    Feedback cut to 3 bytes (a flaky connector) and nothing else, those in `silent` nothing at all."""
    for nd in nodes:
        nid = nd.node_id
        if nid in silent:
            continue
        for arb, data in nd.feedback_frames(0.01, 0.0, (0.0, 0.0), (0.0, 0.0), fp.PitchState.GROUNDED):
            if nid in short:
                bus.queue(arb, data[:3], wall, fd)
                break
            bus.queue(arb, data, wall, fd)
        if nid not in short:
            arb, data = nd.heartbeat_frame()
            bus.queue(arb, data, (hb_t or {}).get(nid, wall), fd)


def robot(fd: bool = False):
    """dual-n8's link on a scripted bus and its reference nodes: (build, bus, link, nodes)."""
    b = make_build("dual-n8", can={"fd": fd})
    bus = ScriptedBus()
    link = CanLink(b, bus=bus)
    link.open(0.0)
    nodes = [fp.NodeStateMachine(i + 1, sum(1 for j in b.wheel_axis if j == i), protocol=2 if fd else 1)
             for i in range(b.n)]
    return b, bus, link, nodes


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_short_frame_missed_sync_gap_and_reports_count_on_their_node(fd):
    b, bus, link, nodes = robot(fd)
    try:
        link.write(cmd(b), 0, 0.00)  # Sync 0: every node answers
        deliver(bus, nodes, 0.0)
        w = time.time()
        answer(bus, nodes, w, hb_t={n.node_id: w - 1.0 for n in nodes}, fd=fd)
        link.read(0.01)
        nodes[4].report_fault(fp.Fault.RANGE, 7)  # node 5 flags a warning with an error code
        link.write(cmd(b), 1, 0.01)  # Sync 1: node 3's Feedback arrives short, node 5 reports the fault
        deliver(bus, nodes, 0.01)
        w = time.time()
        hb = {n.node_id: w - 0.9 for n in nodes}
        hb[2] = w - 0.5  # node 2's Heartbeat 0.5 s after its last: a gap (the period is 0.1 s)
        answer(bus, nodes, w, short=(3,), hb_t=hb, fd=fd)
        r = link.read(0.02)
        assert r.counters["short_frames"] == 1 and r.counters["decode_errors"] == 1
        link.write(cmd(b), 2, 0.02)  # Sync 2 goes out: node 3 had not answered Sync 1
        rows = {x["node"]: x for x in link.node_table(0.03)}
    finally:
        link.close()
    assert set(NODE_COUNTER_NAMES) <= set(rows[1]) and tuple(NODE_COUNTER_NAMES) == COUNTERS

    def only(name, node, value):
        got = {k: v[name] for k, v in rows.items() if v[name]}
        assert got == {node: value}, (name, got)

    only("bad_frames", 3, 1)
    only("missed_syncs", 3, 1)
    only("heartbeat_gaps", 2, 1)
    only("fault_reports", 5, 1)
    only("error_reports", 5, 1)
    assert {k: v["feedback_frames"] for k, v in rows.items()} == {k: 1 if k == 3 else 2 for k in rows}


def test_a_silent_node_misses_every_sync_and_counters_survive_reset():
    b, bus, link, nodes = robot()
    try:
        for t in range(5):
            link.write(cmd(b), t, 0.01 * t)
            deliver(bus, nodes, 0.01 * t)
            answer(bus, nodes, time.time(), silent=(8,))
            link.read(0.01 * t + 0.005)
        link.reset(0.05)
        link.write(cmd(b), 5, 0.05)
        rows = link.node_table(0.06)
    finally:
        link.close()
    assert [x["missed_syncs"] for x in rows] == [0] * 7 + [5]  # Syncs 0..4 unanswered when the next went out
    assert [x["feedback_frames"] for x in rows] == [5] * 7 + [0]


ROW = {"node": 3, "segment": 3, "bus": "can0", "state": "OPERATIONAL", "protocol_version": 1,
       "heartbeat_age_s": 0.05, "feedback_age_s": 0.004, "error_code": 0, "faults": "",
       "feedback_frames": 1520, "missed_syncs": 4, "bad_frames": 2, "heartbeat_gaps": 1, "fault_reports": 0,
       "error_reports": 0}


class StatusLink:
    def __init__(self, rows):
        self.rows = rows

    def command(self, verb):
        assert verb == "status"
        return {"state": "IDLE", "nodes": self.rows}


def test_amrctl_nodes_shows_the_counters_as_columns_and_json():
    text = rows_text([ROW])
    head, line = cells(text[0]), cells(text[1])
    assert head == ["node", "seg", "bus", "state", "proto", "heartbeat", "feedback", "error", "fb_rx", "missed",
                    "bad", "hb_gaps", "fault_rpt", "err_rpt", "faults"]
    assert line[8:] == ["1520", "4", "2", "1", "0", "0", "-"]
    out = io.StringIO()
    assert run_nodes(StatusLink([ROW]), True, out) == 0
    got = json.loads(out.getvalue())
    assert got[0]["missed_syncs"] == 4 and got[0]["bad_frames"] == 2


def test_amrctl_nodes_of_an_older_daemon_without_counters_shows_dashes():
    old = {k: v for k, v in ROW.items() if k not in COUNTERS}
    line = cells(rows_text([old])[1])
    assert line[8:] == ["-"] * 7


def test_node_ages_are_never_negative():
    """A status query whose `now` was taken before the tick that read the frames (the loop ran in between):
    the ages say 0, not -50 ms."""
    b, bus, link, nodes = robot()
    try:
        link.write(cmd(b), 0, 1.0)
        deliver(bus, nodes, 1.0)
        answer(bus, nodes, time.time())
        link.read(1.05)
        rows = link.node_table(1.0)
    finally:
        link.close()
    assert all(r["feedback_age_s"] == 0.0 and r["heartbeat_age_s"] == 0.0 for r in rows), rows[0]
