"""The fixed-rate loop on a SteppedClock: absolute deadlines, overruns, skipped periods, bounds."""
import pytest

from amrd.runtime.clock import MonotonicClock, SteppedClock
from amrd.runtime.loop import FixedRateLoop, Ring


def make(period=0.01, work=None):
    clock = SteppedClock(5.0)
    starts = []

    def tick():
        starts.append(clock.now())
        if work:
            clock.advance(work(len(starts)))

    return clock, FixedRateLoop(clock, period, tick), starts


def test_deadlines_are_absolute_no_drift():
    clock, loop, starts = make(work=lambda i: 0.003)
    assert loop.run(max_ticks=1000) == "max_ticks"
    assert len(starts) == 1000
    # every tick starts exactly on t0 + k*period (no accumulation of the 3 ms of work)
    for k, t in enumerate(starts):
        assert t == pytest.approx(5.0 + k * 0.01, abs=1e-9)
    assert loop.overruns == 0 and loop.skipped == 0
    assert loop.lateness.stats()["max"] == pytest.approx(0.0, abs=1e-9)


def test_overrun_skips_missed_periods_never_bunches():
    # tick 3 takes 35 ms: deadlines at +30, +40, +50, +60 ms pass -> the next tick is at +70 ms
    clock, loop, starts = make(work=lambda i: 0.035 if i == 3 else 0.001)
    loop.run(max_ticks=6)
    rel = [round((t - 5.0) * 1000) for t in starts]
    assert rel == [0, 10, 20, 60, 70, 80]
    assert loop.overruns == 1
    assert loop.skipped == 3
    # no two ticks closer than one period: periods are skipped, never bunched
    assert min(b - a for a, b in zip(starts, starts[1:])) >= 0.01 - 1e-9


def test_overrun_ending_exactly_between_deadlines():
    clock, loop, starts = make(work=lambda i: 0.015 if i == 1 else 0.0)
    loop.run(max_ticks=3)
    assert [round((t - 5.0) * 1000) for t in starts] == [0, 20, 30]
    assert loop.overruns == 1 and loop.skipped == 1  # the +10 ms deadline was dropped


def test_bounded_by_until_and_stop():
    clock, loop, starts = make()
    assert loop.run(until=5.0 + 0.095) == "until"
    assert len(starts) == 10
    clock, loop, starts = make()
    assert loop.run(max_ticks=100, should_stop=lambda: len(starts) >= 7) == "stopped"
    assert len(starts) == 7
    clock2, loop2, s2 = make()
    loop2.request_stop()
    assert loop2.run(max_ticks=5) == "stopped" and not s2


def test_lateness_measured_on_monotonic_clock():
    loop = FixedRateLoop(MonotonicClock(), 0.002, lambda: None)
    assert loop.run(max_ticks=50) == "max_ticks"
    st = loop.stats()
    assert st["ticks"] == 50
    assert st["lateness_us"]["n"] == 50 and st["lateness_us"]["p50"] >= 0.0
    assert st["lateness_us"]["max"] >= st["lateness_us"]["p99"] >= st["lateness_us"]["p50"]


def test_ring_is_fixed_size_and_keeps_global_max():
    r = Ring(8)
    for x in range(100):
        r.add(float(x))
    assert len(r) == 8
    assert sorted(r.values().tolist()) == [float(x) for x in range(92, 100)]
    r.add(-1.0)
    assert r.stats()["max"] == 99.0
    assert Ring(4).stats() == {"p50": 0.0, "p99": 0.0, "max": 0.0, "n": 0}


def test_stepped_clock_only_caller_advances():
    c = SteppedClock(1.0)
    assert c.now() == 1.0
    c.advance(0.5)
    assert c.now() == 1.5
    c.sleep_until(1.2)  # in the past: no change
    assert c.now() == 1.5
    c.sleep_until(2.0)
    assert c.now() == 2.0
    with pytest.raises(ValueError):
        c.set(1.0)
    with pytest.raises(ValueError):
        c.advance(-1)


def test_observers_get_every_tick_and_a_raising_one_is_counted():
    clock, loop, starts = make(work=lambda i: 0.004 if i == 2 else 0.001)
    seen = []
    loop.observers += [lambda start, late, dur: seen.append((start, late, dur)), lambda *a: 1 / 0]
    assert loop.run(max_ticks=4) == "max_ticks"
    assert [s for s, _, _ in seen] == starts  # the wake time of each tick
    assert [d for _, _, d in seen] == pytest.approx([0.001, 0.004, 0.001, 0.001])
    assert all(late == 0.0 for _, late, _ in seen)  # the stepped clock wakes on time
    assert loop.ticks == 4 and loop.observer_errors == 4


def test_period_validation():
    with pytest.raises(ValueError):
        FixedRateLoop(SteppedClock(), 0.0, lambda: None)



class _FakeTime:
    """time.monotonic / time.sleep on a virtual clock: a sleep lasts what was asked plus `late` (the timer's
    wake-up lateness), a yield (sleep(0)) lasts `turn`."""

    def __init__(self, late: float, turn: float = 1e-5):
        self.t, self.late, self.turn, self.calls = 100.0, late, turn, []

    def monotonic(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.calls.append(s)
        self.t += s + self.late if s > 0 else self.turn


def test_wake_early_sleeps_to_early_s_before_the_deadline_then_yields_until_it(monkeypatch):
    """realtime.wake_early_s: one sleep ending early_s before the deadline, then yields (time.sleep(0), the
    interpreter lock released each turn) up to the deadline, never returning before it; 0: one sleep, late."""
    from amrd.runtime import clock as clock_mod

    for early, late in ((50e-6, 20e-6), (50e-6, 80e-6), (0.0, 20e-6)):
        ft = _FakeTime(late)
        monkeypatch.setattr(clock_mod, "time", ft)
        c = MonotonicClock(early_s=early)
        t = ft.t + 0.006
        c.sleep_until(t)
        assert ft.t >= t
        assert ft.calls[0] == pytest.approx(0.006 - early)  # the one real sleep ends early_s before the deadline
        assert all(s == 0 for s in ft.calls[1:])
        if early > late:  # woken before the deadline: yields up to it, no later than one turn
            assert len(ft.calls) > 1 and ft.t - t <= ft.turn + 1e-12
        else:  # woken at or past it (or no early wake): nothing more
            assert len(ft.calls) == 1 and ft.t - t == pytest.approx(late - early)
