"""The loop-stall guard's decision (amrd.runtime.stall, pure) and its place in the daemon's tick."""
import pytest

from amrd.runtime import stall


def test_stall_is_the_gap_beyond_one_period():
    assert stall.stall_s(None, 5.0, 0.01) == 0.0  # the first tick has nothing to be late against
    assert stall.stall_s(1.0, 1.01, 0.01) == pytest.approx(0.0, abs=1e-12)
    assert stall.stall_s(1.0, 1.005, 0.01) == 0.0  # early is not negative
    assert stall.stall_s(1.0, 1.16, 0.01) == pytest.approx(0.15)


def test_verdict_only_while_running_and_past_the_limit():
    assert stall.verdict("RUNNING", 0.15, 0.1) == "loop stalled 150 ms (safety.loop_stall_s 100 ms)"
    assert stall.verdict("RUNNING", 0.1, 0.1) is None  # not past it
    assert stall.verdict("STOPPED", 0.5, 0.1) is None
    assert stall.verdict("IDLE", 0.5, 0.1) is None
    assert stall.verdict("RUNNING", 5.0, None) is None  # disabled


def test_loop_stall_s_default_is_documented_and_validated():
    from amrd.build.config import load_build
    from amrd.build.schema import ConfigError

    b = load_build("paper-n8")
    assert b.safety.loop_stall_s == pytest.approx(b.safety.feedback_timeout_s)
    assert b.with_changes(safety={"loop_stall_s": None}).safety.loop_stall_s is None
    with pytest.raises(ConfigError, match="loop_stall_s"):
        b.with_changes(safety={"loop_stall_s": -1.0})
