"""The daemon's state machine as pure decisions: every transition, what each command may do in each state,
and the actions the daemon must carry out."""
import pytest

from amrd.runtime import machine as mc

READY = mc.Facts(has_pose=True, pose_stale=False, pose_age_s=0.01, feedback_ok=True, faults=())


def test_start_from_idle_needs_pose_feedback_and_no_fault():
    ms = mc.MachineState()
    for facts, why in ((mc.Facts(), "no pose"), (mc.Facts(has_pose=True, pose_stale=True, pose_age_s=0.3), "pose stale"),
                       (mc.Facts(has_pose=True, pose_stale=False, feedback_ok=False), "no CAN feedback"),
                       (mc.Facts(has_pose=True, pose_stale=False, feedback_ok=True, faults=("node3_feedback",)),
                        "node3_feedback")):
        d = mc.apply_command(ms, "start", {}, facts)
        assert not d.ok and why in d.out and d.state == ms and d.actions == ()
    d = mc.apply_command(ms, "start", {}, READY)
    assert d.ok and d.state.state == mc.RUNNING and d.actions == ("start",)
    assert d.transitions == (mc.Transition(mc.IDLE, mc.RUNNING, "start command"),)


def test_stop_guard_fault_estop_reset():
    run = mc.apply_command(mc.MachineState(), "start", {}, READY).state
    d = mc.stop(run, "pose stale")
    assert d.state.state == mc.STOPPED and d.state.stop_reason == "pose stale" and "ground" in d.actions
    assert mc.stop(d.state, "again").transitions == ()  # only RUNNING stops
    f = mc.fault(d.state, "CAN fault: can_tx")
    assert f.state.state == mc.FAULT and f.state.fault_reason == "CAN fault: can_tx"
    refused = mc.apply_command(f.state, "start", {}, READY)
    assert not refused.ok and "reset first" in refused.out
    e = mc.apply_command(f.state, "estop", {}, READY)
    assert e.state.state == mc.ESTOP and e.actions == ("bus_estop", "ground")
    assert mc.fault(e.state, "x").state.state == mc.ESTOP  # an e-stop is not downgraded to a fault
    r = mc.apply_command(e.state, "reset", {}, READY)
    assert r.state.state == mc.IDLE and r.state.fault_reason == "" and r.actions == ("bus_reset", "pose_rebase", "ground")


def test_reset_refused_while_running_and_stop_outside_running_is_a_no_op():
    run = mc.apply_command(mc.MachineState(), "start", {}, READY).state
    d = mc.apply_command(run, "reset", {}, READY)
    assert not d.ok and "stop first" in d.out and d.state == run
    idle = mc.MachineState()
    d = mc.apply_command(idle, "stop", {}, READY)
    assert d.ok and d.state == idle and d.transitions == ()


@pytest.mark.parametrize("state", mc.STATES)
def test_trajectory_is_kept_in_any_state_and_reanchored_only_while_running(state):
    ms = mc.MachineState(state=state)
    d = mc.apply_command(ms, "trajectory", {"type": "line", "speed": 0.02}, mc.Facts())  # no pose needed
    assert d.ok and d.state.traj_spec == {"type": "line", "speed": 0.02} and d.state.state == state
    assert d.actions == (("retrajectory",) if state == mc.RUNNING else ())


def test_unknown_verb_refused():
    d = mc.apply_command(mc.MachineState(), "fly", {}, READY)
    assert not d.ok and "fly" in d.out
