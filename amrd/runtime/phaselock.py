"""Phase-locking the control tick to the pose stream (build: realtime.phase_lock, off by default).

Why: a pose that arrives just after a tick waits almost a period for the next one; with the mocap and the
loop at the same rate on independent clocks the wait is a fixed fraction of the period that depends on
when each started (uniform over [0, period) from run to run: about half a period on average, the pose->CAN
p50 of 5-6 ms at 100 Hz).

How: the loop keeps absolute deadlines t0 + k*period + phi (`FixedRateLoop`); after each tick it asks
`PhaseLock.update(t0, period, phi)` for the next phi. The lock takes the arrival time a of the newest pose
(its receipt on the loop's clock, `source()`), the wanted phase is a + margin modulo the period, and phi
moves toward it by
    phi <- phi + clip(gain * wrap(a + margin - t0 - phi), -max_step, +max_step)
where wrap() maps to [-period/2, period/2). The step is bounded, so the interval between two ticks stays
within period +- max_step: never two ticks bunched, never a skipped deadline because of the lock. The
gain averages the arrival jitter (each pose moves phi by a fraction of its own error).

`pin(phase)` steers to a fixed phase instead (same bounded steps): the A/B measurement's "without" blocks
(`python -m hil.studies.phase_ab`) use it to place the tick at a chosen phase of the pose stream.
"""
from __future__ import annotations

from typing import Callable


def wrap(x: float, period: float) -> float:
    """x modulo period, in [-period/2, period/2)."""
    return (x + 0.5 * period) % period - 0.5 * period


def step(phi: float, target: float, period: float, gain: float, max_step: float) -> float:
    """One bounded step of phi toward the phase `target` (both in seconds, modulo `period`)."""
    e = wrap(target - phi, period)
    d = max(-max_step, min(max_step, gain * e))
    return phi + d


class PhaseLock:
    """`source()` -> the loop-clock time of the newest pose's receipt (None / 0: none yet)."""

    def __init__(self, source: Callable[[], float | None], margin_s: float = 0.0005, gain: float = 0.2,
                 max_step_s: float = 0.0002):
        if not (margin_s >= 0 and 0 < gain <= 1 and max_step_s > 0):
            raise ValueError(f"phase lock: margin_s >= 0, 0 < gain <= 1, max_step_s > 0 (got {margin_s}, {gain}, "
                             f"{max_step_s})")
        self.source = source
        self.margin = float(margin_s)
        self.gain = float(gain)
        self.max_step = float(max_step_s)
        self.enabled = True
        self._pinned: float | None = None
        self._last = None
        self.updates = 0  # poses that moved the phase
        self.arrival_error = 0.0  # the last wrap(a + margin - t0 - phi) [s]

    def pin(self, phase: float | None) -> None:
        """Steer to `phase` (s after the loop's t0 modulo the period) instead of the poses; None: the poses."""
        self._pinned = None if phase is None else float(phase)

    def update(self, t0: float, period: float, phi: float) -> float:
        if not self.enabled:
            return phi
        if self._pinned is not None:
            return step(phi, self._pinned, period, 1.0, self.max_step)
        a = self.source()
        if not a or a == self._last:
            return phi
        self._last = a
        target = a + self.margin - t0
        self.arrival_error = wrap(target - phi, period)
        self.updates += 1
        return step(phi, target, period, self.gain, self.max_step)

    def stats(self) -> dict:
        return {"enabled": self.enabled, "updates": self.updates, "arrival_error_us": self.arrival_error * 1e6,
                "margin_us": self.margin * 1e6, "max_step_us": self.max_step * 1e6}


def from_section(rt: dict, source: Callable[[], float | None]) -> PhaseLock | None:
    """The build's realtime section -> a PhaseLock, or None when realtime.phase_lock is off."""
    if not rt.get("phase_lock"):
        return None
    return PhaseLock(source, rt["phase_lock_margin_s"], rt["phase_lock_gain"], rt["phase_lock_max_step_s"])


def attach(daemon, build) -> PhaseLock | None:
    """Give `daemon.loop` the build's phase lock, fed by the receipt time of the daemon's latest pose
    (`Sample.received`, time.monotonic(): the loop's clock in real time). No-op when the option is off,
    the clock is virtual (lock-step: the simulator owns the phase), or the loop has one already."""
    loop = daemon.loop
    if getattr(loop, "phase_lock", None) is not None or getattr(daemon.clock, "virtual", False):
        return getattr(loop, "phase_lock", None)
    net = daemon.net

    def newest_pose_receipt():
        s = net.latest_pose()
        return getattr(s, "received", None) if s is not None else None

    pl = from_section(build.section("realtime"), newest_pose_receipt)
    loop.phase_lock = pl
    return pl

