"""Clocks that disagree: the pose source's clock offset estimated from the stamps (amrd.runtime.poseclock),
freshness judged by it; the daemon's wall clock stepping mid-run changes nothing. Lock-step daemon with
injected clocks (tests/standin.py): the mocap stamps on `wall` + stamp_offset, the daemon reads its own
wall clock. The same in the lock-step HIL: tests/hil/test_hil_mocap_clock.py."""
from __future__ import annotations

import math

import pytest

from amrd.runtime.poseclock import PoseClock
from amrd.testing.lockstep import LockStep, standin_build as make_build

RUN_S = 3.0


class SteppingWall:
    """The daemon's wall clock: the mocap's, plus `step` seconds (an NTP step, `date -s`)."""

    def __init__(self, wall):
        self.wall, self.step = wall, 0.0
        self.virtual = True

    def now(self):
        return self.wall.now() + self.step


@pytest.fixture
def ls():
    h = LockStep(make_build(), daemon_wall=SteppingWall)
    yield h
    h.close()


def start(h):
    h.step(10)
    assert h.cmd("trajectory", {"type": "line", "speed": 0.02})["ok"]
    r = h.apply("start")
    assert r["ok"], r
    h.step(5)
    assert h.d.state == "RUNNING"


def steps(h, seconds):
    return int(math.ceil(seconds / h.d.period))


# ------------------------------------------------------------------------------------------------ pure
def test_offset_is_the_windows_fastest_delivery_and_spread_its_jitter():
    pc = PoseClock(window_s=1.0, skew_s=0.05, max_offset_s=5.0)
    wall0 = 1_700_000_000.0
    delays = [0.004, 0.030, 0.002, 0.050, 0.010]
    for k, dl in enumerate(delays):  # source 2 s ahead: stamp = true capture + 2
        now = 10.0 + 0.01 * k
        assert pc.offer(wall0 + now - dl + 2.0, now, wall0 + 10.0, running=True)
    assert pc.offset == pytest.approx(-2.0 + 0.002, abs=1e-6)
    assert pc.spread == pytest.approx(0.048, abs=1e-6)
    assert pc.applied == pytest.approx(-2.0 + 0.002 + 0.025, abs=1e-6)  # the excess beyond half the skew
    for k in range(200):  # the jittery samples leave the window; the newest one stays
        pc.offer(wall0 + 12.0 + 0.01 * k - 0.020 + 2.0, 12.0 + 0.01 * k, 0.0, running=True)  # wall read once
    assert pc.offset == pytest.approx(-2.0 + 0.020, abs=1e-6) and pc.spread == pytest.approx(0.0, abs=1e-6)


def test_synchronised_clocks_are_not_corrected_and_a_far_clock_is_refused():
    pc = PoseClock(window_s=5.0, skew_s=0.05, max_offset_s=5.0)
    pc.offer(1000.0 - 0.01, 0.0, 1000.0, running=False)
    assert pc.applied == 0.0 and pc.refusal() is None
    far = PoseClock(window_s=5.0, skew_s=0.05, max_offset_s=5.0)
    far.offer(1000.0 - 30.0, 0.0, 1000.0, running=False)
    v = far.refusal()
    assert v is not None and v.kind == "stale_stamp" and "30.000 s behind" in v.reason and "clock" in v.reason
    ahead = PoseClock(window_s=5.0, skew_s=0.05, max_offset_s=5.0)
    ahead.offer(1000.0 + 6.0, 0.0, 1000.0, running=False)
    assert ahead.refusal().kind == "future_stamp"


def test_inconsistent_samples_are_not_learnt_until_a_still_window_has_none_consistent():
    """A burst of future stamps or a replay cannot drag the estimate; a stepped source clock is
    followed once the robot stands still for a whole window without a consistent sample."""
    pc = PoseClock(window_s=5.0, skew_s=0.05, max_offset_s=5.0, timeout_s=0.2)
    w0 = 1000.0
    for k in range(100):
        assert pc.offer(w0 + 0.01 * k - 0.005, 0.01 * k, w0, running=False)
    th = pc.offset
    assert not pc.offer(w0 + 1.0 + 1.05, 1.0, w0, running=False)  # 1.05 s in the future: not learnt
    assert not pc.offer(w0 + 1.01 - 1.0, 1.01, w0, running=True)  # 1 s old replay: not learnt
    assert pc.offset == th
    t = 1.02
    while t < 6.2:  # the source clock stepped 1 s ahead; the robot is RUNNING: never taken
        assert not pc.offer(w0 + t + 1.0, t, w0, running=True)
        t += 0.01
    assert pc.offset == th and pc.reacquired == 0
    assert pc.offer(w0 + t + 1.0, t, w0, running=False)  # still, a whole window with nothing consistent
    assert pc.reacquired == 1 and pc.offset == pytest.approx(-1.0, abs=1e-6)


