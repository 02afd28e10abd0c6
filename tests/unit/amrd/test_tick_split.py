"""The tick's split (read / supervise / write / publish, wall and thread CPU): it exists, its phases add up to
the whole tick, CPU never exceeds wall, and it reaches the telemetry built off the loop thread. The figures
themselves are the benchmark's (amrd bench, the real-time HIL JSON)."""
import threading

import can
import numpy as np
import pytest

from amrd.io.links import make_daemon
from amrd.runtime.clock import MonotonicClock
from amrd.runtime.ports import NullNet
from amrd.runtime.ticksplit import KINDS, PHASES, TickSplit, kinds_text
from amrd.testing.inprocess import run_daemon_ticks
from amrd.testing.lockstep import LockStep, standin_build as make_build

# what the daemon's own bracket of the tick holds beyond the four phases: two clock reads and the ring's add
OUTSIDE_US_MEAN = 30.0


def _running(h, ticks):
    h.step(3)
    assert h.cmd("trajectory", {"type": "line", "speed": 0.02})["ok"]
    h.step()
    assert h.cmd("start")["ok"]
    h.step()
    assert h.d.state == "RUNNING"
    h.d.split.clear()
    h.step(ticks)
    assert h.d.state == "RUNNING"


@pytest.mark.realtime  # wall-clock intervals between the marks: alone, not beside another test
def test_split_adds_up_to_the_whole_tick_and_cpu_never_exceeds_wall():
    h = LockStep(make_build())
    try:
        _running(h, 150)
        d = h.d.split.durations()
        assert d["wall"].shape == (150, len(PHASES)) and d["cpu"].shape == (150, len(PHASES))
        # the phases cover the tick between its first and last mark, each tick exactly
        assert np.allclose(d["wall"].sum(axis=1), d["tick_wall"])
        assert (d["wall"] >= 0).all() and (d["cpu"] >= 0).all()
        # ... and that is the daemon's own measure of the tick, but for its bracket's bookkeeping
        assert (d["tick_wall"] <= d["tick_us_own"] + 1.0).all()
        assert d["tick_us_own"].mean() - d["tick_wall"].mean() <= OUTSIDE_US_MEAN
        # thread CPU time does not exceed wall time: on the mean of every phase (a single interval can, by
        # some ten microseconds on a VM: the scheduler's clock that the CPU time is charged on is not the
        # monotonic clock), and within 50 us on every whole tick
        assert (d["cpu"].mean(axis=0) <= d["wall"].mean(axis=0) + 1.0).all()
        assert (d["tick_cpu"] <= d["tick_wall"] + 50.0).all()
        # every phase did work: the supervisor ran the control step, the link wrote commands
        assert (d["cpu"].mean(axis=0) > 0).all()
        st = h.d.stats["tick_split_us"]
        assert st["n"] == 150 and set(PHASES) <= set(st)
        for name in (*PHASES, "tick"):
            for kind in ("wall", "cpu"):
                q = st[name][kind]
                assert 0 <= q["p50"] <= q["p99"] <= q["max"]
        doc = h.d.last_telemetry
        ts = doc["timing"]["tick_split"]
        assert ts is not None and set(PHASES) <= set(ts) and ts["tick"]["wall"]["p50"] > 0
    finally:
        h.close()


def test_a_tick_that_raises_is_left_out():
    sp = TickSplit(8)
    sp.begin()
    sp.mark()
    sp.abandon()
    for _ in PHASES:
        sp.mark()
    sp.commit(1e-4)
    assert sp.n == 0
    sp.begin()
    for _ in PHASES:
        sp.mark()
    sp.commit(1e-4)
    assert sp.n == 1 and sp.durations()["tick_us_own"][0] == 100.0


def test_ring_wraps_and_keeps_the_newest():
    sp = TickSplit(4)
    for i in range(10):
        sp.begin()
        for _ in PHASES:
            sp.mark()
        sp.commit(i * 1e-6)
    assert sp.n == 4 and sp.ticks == 10
    assert sorted(sp.durations()["tick_us_own"]) == [6.0, 7.0, 8.0, 9.0]


def _tick(sp, tags=(), us=0.0):
    """One committed tick whose wall marks are set, not read from the clock (a loaded host must not move them):
    10 us a phase, the last one `us` longer."""
    sp.begin()
    for _ in PHASES:
        sp.mark()
    for j in range(len(PHASES) + 1):
        sp._row[j] = 10_000 * j
    sp._row[len(PHASES)] += int(us * 1e3)
    sp.commit(1e-4, tags)


