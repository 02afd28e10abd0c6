"""The commissioning master places each Feedback on the Sync it answers by the counter it carries, not by when
it arrived: a node (or a HIL rig) that answers several periods late must not lengthen a measured time."""
import itertools

import can
import pytest

import firmware_protocol as fp
from amrd.commission.master import Master, NodeView

_chan = itertools.count()


def _feedback(fd: bool, node: int, counter: int, pitch=fp.PitchState.LIFTED):
    if fd:
        return fp.protocol(2).encode(fp.FeedbackFD(node, 0.0, 0.0, pitch, fp.Fault(0), counter))
    return fp.protocol(1).encode(fp.Feedback(node, 0.0, 0.0, pitch, fp.Fault(0), counter))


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


class LateNode:
    """Node 3 on the far end of the bus, answering each Sync `lag` Syncs late (a starved rig on a loaded host):
    it applies the Command before a Sync at that Sync and answers with a Feedback carrying its counter."""

    def __init__(self, bus, lag: int):
        self.bus, self.lag = bus, lag
        self.pending: list = []  # (Command or None, Sync) in the order sent
        self.cmd = None
        self.enabled = True  # as left by the last test of the procedure

    def __call__(self, dt: float) -> None:  # the master's wait(dt): the node's work of one period
        for _ in range(1000):
            m = self.bus.recv(timeout=0.0)
            if m is None:
                break
            msg = fp.from_can_message(m)
            if isinstance(msg, fp.Command) and msg.node == 3:
                self.cmd = msg
            elif isinstance(msg, fp.Sync):
                self.pending.append(self.cmd)
        while len(self.pending) > self.lag:
            cmd = self.pending.pop(0)
            if cmd is not None:
                self.enabled = cmd.enable
                arb, data = _feedback(False, 3, cmd.counter, fp.PitchState.GROUNDED)
                self.bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))


def test_the_safe_end_waits_until_every_node_has_answered_a_disabled_sync():
    """The procedure's last step leaves every node disabled: it ends only once each node's Feedback answers a
    Sync of the disabled Commands, not on a GROUNDED that an earlier Feedback reported."""
    from amrd.build.config import load_build
    from amrd.commission.procedure import Procedure

    ch = f"commission-master-sync-{next(_chan)}"
    bus_m = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    bus_n = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        node = LateNode(bus_n, lag=4)
        m = Master(bus_m, 100.0, node)
        m.tick_no = 50  # the procedure's earlier ticks: node 3's last Feedback answered Sync 49, GROUNDED
        m.nodes[3] = NodeView(3, pitch="GROUNDED", fb_sync=49)
        Procedure(load_build("paper-n8"), m)._safe_end()
        assert not node.enabled  # the node has applied a disabled Command
        assert m.tick_no > 50 + 4  # it took the node's lag to know it
    finally:
        bus_m.shutdown()
        bus_n.shutdown()
