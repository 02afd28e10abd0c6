"""The cold-cache probe (amrd.bench.coldcache): each way does what its name says, in its own column."""
import os
import time

from amrd.bench.coldcache import cold_cache, cold_cache_text


class _Recency:
    """A call whose cost grows with the time since its last call (a stand-in for an evicted cache): it
    busy-waits a tenth of that gap."""

    def __init__(self):
        self.last = time.perf_counter()

    def __call__(self):
        now = time.perf_counter()
        end = now + 0.1 * (now - self.last)
        while time.perf_counter() < end:
            pass
        self.last = time.perf_counter()


def test_each_way_waits_its_period_before_the_call_and_the_warm_way_does_not():
    keep = os.sched_getaffinity(0)
    cc = cold_cache(reps=10, periods=(0.001, 0.004), probes={"fake": _Recency()})
    assert os.sched_getaffinity(0) == keep  # restored
    r = cc["fake"]
    assert set(r) == {"warm", "sleep_1ms", "sleep_4ms", "spin_4ms"}
    assert cc["samples"] == 10
    assert r["warm"]["p50"] < 50.0  # right after the last call: ~0.1 x the bookkeeping between two calls
    # a tenth of the gap: ~100 us after 1 ms, ~400 us after 4 ms (sleep or spin alike)
    assert 80.0 < r["sleep_1ms"]["p50"] < r["sleep_4ms"]["p50"]
    assert 320.0 < r["sleep_4ms"]["p50"] and 320.0 < r["spin_4ms"]["p50"]
    assert r["sleep_4ms"]["cold_over_warm"] > 5
    text = cold_cache_text(cc)
    assert len(text) == 1 and text[0].startswith("fake ") and "sleep 4ms" in text[0] and "spin 4ms" in text[0]


def test_the_tick_probes_run_and_report_both_calls():
    cc = cold_cache(reps=5, periods=(0.001,))
    assert {"step", "numpy"} <= set(cc)
    for name in ("step", "numpy"):
        assert cc[name]["warm"]["p50"] > 0 and cc[name]["sleep_1ms"]["p50"] > 0
