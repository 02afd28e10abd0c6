"""Fixed-rate loop on absolute deadlines.

Deadline k is t0 + k·period + phi (never "now + period", so there is no drift); phi is 0 unless a
`phase_lock` (amrd.runtime.phaselock) moves it after each tick by a bounded step, which shifts the
phase of the grid without giving up absolute deadlines. After each tick:
  * if the tick ended after the next deadline, that is an overrun (counted);
  * every deadline that has already passed is skipped (counted in `skipped`), the loop resumes at
    the first deadline still in the future — periods are never bunched to catch up;
  * the wake-up lateness (wake time − deadline) and the tick duration go into fixed-size rings,
    from which p50/p99/max are computed on demand;
  * `tail` (amrd.runtime.tail.MissTail or None) gets every tick's deadline, wake-up and end and the
    deadlines skipped after it (-1: no overrun): the record of what each missed period was;
  * each of `observers` is called with (wake time, lateness, tick duration) [s, the loop's clock]:
    measurements that need every tick (the bench's wake times) without replacing the rings. An
    observer that raises is counted in `observer_errors` and the loop goes on.
The loop is bounded by `max_ticks` and/or `until` (clock time) and by a stop predicate.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np


class Ring:
    """Fixed-size ring of floats with percentile statistics (no allocation per sample). A sample is stored
    through a memoryview of the array (half the cost of numpy's item store, and none of numpy's code on the
    loop thread); the array's pages are mapped lazily, as they are written."""

    def __init__(self, size: int = 4096):
        self._a = np.zeros(int(size))
        self._m = memoryview(self._a)
        self._size = int(size)
        self._n = 0
        self._i = 0
        self.max_all = 0.0  # max over the whole run, not only the ring

    def add(self, x: float) -> None:
        i = self._i
        self._m[i] = x if type(x) is float else float(x)
        i += 1
        self._i = 0 if i == self._size else i
        if self._n < self._size:
            self._n += 1
        if x > self.max_all:
            self.max_all = x

    def __len__(self) -> int:
        return self._n

    def values(self) -> np.ndarray:
        return self._a[: self._n].copy()

    def stats(self, scale: float = 1.0) -> dict:
        if self._n == 0:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0, "n": 0}
        p50, p99 = np.percentile(self._a[: self._n], (50, 99))
        return {"p50": float(p50) * scale, "p99": float(p99) * scale, "max": float(self.max_all) * scale, "n": self._n}

    def clear(self) -> None:
        self._n = self._i = 0
        self.max_all = 0.0


class FixedRateLoop:
    """Runs `tick()` at `period` seconds on `clock` (an object with now() and sleep_until(t)).

    Counters: ticks, overruns (tick ended after the next deadline), skipped (deadlines dropped).
    Rings: lateness (s), tick duration (s). Observers: callables (start, lateness, duration) -> None,
    called on the loop's thread after every tick (keep them cheap).
    """

    def __init__(self, clock, period: float, tick: Callable[[], None], ring_size: int = 4096):
        if not (period > 0 and math.isfinite(period)):
            raise ValueError(f"period must be a positive number, got {period!r}")
        self.clock = clock
        self.period = float(period)
        self.tick = tick
        self.ticks = 0
        self.overruns = 0
        self.skipped = 0
        self.lateness = Ring(ring_size)
        self.tick_time = Ring(ring_size)
        self.observers: list[Callable[[float, float, float], None]] = []
        self.observer_errors = 0
        self.phase_lock = None  # amrd.runtime.phaselock.PhaseLock or None
        self.tail = None  # amrd.runtime.tail.MissTail or None: the missed periods' record
        self.phase = 0.0  # phi [s]: the grid's shift
        self._stop = False
        self.last_tick_end = None  # clock time of the end of the last tick

    def request_stop(self) -> None:
        self._stop = True
        wake = getattr(self.clock, "wake", None)
        if wake:
            wake()

    @property
    def stopping(self) -> bool:
        return self._stop

    def run(self, max_ticks: int | None = None, until: float | None = None,
            should_stop: Callable[[], bool] | None = None) -> str:
        """Returns the reason it ended: 'max_ticks', 'until' or 'stopped'."""
        clock = self.clock
        t0 = clock.now()
        k = 0
        done = 0
        while True:
            if self._stop or (should_stop is not None and should_stop()):
                return "stopped"
            if max_ticks is not None and done >= max_ticks:
                return "max_ticks"
            deadline = t0 + k * self.period + self.phase
            if until is not None and deadline > until:
                return "until"
            clock.sleep_until(deadline)
            if self._stop:
                return "stopped"
            start = clock.now()
            late = max(0.0, start - deadline)
            self.lateness.add(late)
            self.tick()
            end = clock.now()
            self.last_tick_end = end
            self.tick_time.add(end - start)
            for ob in self.observers:
                try:
                    ob(start, late, end - start)
                except Exception:  # a measurement must never take the loop down
                    self.observer_errors += 1
            self.ticks += 1
            done += 1
            if self.phase_lock is not None:
                try:
                    self.phase = self.phase_lock.update(t0, self.period, self.phase)
                except Exception:  # like an observer: the lock must never take the loop down
                    self.observer_errors += 1
            nxt = t0 + (k + 1) * self.period + self.phase
            if end > nxt:
                self.overruns += 1
                # resume at the first deadline still in the future; the ones in between are skipped
                k_new = int(math.floor((end - t0 - self.phase) / self.period)) + 1
                dropped = k_new - (k + 1)
                self.skipped += dropped
                k = k_new
            else:
                dropped = -1
                k += 1
            if self.tail is not None:
                try:
                    self.tail.after(deadline, start, end, dropped)
                except Exception:  # like an observer: the record must never take the loop down
                    self.observer_errors += 1

    def stats(self) -> dict:
        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "skipped": self.skipped,
            "lateness_us": self.lateness.stats(1e6),
            "tick_us": self.tick_time.stats(1e6),
            **({"phase_lock": {**self.phase_lock.stats(), "phase_us": self.phase * 1e6}} if self.phase_lock else {}),
        }
