"""The phase lock of the control tick to the pose stream (amrd/runtime/phaselock.py, FixedRateLoop.phase)."""
import math

import pytest

from amrd.build.config import load_build
from amrd.runtime.clock import SteppedClock
from amrd.runtime.loop import FixedRateLoop
from amrd.runtime.phaselock import PhaseLock, attach, from_section, step, wrap

P = 0.01


def test_wrap_maps_into_half_open_half_periods():
    for x in (-0.023, -0.005, 0.0, 0.0049, 0.005, 0.0151, 0.5):
        y = wrap(x, P)
        assert -P / 2 <= y < P / 2
        assert math.isclose(math.remainder(x - y, P), 0.0, abs_tol=1e-12)


def test_each_step_is_bounded_and_goes_the_short_way_round():
    for phi in (0.0, 0.003, 0.0099, -0.02):
        for target in (0.0, 0.0001, 0.004, 0.0061, 0.0098):
            nxt = step(phi, target, P, 1.0, 0.0002)
            assert abs(nxt - phi) <= 0.0002 + 1e-15
            e = wrap(target - phi, P)
            assert (nxt - phi) * e >= 0  # toward the target along the shorter arc
    assert step(0.0, 0.0095, P, 1.0, 0.0002) == pytest.approx(-0.0002)  # 0.5 ms back, not 9.5 ms on


class PoseStream:
    """Poses received at `phase` + j*P on the loop's clock (the newest one up to now)."""

    def __init__(self, clock, phase):
        self.clock, self.phase = clock, phase

    def __call__(self):
        j = math.floor((self.clock.now() - self.phase) / P)
        return self.phase + j * P if j >= 0 else None


def test_loop_settles_just_after_the_pose_arrivals_with_bounded_intervals():
    clock = SteppedClock(0.0)
    starts = []
    loop = FixedRateLoop(clock, P, lambda: starts.append(clock.now()))
    loop.phase_lock = PhaseLock(PoseStream(clock, 0.0063), margin_s=0.0005, gain=0.5, max_step_s=0.0002)
    assert loop.run(max_ticks=300) == "max_ticks"
    iv = [b - a for a, b in zip(starts, starts[1:])]
    assert all(P - 0.0002 - 1e-12 <= d <= P + 0.0002 + 1e-12 for d in iv)  # never bunched, never skipped
    assert loop.skipped == 0 and loop.overruns == 0
    for t in starts[-50:]:  # locked: each tick 0.5 ms after the pose of its period
        assert wrap(t - (0.0063 + 0.0005), P) == pytest.approx(0.0, abs=2e-5)
    assert loop.stats()["phase_lock"]["updates"] > 250


def test_pinned_phase_holds_the_tick_there_whatever_the_poses():
    clock = SteppedClock(0.0)
    starts = []
    loop = FixedRateLoop(clock, P, lambda: starts.append(clock.now()))
    pl = PhaseLock(PoseStream(clock, 0.002), max_step_s=0.0002)
    pl.pin(0.007)
    loop.phase_lock = pl
    loop.run(max_ticks=100)
    assert wrap(starts[-1] - 0.007, P) == pytest.approx(0.0, abs=1e-9)


def test_a_failing_pose_source_is_counted_and_the_loop_goes_on():
    clock = SteppedClock(0.0)
    n = [0]

    def bad():
        raise RuntimeError("no pose link")

    loop = FixedRateLoop(clock, P, lambda: n.__setitem__(0, n[0] + 1))
    loop.phase_lock = PhaseLock(bad)
    assert loop.run(max_ticks=20) == "max_ticks"
    assert n[0] == 20 and loop.observer_errors == 20 and loop.phase == 0.0


def test_without_a_lock_the_deadlines_are_the_plain_grid():
    clock = SteppedClock(0.0)
    starts = []
    loop = FixedRateLoop(clock, P, lambda: starts.append(clock.now()))
    loop.run(max_ticks=5)
    assert starts == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.04])
    assert "phase_lock" not in loop.stats()


def test_build_option_is_on_by_default_and_validated():
    b = load_build("paper-n8")
    rt = b.section("realtime")
    assert rt["phase_lock"] is True
    assert isinstance(from_section(rt, lambda: None), PhaseLock)
    off = b.with_changes(realtime={"phase_lock": False}).section("realtime")
    assert from_section(off, lambda: None) is None
    on = b.with_changes(realtime={"phase_lock": True, "phase_lock_margin_s": 0.001}).section("realtime")
    pl = from_section(on, lambda: None)
    assert pl.margin == 0.001 and pl.max_step == rt["phase_lock_max_step_s"]
    from amrd.build.schema import ConfigError

    with pytest.raises(ConfigError, match="phase_lock_max_step_s"):
        b.with_changes(realtime={"phase_lock_max_step_s": 0.0})


def test_attach_is_a_no_op_on_a_virtual_clock():
    class D:
        clock = SteppedClock(0.0)
        loop = FixedRateLoop(clock, P, lambda: None)
        net = None

    b = load_build("paper-n8").with_changes(realtime={"phase_lock": True})
    assert attach(D(), b) is None and D.loop.phase_lock is None
