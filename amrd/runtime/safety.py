"""Safety guards of the daemon (issue 4, "Safety"). Pure functions / small state holders; the daemon
decides what each trip does:

  pose guard        stale (no new sample within safety.pose_timeout_s), non-finite, or an implausible
                    jump from the last accepted sample (max_pose_jump_m / max_pose_jump_rad)
                    -> controlled stop, latched until reset/start.
  stability guard   measured state not statically stable in the current mode -> ground every axis
                    at once (docs/design.md §Guards), event; the next selection may lift again.
  singularity guard s < safety.singularity_min in the current mode -> ground every axis at once; if
                    the all-grounded mode is singular too -> controlled stop.
  rate limits       |phi_dot| <= limits.joint_rate, |rho_dot| <= limits.wheel_rate: the WHOLE input
                    vector u is scaled by one factor, so A_sigma w_dot = B_sigma u still holds with
                    w_dot scaled by the same factor (the constraints are linear and homogeneous).
  joint limit       |phi| > limits.joint_angle -> controlled stop.
  non-finite u      -> controlled stop.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..control.inputs import wrap
from ..model.stability import stability_margin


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


def rate_limit_scale(u: np.ndarray, n: int, joint_rate: float, wheel_rate: float) -> float:
    """The one factor in (0, 1] that brings |phi_dot| and |rho_dot| within their limits."""
    s = 1.0
    jp = float(np.max(np.abs(u[:n]))) if n else 0.0
    if jp > joint_rate:
        s = min(s, joint_rate / jp)
    if u.shape[0] > n:
        wp = float(np.max(np.abs(u[n:])))
        if wp > wheel_rate:
            s = min(s, wheel_rate / wp)
    return s


def stable_margin(build, w, phi, lifted) -> float:
    return float(stability_margin(build, np.asarray(w), np.asarray(phi), np.asarray(lifted, dtype=bool)))


def unstable(build, w, phi, lifted) -> tuple[bool, float]:
    """(True, margin) if the stability guard must ground everything: enabled, something lifted, and
    the CoG not inside the grounded support polygon by the build's margin."""
    st = build.section("stability")
    lifted = np.asarray(lifted, dtype=bool)
    if not st["enabled"] or not lifted.any():
        return False, math.inf
    m = stable_margin(build, w, phi, lifted)
    return (not m > st["margin_m"]), m
