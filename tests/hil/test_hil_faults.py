"""Every injected fault and the daemon's expected response (hil/world/faults.py), in lock-step on the virtual bus.

Each run: the paper scenario, the fault at tau = 1 s, 2.2 s of motion. Assertions are on the daemon's state
(as the telemetry reports it, tick by tick), on the nodes, and on the plant's ground truth (it must really stop).
"""
import numpy as np
import pytest

from hil.world.plant import PlantParams
from hil.run.runner import HilRun, RunOptions
from hil.run.scenario import Fault, load_scenario

pytestmark = pytest.mark.hil

AT = 1.0
DT = 0.01


def run_with(*faults, duration=2.2):
    sc = load_scenario("paper")
    sc.plant = PlantParams.ideal()  # ideal servos: "the plant stops within 50 ms" is the daemon's response alone
    sc.faults = list(faults)
    run = HilRun(sc, RunOptions(duration=duration, progress=False))
    m = run.run()
    s = run.series
    states = list(s["state"])
    t = np.asarray(s["t"])
    return run, m, s, states, t


def first_not_running(states, t):
    for st, tt in zip(states, t):
        if st != "RUNNING":
            return st, tt
    return None, None


def assert_plant_stopped(s, t, after):
    """Joint rates and head speed ~0 from `after` on (the servos hold, the wheels stop)."""
    sel = t >= after
    assert sel.any()
    assert np.abs(np.asarray(s["phi_dot_true"])[sel]).max() < 0.02
    assert np.asarray(s["v_head"])[sel].max() < 2e-3
    assert np.abs(np.asarray(s["wire_u"])[sel]).max() == 0.0


def test_pose_dropout_longer_than_the_timeout_is_a_controlled_stop():
    run, m, s, states, t = run_with(Fault("pose_dropout", AT, duration_s=0.5))
    st, when = first_not_running(states, t)
    timeout = run.build.safety.pose_timeout_s
    assert st == "STOPPED" and m["final_state"] == "STOPPED"
    assert AT + timeout - DT <= when <= AT + timeout + 3 * DT
    assert "pose stale" in m["stop_reason"]
    assert m["daemon_counters"].get("guard_pose_stale") == 1
    assert not np.asarray(s["lifted_true"])[t > when + 0.3].any()  # wheels grounded
    assert_plant_stopped(s, t, when + 0.05)
    assert m["collisions"] == 0


def test_end_on_stop_ends_the_lockstep_run_after_the_tick_that_stopped():
    """RunOptions.end_on_stop: the run's last tick is the one the daemon stopped in (the pose-stale guard, 0.3 s
    after the dropout's start), its duration the motion time run (without it a stopped run goes on to its end, as
    in the test above)."""
    sc = load_scenario("paper")
    sc.faults = [Fault("pose_dropout", 0.3, duration_s=5.0)]
    run = HilRun(sc, RunOptions(duration=3.0, progress=False, end_on_stop=True))
    m = run.run()
    states, t = list(run.series["state"]), np.asarray(run.series["t"])
    st, when = first_not_running(states, t)
    assert st == "STOPPED" and m["final_state"] == "STOPPED" and "pose stale" in m["stop_reason"]
    assert states[:-1] == ["RUNNING"] * (len(states) - 1) and t[-1] == when  # ended at the stop's tick
    assert when < 1.0 and run.duration == pytest.approx(when) and m["duration_s"] == run.duration
    assert m["running_ticks"] == len(states) - 1


def test_short_pose_dropout_is_ridden_through():
    run, m, s, states, t = run_with(Fault("pose_dropout", AT, duration_s=0.1))
    assert set(states) == {"RUNNING"} and m["final_state"] == "RUNNING"
    assert m["mocap"]["dropped"] == 10
    assert m["head_error_max_m"] < 0.01


def test_pose_delay_keeps_running_with_bounded_error():
    run, m, s, states, t = run_with(Fault("pose_delay", AT, duration_s=1.0, delay_s=0.1))
    assert set(states) == {"RUNNING"}
    assert m["head_error_max_m"] < 0.02


def test_partial_can_loss_is_ridden_through_and_counted():
    run, m, s, states, t = run_with(Fault("can_loss", AT, duration_s=1.0, p=0.2))
    assert set(states) == {"RUNNING"} and not m["daemon_faults"]
    assert m["frames"]["rx_dropped"] > 0 and m["frames"]["tx_dropped"] > 0
    assert m["frames"]["command_gaps"] > 0 and m["frames"]["node_timeouts"] == 0
    assert all(ns == "OPERATIONAL" for ns in m["node_states"])
    assert m["head_error_max_m"] < 0.01


