"""Regression tests of issue 11, zenoh side: stale poses that look fresh (item 2), a second daemon
on the same robot name (item 4), raw zenoh errors and amrctl's credentials and plot errors (item 8).

Daemon cases run in lock-step (tests/standin.LockStep: virtual time, poses stamped on a wall clock
tied to it); CLI cases run as subprocesses with timeouts and assert the exit code, one stderr line
and no traceback or library internals."""
from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from amrd.runtime.safety import PoseGuard, RateLimit
from standin import LockStep, test_build as make_build

ROOT = Path(__file__).resolve().parents[1]


# ====================================================================== item 2: pose freshness (pure guard)
def guard(**kw):
    args = dict(max_jump_m=0.05, max_jump_rad=0.5, timeout_s=0.2, clock_skew_s=0.05)
    args.update(kw)
    return PoseGuard(**args)


def test_guard_repeated_seq_is_not_new():
    g = guard()
    wall, now = 1_700_000_000.0, 10.0
    assert g.check_fresh(5, wall, wall, now, running=True).ok
    g.accept([0, 0, 0], now, 5, 0.0)
    v = g.check_fresh(5, wall + 0.01, wall + 0.01, now + 0.01, running=True)
    assert not v.ok and v.kind == "seq_repeat"
    v = g.check_fresh(5, wall + 0.01, wall + 0.01, now + 0.01, running=False)
    assert not v.ok and v.kind == "seq_repeat"  # an equal seq is never new, RUNNING or not


def test_guard_stamp_older_than_timeout_plus_skew_is_stale():
    g = guard()
    wall = 1_700_000_000.0
    assert g.check_fresh(1, wall - 0.24, wall, 0.0, running=True).ok  # 0.24 <= 0.2 + 0.05
    v = g.check_fresh(1, wall - 0.26, wall, 0.0, running=True)
    assert not v.ok and v.kind == "stale_stamp" and "pose_timeout_s" in v.reason
    v = g.check_fresh(1, wall - 30.0, wall, 0.0, running=False)
    assert not v.ok and v.kind == "stale_stamp"


def test_guard_stamp_in_the_future_beyond_skew_is_rejected():
    g = guard()
    wall = 1_700_000_000.0
    assert g.check_fresh(1, wall + 0.04, wall, 0.0, running=True).ok
    v = g.check_fresh(1, wall + 0.06, wall, 0.0, running=True)
    assert not v.ok and v.kind == "future_stamp" and "pose_clock_skew_s" in v.reason


def test_guard_missing_or_1970_stamp_is_rejected():
    g = guard()
    wall = 1_700_000_000.0
    assert g.check_fresh(1, 0.0, wall, 0.0, running=False).kind == "no_stamp"
    assert g.check_fresh(1, 1.0, wall, 0.0, running=False).kind == "stale_stamp"


def test_guard_seq_reset_accepted_only_when_not_running():
    g = guard()
    wall, now = 1_700_000_000.0, 10.0
    g.accept([0, 0, 0], now, 1000, 0.0)
    assert g.check_fresh(1, wall, wall, now + 0.05, running=True).kind == "seq_repeat"
    assert g.check_fresh(1, wall, wall, now + 0.3, running=True).kind == "seq_repeat"
    v = g.check_fresh(1, wall, wall, now + 0.05, running=False)
    assert v.ok and v.seq_reset


def test_guard_age_counts_from_the_capture_not_the_arrival():
    g = guard()
    g.accept([0, 0, 0], 10.0, 1, 0.15)
    assert g.age(10.0) == pytest.approx(0.15)
    assert not g.stale(10.04) and g.stale(10.06)


def test_rate_limit_reports_once_per_interval_and_counts_the_rest():
    r = RateLimit(1.0)
    assert r.due("a", 0.0) == (True, 0)
    assert [r.due("a", 0.1 * i)[0] for i in range(1, 10)] == [False] * 9
    assert r.due("b", 0.5) == (True, 0)
    assert r.due("a", 1.0) == (True, 9)


# ====================================================================== item 2: pose freshness (daemon)
@pytest.fixture
def ls():
    h = LockStep(make_build())
    yield h
    h.close()


def running(h):
    h.step(3)
    assert h.cmd("trajectory", {"type": "line", "speed": 0.02})["ok"]
    r = h.apply("start")
    assert r["ok"], r
    h.step(5)
    assert h.d.state == "RUNNING"
    return h


def steps_for(h, seconds):
    return int(math.ceil(seconds / h.d.period)) + 3


def test_same_seq_with_30s_old_stamp_does_not_keep_running(ls):
    running(ls)
    ls.pose_paused = True
    seq = ls.seq
    timeout = ls.build.section("safety")["pose_timeout_s"]
    for _ in range(steps_for(ls, timeout)):
        ls.publish_pose(seq=seq, stamp=ls.wall.now() - 30.0)
        ls.step()
    assert ls.d.state == "STOPPED" and "stale" in ls.d.stop_reason
    st = ls.d.status()
    assert st["pose_age_s"] > timeout
    assert ls.d.counters["pose_stale_stamp"] + ls.d.counters["pose_seq_repeat"] >= steps_for(ls, timeout) - 1


