"""The rooms CanLink is composed of, each on its own: send accounting, foreign master / own echo,
the trace writer, the compiled tables."""
import can
import pytest

import firmware_protocol as fp
from amrd.io.can.guard import ForeignWatch, TxAccount, fault_names
from amrd.io.can.tables import FastTables
from amrd.io.can.trace import CanTrace
from amrd.io.can.link import CanLink
from amrd.testing.lockstep import standin_build as make_build


def counters():
    return {"tx_frames": 0, "tx_errors": 0, "own_echo_frames": 0, "foreign_master_frames": 0}


def test_tx_rate_is_not_judged_before_a_whole_window_then_trips_on_the_window_only():
    c = counters()
    a = TxAccount(c, limit=3, rate_limit=0.5, window_s=1.0)
    a.opened(0.0)
    c["tx_errors"] = 9  # a burst at start: 9 of 10 failed
    c["tx_frames"] = 1
    a.mark(0.5)
    assert not a.rate_bad(0.5)  # open less than a window
    assert a.rate_bad(1.0)
    # a clean window after the burst: the old snapshots leave the window
    c["tx_frames"] += 100
    a.mark(2.1)
    a.mark(3.2)
    assert a.window() == (0, 0)
    assert not a.rate_bad(3.2)


def test_tx_stuck_after_limit_consecutive_failures():
    a = TxAccount(counters(), limit=3, rate_limit=0.5, window_s=1.0)
    a.consecutive = 2
    assert not a.stuck()
    a.consecutive = 3
    assert a.stuck()


def _collect():
    ev = []
    return ev, (lambda now, kind, msg, detail=None, force=False: ev.append((kind, force))), (lambda now, kind: True)


def test_own_echo_matches_once_then_the_same_frame_is_another_masters():
    w = ForeignWatch(hold_s=2.0, n=2)
    w.echo = True
    w.sent.append((fp.SYNC_ID, b"\x01\x00"))
    m = can.Message(arbitration_id=fp.SYNC_ID, data=b"\x01\x00", is_extended_id=False)
    c = counters()
    ev, event, due = _collect()
    assert w.host_frame(m, fp.Sync(1), 5.0, c, event, due)
    assert c["own_echo_frames"] == 1 and not w.master_active(5.0)
    assert not w.host_frame(m, fp.Sync(1), 5.0, c, event, due)
    assert c["foreign_master_frames"] == 1 and ev == [("can_foreign_master", True)]
    assert w.master_active(7.0) and not w.master_active(7.1)
    assert not w.estop_active(5.0)


def test_foreign_estop_assertion_is_its_own_fault_and_a_release_is_a_master():
    w = ForeignWatch(hold_s=1.0, n=2)
    m = can.Message(arbitration_id=fp.ESTOP_ID, data=b"\x01", is_extended_id=False)
    ev, event, due = _collect()
    w.host_frame(m, fp.EStop(True), 3.0, counters(), event, due)
    assert w.estop_active(3.5) and not w.master_active(3.5)
    w.host_frame(m, fp.EStop(False), 3.0, counters(), event, due)
    assert w.master_active(3.5)
    assert [k for k, _ in ev] == ["can_foreign_estop", "can_foreign_master"]


def test_fault_names_lists_every_set_bit_in_enum_order():
    a, b = [m for m in fp.Fault if m.value][:2]
    assert fault_names(a) == a.name.lower()
    assert fault_names(b | a) == f"{a.name.lower()}|{b.name.lower()}"


class _Raising:
    def on_message_received(self, m):
        raise OSError("disk full")

    def stop(self):
        raise OSError("disk full")


def test_trace_writer_that_fails_never_raises_and_names_direction_and_channel():
    t = CanTrace(None, "can1")
    t.open()
    assert t.logger is None  # no trace asked for
    t.logger = _Raising()
    m = can.Message(arbitration_id=0x10, data=b"\x00")
    t.sent(m)
    assert m.is_rx is False and m.channel == "can1" and m.timestamp > 0
    r = can.Message(arbitration_id=0x11, data=b"\x00", channel=None)
    t.received(r)
    assert r.channel == "can1"
    t.close()
    assert t.logger is None


@pytest.mark.parametrize("fd", [False, True])
def test_fast_tables_cover_this_builds_node_frames_and_only_other_ids_are_foreign(fd):
    b = make_build("dual-n8", can={"fd": fd, "data_bitrate": 8_000_000} if fd else {})
    link = CanLink(b, bus=None)
    t = FastTables(link.proto, link.fd, link.node_ids, link.wheel_slots, b.n)
    assert not set(t.rx) & set(t.other_nodes)
    nodes_rx = {t.rx[fid][1] for fid in t.rx}
    assert nodes_rx == set(range(b.n))
    assert t.rx == link.rx._rx and t.other_nodes == link.rx._other_nodes
    assert link.fd == fd
    if fd:
        assert t.tx_cmd is None and len(t.slot) == b.n and all(s is not None for s in t.slot)
    else:
        assert len(t.tx_cmd) == b.n and all(e is not None for e in t.tx_cmd)
