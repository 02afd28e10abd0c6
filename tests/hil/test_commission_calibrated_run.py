"""The proof that commissioning's calibration works: a miswired robot (swapped node ids, a reversed
yaw encoder, a yaw zero offset, a backwards wheel) runs the paper scenario through the unchanged daemon, in
lock-step, like the correctly wired robot once the calibration that commissioning wrote for it is in its build;
without that calibration the same run stops or collides."""
import pytest

pytest.importorskip("pymunk")

from hil.world import miswire
from hil.studies.commission import commission
from hil.run.runner import HilRun, RunOptions
from hil.run.scenario import load_scenario

# the correct robot's run is tests/hil/conftest.py's paper_runs("smooth") (the paper build's controller), shared
# with test_hil_paper.py on one pytest-xdist worker; the miswired robot's runs are shared by this module's tests
pytestmark = [pytest.mark.hil, pytest.mark.slow, pytest.mark.xdist_group("paper_runs")]

SPEC = "swap:2/3,invert:4,offset:5/0.05,wheel:6"
SC = load_scenario("paper")
MIS = miswire.parse(SPEC, SC.build.n)
_RUNS: dict = {}


def paper(paper_runs, name: str) -> dict:
    """The paper scenario's metrics for the correct robot, the miswired one with / without its calibration.
    The uncalibrated run ends when the daemon stops (RunOptions.end_on_stop): it never restarts in lock-step,
    and a run that does not stop goes on to the scenario's end."""
    if name == "correct":
        assert SC.controller == "smooth"
        return paper_runs("smooth")[1]
    if name not in _RUNS:
        if name == "calibrated":
            cal = commission(SC.build, MIS)["calibration"]
            assert cal["verified"], cal["unverified"]
            opts = RunOptions(progress=False, miswire=MIS, build_changes={"calibration": cal})
        else:
            opts = RunOptions(progress=False, miswire=MIS, end_on_stop=True)
        _RUNS[name] = HilRun(SC, opts).run()
    return _RUNS[name]


def test_miswired_robot_with_commissioned_calibration_runs_like_the_correct_robot(paper_runs):
    ok, cal = paper(paper_runs, "correct"), paper(paper_runs, "calibrated")
    assert ok["final_state"] == "RUNNING" and cal["final_state"] == "RUNNING", (cal["fault_reason"], cal["stop_reason"])
    assert cal["running_ticks"] == ok["running_ticks"]
    assert cal["collisions"] == ok["collisions"] == 0 and cal["contacts_physical"] == 0
    assert abs(cal["head_error_max_m"] - ok["head_error_max_m"]) < 0.002
    assert abs(cal["head_error_rms_m"] - ok["head_error_rms_m"]) < 0.0005
    assert abs(cal["avoidance_clearance_min_m"] - ok["avoidance_clearance_min_m"]) < 0.005
    assert abs(cal["clearance_min_m"] - ok["clearance_min_m"]) < 0.005


def test_miswired_robot_without_calibration_stops_or_collides(paper_runs):
    ok, bad = paper(paper_runs, "correct"), paper(paper_runs, "uncalibrated")
    failed = (bad["final_state"] != "RUNNING" or bad["collisions"] > 0
              or bad["head_error_max_m"] > 10 * ok["head_error_max_m"])
    assert failed, {k: bad[k] for k in ("final_state", "collisions", "head_error_max_m", "avoidance_clearance_min_m")}
    assert bad["running_ticks"] < ok["running_ticks"] or bad["collisions"] > 0
