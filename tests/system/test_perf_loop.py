"""The loop bench's statistics (no daemon): cyclictest -v parsing with the start-up second left out, the
per-run ratios and the medians over alternating runs, /proc placement of a thread."""
import os

import pytest

from amrd.bench import cyclictest
from amrd.bench import loop_stats
from amrd.bench.support import task_placement


def test_parse_verbose_skips_the_startup_cycles():
    text = "Thread 0 Interval: 2500\n" + "".join(f"       0:{i:8d}:{1000 if i < 500 else 20:8d}\n" for i in range(1000))
    text += "T: 0 ( 7327) P:50 I:2000 C:   1000 Min:     17 Act:   33 Avg:   32 Max:     1000\n"
    lat = cyclictest.parse_verbose(text, 2000, skip_s=1.0)
    assert len(lat) == 500 and lat.max() == 20
    assert len(cyclictest.parse_verbose(text, 2000)) == 1000


def test_parse_histogram_percentiles_with_overflows():
    text = "# Histogram\n000010 000050\n000011 000000\n000020 000045\n000030 000004\n"
    text += "# Total: 000000099\n# Min Latencies: 00010\n# Avg Latencies: 00015\n# Max Latencies: 00250\n"
    text += "# Histogram Overflows: 00001\n"
    r = cyclictest.parse_histogram(text, max_us=200)
    assert (r["p50"], r["p99"], r["max"]) == (10.0, 30.0, 250.0)  # 50 of 100 samples at 10 us, 99th at 30 us
    assert r["samples"] == 100 and r["overflows"] == 1
    many = text.replace("# Histogram Overflows: 00001", "# Histogram Overflows: 00900")
    assert cyclictest.parse_histogram(many, max_us=200)["p50"] == 200.0  # among the overflows: the histogram's end
    with pytest.raises(ValueError, match="no samples"):
        cyclictest.parse_histogram("# Histogram\n000010 000000\n", max_us=200)


def _run(active, loop_p99, cyc_p99):
    return {"active": active, "state": "RUNNING", "overruns": 0, "ticks": 500, "selections": 5 * active,
            "selection_late": 0, "lateness_us": {"p99": loop_p99, "max": loop_p99}, "cyclictest_us": {"p99": cyc_p99},
            "ratio_p99_vs_cyclictest": loop_p99 / cyc_p99, "placement": {"ok": True}}


def test_summary_normalises_by_cyclictest_of_the_same_run():
    # the host's load doubles the OS latency in pairs 2 and 3; the loop follows it, selection has no effect
    runs = [_run(False, 100, 100), _run(True, 100, 100), _run(True, 400, 200), _run(False, 400, 200),
            _run(False, 800, 400), _run(True, 800, 400), _run(True, 110, 100), _run(False, 100, 100)]
    s = loop_stats.summarize_loop(runs)
    assert s["vs_cyclictest"] == pytest.approx((1.1 + 2.0) / 2)  # active ratios 1.0, 2.0, 2.0, 1.1
    assert s["selection_change"] == pytest.approx(1.55 / 1.5 - 1)  # inactive ratios 1, 2, 2, 1
    assert s["raw_p99_change"] == pytest.approx(((110 + 400) / 2) / ((100 + 400) / 2) - 1)  # raw medians
    assert s["active"]["ratio"]["min"] == pytest.approx(1.0) and s["active"]["ratio"]["max"] == pytest.approx(2.0)
    assert s["inactive"]["runs"] == s["active"]["runs"] == 4
    assert s["paired_change"]["values"] == pytest.approx([0.0, 0.0, 0.0, 0.1])
    assert s["pairs_active_worse"] == "1/4"
    assert s["placement_ok"]


def test_summary_selection_change_is_the_change_of_the_median_ratio():
    runs = [_run(False, 100, 100), _run(True, 150, 100), _run(True, 300, 200), _run(False, 200, 200)]
    s = loop_stats.summarize_loop(runs)
    assert s["vs_cyclictest"] == pytest.approx(1.5)
    assert s["selection_change"] == pytest.approx(0.5)
    assert s["raw_p99_change"] == pytest.approx(225 / 150 - 1)
    assert s["pairs_active_worse"] == "2/2"


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="needs /proc")
def test_task_placement_of_this_thread():
    t = task_placement(os.getpid(), os.getpid())
    assert len(t) == 1 and t[0]["policy"] in ("SCHED_OTHER", "SCHED_BATCH", "SCHED_FIFO", "SCHED_RR", "SCHED_IDLE")
    assert t[0]["cpus_allowed"]
    assert task_placement(2 ** 22 + 12345) == []


