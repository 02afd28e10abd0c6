"""The pose source's clock offset in the lock-step HIL: the paper scenario with the mocap host's clock ahead
or behind the robot's runs like the synchronised one (the offset estimate itself:
tests/unit/amrd/test_pose_clock.py)."""
import pytest

pytestmark = [pytest.mark.hil, pytest.mark.xdist_group("test_hil_mocap_clock")]  # a module-scoped HIL run: one pytest-xdist worker runs all of them


@pytest.fixture(scope="module")
def synchronised():
    """The paper scenario, 3 s, with synchronised clocks: the run every offset is compared with."""
    return _run_paper(0.0)


def _run_paper(offset: float):
    from hil.run.runner import HilRun, RunOptions
    from hil.run.scenario import load_scenario

    sc = load_scenario("paper")
    sc.mocap.clock_offset_s = offset
    run = HilRun(sc, RunOptions(duration=3.0, progress=False))
    m = run.run()
    return m, run.daemon.last_telemetry["pose_clock"], dict(run.daemon.counters)


@pytest.mark.parametrize("offset", [2.0, -2.0])
def test_hil_mocap_clock_offset_runs_like_a_synchronised_one(offset, synchronised):
    """The paper scenario in the lock-step HIL with the mocap host's clock 2 s ahead / behind the robot's:
    the same motion as with synchronised clocks, no pose refused, the offset in the telemetry."""
    m0, _, _ = synchronised
    m1, pc1, c1 = _run_paper(offset)
    assert m1["final_state"] == "RUNNING" and not m1["trips"]
    assert m1["events"].get("pose_not_fresh", 0) == 0 and c1.get("pose_stale_stamp", 0) == 0
    assert c1.get("pose_future_stamp", 0) == 0
    assert m1["head_error_max_m"] == pytest.approx(m0["head_error_max_m"], rel=0.05, abs=1e-3)
    assert pc1["offset_s"] == pytest.approx(-offset, abs=0.02)
