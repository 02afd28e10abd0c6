"""The pose guard of the daemon (issue 4, "Safety"): input checking upstream of the supervisor.

  pose guard        stale (no new sample within safety.pose_timeout_s), non-finite, or an implausible
                    jump from the last accepted sample (max_pose_jump_m / max_pose_jump_rad)
                    -> controlled stop, latched until reset/start.

The guards on the controller's own state and output (stability, singularity, joint limit, non-finite
values, rate limits) are in amrd.control.supervisor, shared with `amrd sim` and `hil/direct`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..control.inputs import wrap


@dataclass
class PoseVerdict:
    ok: bool
    reason: str = ""


class PoseGuard:
    """Checks each new pose sample against the last accepted one."""

    def __init__(self, max_jump_m: float, max_jump_rad: float, timeout_s: float):
        self.max_jump_m = max_jump_m
        self.max_jump_rad = max_jump_rad
        self.timeout_s = timeout_s
        self.last_w: np.ndarray | None = None
        self.last_t: float | None = None  # clock time the last accepted sample was first seen

    def check(self, w) -> PoseVerdict:
        w = np.asarray(w, dtype=float)
        if w.shape != (3,) or not np.isfinite(w).all():
            return PoseVerdict(False, f"non-finite pose {w.tolist()}")
        if self.last_w is not None:
            d = math.hypot(w[0] - self.last_w[0], w[1] - self.last_w[1])
            a = abs(float(wrap(w[2] - self.last_w[2])))
            if d > self.max_jump_m:
                return PoseVerdict(False, f"pose jump {d:.3f} m > {self.max_jump_m} m")
            if a > self.max_jump_rad:
                return PoseVerdict(False, f"pose jump {a:.3f} rad > {self.max_jump_rad} rad")
        return PoseVerdict(True)

    def accept(self, w, now: float) -> None:
        self.last_w = np.asarray(w, dtype=float).copy()
        self.last_t = now

    def rebase(self) -> None:
        """Forget the last sample (after reset/start, a new first sample is accepted as is)."""
        self.last_w = None

    def age(self, now: float) -> float:
        return math.inf if self.last_t is None else max(0.0, now - self.last_t)

    def stale(self, now: float) -> bool:
        return self.age(now) > self.timeout_s
