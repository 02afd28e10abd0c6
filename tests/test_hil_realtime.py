"""A real-time run: the daemon's own fixed-rate loop on the monotonic clock, timing reported next to cyclictest."""
import shutil

import pytest

from hil.runner import HilRun, RunOptions

pytestmark = pytest.mark.hil


def test_realtime_run_reports_timing():
    run = HilRun("paper", RunOptions(clock="realtime", duration=4.0, progress=False))
    m = run.run()
    rate = run.build.rate_hz
    # the loop ran at its rate (missed periods are skipped, never bunched)
    assert m["ticks"] >= 0.6 * 4.0 * rate
    assert m["ticks"] + m["skipped"] <= (4.0 + 3.0) * rate
    lat = m["lateness_us"]
    assert 0.0 <= lat["p50"] <= lat["p99"] <= lat["max"]
    assert lat["p50"] > 0.0  # wall-clock lateness, not the stepped clock's zero
    assert m["pose_to_can_us"]["p50"] > 0.0
    assert m["tick_us"]["p50"] > 0.0
    if shutil.which("cyclictest"):
        c = m["cyclictest_us"]
        assert 0.0 < c["p50"] <= c["p99"] <= c["max"]
        assert m["cyclictest"]["samples"] > 0.5 * 4.0 * rate
    else:
        assert "cyclictest_error" in m
    # the run itself: on this VM the host steals the CPU for up to ~160 ms, which may trip the daemon's
    # feedback / pose timeouts; whatever happened must be a clean, reported state
    assert m["final_state"] in ("RUNNING", "STOPPED", "FAULT")
    if m["final_state"] != "RUNNING":
        assert m["stop_reason"] or m["fault_reason"]
    else:
        assert m["collisions"] == 0 and m["head_error_max_m"] < 0.02