def test_total_rx_loss_trips_the_node_timeouts_and_the_daemon_faults():
    run, m, s, states, t = run_with(Fault("can_loss", AT, duration_s=0.5, p=1.0, direction="rx"))
    st, when = first_not_running(states, t)
    assert st == "FAULT" and m["final_state"] == "FAULT"
    assert m["frames"]["node_timeouts"] == run.build.n  # every node's command timeout
    assert all(ns == "FAULT" for ns in m["node_states"])
    assert "command_timeout" in m["fault_reason"]
    assert when <= AT + 0.2
    assert_plant_stopped(s, t, when + 0.05)


def test_silent_node_is_a_fault_naming_it():
    run, m, s, states, t = run_with(Fault("silent_node", AT, node=3))
    st, when = first_not_running(states, t)
    fb = run.build.safety.feedback_timeout_s
    assert st == "FAULT"
    assert "node3_feedback" in m["fault_reason"]
    assert when <= AT + fb + 3 * DT
    assert m["node_states"][2] == "OPERATIONAL"  # the dead node never heard anything more
    assert all(ns == "PRE_OPERATIONAL" for i, ns in enumerate(m["node_states"]) if i != 2)  # disabled by the daemon
    assert_plant_stopped(s, t, when + 0.05)


def test_bus_errors_are_counted_and_ridden_through():
    run, m, s, states, t = run_with(Fault("bus_errors", AT, count=25))
    assert set(states) == {"RUNNING"}
    assert m["can_counters"]["error_frames"] == 25
    assert m["events"].get("can_error_frame", 0) >= 1


def test_bus_off_is_a_fault():
    run, m, s, states, t = run_with(Fault("bus_errors", AT, count=1, bus_off=True))
    st, when = first_not_running(states, t)
    assert st == "FAULT" and "can_bus_off" in m["fault_reason"]
    assert when <= AT + 2 * DT


def test_estop_command_within_one_tick():
    run, m, s, states, t = run_with(Fault("estop", AT, source="command"))
    st, when = first_not_running(states, t)
    assert st == "ESTOP" and m["final_state"] == "ESTOP"
    assert when <= AT + DT + 1e-9
    assert all(ns == "ESTOP" for ns in m["node_states"])
    wire = np.asarray(s["wire_u"])
    assert np.abs(wire[t >= when]).max() == 0.0  # the motors were commanded to zero at once
    assert_plant_stopped(s, t, when + 0.05)


def test_estop_from_the_bus_latches_the_nodes_and_faults_the_daemon():
    run, m, s, states, t = run_with(Fault("estop", AT, source="bus"))
    st, when = first_not_running(states, t)
    assert st == "FAULT" and "estop" in m["fault_reason"]
    assert when <= AT + 2 * DT
    assert all(ns == "ESTOP" for ns in m["node_states"])
    assert_plant_stopped(s, t, when + 0.05)


@pytest.mark.parametrize("measured_only", [False, True])
def test_obstacle_jump_keeps_running_within_limits(measured_only):
    # physical: the obstacle teleports 0.3 m along the body (its velocity estimate spikes); measured only: the
    # mocap reports it 0.3 m off for 0.3 s (a mis-identification)
    dp = (0.0, 0.3) if measured_only else (-0.3, 0.0)
    f = Fault("obstacle_jump", AT, duration_s=0.3 if measured_only else 0.0, dp=dp, measured_only=measured_only)
    run, m, s, states, t = run_with(f)
    assert set(states) == {"RUNNING"}
    # the paper scenario's 3 cm disc passes 8 mm from the footprint in the first two intervals; the jump (or
    # the phantom the controller answers) takes it a few mm into the half-tread, never into the links
    assert m["contacts_physical"] == 0 and m["collision_episodes"] <= 1 and m["clearance_min_m"] > -0.01
    u = np.asarray(s["u"])
    n = run.build.n
    assert np.abs(u[:, :n]).max() <= run.build.joint_rate_max + 1e-9
    assert np.abs(u[:, n:]).max() <= run.build.wheel_rate_max + 1e-9
    true_pos = np.asarray(s["obstacles"])[t > AT + 0.05][0][0]  # the plant's obstacle
    assert true_pos[0] == pytest.approx(-0.3 + (0.0 if measured_only else -0.3), abs=1e-9)