def test_kinds_say_what_the_tail_is_made_of():
    sp = TickSplit(512)
    for i in range(300):
        _tick(sp)
    for i in range(5):  # a few long ticks that submitted a selection, one that also published an event
        _tick(sp, ("selection_submitted",) + (("state",) if i == 0 else ()), us=500.0 + i)
    _tick(sp, ("telemetry",))
    kd = sp.kinds()
    assert kd["plain"]["n"] == 300 and kd["selection_submitted"]["n"] == 5 and kd["telemetry"]["n"] == 1
    assert kd["event"]["n"] == 1  # a tag outside KINDS counts as an event
    assert kd["selection_submitted"]["p50"] == 542.0 and kd["plain"]["p99"] == 40.0
    tail = kd["tail"]
    # 306 ticks, 5 of 540-544 us: the p99 falls between the 301st and 302nd of the sorted ticks: 4 are over it
    assert tail["n"] == 4 and tail["selection_submitted"] == 4 and tail["plain"] == 0
    assert "lift_sequence" not in kd  # a kind no tick carried is left out
    text = kinds_text(kd)
    assert "plain" in text and "selection_submitted 4" in text and text.index("plain") < text.index("telemetry")
    assert sp.stats(kinds=True)["kinds"]["plain"]["n"] == 300 and "kinds" not in sp.stats()


def test_daemon_tags_reach_the_split():
    h = LockStep(make_build())
    try:
        _running(h, 60)
        kd = h.d.stats["tick_split_us"]["kinds"]
        # the stand-in build publishes telemetry every few ticks: those ticks carry it, the others are plain
        assert kd["telemetry"]["n"] > 0 and kd["plain"]["n"] > 0
        assert kd["telemetry"]["n"] + kd["plain"]["n"] <= 60 + kd.get("event", {"n": 0})["n"]
        assert set(kd) - {"tail", "plain"} <= set(KINDS)
        # the status reply carries them, and amrctl status says what the tail is made of
        from amrd.ctl.status import status_summary

        rep = h.cmd("status")["result"]
        assert rep["tick_kinds"]["plain"]["n"] >= kd["plain"]["n"] and "over_us" in rep["tick_kinds"]["tail"]
        row = [line for line in status_summary(rep) if line.strip().startswith("tick kinds")]
        assert len(row) == 1 and "plain" in row[0] and "ticks over p99" in row[0]
    finally:
        h.close()


def test_real_time_run_builds_telemetry_on_its_own_thread():
    b = make_build()
    bus = can.Bus(interface="virtual", channel=b.can.channel)
    net = NullNet()
    d = make_daemon(b, clock=MonotonicClock(), can_bus=bus, net_port=net)
    builders = []  # the thread each document was built on, while the loop ran
    orig = d.publisher._publish

    def spy(*a):
        builders.append(threading.current_thread().name)
        orig(*a)

    d.publisher._publish = spy
    try:
        d.open()
        assert d.run(max_ticks=30) == "max_ticks"  # the loop on this thread
        during = list(builders)
    finally:
        d.close()
        bus.shutdown()
    # 30 ticks at 100 Hz, telemetry at 20 Hz: every fifth tick hands a snapshot over
    assert during and set(during) == {"amrd-telemetry"}, during
    assert d.last_telemetry["timing"]["tick_split"]["n"] > 0
    assert d.split.n == 30


