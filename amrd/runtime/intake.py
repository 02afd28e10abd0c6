"""The read side of a tick: the latest pose and obstacle samples from the NetPort, checked.

    intake = Intake(build, wall_clock)
    out = intake.read(net, now, running)   # -> IntakeResult(events, stop)
    intake.w, intake.pose_seq, intake.obstacles, intake.obstacle_vel, intake.obstacle_age(now)
    obstacle_arrays(doc)                   # what the obstacles' receiving thread prepares (Sample.prepared)

A pose is taken only when it is new and recent by its own data (seq advances, stamp within
safety.pose_timeout_s + pose_clock_skew_s of the daemon's time on the source's clock: `PoseGuard.check_fresh`
with the offset `PoseClock` estimates, docs/zenoh-api.md "Time contract") and plausible (no jump beyond safety.max_pose_jump_*). A sample that is not fresh is
ignored and counted (the last accepted capture keeps ageing, so a replayed stream stops the robot on
the pose timeout like a silent one); an implausible one while RUNNING asks for a controlled stop.
Obstacle velocities come from successive samples (VelocityEstimator). Events are returned as data.
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

import numpy as np

from amrd.control.obstacles import VelocityEstimator
from amrd.runtime.poseclock import PoseClock
from amrd.runtime.safety import PoseGuard, RateLimit


def _f(x):
    x = float(x)
    return x if math.isfinite(x) else None


def obstacle_arrays(doc: dict) -> tuple[np.ndarray, np.ndarray]:
    """A parsed obstacles document (amrd.payloads.parse_obstacles) -> (centres (k, 2), radii (k,)) [m], 0 for a
    point. Pure: the link's receiving thread makes them (Sample.prepared), off the tick."""
    obs = doc["obstacles"]
    return (np.array([ob["p"] for ob in obs], dtype=float).reshape(-1, 2),
            np.array([ob.get("radius") or 0.0 for ob in obs], dtype=float))


@dataclass
class IntakeResult:
    """events: (kind, msg, detail) to publish; stop: (reason, guard) when the robot must stop, else None."""

    events: list = field(default_factory=list)
    stop: tuple | None = None


class Intake:
    def __init__(self, build, wall_clock, counters: collections.Counter | None = None):
        """counters: where the pose counters go (the daemon's own, so status shows them)."""
        saf = build.safety
        self.guard = PoseGuard(saf.max_pose_jump_m, saf.max_pose_jump_rad, saf.pose_timeout_s,
                               saf.pose_clock_skew_s)
        self.wall = wall_clock
        self.clock = PoseClock(saf.pose_clock_window_s, saf.pose_clock_skew_s, saf.pose_clock_offset_max_s,
                               saf.pose_timeout_s)
        self._latency_now: float | None = None  # the tick's clock time, for take_latency
        self.vel_est = VelocityEstimator()
        self.reports = RateLimit(1.0)  # not-fresh pose reports: at most one event per kind per second
        self.counters = counters if counters is not None else collections.Counter()
        self.w: np.ndarray | None = None
        self.pose_seq: int | None = None
        self.fresh_stamp: float | None = None  # stamp of an accepted pose not yet used by a CAN write
        self.obstacles = np.zeros((0, 2))
        self.obstacle_vel = np.zeros((0, 2))
        self.obstacle_radius = np.zeros(0)  # (k,) [m], 0 for a point obstacle
        self.obs_seen = 0.0
        self._pose_arrival = 0
        self._obs_arrival = 0
        self._last_net_bad = (0, 0)

    def obstacle_age(self, now: float) -> float:
        return now - self.obs_seen if len(self.obstacles) else 0.0

    def read(self, net, now: float, running: bool) -> IntakeResult:
        out = IntakeResult()
        self._latency_now = now
        s = net.latest_pose()
        if s is not None and s.arrival != self._pose_arrival:
            self._pose_arrival = s.arrival
            self._pose(s.doc, now, running, out)
        o = net.latest_obstacles()
        if o is not None and o.arrival != self._obs_arrival:
            self._obs_arrival = o.arrival
            pos, self.obstacle_radius = o.prepared if o.prepared is not None else obstacle_arrays(o.doc)
            self.obstacle_vel = self.vel_est.update(now, pos)
            self.obstacles = pos
            self.obs_seen = now
        c = net.counters()  # malformed samples the link refused become one event per change
        bad = (c.get("pose_bad", 0), c.get("obstacles_bad", 0))
        if bad != self._last_net_bad:
            out.events.append(("bad_input", f"malformed pose/obstacle samples: pose {bad[0]}, obstacles {bad[1]}",
                               {"pose_bad": bad[0], "obstacles_bad": bad[1], "last_error": c.get("last_error", "")}))
            self._last_net_bad = bad
        return out

    def _pose(self, doc: dict, now: float, running: bool, out: IntakeResult) -> None:
        g = self.guard
        w = doc["w"]
        seq, stamp = doc.get("seq", 0), doc.get("stamp", 0.0)
        if not running:
            g.rebase()  # jumps matter only while moving: a carried robot may restart
        wall = self.wall.now()
        if isinstance(stamp, (int, float)) and stamp > 0.0 and seq != g.last_seq:
            self.clock.offer(stamp, now, wall, running)  # learnt when consistent with the estimate
        f = self.clock.refusal() or g.check_fresh(seq, stamp, self.clock.source_now(now, wall), now, running)
        if not f.ok:
            self.counters[f"pose_{f.kind}"] += 1
            due, held = self.reports.due(f.kind, now)
            if due:
                out.events.append(("pose_not_fresh", f.reason + (f" ({held} more since the last report)" if held else ""),
                                   {"kind": f.kind, "count": self.counters[f"pose_{f.kind}"], "age_s": _f(f.age_s)}))
            return
        v = g.check(w)
        if not v.ok:
            self.counters["pose_rejected"] += 1
            if running:
                out.stop = (v.reason, "pose")
            else:
                out.events.append(("pose_rejected", v.reason, {}))
            return
        if f.seq_reset:
            self.counters["pose_seq_reset"] += 1
            out.events.append(("pose_seq_reset", f"pose seq restarted at {seq} (was {g.last_seq}): accepted as a "
                                                 f"mocap restart", {"seq": seq, "last": g.last_seq}))
        g.accept(w, now, seq, f.age_s)
        self.w = np.asarray(w, dtype=float)
        self.pose_seq = seq
        self.fresh_stamp = stamp

    def take_latency(self) -> float | None:
        """pose -> CAN latency of the pose accepted since the last write [s] (None: none), on the source's
        clock as the daemon estimates it (the offset beyond the skew allowance removed)."""
        if self.fresh_stamp is None:
            return None
        now = self._latency_now if self._latency_now is not None else 0.0
        lat = max(0.0, self.clock.source_now(now, self.wall.now()) - self.fresh_stamp)
        self.fresh_stamp = None
        return lat
