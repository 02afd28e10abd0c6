"""The loop-stall guard (docs/design.md §Guards): the daemon's own timing, not a CAN or node fault.

    s = stall_s(prev_now, now, period)           # how much later than one period this tick woke [s]
    reason = verdict(state, s, limit_s)          # "loop stalled N ms (...)" while RUNNING, else None

A tick normally follows the previous one by one period; the excess is the time the robot ran on the
previous command with nobody looking (a host that stopped the whole machine, a stepped clock that
jumped). The excess is measured between consecutive ticks rather than against the loop's deadline, so
it is the same figure whether the ticks come from `FixedRateLoop` (real time) or from a caller stepping
the clock (lock-step): in both a jump of the clock past several periods is the stall. Past
`safety.loop_stall_s` while RUNNING the daemon makes a controlled stop. The nodes' own command / Sync
timeouts (firmware_protocol) are unchanged: on a real robot they, not the daemon, catch a host that
never wakes.
"""
from __future__ import annotations

import math

GUARD = "loop_stall"


def stall_s(prev_now: float | None, now: float, period: float) -> float:
    """now - prev_now - period, floored at 0; 0 on the first tick (no previous one)."""
    if prev_now is None or not math.isfinite(prev_now) or not math.isfinite(now):
        return 0.0
    return max(0.0, now - prev_now - period)


def verdict(state: str, stall: float, limit_s: float | None) -> str | None:
    """The controlled stop's reason when RUNNING and the stall exceeds `limit_s` (None: disabled)."""
    if state != "RUNNING" or limit_s is None or not stall > limit_s:
        return None
    return f"loop stalled {stall * 1e3:.0f} ms (safety.loop_stall_s {limit_s * 1e3:.0f} ms)"


__all__ = ["GUARD", "stall_s", "verdict"]
