"""The feedback age the daemon's CAN link measures itself (amrd.io.can.rx `feedback_age`): per read that took a
frame, how old the last frame it took was when the read began; one sample per read, none for an empty read,
never negative. The daemon reports it in its stats, its status and its telemetry's timing (`feedback_age_us`)."""
import time

import can

import firmware_protocol as fp
from amrd.build.config import load_build
from amrd.io.can.link import CanLink
from amrd.io.links import make_daemon
from amrd.runtime import telemetry as tm
from amrd.runtime.clock import SteppedClock, TiedWallClock
from amrd.runtime.ports import NullNet
from amrd.testing.buses import ScriptedBus
from amrd.testing.lockstep import standin_build


def heartbeat(proto, nid: int) -> can.Message:
    return proto.to_can_message(fp.Heartbeat(nid, fp.NodeState.OPERATIONAL, 0, proto.PROTOCOL_VERSION))


def test_one_sample_per_read_the_age_of_its_newest_frame():
    b = load_build("paper-n8")
    bus = ScriptedBus()
    link = CanLink(b, bus=bus)
    link.open(0.0)
    try:
        m = heartbeat(link.proto, b.node_ids[0])
        t = time.time()
        for age in (0.9, 0.6, 0.3):  # oldest first, as a queue holds them
            bus.queue(m.arbitration_id, bytes(m.data), t - age)
        link.read(0.0)
        ages = link.feedback_age.values()
        assert len(ages) == 1, ages  # one per read, not one per frame
        assert 0.3 <= ages[0] < 0.6, ages  # the newest frame's, not the oldest's
        assert link.rx.node_state[0] == "OPERATIONAL"  # the frames took their usual path
        link.read(0.01)
        assert len(link.feedback_age) == 1  # an empty read adds nothing
        bus.queue(m.arbitration_id, bytes(m.data), time.time() + 5.0)  # stamped after the read: counts at the read
        link.read(0.02)
        assert len(link.feedback_age) == 2 and link.feedback_age.values()[1] == 0.0
    finally:
        link.close()


def test_the_daemon_reports_its_links_feedback_age_in_stats_status_and_telemetry():
    build = standin_build()
    bus = can.Bus(interface="virtual", channel=f"{build.can.channel}-fbage")
    peer = can.Bus(interface="virtual", channel=f"{build.can.channel}-fbage")
    clock = SteppedClock(100.0)
    d = make_daemon(build, clock=clock, can_bus=bus, net_port=NullNet(), wall_clock=TiedWallClock(clock))
    try:
        d.open()
        assert d.feedback_age is d.bus.feedback_age  # the link's own ring, filled as the loop reads
        peer.send(heartbeat(d.bus.proto, build.node_ids[0]))  # stamped now by the virtual bus
        d.tick()
        st = d.stats["feedback_age_us"]
        assert st["n"] == 1 and 0.0 <= st["p50"] <= st["max"] < 5e6, st
        assert tm.status_doc(d, clock.now())["timing"]["feedback_age_us"] == st
        rings = tm.ring_stats(tm.snapshot(d, clock.now()))
        assert rings["feedback_age_us"] == {k: st[k] for k in ("p50", "p99", "max")}
    finally:
        d.close()
        bus.shutdown()
        peer.shutdown()


def test_a_bus_port_without_the_figure_reports_no_samples():
    """A BusPort of the methods only (amrd.runtime.ports): the daemon's figure is there, empty."""
    from amrd.runtime.daemon import Daemon

    class Port:
        def open(self, now):
            pass

    build = standin_build()
    clock = SteppedClock(0.0)
    d = Daemon(build, clock=clock, bus_port=Port(), net_port=NullNet(), wall_clock=TiedWallClock(clock))  # not opened
    assert d.stats["feedback_age_us"] == {"p50": 0.0, "p99": 0.0, "max": 0.0, "n": 0}
