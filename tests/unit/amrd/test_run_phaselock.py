"""`amrd run` honours realtime.phase_lock: the daemon it builds (make_daemon, the monotonic clock) carries the
build's phase lock in its loop, fed by the receipt time of the newest pose."""
from __future__ import annotations

import can

from amrd.io.links import make_daemon
from amrd.runtime.phaselock import PhaseLock
from amrd.runtime.ports import NullNet, Sample
from amrd.testing.lockstep import standin_build


def _loop_lock(**rt):
    b = standin_build(realtime=rt)
    bus = can.Bus(interface="virtual", channel=b.can.channel)
    try:
        class Net(NullNet):
            def latest_pose(self):
                return Sample(1, {"seq": 1, "stamp": 0.0, "w": [0.0, 0.0, 0.0]}, received=123.25)

        net = Net()
        d = make_daemon(b, can_bus=bus, net_port=net)  # as amrd.cli.run does: the default (monotonic) clock
        pl = d.loop.phase_lock
        if pl is not None:
            assert pl.source() == 123.25  # the newest pose's receipt, as NetPort samples carry it
        return pl
    finally:
        bus.shutdown()


def test_amrd_run_daemon_has_the_phase_lock_when_the_build_asks():
    pl = _loop_lock(phase_lock=True, phase_lock_margin_s=0.001)
    assert isinstance(pl, PhaseLock) and pl.margin == 0.001


def test_amrd_run_daemon_has_the_phase_lock_by_default():
    assert isinstance(_loop_lock(), PhaseLock)


def test_amrd_run_daemon_without_the_phase_lock_when_the_build_turns_it_off():
    assert _loop_lock(phase_lock=False) is None