def test_a_first_sample_that_waited_is_replaced_by_the_next_faster_delivery_before_running():
    """The first sample arrives 2.2 s after its capture (a start-up stall, a source's first put): its level is
    not confirmed, so the next fresh sample replaces it at once instead of being refused as a future stamp for a
    whole window (which refused the start: 'pose stale'). Once a level is confirmed, or while RUNNING, a faster
    sample below the band is refused as before."""
    pc = PoseClock(window_s=5.0, skew_s=0.05, max_offset_s=5.0, timeout_s=0.2)
    w0 = 1000.0
    assert pc.offer(w0 - 2.2, 0.0, w0, running=False)  # captured 2.2 s ago
    assert pc.offset == pytest.approx(2.2)
    assert pc.offer(w0 + 0.02 - 0.005, 0.02, w0, running=False)  # fresh: replaces the unconfirmed level
    assert pc.offset == pytest.approx(0.005, abs=1e-9) and pc.first_replaced == 1 and pc.reacquired == 0
    assert pc.applied == 0.0  # synchronised clocks again: ages are the true ones
    assert pc.offer(w0 + 0.04 - 0.004, 0.04, w0, running=False)  # confirmed now (two samples at this level)
    assert not pc.offer(w0 + 0.06 + 1.05, 0.06, w0, running=False)  # a future stamp: refused as before
    assert pc.offset == pytest.approx(0.004, abs=1e-9) and pc.first_replaced == 1
    running = PoseClock(window_s=5.0, skew_s=0.05, max_offset_s=5.0, timeout_s=0.2)
    running.offer(w0 - 2.2, 0.0, w0, running=True)
    assert not running.offer(w0 + 0.02, 0.02, w0, running=True)  # RUNNING: never replaced
    assert running.offset == pytest.approx(2.2) and running.report()["first_replaced"] == 0


# ------------------------------------------------------------------------------------------ daemon
@pytest.mark.parametrize("offset", [2.0, -2.0])
def test_mocap_clock_two_seconds_off_neither_blocks_the_robot(ls, offset):
    ls.stamp_offset = offset
    start(ls)
    ls.step(steps(ls, RUN_S))
    assert ls.d.state == "RUNNING"
    assert not ls.kinds("pose_not_fresh")
    assert sum(v for k, v in ls.d.counters.items() if k.startswith("pose_") and k != "pose_seq_reset") == 0
    st = ls.d.status()
    assert st["pose_age_s"] <= ls.build.safety.pose_timeout_s
    pc = ls.d.last_telemetry["pose_clock"]
    assert pc["offset_s"] == pytest.approx(-offset, abs=1e-6)  # lock-step: no transport delay
    assert pc["spread_s"] == pytest.approx(0.0, abs=1e-6) and pc["samples"] > 10
    assert st["pose_clock"]["offset_s"] == pytest.approx(-offset, abs=1e-6)


@pytest.mark.parametrize("offset", [2.0, -2.0])
def test_replayed_stale_pose_is_still_refused_with_the_clock_off(ls, offset):
    ls.stamp_offset = offset
    start(ls)
    ls.pose_paused = True
    timeout = ls.build.safety.pose_timeout_s
    for _ in range(steps(ls, timeout) + 3):  # advancing seq, stamps 1 s old on the source's own clock
        ls.publish_pose(stamp=ls.wall.now() + offset - 1.0)
        ls.step()
    assert ls.d.state == "STOPPED" and "stale" in ls.d.stop_reason
    assert ls.d.counters["pose_stale_stamp"] >= steps(ls, timeout)
    assert ls.d.last_telemetry["pose_clock"]["offset_s"] == pytest.approx(-offset, abs=1e-6)  # not dragged


def test_replay_of_the_same_seq_with_the_clock_off_is_refused(ls):
    ls.stamp_offset = 2.0
    start(ls)
    ls.pose_paused = True
    seq = ls.seq
    for _ in range(steps(ls, ls.build.safety.pose_timeout_s) + 3):
        ls.publish_pose(seq=seq)
        ls.step()
    assert ls.d.state == "STOPPED" and ls.d.counters["pose_seq_repeat"] > 0 and ls.d.pose_seq == seq


def clock_run(step_s: float | None):
    """A lock-step run of RUN_S, the daemon's wall clock stepped by `step_s` half-way (None: never) -> (per tick:
    state, pose seq, pose age, telemetry t / t_ctrl / ticks / clock offset; the counters; the max pose-to-CAN)."""
    h = LockStep(make_build(), daemon_wall=SteppingWall)
    try:
        start(h)
        rows = []
        for k in range(steps(h, RUN_S)):
            if step_s is not None and k == steps(h, RUN_S) // 2:
                h.daemon_wall.step = step_s
            h.step()
            t = h.d.last_telemetry
            rows.append((h.d.state, h.d.pose_seq, round(h.d.status()["pose_age_s"], 9), t["t"], t["t_ctrl"],
                         t["timing"]["ticks"], t["pose_clock"]["offset_s"]))
        return rows, dict(h.d.counters), h.d.stats["pose_to_can_us"]["max"]
    finally:
        h.close()


@pytest.fixture(scope="module")
def unstepped_run():
    """The run without a step: the reference of both steps (a lock-step run is the same every time)."""
    return clock_run(None)


@pytest.mark.parametrize("step_s", [3600.0, -3600.0])
def test_wall_clock_step_of_an_hour_while_running_changes_nothing(unstepped_run, step_s):
    """Two identical runs, one with the daemon's wall clock stepped by an hour mid-run: the same states,
    pose ages, accepted poses, loop timing and telemetry clock fields, tick by tick."""
    (a, ca, pa), (b, cb, pb) = unstepped_run, clock_run(step_s)
    assert a == b and all(r[0] == "RUNNING" for r in b)
    assert ca == cb and pa == pytest.approx(pb)
