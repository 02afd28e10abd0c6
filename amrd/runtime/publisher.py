"""The telemetry document, built off the loop thread.

The tick hands over a snapshot (`telemetry.snapshot`: references to the values of this tick, no copies of
what the tick replaces anyway, no statistics); a thread of its own builds the document from it
(`telemetry.telemetry_doc`, with the rings' percentiles) and gives it to the NetPort: to its
`publish_state_now` where it has one (the zenoh link: encoded and sent on this thread), else to
`publish_state` (the link's publisher thread encodes and sends it). A snapshot the thread has not taken yet
when the next one comes is replaced
(the latest counts; `dropped` and the daemon's counter `telemetry_coalesced` count the replaced ones). A
document's `seq` numbers the documents built here, one after the other: a replaced snapshot takes no
number, so a gap in `seq` on a subscriber is a document built and given to the NetPort that did not arrive
(the NetPort's queue full, zenoh's congestion drop, the link), never one coalesced here. The statistics — the rings' percentiles
(`timing.lateness_us`, `timing.tick_us`) and the tick's split (`timing.tick_split`,
amrd.runtime.ticksplit) — are computed here at most once every `split_every_s` (1 s) and carried in every
document until the next computation; the counters (ticks, overruns, skipped) are every document's own.

The path ahead (event 'plan', every telemetry.PLAN_EVERY_S while RUNNING) is sampled here too: the tick
hands over the trajectory and the controller time (`hand_plan`), this thread samples it (`telemetry.plan_detail`:
150 evaluations of w_d, about 0.5 ms, once every 5 s: a tick of its own at 500 Hz) and gives the detail to
the daemon's `emit` (its `_event`). A plan not taken yet when the next comes is replaced.

Without the thread (`start()` not called: lock-step and direct `tick()` calls), `hand()` and `hand_plan()`
build and publish at once, on the caller's thread, so a caller that ticks gets the documents of that tick.
"""
from __future__ import annotations

import threading
import time

from amrd.runtime import telemetry as tm
from amrd.runtime.ticksplit import compact


class Wake:
    """The loop thread's signal to the publisher's thread: a binary semaphore on one lock, held while there is
    nothing to do. `set()` is one lock release (a futex wake when the thread waits), half the cost of
    threading.Event.set (its Condition's Python code) when the tick that calls it finds its caches cold: 19
    against 38 µs after 10 ms of sleep on this VM. Several set() before a wait() count as one."""

    def __init__(self):
        self._lock = threading.Lock()
        self._lock.acquire()

    def set(self) -> None:
        try:
            self._lock.release()
        except RuntimeError:  # already set, not taken yet
            pass

    def wait(self, timeout: float) -> bool:
        """True when set (and cleared again), False after `timeout` seconds."""
        return self._lock.acquire(timeout=timeout)


class TelemetryPublisher:
    def __init__(self, net, counters, split, split_every_s: float = 1.0):
        self.net = net
        self.counters = counters
        self.split = split
        self.split_every_s = float(split_every_s)
        self.last: dict | None = None  # the last document built
        self.split_doc: dict | None = None
        self._split_t = -float("inf")
        self._rings = None  # the timing block's percentiles, refreshed with the split
        self._slot = None  # (snapshot, now) not taken yet
        self._plan = None  # (trajectory, t_ctrl, emit) not taken yet
        self._wake = Wake()
        self._thread: threading.Thread | None = None
        self._stop = False
        self.built = 0
        self.dropped = 0

    @property
    def native_id(self) -> int | None:
        """The thread's id for the scheduler (its policy and CPUs: amrd.runtime.realtime.helper), None unstarted."""
        t = self._thread
        return t.native_id if t is not None else None

    @property
    def threaded(self) -> bool:
        return self._thread is not None

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop = False
        self._thread = threading.Thread(target=self._main, name="amrd-telemetry", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 1.0) -> None:
        t = self._thread
        if t is None:
            return
        self._stop = True
        self._wake.set()
        t.join(timeout)
        self._thread = None
        self._flush()
        self._flush_plan()

    def hand(self, snap, now: float) -> None:
        """The loop thread: one attribute store and an event set when threaded."""
        if self._thread is None:
            self._publish(snap, now)
            return
        if self._slot is not None:
            self.dropped += 1
            self.counters["telemetry_coalesced"] += 1
        self._slot = (snap, now)
        self._wake.set()

    def hand_plan(self, trajectory, t_ctrl: float, emit) -> None:
        """The loop thread: the path ahead of `trajectory` from controller time `t_ctrl`, sampled off the loop
        and given to `emit(detail)`; at once when not threaded."""
        self._plan = (trajectory, t_ctrl, emit)
        if self._thread is None:
            self._flush_plan()
        else:
            self._wake.set()

    def _flush_plan(self) -> None:
        item, self._plan = self._plan, None
        if item is None:
            return
        trajectory, t_ctrl, emit = item
        try:
            detail = tm.plan_detail(trajectory, t_ctrl)
        except Exception as e:  # a drawing aid: never the loop's concern
            self.counters["plan_errors"] += 1
            emit(None, f"plan: {type(e).__name__}: {e}")
            return
        emit(detail, None)

    def _main(self) -> None:
        while not self._stop:
            self._wake.wait(0.5)
            self._flush()
            self._flush_plan()

    def _flush(self) -> None:
        item, self._slot = self._slot, None
        if item is not None:
            self._publish(*item)

    def _publish(self, snap, now: float) -> None:
        t = time.monotonic()
        if self._rings is None or t - self._split_t >= self.split_every_s:
            self._split_t = t
            self._rings = tm.ring_stats(snap)
            if self.split is not None:
                self.split_doc = compact(self.split.stats())
        doc = tm.telemetry_doc(snap, now, self.built + 1, self._rings)
        doc["timing"]["tick_split"] = self.split_doc
        self.last = doc
        self.built += 1
        # off the loop (threaded), a NetPort that can encode and send on this thread does (no second hop)
        put = getattr(self.net, "publish_state_now", None) if self._thread is not None else None
        try:
            (put or self.net.publish_state)(doc)
        except Exception:
            self.counters["telemetry_errors"] += 1
