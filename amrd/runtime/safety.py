"""The pose guard of the daemon: input checking upstream of the supervisor.

  pose guard        freshness from the data (`check_fresh`): a sample whose seq does not advance is
                    not new; a stamp older than pose_timeout_s + pose_clock_skew_s, or more than
                    pose_clock_skew_s in the future, is stale; both are ignored (counted, reported)
                    and the age of the last accepted capture keeps growing. Stale (the last accepted
                    capture older than safety.pose_timeout_s), non-finite, or an implausible jump from
                    the last accepted sample (max_pose_jump_m / max_pose_jump_rad)
                    -> controlled stop, latched until reset/start.

The guards on the controller's own state and output (stability, singularity, joint limit, non-finite
values, rate limits) are in amrd.control.supervisor, shared with `amrd sim` and `hil/run/direct`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np



@dataclass
class PoseVerdict:
    ok: bool
    reason: str = ""
    kind: str = ""  # why not fresh: "no_stamp" | "stale_stamp" | "future_stamp" | "seq_repeat"
    age_s: float = 0.0  # wall - stamp at the check (the capture's age; negative within the skew allowance)
    seq_reset: bool = False  # accepted although seq went backwards (a mocap restart)


def _wrap(a: float) -> float:
    """amrd.control.inputs.wrap of one float, without numpy (the same operations: the same value)."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


class PoseGuard:
    """Checks each new pose sample: freshness from its own seq and stamp (`check_fresh`), then
    plausibility against the last accepted one (`check`). Pure: every time is passed in (`now` on
    the daemon's monotonic clock, `wall` UNIX time, the stamps' clock)."""

    def __init__(self, max_jump_m: float, max_jump_rad: float, timeout_s: float, clock_skew_s: float = 0.05):
        self.max_jump_m = max_jump_m
        self.max_jump_rad = max_jump_rad
        self.timeout_s = timeout_s
        self.clock_skew_s = clock_skew_s
        self.last_w: np.ndarray | None = None
        self._last_xyz: list | None = None  # last_w as floats (the jump check's reference)
        self.last_seq: int | None = None
        self.last_t: float | None = None  # clock time of the last accepted sample's capture

    def check_fresh(self, seq: int, stamp: float, wall: float, now: float, running: bool) -> PoseVerdict:
        """Is this sample new and recent? An equal seq is never new. A seq that goes backwards is a
        mocap restart, accepted only while not RUNNING: while RUNNING the restarted stream is not new,
        so the robot stops on the pose timeout (pose_stale) and the restart is taken from then on."""
        if not stamp > 0.0:
            return PoseVerdict(False, "pose without stamp: the mocap must stamp each pose with its capture "
                                      "time (UNIX seconds)", "no_stamp")
        age = wall - stamp
        if age < -self.clock_skew_s:
            return PoseVerdict(False, f"pose stamp {-age:.3f} s in the future (> safety.pose_clock_skew_s "
                                      f"{self.clock_skew_s} s): check the mocap host's clock synchronisation",
                               "future_stamp", age)
        if age > self.timeout_s + self.clock_skew_s:
            return PoseVerdict(False, f"pose stamp {age:.3f} s old (> safety.pose_timeout_s {self.timeout_s} s "
                                      f"+ pose_clock_skew_s {self.clock_skew_s} s)", "stale_stamp", age)
        reset = False
        if self.last_seq is not None and seq <= self.last_seq:
            if seq == self.last_seq or running:
                return PoseVerdict(False, f"pose seq {seq} does not advance (last accepted {self.last_seq}): "
                                          f"not a new sample", "seq_repeat", age)
            reset = True
        return PoseVerdict(True, age_s=age, seq_reset=reset)

    def check(self, w) -> PoseVerdict:
        if type(w) in (list, tuple) and len(w) == 3 and all(type(x) is float or type(x) is int for x in w):
            xyz = [float(x) for x in w]  # a pose of three plain numbers (the mocap's JSON): no numpy per sample
            if not all(map(math.isfinite, xyz)):
                return PoseVerdict(False, f"non-finite pose {xyz}")
        else:
            w = np.asarray(w, dtype=float)
            if w.shape != (3,) or not np.isfinite(w).all():
                return PoseVerdict(False, f"non-finite pose {w.tolist()}")
            xyz = w.tolist()
        last = self._last_xyz
        if last is not None:
            d = math.hypot(xyz[0] - last[0], xyz[1] - last[1])
            a = abs(_wrap(xyz[2] - last[2]))
            if d > self.max_jump_m:
                return PoseVerdict(False, f"pose jump {d:.3f} m > {self.max_jump_m} m")
            if a > self.max_jump_rad:
                return PoseVerdict(False, f"pose jump {a:.3f} rad > {self.max_jump_rad} rad")
        return PoseVerdict(True)

    def accept(self, w, now: float, seq: int | None = None, age_s: float = 0.0) -> None:
        """Take the sample: its capture happened age_s (>= 0) before clock time `now`."""
        self.last_w = np.asarray(w, dtype=float).copy()
        self._last_xyz = self.last_w.tolist()
        self.last_t = now - max(0.0, age_s)
        if seq is not None:
            self.last_seq = seq

    def anchor(self, w) -> None:
        """The reference of the jump check, without touching freshness (at start)."""
        self.last_w = np.asarray(w, dtype=float).copy()
        self._last_xyz = self.last_w.tolist()

    def rebase(self) -> None:
        """Forget the last sample (after reset/start, a new first sample is accepted as is)."""
        self.last_w = None
        self._last_xyz = None

    def age(self, now: float) -> float:
        return math.inf if self.last_t is None else max(0.0, now - self.last_t)

    def stale(self, now: float) -> bool:
        return self.age(now) > self.timeout_s


class RateLimit:
    """At most one report per `interval_s` per key; counts what it held back. Pure (time passed in)."""

    def __init__(self, interval_s: float = 1.0):
        self.interval_s = interval_s
        self._next: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def due(self, key: str, now: float) -> tuple[bool, int]:
        """(report now?, how many were held back since the last report)."""
        if now >= self._next.get(key, -math.inf):
            self._next[key] = now + self.interval_s
            held = self._held.pop(key, 0)
            return True, held
        self._held[key] = self._held.get(key, 0) + 1
        return False, 0