@pytest.mark.parametrize("helper", [0, 1])
def test_the_publisher_does_not_inherit_the_loops_real_time_knobs(helper):
    """The loop thread runs SCHED_FIFO on its own core (realtime.sched_fifo_priority, cpu_affinity); the
    telemetry thread it hands snapshots to must not run at that priority on that core (a thread inherits its
    starter's policy and affinity), where it would hold the loop's core and the interpreter lock. With
    realtime.helper_fifo_priority it runs SCHED_FIFO below the loop, off the loop's core (ordinary load does
    not preempt it while it holds the lock); with 0, SCHED_OTHER on every CPU."""
    import os

    cpus = sorted(os.sched_getaffinity(0))
    b = make_build().with_changes(realtime={"sched_fifo_priority": 10, "cpu_affinity": [cpus[0]],
                                            "helper_fifo_priority": helper})
    bus = can.Bus(interface="virtual", channel=b.can.channel)
    d = make_daemon(b, clock=MonotonicClock(), can_bus=bus, net_port=NullNet())
    seen = []  # (policy, priority, affinity) of the publisher's thread at each document it builds
    orig = d.publisher._publish

    def spy(*a):
        if threading.current_thread().name == "amrd-telemetry":
            seen.append((os.sched_getscheduler(0), os.sched_getparam(0).sched_priority,
                         frozenset(os.sched_getaffinity(0))))
        orig(*a)

    d.publisher._publish = spy
    assert run_daemon_ticks(d, bus, 30)
    fifo = next(r for r in d.realtime_report if r["knob"] == "sched_fifo_priority")
    if not fifo["applied"]:
        pytest.skip(f"SCHED_FIFO not permitted here ({fifo['detail']}): nothing for the publisher to inherit")
    assert seen, "no document built on the publisher's thread"
    if helper == 0:
        assert all(pol == os.SCHED_OTHER for pol, _, _ in seen), seen
        assert all(aff == frozenset(cpus) for _, _, aff in seen), seen
    else:
        assert all(pol == os.SCHED_FIFO and 0 < prio < 10 for pol, prio, _ in seen), seen
        rest = frozenset(cpus[1:]) or frozenset(cpus)
        assert all(aff == rest for _, _, aff in seen), seen


@pytest.mark.parametrize("where", ["any", "loop", "others"])
def test_the_helpers_cpus_by_helper_cpus(where):
    """realtime.helper_cpus places the daemon's helper threads that take the interpreter lock: "loop" on the
    control thread's CPUs (cpu_affinity), "others" on the rest, "any" as started (every CPU); the report says
    which thread went where."""
    import os

    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        pytest.skip("one CPU: nothing to place")
    b = make_build().with_changes(realtime={"cpu_affinity": [cpus[0]], "helper_cpus": where})
    bus = can.Bus(interface="virtual", channel=b.can.channel)
    d = make_daemon(b, clock=MonotonicClock(), can_bus=bus, net_port=NullNet())
    seen = []
    orig = d.publisher._publish

    def spy(*a):
        if threading.current_thread().name == "amrd-telemetry":
            seen.append(frozenset(os.sched_getaffinity(0)))
        orig(*a)

    d.publisher._publish = spy
    assert run_daemon_ticks(d, bus, 30)
    assert seen, "no document built on the publisher's thread"
    want = {"any": frozenset(cpus), "loop": frozenset(cpus[:1]), "others": frozenset(cpus[1:])}[where]
    assert set(seen) == {want}, seen
    r = next(r for r in d.realtime_report if r["knob"] == "helper_cpus" and r["thread"] == "amrd-telemetry")
    assert r["applied"] == (where != "any"), r
    assert bool(r["requested"]) == (where != "any"), r  # the default is not a request: no 'not applied' event
    if where != "any":
        assert str(sorted(want)) in r["detail"], r


def test_stats_are_each_series_own_figures():
    """stats() computes every series at once: each phase's, and the whole tick's, p50 / p99 / max / mean are
    those of its own column of durations() (the telemetry thread's split, the status reply)."""
    sp = TickSplit(size=64)
    rng = np.random.default_rng(3)
    for k in range(100):  # wraps: the newest 64 rows
        sp.begin()
        r = sp._row
        base = int(rng.integers(1, 10**6))
        for j in range(len(PHASES) + 1):  # marks as the loop's clocks would take them, rising
            r[j] = base + j * int(rng.integers(1, 5000))
            r[len(PHASES) + 1 + j] = base + j * int(rng.integers(1, 4000))
        sp._k = len(PHASES) + 1
        sp.commit(float(rng.random()) * 1e-3)
    d = sp.durations()
    st = sp.stats()
    assert st["n"] == 64

    def own(x):
        return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(x.max()),
                "mean": float(x.mean())}

    for j, name in enumerate(PHASES):
        assert st[name] == {"wall": own(d["wall"][:, j]), "cpu": own(d["cpu"][:, j])}, name
    assert st["tick"] == {"wall": own(d["tick_wall"]), "cpu": own(d["tick_cpu"]), "own": own(d["tick_us_own"])}
    empty = TickSplit().stats()
    assert empty["n"] == 0 and empty["read"]["wall"] == {"p50": 0.0, "p99": 0.0, "max": 0.0, "mean": 0.0}