def test_in_selection_finds_the_ticks_the_selection_delays():
    """Synthetic run at 500 Hz: 3 selections of 10 ms; the ticks in their windows late by 5 ms (disturbed)
    or like the others (not disturbed)."""
    import numpy as np

    rng = np.random.default_rng(1)
    period = 0.002
    t = 100.0 + np.arange(5000) * period
    lat = rng.uniform(20.0, 60.0, t.size)
    submitted = {1: 101.0, 2: 103.0, 3: 105.0}
    took = {k: 0.010 for k in submitted}
    taken = {1: 101.5, 2: 103.5, 3: 105.5}
    quiet = loop_stats.in_selection(lat, t, period, submitted, took, taken)
    assert quiet["n_in"] > 3 * 6 and quiet["n_out"] + quiet["n_in"] == t.size
    assert quiet["exceed"] <= 2 and abs(quiet["change"]) < 0.05
    inside = np.zeros(t.size, dtype=bool)
    for k, t0 in submitted.items():
        inside |= (t >= t0 - period) & (t <= t0 + took[k] + loop_stats.SELECTION_MARGIN_S)
    late = lat + 5000.0 * inside
    hit = loop_stats.in_selection(late, t, period, submitted, took, taken)
    assert hit["exceed"] == int(inside.sum()) > 0
    assert hit["p50_in_us"] > 5000.0 > hit["p50_out_us"]
    assert loop_stats.in_selection(lat, t, period, {}, {}, {}) is None


def test_on_off_compares_loaded_and_idle_blocks():
    import numpy as np

    t = np.arange(0.0, 4.0, 0.002)
    lat = np.full(t.size, 50.0)
    blocks = [(0.0, 1.0, True), (1.0, 2.0, False), (2.0, 3.0, False), (3.0, 4.0, True)]
    on = (t < 1.0) | (t >= 3.0)
    lat[on] = 100.0
    r = loop_stats.on_off(lat, t, blocks)
    assert r["on"]["n"] == int(on.sum()) and r["off"]["n"] == int((~on).sum())
    assert r["on"]["p99"] == 100.0 and r["off"]["p99"] == 50.0
    assert r["p99_change"] == 1.0


def test_tick_log_records_each_ticks_wake_time_and_stays_bounded():
    from amrd.bench.loop import TickLog
    from amrd.runtime.clock import SteppedClock
    from amrd.runtime.loop import FixedRateLoop

    clock = SteppedClock(10.0)
    loop = FixedRateLoop(clock, 0.002, lambda: clock.advance(0.0005))
    log = TickLog(5)
    loop.observers.append(log)
    loop.run(max_ticks=8)
    t, late = log.values()
    assert t.tolist() == pytest.approx([10.0 + 0.002 * k for k in range(5)])
    assert late.tolist() == [0.0] * 5 and log.dropped == 3 and loop.observer_errors == 0


def test_cyclictest_wake_times_follow_the_deadlines_it_skips_after_a_stall():
    """10 ms period: a wake-up 105 ms late makes cyclictest skip the 10 deadlines already past, so the next
    cycle is 11 periods later, not 1 (index x period would be 100 ms off from then on)."""
    lat = [100.0] * 5 + [105_000.0] + [100.0] * 5
    t = cyclictest.wake_times(lat, 50.0, 10_000)
    assert t[:5] == pytest.approx([50.0 + 0.01 * (i + 1) + 1e-4 for i in range(5)])
    assert t[5] == pytest.approx(50.06 + 0.105)
    assert t[6] == pytest.approx(50.06 + 0.11 + 1e-4)  # the first deadline after the wake-up at 50.165
    assert t[10] == pytest.approx(50.06 + 0.15 + 1e-4)
    text = "".join(f"{k}:{i:8d}:{int(v):8d}\n" for i, v in enumerate(lat) for k in (0, 1))
    per = cyclictest.parse_verbose_threads(text)
    assert sorted(per) == [0, 1] and per[1].tolist() == lat
