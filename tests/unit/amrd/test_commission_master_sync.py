"""The commissioning master places each Feedback on the Sync it answers by the counter it carries, not by when
it arrived: a node (or a HIL rig) that answers several periods late must not lengthen a measured time."""
import itertools

import can
import pytest

import firmware_protocol as fp
from amrd.commission.master import Master, NodeView

_chan = itertools.count()


def _feedback(fd: bool, node: int, counter: int):
    if fd:
        return fp.protocol(2).encode(fp.FeedbackFD(node, 0.0, 0.0, fp.PitchState.LIFTED, fp.Fault(0), counter))
    return fp.protocol(1).encode(fp.Feedback(node, 0.0, 0.0, fp.PitchState.LIFTED, fp.Fault(0), counter))


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_a_late_feedback_is_placed_on_the_sync_its_counter_names(fd):
    ch = f"commission-master-sync-{next(_chan)}"
    bus_m = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    bus_n = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        m = Master(bus_m, 100.0, lambda dt: None, fd=fd)
        m.nodes[3] = NodeView(3)
        for _ in range(6):  # Syncs 0..5; protocol 1: node 3's Commands carry counters 1..6
            m.tick()
        assert m.tick_no == 6
        counter = 3 if not fd else 2  # the Command before Sync 2 (protocol 1) / Sync 2's tick (protocol 2)
        arb, data = _feedback(fd, 3, counter)
        bus_n.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=fd))  # after Sync 5
        m.drain()
        assert m.nodes[3].fb_sync == 2  # by its receive stamp it would answer Sync 5
        assert m.nodes[3].pitch == "LIFTED"
        # a counter this master never sent (protocol 1) or one more than 255 Syncs old: the stamp's Sync
        if not fd:
            arb, data = _feedback(fd, 3, 200)
            bus_n.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
            m.drain()
            assert m.nodes[3].fb_sync == 5
    finally:
        bus_m.shutdown()
        bus_n.shutdown()
