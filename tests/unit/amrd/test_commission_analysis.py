"""Commissioning's analysis on measurements made by hand: a head response counts only above C_MIN and above
twice the held joints' play; a joint it does not place keeps the build's slot and cannot fix its motor sign;
a tie the pivot distance cannot break is reported ambiguous, not guessed."""
import pytest

from amrd.build.config import load_build
from amrd.commission import analysis
from amrd.commission.procedure import Result, SegmentMeasure, WheelMeasure

B = load_build("paper-n8")
CMD = 0.078


def seg(nid, c, d=None, others=0.0, fb=CMD, motor=1):
    """Node nid's measurement: head response c (head rotation / excursion), pivot d [m] behind the head."""
    dtheta = -motor * c * CMD
    d = 0.1 * nid if d is None else d
    w = WheelMeasure(0, 0.9, 0.9, -B.r_w * 0.9)
    return SegmentMeasure(nid, 0.0, CMD, fb, others, dtheta, d * abs(dtheta), [w], 0.15, 0.15)


def analyse(segments):
    disc = {nid: {"state": "PRE_OPERATIONAL", "version": 1, "n_wheels": 1, "heartbeats": 2} for nid in B.node_ids}
    return analysis.analyse(B, Result(disc, {s.node: s for s in segments}, True))


RESPONSES = [1.0, 0.9, 0.7, 0.45, 0.2, 0.04, 0.03, 0.01]  # the xm430 plant's, correctly wired


def kinds(out):
    return [(f["kind"], f["segment"]) for f in out["findings"]]


def test_head_response_counts_only_above_c_min_and_twice_the_play():
    assert analysis.reaches_head(seg(1, 0.2, others=0.004))
    assert not analysis.reaches_head(seg(1, 0.04))  # below C_MIN
    assert not analysis.reaches_head(seg(1, 0.09, others=0.004))  # 0.007 rad: within 2 x the held joints' 0.004
    assert analysis.reaches_head(seg(1, 0.09, others=0.003))
    assert not analysis.reaches_head(SegmentMeasure(1, 0.0, CMD, CMD))  # no pose


def test_joints_within_the_play_keep_the_build_slots_and_are_no_finding():
    """Joints 6-8 respond (0.06, 0.13, 0.07 > C_MIN) but no more than twice their held neighbours' play (0.0061
    rad, the xm430's largest): placing them would put 7 before 6; they are kept where the build puts them."""
    tail = [0.06, 0.13, 0.07]
    segs = [seg(n, c, others=0.0061) for n, c in zip(B.node_ids, RESPONSES[:5] + tail)]
    out = analyse(segs)
    assert out["clean"] and out["calibration"]["verified"], out["findings"]
    assert out["calibration"]["node_ids"] == list(B.node_ids)
    assert [r["placed_by_pose"] for r in out["table"]] == [True] * 5 + [False] * 3
    no_guard = analyse([seg(n, c) for n, c in zip(B.node_ids, RESPONSES[:5] + tail)])
    assert ("swapped_ids", 6) in kinds(no_guard)  # the same responses without play would be read as a swap


def test_a_reversed_feedback_within_the_play_is_ambiguous_not_guessed():
    """A negative feedback needs the head to tell a reversed motor from a reversed encoder: with the head response
    within the play it is reported (unverified), never calibrated as one of them."""
    segs = [seg(n, c, others=0.0046) for n, c in zip(B.node_ids, RESPONSES)]
    segs[5] = seg(6, 0.09, others=0.0046, fb=-CMD, motor=-1)
    out = analyse(segs)
    assert ("yaw_sign_ambiguous", 6) in kinds(out) and not out["calibration"]["verified"]
    assert "held joints' play" in next(f["text"] for f in out["findings"] if f["kind"] == "yaw_sign_ambiguous")
    segs[5] = seg(6, 0.19, others=0.0046, fb=-CMD, motor=-1)  # well above the play: the motor is reversed
    out = analyse(segs)
    assert kinds(out) == [("yaw_motor_sign", 6)] and out["calibration"]["yaw_motor_sign"][5] == -1
    assert out["calibration"]["yaw_sign"][5] == 1


def test_a_tie_is_ordered_by_the_pivot_or_reported_ambiguous():
    """Nodes 2 and 3 swapped: head responses within C_TIE, pivots far apart: the nearer pivot is segment 2's.
    Pivots within D_TIE x 2 l as well: the pair is ambiguous (unverified), kept in the build's order."""
    segs = [seg(n, c) for n, c in zip(B.node_ids, RESPONSES)]
    segs[1], segs[2] = seg(2, 0.78, d=0.33), seg(3, 0.80, d=0.20)
    out = analyse(segs)
    assert out["calibration"]["node_ids"][:3] == [1, 3, 2] and out["calibration"]["verified"]
    segs[1], segs[2] = seg(2, 0.78, d=0.33), seg(3, 0.80, d=0.32)
    out = analyse(segs)
    amb = [f for f in out["findings"] if f["kind"] == "mapping_ambiguous"]
    assert amb and amb[0]["value"] == [2, 3] and "check by hand" in amb[0]["text"]
    assert out["calibration"]["node_ids"][:3] == [1, 2, 3] and not out["calibration"]["verified"]
    assert not any(k == "swapped_ids" for k, _ in kinds(out))


@pytest.mark.parametrize("responses", [RESPONSES, [1.0, 0.99, 0.87, 0.62, 0.37, 0.15, 0.01, 0.0]],
                         ids=["xm430", "ideal"])
def test_a_correct_robot_is_clean(responses):
    out = analyse([seg(n, c, others=0.0046 if responses is RESPONSES else 0.0) for n, c in zip(B.node_ids, responses)])
    assert out["clean"] and out["calibration"]["verified"] and out["calibration"]["node_ids"] == list(B.node_ids)
