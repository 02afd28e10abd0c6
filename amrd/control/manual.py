"""Manual joint motion, the way back inside the joint limits: `home` (every joint to phi = 0) and `jog`
(one joint at a signed rate for a bounded time), at a reduced rate, every wheel grounded at zero rate.
Pure: (spec, measured phi, time since the motion began) -> ManualStep; the daemon runs it in its MANUAL
state (amrd.runtime.machine) and ends the motion on `done` or `stop`.

    ctx = ManualContext.from_build(build)
    st = step(ctx, {"verb": "home"}, phi, t)         # -> ManualStep(u_phi (n,), done: str, stop: str)
    st = step(ctx, {"verb": "jog", "joint": 3, "rate": -0.05, "duration": 1.0}, phi, t)

Guards, every tick: joint feedback finite; no joint driven further beyond limits.joint_angle (a jog of a
joint beyond the limit only toward 0); |u_i| <= the reduced rate (MANUAL_RATE_FRACTION x limits.joint_rate);
a time bound (home: HOME_TIMEOUT_S beyond what the limit needs at the rate).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MANUAL_RATE_FRACTION = 0.25  # home / jog rates are at most this fraction of limits.joint_rate
HOME_TOL_RAD = 0.01  # home is done when every |phi_i| is below this [rad]
HOME_BAND_RAD = 0.05  # within this of 0 the home rate falls in proportion to phi (no chatter) [rad]
HOME_TIMEOUT_S = 2.0  # home stops when not done this long after the limit / rate [s]


@dataclass(frozen=True)
class ManualContext:
    n: int
    rate_max: float  # [rad/s] the reduced rate
    joint_angle_max: float  # [rad] limits.joint_angle

    @classmethod
    def from_build(cls, build) -> "ManualContext":
        return cls(n=build.n, rate_max=MANUAL_RATE_FRACTION * float(build.joint_rate_max),
                   joint_angle_max=float(build.joint_angle_max))


@dataclass(frozen=True)
class ManualStep:
    u_phi: np.ndarray  # (n,) joint rates [rad/s]
    done: str = ""  # why the motion ended normally ('' while it goes on)
    stop: str = ""  # why a guard ended it ('' if none)


def home_timeout(ctx: ManualContext, rate: float) -> float:
    """The longest a home may take [s]: from the limit to 0 at `rate`, plus HOME_TIMEOUT_S."""
    return ctx.joint_angle_max / rate + HOME_TIMEOUT_S


def step(ctx: ManualContext, spec: dict, phi, t: float) -> ManualStep:
    """One tick of the manual motion `spec` (the validated home / jog arguments plus "verb")."""
    zero = np.zeros(ctx.n)
    phi = np.asarray(phi, dtype=float)
    if phi.shape != (ctx.n,) or not np.isfinite(phi).all():
        return ManualStep(zero, stop="joint feedback missing or non-finite")
    if spec.get("verb") == "home":
        return _home(ctx, spec, phi, t)
    return _jog(ctx, spec, phi, t)


def _home(ctx: ManualContext, spec: dict, phi: np.ndarray, t: float) -> ManualStep:
    rate = min(float(spec.get("rate", ctx.rate_max)), ctx.rate_max)
    if float(np.abs(phi).max()) < HOME_TOL_RAD:
        return ManualStep(np.zeros(ctx.n), done=f"home reached (every |phi_i| < {HOME_TOL_RAD} rad)")
    if t > home_timeout(ctx, rate):
        i = int(np.argmax(np.abs(phi)))
        return ManualStep(np.zeros(ctx.n), stop=f"home not reached in {t:.1f} s: joint {i + 1} at {phi[i]:+.3f} rad "
                                                f"(blocked joint?)")
    u = np.clip(-phi * (rate / HOME_BAND_RAD), -rate, rate)  # toward 0, proportional inside the band
    return ManualStep(u)


def _jog(ctx: ManualContext, spec: dict, phi: np.ndarray, t: float) -> ManualStep:
    j = int(spec["joint"]) - 1
    rate = math.copysign(min(abs(float(spec["rate"])), ctx.rate_max), float(spec["rate"]))
    if t >= float(spec["duration"]):
        return ManualStep(np.zeros(ctx.n), done=f"jog of joint {j + 1} done ({spec['duration']:g} s)")
    if abs(phi[j]) >= ctx.joint_angle_max and rate * phi[j] > 0:
        return ManualStep(np.zeros(ctx.n), stop=outward(ctx, j, phi[j]))
    u = np.zeros(ctx.n)
    u[j] = rate
    return ManualStep(u)


def outward(ctx: ManualContext, j: int, phi_j: float) -> str:
    """Why a jog of joint j (0-based) at phi_j in that direction is refused."""
    return (f"jog would drive joint {j + 1} further beyond the limit (at {phi_j:+.3f} rad, limit "
            f"±{ctx.joint_angle_max:g} rad): jog it toward 0")


__all__ = ["MANUAL_RATE_FRACTION", "HOME_TOL_RAD", "ManualContext", "ManualStep", "home_timeout", "step", "outward"]