def test_same_seq_with_fresh_stamp_is_not_new(ls):
    running(ls)
    ls.pose_paused = True
    seq = ls.seq
    timeout = ls.build.section("safety")["pose_timeout_s"]
    for _ in range(steps_for(ls, timeout)):
        ls.publish_pose(seq=seq)  # stamped now, but the same sample
        ls.step()
    assert ls.d.state == "STOPPED" and "stale" in ls.d.stop_reason
    assert ls.d.counters["pose_seq_repeat"] >= steps_for(ls, timeout) - 1
    assert ls.d.pose_seq == seq


def test_advancing_seq_with_30s_old_stamps_stops_the_robot(ls):
    running(ls)
    ls.pose_paused = True
    timeout = ls.build.section("safety")["pose_timeout_s"]
    for _ in range(steps_for(ls, timeout)):
        ls.publish_pose(stamp=ls.wall.now() - 30.0)
        ls.step()
    assert ls.d.state == "STOPPED"
    assert ls.d.counters["pose_stale_stamp"] >= steps_for(ls, timeout) - 1


def test_stamp_in_the_future_beyond_skew_is_rejected(ls):
    skew = ls.build.section("safety")["pose_clock_skew_s"]
    ls.pose_paused = True
    for _ in range(5):
        ls.publish_pose(stamp=ls.wall.now() + skew + 0.5)
        ls.step()
    assert ls.d.w is None  # never accepted
    assert ls.d.counters["pose_future_stamp"] == 5
    ev = ls.kinds("pose_not_fresh")
    assert ev and ev[0]["detail"]["kind"] == "future_stamp" and "clock" in ev[0]["msg"]


def test_stamp_within_skew_is_accepted(ls):
    skew = ls.build.section("safety")["pose_clock_skew_s"]
    ls.pose_paused = True
    ls.publish_pose(stamp=ls.wall.now() + 0.5 * skew)
    ls.step()
    assert ls.d.w is not None and ls.d.counters["pose_future_stamp"] == 0


def test_1970_stamp_never_enters_the_latency_figure(ls):
    running(ls)
    ls.pose_paused = True
    for _ in range(5):
        ls.publish_pose(stamp=1.0)
        ls.step()
    ls.pose_paused = False
    ls.step(5)
    p2c = ls.d.stats["pose_to_can_us"]
    assert p2c["n"] > 0 and p2c["max"] < 1e6  # under a second: only stamps that passed the check
    assert ls.d.counters["pose_stale_stamp"] == 5


def test_pose_age_counts_from_the_stamp(ls):
    ls.pose_paused = True
    ls.publish_pose(stamp=ls.wall.now() - 0.12)
    ls.step()
    # the tick read it at the same clock time it was stamped 0.12 s before; one period has passed since
    assert ls.d.status()["pose_age_s"] == pytest.approx(0.12 + ls.d.period, abs=1e-6)


def test_not_fresh_reports_are_rate_limited(ls):
    ls.pose_paused = True
    n = int(2.0 / ls.d.period)  # 2 s of stale samples at the control rate
    for _ in range(n):
        ls.publish_pose(stamp=ls.wall.now() - 30.0)
        ls.step()
    ev = [e for e in ls.kinds("pose_not_fresh") if e["detail"]["kind"] == "stale_stamp"]
    assert 2 <= len(ev) <= 3
    assert ls.d.counters["pose_stale_stamp"] == n
    assert "more since the last report" in ev[-1]["msg"]


def test_mocap_restart_seq_reset_accepted_while_idle(ls):
    ls.step(5)
    assert ls.d.pose_seq == 5
    ls.pose_paused = True
    ls.publish_pose(seq=1)
    ls.step()
    assert ls.d.pose_seq == 1 and ls.d.counters["pose_seq_reset"] == 1
    assert ls.kinds("pose_seq_reset")


def test_mocap_restart_seq_reset_refused_while_running_until_the_timeout(ls):
    running(ls)
    ls.pose_paused = True
    ls.publish_pose(seq=10_000)  # a long-running mocap
    ls.step()
    last = ls.seq
    ls.publish_pose(seq=1)
    ls.step()
    assert ls.d.pose_seq == last and ls.d.counters["pose_seq_repeat"] == 1
    assert ls.d.state == "RUNNING"
    # the restarted stream goes on from 2, 3, ...: still behind the last accepted seq, so the robot
    # stops once the last accepted capture is older than pose_timeout_s; then the restart is taken
    timeout = ls.build.section("safety")["pose_timeout_s"]
    for i in range(steps_for(ls, timeout) + 2):
        ls.publish_pose(seq=2 + i)
        ls.step()
    assert ls.d.state == "STOPPED" and "stale" in ls.d.stop_reason
    assert ls.d.counters["pose_seq_reset"] == 1 and ls.d.pose_seq < last
