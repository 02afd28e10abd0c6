"""Daemon state machine and every safety guard, triggered and recovered from, in lock-step on the
virtual CAN bus with the protocol's reference nodes and the stand-in plant."""
import math

import numpy as np
import pytest

import firmware_protocol as fp
from amrd.control.inputs import head_velocity
from amrd.model.kinematics import constraint_matrices
from amrd.testing.lockstep import LockStep, standin_build as make_build


@pytest.fixture
def ls():
    h = LockStep(make_build())
    yield h
    h.close()


def started(h, traj=None):
    h.step(3)
    if traj:
        assert h.cmd("trajectory", traj)["ok"]
    r = h.apply("start")
    assert r["ok"], r
    assert h.d.state == "RUNNING"
    return h


def node_states(h):
    return {n.state.name for n in h.plant.nodes}


def test_boots_idle_disabled_and_moves_only_after_start(ls):
    ls.step(20)
    assert ls.d.state == "IDLE"
    assert node_states(ls) == {"PRE_OPERATIONAL"}  # enable=0 commands: servos disabled
    assert all(not n.actuators.enabled for n in ls.plant.nodes)
    w0 = ls.plant.w.copy()
    assert np.allclose(ls.plant.w, w0)
    started(ls, {"type": "line", "speed": 0.02})
    ls.step(100)
    assert node_states(ls) == {"OPERATIONAL"}
    assert ls.plant.w[0] > w0[0] + 0.01  # head-first toward +x
    assert abs(ls.plant.w[1]) < 1e-3


def test_start_refused_without_pose_or_feedback():
    h = LockStep(make_build())
    try:
        h.pose_paused = True
        h.step(2)
        r = h.apply("start")
        assert not r["ok"] and "no pose" in r["msg"]
        assert h.d.state == "IDLE"
    finally:
        h.close()


def test_stop_then_start(ls):
    started(ls, {"type": "line", "speed": 0.02})
    ls.step(20)
    assert ls.apply("stop")["ok"]
    assert ls.d.state == "STOPPED"
    ls.step(3)
    x = ls.plant.w[0]
    ls.step(20)
    assert ls.plant.w[0] == pytest.approx(x, abs=1e-9)  # zero rates: no motion
    assert all(n.actuators.enabled and not n.actuators.lift for n in ls.plant.nodes)
    assert ls.apply("start")["ok"] and ls.d.state == "RUNNING"


def test_stale_pose_controlled_stop_latched_until_start(ls):
    started(ls, {"type": "line", "speed": 0.02})
    ls.step(10)
    ls.pose_paused = True
    timeout = ls.build.safety.pose_timeout_s
    ls.step(int(timeout / ls.d.period) + 3)
    assert ls.d.state == "STOPPED" and "stale" in ls.d.stop_reason
    assert ls.kinds("guard")[-1]["detail"]["guard"] == "pose_stale"
    ls.pose_paused = False
    ls.step(10)
    assert ls.d.state == "STOPPED"  # latched: fresh poses alone do not restart it
    assert ls.apply("start")["ok"] and ls.d.state == "RUNNING"


def test_pose_jump_controlled_stop_then_reset(ls):
    started(ls, {"type": "line", "speed": 0.02})
    ls.step(5)
    ls.pose_override = ls.plant.w + np.array([0.5, 0.0, 0.0])
    ls.step(1)
    assert ls.d.state == "STOPPED" and "jump" in ls.d.stop_reason
    assert ls.d.counters["pose_rejected"] >= 1
    ls.pose_override = None
    assert ls.apply("reset")["ok"] and ls.d.state == "IDLE"
    assert ls.apply("start")["ok"] and ls.d.state == "RUNNING"


def test_heading_jump_and_nonfinite_pose(ls):
    started(ls)
    ls.pose_override = ls.plant.w + np.array([0.0, 0.0, 1.0])
    ls.step(1)
    assert ls.d.state == "STOPPED" and "rad" in ls.d.stop_reason
    ls.pose_override = None
    assert ls.apply("start")["ok"]
    ls.pose_override = np.array([np.nan, 0.0, 0.0])
    ls.step(1)
    assert ls.d.state == "STOPPED" and "non-finite" in ls.d.stop_reason
    ls.pose_override = None
    assert ls.apply("start")["ok"] and ls.d.state == "RUNNING"


