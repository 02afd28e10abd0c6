"""`amr-hil run --miswire SPEC [--commissioned]`: the robot wired differently from its build file (swapped ids, a
reversed encoder, a zero offset, a mirrored wheel unit, a reversed yaw servo) runs like the correctly wired
robot once the calibration commissioning measures for it is in the daemon's build, and stops on a guard without
it; on classic CAN and on CAN FD (the set-point pipeline applies the calibration on both)."""
import json

import pytest

pytest.importorskip("pymunk")

from hil.cli import main

pytestmark = pytest.mark.hil

SPEC = "swap:2/3,invert:4,offset:5/0.05,wheel:6,motor:1"
DURATION = "6"  # the uncalibrated robot trips its joint-limit guard after about 4 s of the paper scenario


def run(capsys, *flags):
    rc = main(["run", "--duration", DURATION, "--json", *flags])
    out = capsys.readouterr()
    assert rc in (0, 1), out.err  # 1: the scenario's expectations missed (printed on stderr), not an error
    return json.loads(out.out.strip().splitlines()[-1]), out.err


def test_miswire_flag_errors_are_one_line_exit_2(capsys):
    assert main(["run", "--commissioned", "--duration", "0.1"]) == 2
    assert "add --miswire SPEC" in capsys.readouterr().err
    assert main(["run", "--miswire", "flip:2", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "unknown kind 'flip'" in err and "Traceback" not in err
    assert main(["run", "--miswire", "motor:9", "--duration", "0.1"]) == 2
    assert "segment 9 is outside 1..8" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("fd", [["--can-fd"]], ids=["fd"])
def test_miswired_robot_runs_like_the_correct_one_when_commissioned_and_stops_without(capsys, fd):
    """On CAN FD through the command line (`--commissioned` commissions the build's classic twin, so this is also
    the command line's commissioning). Classic CAN is the same proof over the whole paper scenario:
    test_commission_calibrated_run.py."""
    ok, _ = run(capsys, *fd)
    cal, _ = run(capsys, "--miswire", SPEC, "--commissioned", *fd)
    bad, _ = run(capsys, "--miswire", SPEC, *fd)
    assert ok["final_state"] == cal["final_state"] == "RUNNING", (cal["fault_reason"], cal["stop_reason"])
    assert cal["running_ticks"] == ok["running_ticks"] and cal["collisions"] == ok["collisions"] == 0
    assert abs(cal["head_error_max_m"] - ok["head_error_max_m"]) < 0.002
    assert abs(cal["avoidance_clearance_min_m"] - ok["avoidance_clearance_min_m"]) < 0.005
    assert bad["final_state"] in ("STOPPED", "FAULT") and bad["running_ticks"] < ok["running_ticks"]
    assert bad["stop_reason"] or bad["fault_reason"]  # a guard named the stop
