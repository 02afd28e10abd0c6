"""Discover and Identify (docs/commissioning.md): the bounded test motions, run through a `Master`.

Preconditions the operator provides: the daemon stopped (this is the only master on the bus: checked, a
foreign Sync / Command stops the procedure), the robot laid out straight on the floor (every joint at its
mechanical zero: the raw reading at rest is the yaw zero offset), wheels grounded, room for a few cm.

Per segment i, with every other node disabled (enable=0: zero rates, grounded):
  yaw     +r for A/r s, held, then -r for A/r s (a trapezoid of height A), r = yaw_rate_fraction x limits.joint_rate,
          A = yaw_amplitude_fraction x limits.joint_angle; read back: the node's raw Feedback yaw, the other
          nodes' (they must not move) and the head pose (which joint moved, and its true direction)
  wheel   per wheel slot: +w for T, held, then -w for T (back to the start), w = wheel_rate_fraction x
          limits.wheel_rate; read back: WheelFeedback and the head pose (the robot's true direction)
  pitch   lift, then ground, each bounded by pitch_timeout_s: ticks from the command to LIFTED / GROUNDED;
          a time off the build's limits.pitch_transition_s is measured again (pitch_retries) and the shortest
          try kept, since a late tick or frame only lengthens a measurement; skipped when lifting that axis
          alone is not statically stable (amrd.model.stability)
Every motion is bounded in amplitude, rate and time; the procedure stops at the first fault, e-stop, foreign
master, missing Feedback or a joint that moves more than twice the amplitude, and always ends with every node
disabled and grounded.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

import firmware_protocol as fp

from amrd.model.stability import stability_margin
from amrd.commission.analysis import pitch_time_off
from amrd.commission.master import Master


@dataclass(frozen=True)
class MotionLimits:
    yaw_amplitude_fraction: float = 0.05
    yaw_rate_fraction: float = 0.2
    wheel_rate_fraction: float = 0.1
    wheel_time_s: float = 0.3
    settle_s: float = 0.1
    rest_s: float = 0.2
    feedback_missing_ticks: int = 10
    pitch_timeout_factor: float = 5.0  # x limits.pitch_transition_s (at least 1 s)
    pitch_retries: int = 2  # further lift / ground pairs when a time is off the build's (the shortest is kept)
    pose_wait_s: float = 0.5  # longest gap in the pose stream waited out (at rest) before stopping


class Abort(Exception):
    """The procedure stopped: str() names why."""


@dataclass
class WheelMeasure:
    slot: int
    cmd_rad: float  # commanded wheel rotation of the forward phase [rad]
    fb_rad: float  # raw WheelFeedback rotation over it
    head_ds: float | None  # head displacement along its heading over it [m] (pose stream)


@dataclass
class SegmentMeasure:
    node: int
    rest_yaw: float
    yaw_cmd: float = math.nan  # commanded excursion [rad]
    yaw_fb: float = math.nan  # raw Feedback change at the peak [rad]
    others_moved: float = 0.0  # largest raw change of the other nodes [rad]
    head_dtheta: float | None = None  # head rotation at the peak [rad]
    head_dlat: float | None = None  # head displacement across its heading at the peak [m]
    wheels: list = field(default_factory=list)
    lift_s: float | None = None  # the shortest of lift_tries
    ground_s: float | None = None
    lift_tries: list = field(default_factory=list)  # every measured lift [s], in order
    ground_tries: list = field(default_factory=list)
    notes: list = field(default_factory=list)


@dataclass
class Result:
    discovered: dict  # node id -> {"state", "version", "n_wheels", "heartbeats"}
    segments: dict  # node id -> SegmentMeasure
    pose: bool  # a pose stream was used
    aborted: str = ""
    duration_s: float = 0.0  # commissioning time on the master's timeline
    wall_s: float = 0.0

    def to_dict(self) -> dict:
        return {"discovered": {str(k): v for k, v in self.discovered.items()},
                "segments": {str(k): asdict(v) for k, v in self.segments.items()},
                "pose": self.pose, "aborted": self.aborted, "duration_s": self.duration_s, "wall_s": self.wall_s}


def _unwrap_delta(a: float, b: float) -> float:
    return (b - a + math.pi) % (2.0 * math.pi) - math.pi


class Procedure:
    def __init__(self, build, master: Master, pose=None, limits: MotionLimits | None = None):
        """pose: None, or a callable -> (x, y, theta) of the head, or None when no fresh pose is available."""
        self.b, self.m, self.pose_fn, self.lim = build, master, pose, limits or MotionLimits()
        b, lim = build, self.lim
        self.A = lim.yaw_amplitude_fraction * b.joint_angle_max
        self.r = lim.yaw_rate_fraction * b.joint_rate_max
        self.w = lim.wheel_rate_fraction * b.wheel_rate_max
        self.pitch_timeout = max(1.0, lim.pitch_timeout_factor * b.pitch_transition_s)
        self.margin = b.stability.margin_m
        self._test: int | None = None  # node under test
        self._rest: dict = {}

    # ------------------------------------------------------------------ safety
    def _check(self, bound_yaw: bool = False) -> None:
        m = self.m
        if m.estop_seen:
            raise Abort("e-stop seen on the bus")
        if m.foreign:
            raise Abort(f"another master on the bus ({m.foreign[0]}): stop the daemon (systemctl stop amrd) first")
        for nid, v in m.nodes.items():
            if v.state in ("FAULT", "ESTOP") or v.faults & int(fp.LATCHED_FAULTS):
                raise Abort(f"node {nid} reports {v.state} (faults 0x{v.faults:03X})")
        t = self._test
        if t is not None:
            v = m.nodes[t]
            if m.tick_no - v.fb_tick > self.lim.feedback_missing_ticks:
                raise Abort(f"node {t} stopped answering (no Feedback for {m.tick_no - v.fb_tick} Syncs)")
            if bound_yaw and abs(_unwrap_delta(self._rest[t], v.yaw)) > 2.0 * self.A + 0.02:
                raise Abort(f"node {t}'s joint moved {abs(_unwrap_delta(self._rest[t], v.yaw)):.3f} rad, more than "
                            f"twice the test amplitude {self.A:.3f} rad")

    def _ticks(self, seconds: float, cmd: dict | None = None, bound_yaw: bool = False) -> None:
        for _ in range(max(1, int(round(seconds * self.m.rate_hz)))):
            self.m.tick(cmd)
            self._check(bound_yaw)

    def _pose(self):
        if self.pose_fn is None:
            return None
        p = self.pose_fn()
        # read only with the robot at rest: a gap in the stream is waited out (bounded), holding still
        hold = {self._test: (0.0, (0.0, 0.0), False, True)} if self._test is not None else None
        for _ in range(int(round(self.lim.pose_wait_s * self.m.rate_hz))):
            if p is not None:
                break
            self._ticks(1.0 / self.m.rate_hz, hold)
            p = self.pose_fn()
        if p is None:
            raise Abort(f"the pose stream is not fresh (none for {self.lim.pose_wait_s:g} s): fix the mocap or "
                        f"commission without --pose")
        return np.asarray(p, dtype=float)

    def _safe_end(self) -> None:
        """Every node disabled and grounded: disabled Commands until every node that reports its joints has
        answered a Sync of them (it has left OPERATIONAL) and reports GROUNDED (bounded)."""
        m = self.m
        s_end = m.tick_no  # the first Sync after a disabled Command
        for _ in range(int(math.ceil(self.pitch_timeout * m.rate_hz)) + 1):
            try:
                m.tick()
            except Abort:
                continue  # the operator's interrupt or the time bound, raised once: keep grounding
            except Exception:
                return
            if all(v.pitch == "unknown" or (v.pitch == "GROUNDED" and v.fb_sync >= s_end) for v in m.nodes.values()):
                return

    def max_duration_s(self) -> float:
        """The longest the procedure can take on its own timeline: every step at its bound (pitch timeouts and
        pose gaps included), for the real-time master's overall time limit."""
        b, lim = self.b, self.lim
        ticks = lambda s: max(1, int(round(s * b.rate_hz))) / b.rate_hz  # noqa: E731
        pitch = int(math.ceil(self.pitch_timeout * b.rate_hz)) / b.rate_hz
        seg = (2 * ticks(self.A / self.r) + 2 * ticks(lim.settle_s)
               + 2 * (2 * ticks(lim.wheel_time_s) + 2 * ticks(lim.settle_s))
               + 2 * pitch * (1 + max(0, lim.pitch_retries)) + ticks(lim.settle_s))
        if self.pose_fn is not None:  # each pose read may wait out a gap: p0, p1, the pitch check, q0 / q1 per slot
            seg += (3 + 2 * 2) * lim.pose_wait_s
        return 1.5 * fp.HEARTBEAT_PERIOD_S + ticks(lim.rest_s) + b.n * seg + pitch + 2.0 / b.rate_hz

    # ------------------------------------------------------------------ steps
    def run(self) -> Result:
        wall0 = time.monotonic()
        m = self.m
        res = Result({}, {}, self.pose_fn is not None)
        try:
            m.listen(1.5 * fp.HEARTBEAT_PERIOD_S)  # every node has sent at least one heartbeat
            self._check()
            res.discovered = {nid: {"state": v.state, "version": v.version, "n_wheels": v.n_wheels,
                                    "heartbeats": v.heartbeats} for nid, v in sorted(m.nodes.items())}
            self._pose()  # with a pose stream: fresh before anything moves
            self._ticks(self.lim.rest_s)  # every node disabled; the robot at rest, laid out straight
            self._rest = {nid: v.yaw for nid, v in m.nodes.items()}
            for nid in self.b.node_ids:
                if nid in m.nodes and math.isfinite(self._rest.get(nid, math.nan)):
                    res.segments[nid] = self._segment(nid)
        except Abort as e:
            res.aborted = str(e)
        finally:
            self._test = None
            self._safe_end()
        res.duration_s = m.t
        res.wall_s = time.monotonic() - wall0
        return res

    def _segment(self, nid: int) -> SegmentMeasure:
        m, lim = self.m, self.lim
        sm = SegmentMeasure(nid, self._rest[nid])
        self._test = nid
        # yaw: a triangle of height A at rate r
        t_half = self.A / self.r
        p0 = self._pose()
        self._ticks(t_half, {nid: (self.r, (0.0, 0.0), False, True)}, bound_yaw=True)
        # held at the peak: Feedback and the pose stream (its latency) show the joint at rest there
        self._ticks(lim.settle_s, {nid: (0.0, (0.0, 0.0), False, True)}, bound_yaw=True)
        p1 = self._pose()
        peak = m.nodes[nid].yaw
        others = max((abs(_unwrap_delta(self._rest[k], v.yaw)) for k, v in m.nodes.items()
                      if k != nid and math.isfinite(v.yaw) and k in self._rest), default=0.0)
        self._ticks(t_half, {nid: (-self.r, (0.0, 0.0), False, True)}, bound_yaw=True)
        self._ticks(lim.settle_s, {nid: (0.0, (0.0, 0.0), False, True)}, bound_yaw=True)
        n_ticks = max(1, int(round(t_half * m.rate_hz)))
        sm.yaw_cmd = self.r * n_ticks / m.rate_hz
        sm.yaw_fb = _unwrap_delta(self._rest[nid], peak)
        sm.others_moved = others
        if p0 is not None and p1 is not None:
            sm.head_dtheta = _unwrap_delta(p0[2], p1[2])
            d = p1[:2] - p0[:2]
            sm.head_dlat = float(-d[0] * math.sin(p0[2]) + d[1] * math.cos(p0[2]))
        # wheels: forward then back
        nw = m.nodes[nid].n_wheels or 0
        for slot in range(min(nw, 2)):
            wr = [0.0, 0.0]
            wr[slot] = self.w
            a0, q0 = m.nodes[nid].wheel_angle[slot], self._pose()
            self._ticks(lim.wheel_time_s, {nid: (0.0, tuple(wr), False, True)})
            self._ticks(lim.settle_s, {nid: (0.0, (0.0, 0.0), False, True)})  # at rest: the pose has caught up
            a1, q1 = m.nodes[nid].wheel_angle[slot], self._pose()
            wr[slot] = -self.w
            self._ticks(lim.wheel_time_s, {nid: (0.0, tuple(wr), False, True)})
            self._ticks(lim.settle_s, {nid: (0.0, (0.0, 0.0), False, True)})
            ds = None
            if q0 is not None and q1 is not None:
                ds = float((q1[0] - q0[0]) * math.cos(q0[2]) + (q1[1] - q0[1]) * math.sin(q0[2]))
            k = max(1, int(round(lim.wheel_time_s * m.rate_hz)))
            sm.wheels.append(WheelMeasure(slot, self.w * k / m.rate_hz, _unwrap_delta(a0, a1) if math.isfinite(a0 + a1)
                                          else math.nan, ds))
        # pitch: lift then ground, if lifting this axis alone keeps the robot statically stable
        i = self.b.node_ids.index(nid)
        lifted = np.zeros(self.b.n, dtype=bool)
        lifted[i] = True
        w = self._pose()
        if float(stability_margin(self.b, w if w is not None else np.zeros(3), np.zeros(self.b.n), lifted)) <= self.margin:
            sm.notes.append("pitch not tested: lifting this axis alone is not statically stable")
        else:
            self._pitch_pairs(nid, sm)
        self._ticks(lim.settle_s)
        self._test = None
        return sm

    def _pitch_pairs(self, nid: int, sm: SegmentMeasure) -> None:
        """Lift then ground; again (at most pitch_retries times) while a measured time is off the build's. A
        late tick, frame or plant step only ever lengthens a try, so the shortest try is the servo's time."""
        T, rate = self.b.pitch_transition_s, self.m.rate_hz
        for _ in range(1 + max(0, self.lim.pitch_retries)):
            up = self._pitch(nid, True, "LIFTED")
            down = self._pitch(nid, False, "GROUNDED")
            if up is None or down is None:  # a timeout is its own finding: not retried
                sm.lift_tries.append(up)
                sm.ground_tries.append(down)
                sm.lift_s, sm.ground_s = up, down
                return
            sm.lift_tries.append(up)
            sm.ground_tries.append(down)
            sm.lift_s, sm.ground_s = min(sm.lift_tries), min(sm.ground_tries)
            if not (pitch_time_off(T, sm.lift_s, rate) or pitch_time_off(T, sm.ground_s, rate)):
                return

    def _pitch(self, nid: int, lift: bool, target: str) -> float | None:
        m = self.m
        s0 = m.tick_no  # the Sync the command acts at
        for _ in range(int(math.ceil(self.pitch_timeout * m.rate_hz))):
            m.tick({nid: (0.0, (0.0, 0.0), lift, True)})
            self._check()
            v = m.nodes[nid]
            if v.pitch == target:
                t0, t1 = m.sync_time(s0), m.sync_time(v.fb_sync)  # the Feedback of that Sync shows it
                return None if t0 is None or t1 is None else max(0.0, t1 - t0)
        return None