def test_estop_within_one_tick_latched_until_reset(ls):
    started(ls, {"type": "line", "speed": 0.02})
    ls.step(10)
    ls.cmd("estop")
    ls.step(1)  # the very next tick
    assert ls.d.state == "ESTOP"
    assert node_states(ls) == {"ESTOP"}
    assert all(not n.actuators.enabled for n in ls.plant.nodes)
    r = ls.apply("start")
    assert not r["ok"] and "reset first" in r["msg"]
    ls.step(5)
    assert ls.d.state == "ESTOP"
    assert ls.apply("reset")["ok"] and ls.d.state == "IDLE"
    ls.step(5)
    assert node_states(ls) == {"PRE_OPERATIONAL"}
    assert not ls.d.faults
    assert ls.apply("start")["ok"]
    ls.step(5)
    assert node_states(ls) == {"OPERATIONAL"}


def test_silent_node_faults_latched_until_reset(ls):
    started(ls)
    ls.plant.silent.add(3)
    ls.step(int(ls.build.safety.feedback_timeout_s / ls.d.period) + 3)
    assert ls.d.state == "FAULT"
    assert any(f.startswith("node4_") for f in ls.d.faults)
    assert not ls.apply("start")["ok"]
    r = ls.apply("reset")
    assert r["ok"] and ls.d.state == "IDLE"
    ls.step(2)
    r = ls.apply("start")
    assert not r["ok"] and "node4" in r["msg"]  # still silent: refused
    ls.plant.silent.clear()
    ls.plant.heartbeats()
    ls.step(3)
    assert not ls.d.faults
    assert ls.apply("start")["ok"] and ls.d.state == "RUNNING"


def test_node_fault_report_faults_daemon(ls):
    started(ls)
    ls.plant._send(ls.plant.nodes[2].report_fault(fp.Fault.OVERCURRENT))
    ls.step(2)
    assert ls.d.state == "FAULT"
    assert any("node3" in f for f in ls.d.faults)
    assert ls.apply("reset")["ok"]
    ls.step(3)
    assert ls.d.state == "IDLE" and not ls.d.faults


