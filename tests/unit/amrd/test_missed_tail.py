"""The missed periods' record (amrd.runtime.tail): one entry per overrun naming what was long (the wake-up or
the tick, and the tick's phase), counts that add up to the loop's own counters, cyclictest's verdict on each
late wake-up, and the daemon's stats carrying it."""
import time

import can
import pytest

from amrd.io.links import make_daemon
from amrd.runtime import tail
from amrd.runtime.clock import MonotonicClock, SteppedClock
from amrd.runtime.loop import FixedRateLoop
from amrd.runtime.ports import NullNet
from amrd.testing.inprocess import run_daemon_ticks
from amrd.testing.lockstep import standin_build


class LateClock(SteppedClock):
    """A stepped clock whose wake-up at the i-th sleep comes `late[i]` after the deadline."""

    def __init__(self, late: dict):
        super().__init__(0.0)
        self.late = late
        self.sleeps = 0

    def sleep_until(self, t):
        super().sleep_until(t)
        self.advance(self.late.get(self.sleeps, 0.0))
        self.sleeps += 1


def test_every_overrun_has_an_entry_naming_its_cause_and_the_counts_add_up_to_the_loops():
    P = 0.01
    work = {3: 0.035, 9: 0.012}  # long ticks: 3 skips 3 deadlines, 9 skips 1
    clock = LateClock({6: 0.027, 12: 0.0095})  # late wake-ups: 6 by 2.7 periods (skips 2), 12 by 0.95 with a
    # 1 ms tick (skips 1)
    n = [0]

    def tick():
        rec.tags.clear()  # as the daemon's tick does at its start
        clock.advance(work.get(n[0], 0.001 if n[0] == 12 else 0.0))
        rec.note("switch" if n[0] == 9 else "telemetry")
        n[0] += 1

    loop = FixedRateLoop(clock, P, tick)
    rec = tail.MissTail(P, virtual=True)
    loop.tail = rec
    loop.run(max_ticks=20)
    rep = rec.report()
    assert loop.overruns == 4 and rep["overruns"] == loop.overruns and rep["skipped"] == loop.skipped
    assert rep["periods"] == loop.overruns + loop.skipped
    assert sum(c["periods"] for c in rep["by_cause"].values()) == rep["periods"]
    assert sum(c["events"] for c in rep["by_cause"].values()) == len(rep["entries"]) == loop.overruns
    assert sum(e["missed"] for e in rep["entries"]) == rep["periods"]
    causes = [e["cause"] for e in rep["entries"]]
    assert causes == [tail.TICK, tail.WAKE, tail.TICK, tail.WAKE]
    assert [e["missed"] for e in rep["entries"]] == [4, 3, 2, 2]
    assert rep["entries"][2]["tags"] == ["switch"]  # what the long tick did
    assert rep["entries"][0]["tick_us"] == pytest.approx(35000.0) and rep["entries"][1]["late_us"] == pytest.approx(27000.0)
    assert rep["worst"][0]["tick_us"] == pytest.approx(35000.0)  # the worst ticks, longest first
    line = tail.summary(rep, loop.ticks + loop.skipped)
    assert line.startswith(f"missed {rep['periods']} of {loop.ticks + loop.skipped}: ")
    assert "5 in 2 late wake-ups" in line and "6 in 2 long ticks" in line


def test_cyclictest_names_a_host_stall_and_clears_the_host_of_the_others():
    P = 0.002
    rep = {"entries": [{"cause": tail.WAKE, "at": 10.0, "late_us": 3000.0, "tags": []},
                       {"cause": tail.WAKE, "at": 20.0, "late_us": 3000.0, "tags": []},
                       {"cause": tail.TICK, "at": 30.0, "late_us": 0.0, "tags": ["plan"]}],
           "overruns": 3, "skipped": 3, "periods": 6, "kept": 3,
           "by_cause": {tail.WAKE: {"events": 2, "periods": 4}, tail.TICK: {"events": 1, "periods": 2}},
           "long_tick_phase": {"publish": 1}}
    t = [9.999, 10.001, 10.0025, 19.999, 20.002]  # cyclictest's wake-ups: late 2.4 ms at 10 s, 50 us at 20 s
    late = [50e-6, 2.4e-3, 30e-6, 50e-6, 50e-6]
    out = tail.with_host(rep, t, late, P)
    e = out["entries"]
    assert e[0]["host"] is True and e[1]["host"] is False and "host" not in e[2]
    assert out["late_wake_up"] == {tail.HOST: 1, tail.OWN: 1}
    assert "host" not in rep["entries"][0]  # the daemon's own report is left as it was
    assert f"{tail.HOST} 1" in tail.summary(out, 1000)


def test_the_daemons_stats_carry_the_record_of_a_real_time_run():
    """A real-time run at 100 Hz whose 10th write blocks 35 ms: a long tick in the write phase, recorded with
    its split and the threads' times; whatever else the host adds, the record adds up to the loop's counters."""
    b = standin_build()
    bus = can.Bus(interface="virtual", channel=b.can.channel)
    d = make_daemon(b, clock=MonotonicClock(), can_bus=bus, net_port=NullNet())
    orig, n = d.bus.write, [0]

    def write(*a):
        n[0] += 1
        if n[0] == 10:
            d.tick_tags.append("blocked_write")
            time.sleep(0.035)
        return orig(*a)

    d.bus.write = write
    assert run_daemon_ticks(d, bus, 25)
    rep = d.stats["missed"]
    assert rep["overruns"] == d.loop.overruns >= 1 and rep["skipped"] == d.loop.skipped
    assert sum(c["periods"] for c in rep["by_cause"].values()) == d.loop.overruns + d.loop.skipped
    assert all(e["cause"] in tail.CAUSES for e in rep["entries"])
    blocked = [e for e in rep["entries"] if "blocked_write" in e["tags"]]
    assert len(blocked) == 1, rep["entries"]
    e = blocked[0]
    assert e["cause"] == tail.TICK and e["phase"] == "write" and e["missed"] >= 4
    w, c = e["split"]["write"]
    assert w >= 30000.0 and c < w / 2  # the write waited (slept): wall far above the loop thread's CPU
    assert "threads" in e and "loop_sched_ms" in e and e["state"] == "IDLE"
    assert rep["worst"][0]["tick_us"] >= e["tick_us"]  # (the host may add a longer one)


def test_thread_clocks_baseline_unparsed_and_the_increase_at_a_miss():
    """The periodic baseline only reads (delta=False: None); the sample at a miss gives each thread's increase
    since it: a 30 ms busy spin of this thread shows as at least ~30 ms on a CPU."""
    import threading

    s = tail.ThreadSched()
    assert s.sample(time.monotonic(), delta=False) is None
    assert s.sample(time.monotonic(), delta=False) is None  # a baseline again, never parsed
    me = threading.get_native_id()
    end = time.thread_time() + 0.03
    while time.thread_time() < end:
        pass
    d = s.sample(time.monotonic())
    assert d is not None and me in d
    run, wait = d[me]
    assert run >= 25e6 and wait >= 0
    assert all(r >= 0 and w >= 0 for r, w in d.values())
