"""Clocks for the control loop (time is injected, docs/design.md §Time).

`MonotonicClock` is the production clock (time.monotonic, sleeps until an absolute deadline).
`SteppedClock` is virtual time for lock-step HIL and tests: its time changes only when the caller
advances it (`advance`, `set`) or when the loop "sleeps" until a deadline, which jumps time there.
Both expose: now() -> float seconds, sleep_until(t) -> None, and `virtual` (bool).
"""
from __future__ import annotations

import threading
import time


class MonotonicClock:
    """time.monotonic(); sleep_until sleeps on the remaining time, in slices so a shutdown request
    (`wake()`) interrupts it within one slice.

    `early_s` (realtime.wake_early_s; 0 = off): the sleep ends that long before the deadline and the rest is
    waited by yielding (time.sleep(0): the interpreter lock is released at every turn, so the threads that
    carry a pose are not held up) until the deadline. A timer's wake-up on a virtual machine or a busy host
    comes tens of µs late; the yielding wait takes those µs back for at most `early_s` of CPU a period."""

    virtual = False

    def __init__(self, max_slice_s: float = 0.05, early_s: float = 0.0):
        self._wake = threading.Event()
        self._slice = max_slice_s
        self.early_s = float(early_s)

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        early = self.early_s
        while True:
            dt = t - time.monotonic()
            if dt <= 0 or self._wake.is_set():
                return
            if dt > self._slice:
                self._wake.wait(self._slice)
            elif dt > early:
                time.sleep(dt - early)
            else:
                time.sleep(0)  # the last early_s: yield until the deadline

    def wake(self) -> None:
        """Make a pending sleep_until return early (thread/signal safe)."""
        self._wake.set()


class SteppedClock:
    """Virtual time that only the caller advances.

    now() returns the current virtual time; advance(dt)/set(t) move it (never backwards);
    sleep_until(t) jumps to t if t is in the future (so `Daemon.run` on a SteppedClock runs as
    fast as the CPU allows, deterministically). Thread-safe.
    """

    virtual = True

    def __init__(self, t0: float = 0.0):
        self._t = float(t0)
        self._lock = threading.Lock()

    def now(self) -> float:
        return self._t

    def advance(self, dt: float) -> float:
        if not dt >= 0:
            raise ValueError(f"SteppedClock.advance: dt must be >= 0, got {dt!r}")
        with self._lock:
            self._t += float(dt)
            return self._t

    def set(self, t: float) -> float:
        with self._lock:
            if t < self._t:
                raise ValueError(f"SteppedClock.set: time cannot go backwards ({t} < {self._t})")
            self._t = float(t)
            return self._t

    def sleep_until(self, t: float) -> None:
        with self._lock:
            if t > self._t:
                self._t = float(t)

    def wake(self) -> None:
        pass


# ---------------------------------------------------------------- wall clocks (the pose stamps' clock)
# The pose stream is stamped in UNIX time by the mocap host (docs/zenoh-api.md, "Time contract"); the
# daemon judges a stamp's age against its own UNIX time. Monotonic and wall time are kept apart: the
# loop never sleeps on wall time, and a wall-clock step (chrony slewing, an operator's `date`) only
# changes the ages of the stamps, never the loop's deadlines.

VIRTUAL_EPOCH = 1_700_000_000.0  # UNIX time of virtual t = 0 (lock-step runs in one or two processes agree)


class SystemWallClock:
    """time.time(): the host's UNIX time (synchronised with the mocap host by chrony or PTP)."""

    virtual = False

    def now(self) -> float:
        return time.time()


class TiedWallClock:
    """UNIX time that follows a (virtual) clock: `epoch + clock.now()`. Lock-step runs: the mocap
    stamps with it and the daemon judges with it, so a stamp's age is virtual time (deterministic,
    independent of how fast the host computes)."""

    def __init__(self, clock, epoch: float = VIRTUAL_EPOCH):
        self.clock = clock
        self.epoch = float(epoch)
        self.virtual = bool(getattr(clock, "virtual", False))

    def now(self) -> float:
        return self.epoch + self.clock.now()