def test_bus_off_error_frame_faults(ls):
    import can

    started(ls)
    ls.pbus.send(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
    ls.step(1)
    assert ls.d.state == "FAULT" and "can_bus_off" in ls.d.faults
    assert ls.d.reading.counters["bus_off"] == 1
    assert ls.apply("reset")["ok"] and ls.d.state == "IDLE"
    ls.step(2)
    assert "can_bus_off" not in ls.d.faults


def stability_build():
    # a mode lifting axes 1..6 leaves the CoG outside the support of axes 7, 8
    return make_build(modes={"table": "reduced", "reduced": [[], [1, 2, 3, 4, 5, 6]]})


def test_stability_guard_grounds_all_axes_at_once():
    h = LockStep(stability_build())
    try:
        started(h)
        h.step(3)
        h.d.mode = 1
        h.d.lifted = h.d.table.lifted[1].copy()
        h.step(1)
        assert h.d.mode == 0 and not h.d.lifted.any()
        ev = [e for e in h.kinds("guard") if e["detail"]["guard"] == "stability"]
        assert ev and ev[-1]["detail"]["margin"] <= 0.005
        assert h.d.state == "RUNNING"  # not a stop: it keeps going, all grounded
        h.step(2)
        assert not any(n.actuators.lift for n in h.plant.nodes)
    finally:
        h.close()


def test_singularity_guard_grounds_then_stops():
    # s(grounded) = 0.24, s(lift{1,2}) = 0.15 for the straight paper robot
    h = LockStep(make_build(safety={"singularity_min": 0.2}))
    try:
        started(h)
        h.d.mode = 1
        h.d.lifted = h.d.table.lifted[1].copy()
        h.step(1)
        assert h.d.state == "RUNNING" and h.d.mode == 0
        assert h.kinds("guard")[-1]["detail"]["guard"] == "singularity"
    finally:
        h.close()
    h = LockStep(make_build(safety={"singularity_min": 0.5}))
    try:
        h.step(3)
        assert h.apply("start")["ok"]  # the start tick itself finds s < 0.5 in every mode
        assert h.d.state == "STOPPED" and "singular" in h.d.stop_reason
    finally:
        h.close()


def test_rate_limit_scales_whole_input_constraints_hold():
    h = LockStep(make_build(limits={"joint_rate": 0.05, "wheel_rate": 2.0, "joint_angle": 1.57}))
    try:
        started(h, {"type": "arc", "speed": 0.05, "radius": 0.2})
        h.step(20)
        d = h.d
        assert d.u_scale < 1.0
        assert d.counters["rate_limited_ticks"] >= 1
        assert np.abs(d.u[d.n:]).max() <= 2.0 + 1e-9
        assert np.abs(d.u[: d.n]).max() <= 0.05 + 1e-9
        assert h.kinds("rate_limit")
        # the scaled input still satisfies the grounded constraints: A_s w_dot = B_s u has an exact solution
        A, B = constraint_matrices(h.build, d.w, h.d.reading.phi)
        rows = d.table.rows[d.mode]
        wd = head_velocity(A, B, rows, d.u)
        res = (A @ wd - B @ d.u)[rows]
        assert np.abs(res).max() < 1e-9
        assert d.last_telemetry is None or "u_scale" in d.last_telemetry
    finally:
        h.close()


def test_joint_limit_stop():
    h = LockStep(make_build())
    try:
        started(h)
        h.plant.phi[2] = 1.6  # beyond limits.joint_angle = 1.57
        h.step(3)
        assert h.d.state == "STOPPED"
        assert "joint 3 (node 3) at +1.600 rad beyond the limit" in h.d.stop_reason
        ev = next(e for e in reversed(h.d.events) if e["kind"] == "guard")
        assert ev["msg"].startswith("joint_limit: joint 3") and ev["detail"]["guard"] == "joint_limit"
        assert (ev["detail"]["joint"], ev["detail"]["node"], ev["detail"]["limit_rad"]) == (3, 3, 1.57)
        assert abs(ev["detail"]["value_rad"] - 1.6) < 1e-3
        h.plant.phi[2] = 0.0
        h.step(2)
        assert h.apply("start")["ok"]
    finally:
        h.close()


def test_reset_refused_while_running(ls):
    started(ls)
    r = ls.apply("reset")
    assert not r["ok"] and "stop first" in r["msg"]
    assert ls.d.state == "RUNNING"


def test_internal_error_faults_and_stops_motors(ls, monkeypatch):
    started(ls)
    ls.step(2)
    import amrd.control.supervisor as sup

    def boom(*a, **k):
        raise RuntimeError("injected")

    monkeypatch.setattr(sup, "control_step", boom)  # the control law inside the daemon's supervisor
    ls.step(2)
    assert ls.d.state == "FAULT" and "injected" in ls.d.fault_reason
    assert all(not n.actuators.enabled for n in ls.plant.nodes)


def test_telemetry_fields(ls):
    started(ls, {"type": "arc", "speed": 0.02, "radius": 0.5})
    ls.step(30)
    n0 = len(ls.net.states)
    while len(ls.net.states) == n0:
        ls.step(1)
    t = ls.net.states[-1]
    for k in ("v", "seq", "t", "state", "w", "w_d", "phi", "phi_dot", "rho_dot", "u_scale", "mode", "mode_label",
              "lifted", "s", "V", "d_min", "kappa", "obstacles", "faults", "pose_age_s", "timing", "selection"):
        assert k in t, k
    assert set(t["timing"]) >= {"ticks", "overruns", "lateness_us", "tick_us"}
    assert set(t["timing"]["lateness_us"]) == {"p50", "p99", "max"}
    assert set(t["selection"]) >= {"last_ms", "fallback"}
    assert len(t["lifted"]) == ls.build.n and len(t["phi"]) == ls.build.n and len(t["rho_dot"]) == ls.build.n_w
    # phi comes from CAN feedback (the plant), not from integrating commands
    assert np.allclose(t["phi"], ls.d.reading.phi, atol=1e-12)
    assert np.allclose(ls.d.reading.phi, ls.plant.phi, atol=2e-3)  # CAN resolution, one tick behind
    st = ls.d.stats
    assert st["ticks"] > 30 and "pose_to_can_us" in st


def test_paper_trajectory_starts_at_the_current_pose():
    """`trajectory {"type": "paper"}` is section 4's head-first line at 0.01 m/s from where the robot is:
    a start away from the origin must not command a jump back to it."""
    h = LockStep(make_build(), w0=(1.5, -0.7, 2.0))
    try:
        started(h, {"type": "paper"})
        h.step(100)
        tr = h.d.trajectory.describe()
        assert tr["type"] == "line" and tr["speed"] == pytest.approx(0.01)
        assert tr["w0"] == pytest.approx([1.5, -0.7, 2.0], abs=1e-6)
        assert h.d.state == "RUNNING"
        assert np.hypot(h.plant.w[0] - 1.5, h.plant.w[1] + 0.7) < 0.02  # moved ~1 cm along its line, no lunge
    finally:
        h.close()
