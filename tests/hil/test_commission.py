"""Commissioning: each HIL miswiring is found with its measured value; a correct robot is clean;
the written calibration is applied by the CAN link; start refuses an unverified calibration unless forced."""
import numpy as np
import pytest

pytest.importorskip("pymunk")

from amrd.build.config import load_build
from amrd.io.can.link import CanLink
from amrd.payloads import PayloadError, validate_command
from amrd.runtime import machine as mc
from hil.world import miswire
from hil.studies.commission import commission

B = load_build("paper-n8")


def run(spec):
    return commission(B, miswire.parse(spec, B.n))


def kinds(out):
    return {(f["kind"], f["segment"]) for f in out["findings"]}


def test_correct_robot_is_clean_and_left_disabled_grounded():
    out = run("")
    assert out["clean"], out["findings"]
    assert out["calibration"]["verified"]
    assert out["calibration"]["node_ids"] == list(B.node_ids)
    assert set(out["final"]["node_states"]) == {"PRE_OPERATIONAL"} and not any(out["final"]["lifted"])


def test_reversed_yaw_servos_found_not_ambiguous():
    """Joint 1 and joint 6 reversed: both are placed by the head (joint 6 reversed turns the head well above
    the held joints' play) and found as reversed servos, their encoders right, no node order in doubt."""
    out = run("motor:1,motor:6")
    assert kinds(out) == {("yaw_motor_sign", 1), ("yaw_motor_sign", 6)}, out["findings"]
    cal = out["calibration"]
    assert cal["verified"] and cal["node_ids"] == list(B.node_ids)
    assert cal["yaw_motor_sign"] == [-1, 1, 1, 1, 1, -1, 1, 1] and cal["yaw_sign"] == [1] * 8


@pytest.mark.parametrize("preset", ["xm430", "ideal"])
def test_each_miswiring_found_exactly_on_either_plant(preset):
    """The documented miswiring: exactly its five findings, and its calibration, on the realistic plant (gear
    play in every servo and wheel) and on the ideal one. Each kind is held to its own value here (the ids
    swapped, the encoder inverted with its servo right, the offset within 10 mrad, the wheel reversed), and
    "exactly" holds them free of false findings: one commissioning per plant instead of one per kind."""
    out = commission(B, miswire.parse("swap:2/3,invert:4,offset:5/0.05,wheel:6", B.n), preset=preset)
    assert out["plant"] == preset
    assert kinds(out) == {("swapped_ids", 2), ("swapped_ids", 3), ("yaw_encoder_sign", 4), ("yaw_offset", 5),
                          ("wheel_direction", 6)}, out["findings"]
    cal = out["calibration"]
    assert cal["verified"] and cal["node_ids"] == [1, 3, 2, 4, 5, 6, 7, 8]
    assert cal["yaw_sign"] == [1, 1, 1, -1, 1, 1, 1, 1] and cal["yaw_motor_sign"] == [1] * 8
    assert cal["wheel_sign"] == [1, 1, 1, 1, 1, -1, 1, 1] and abs(cal["yaw_offset_rad"][4] - 0.05) < 0.01


def test_slow_pitch_measured_within_20_ms():
    out = run("slow_pitch:7/0.3")
    f = [f for f in out["findings"] if f["kind"] == "pitch_time"]
    assert {x["segment"] for x in f} == {7} and all(abs(x["value"] - 0.3) < 0.02 for x in f)


def test_missing_node_found():
    out = run("missing:6")
    assert ("missing_node", 6) in kinds(out) and not out["calibration"]["verified"]


def test_protocol_version_found():
    out = run("version:8/2")
    f = [f for f in out["findings"] if f["kind"] == "protocol_version"]
    assert f and f[0]["node"] == 8 and f[0]["value"] == 2


def test_miswire_spec_errors_are_one_line():
    with pytest.raises(miswire.MiswireError, match="segment 9 is outside 1..8"):
        miswire.parse("invert:9", 8)
    with pytest.raises(miswire.MiswireError, match="unknown kind"):
        miswire.parse("flip:2", 8)


def test_can_link_applies_calibration_raw_to_calibrated():
    cal = {"verified": True, "node_ids": [1, 3, 2, 4, 5, 6, 7, 8], "yaw_sign": [1, 1, 1, -1, 1, 1, 1, 1],
           "yaw_offset_rad": [0, 0, 0, 0, 0.05, 0, 0, 0], "wheel_sign": [1, 1, 1, 1, 1, -1, 1, 1]}
    link = CanLink(B.with_changes(calibration=cal), bus=None)
    assert link.node_ids[:3] == [1, 3, 2]
    raw = np.array([0.0, 0.1, 0.2, 0.3, 0.35, 0.0, 0.0, 0.0])
    phi = link.cal.phi(raw)
    assert phi[3] == pytest.approx(-0.3) and phi[4] == pytest.approx(0.30)
    assert link.cal.wheel_cmd(np.ones(8))[5] == -1


def test_start_refused_on_unverified_calibration_unless_forced():
    facts = mc.Facts(has_pose=True, pose_stale=False, pose_age_s=0.0, feedback_ok=True, calibration_unverified=True)
    d = mc.apply_command(mc.MachineState(), "start", {}, facts)
    assert not d.ok and "unverified" in d.out
    assert mc.apply_command(mc.MachineState(), "start", {"force": True}, facts).ok
    assert validate_command("start", {"force": True}, None) == {"force": True}
    with pytest.raises(PayloadError, match="force"):
        validate_command("start", {"force": 1}, None)


def test_missing_node_skips_the_wheel_tests_it_invalidates():
    """A node that does not answer holds the robot: the wheels that then did not move it are not tested
    (with that reason), not six wheel_no_motion findings."""
    out = run("missing:8")
    found = kinds(out)
    assert ("missing_node", 8) in found and not out["calibration"]["verified"]
    assert not any(k == "wheel_no_motion" for k, _ in found), out["findings"]
    skipped = [f for f in out["findings"] if f["kind"] == "not_tested" and "node 8 does not answer" in f["text"]]
    assert skipped and all("wheel" in f["text"] for f in skipped)
    assert [f["kind"] for f in out["findings"] if f["kind"] not in ("not_tested",)] == ["missing_node"]


@pytest.mark.parametrize("buses", [None, [{"channel": "fd0", "nodes": [1, 2, 3, 4]},
                                          {"channel": "fd1", "nodes": [5, 6, 7, 8]}]], ids=["one-bus", "two-buses"])
def test_fd_commissioning_finds_a_miswiring(buses):
    b = B.with_changes(can={"fd": True, "buses": buses})
    clean = commission(b, miswire.parse("", b.n))
    assert clean["clean"], clean["findings"]
    assert clean["result"]["discovered"] and sorted(map(int, clean["result"]["discovered"])) == list(range(1, 9))
    out = commission(b, miswire.parse("swap:2/3", b.n))
    assert ("swapped_ids", 2) in kinds(out) and out["calibration"]["node_ids"][1:3] == [3, 2]
