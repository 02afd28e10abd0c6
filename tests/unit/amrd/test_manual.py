"""The way back inside the joint limits: `home` and `jog` (amrd.control.manual) in the daemon's MANUAL
state, in lock-step on the virtual CAN bus with the stand-in plant; the machine's decisions; amrctl's
requests."""
import numpy as np
import pytest

from amrd import payloads as pl
from amrd.control import manual
from amrd.ctl.parser import build_parser
from amrd.ctl.manual import request
from amrd.runtime import machine as mc
from amrd.testing.lockstep import LockStep, standin_build as make_build

READY = mc.Facts(has_pose=True, pose_stale=False, pose_age_s=0.0, feedback_ok=True, phi=(0.0,) * 8,
                 joint_angle_max=1.57)


def tripped(h):
    """Started, then joint 3 pushed beyond limits.joint_angle: the joint-limit stop."""
    h.step(3)
    assert h.apply("start")["ok"]
    h.plant.phi[2] = 1.6
    h.step(3)
    assert h.d.state == "STOPPED" and "joint 3" in h.d.stop_reason
    return h


def run_until(h, state, max_ticks):
    for _ in range(max_ticks):
        h.step()
        if h.d.state == state:
            return True
    return False


def test_home_after_a_joint_limit_stop_and_reset_brings_every_joint_back_and_start_works():
    h = LockStep(make_build())
    try:
        tripped(h)
        assert h.apply("reset")["ok"] and h.d.state == "IDLE"
        h.apply("start")  # still beyond the limit: start is accepted but the guard trips at once
        h.step(2)
        assert h.d.state == "STOPPED"
        assert h.apply("reset")["ok"]
        assert h.apply("home")["ok"] and h.d.state == "MANUAL"
        ctx = manual.ManualContext.from_build(h.build)
        n_manual = 0
        for _ in range(int(manual.home_timeout(ctx, ctx.rate_max) * h.build.rate_hz)):
            h.step()
            n_manual += 1
            if h.d.state != "MANUAL":
                break
        assert h.d.state == "IDLE", h.d.stop_reason
        assert np.abs(h.plant.phi).max() < manual.HOME_TOL_RAD + 1e-3
        ev = [e for e in h.d.events if e["kind"] == "state" and e["detail"].get("to") == "IDLE"]
        assert "home reached" in ev[-1]["msg"]
        # the home took at least the distance at the reduced rate (not the full joint rate)
        assert n_manual / h.build.rate_hz >= (1.6 - 0.05) / ctx.rate_max * 0.95
        assert ctx.rate_max < h.build.joint_rate_max
        r = h.apply("start")
        assert r["ok"], r
        h.step(5)
        assert h.d.state == "RUNNING"
    finally:
        h.close()


def test_jog_outward_refused_inward_accepted_and_bounded_in_time():
    h = LockStep(make_build())
    try:
        tripped(h)
        assert h.apply("reset")["ok"]
        r = h.apply("jog", {"joint": 3, "rate": 0.05, "duration": 1.0})  # further out
        assert not r["ok"] and "beyond the limit" in r["msg"] and h.d.state == "IDLE"
        before = float(h.plant.phi[2])
        assert h.apply("jog", {"joint": 3, "rate": -0.05, "duration": 0.5})["ok"]
        assert h.d.state == "MANUAL"
        assert run_until(h, "IDLE", int(1.0 * h.build.rate_hz))
        moved = before - float(h.plant.phi[2])
        assert 0.02 < moved < 0.03  # 0.05 rad/s for 0.5 s
        others = np.delete(h.plant.phi, 2)
        assert np.abs(others).max() < 1e-6
    finally:
        h.close()


def test_stop_ends_a_home_and_estop_wins():
    h = LockStep(make_build())
    try:
        tripped(h)
        assert h.apply("reset")["ok"] and h.apply("home")["ok"]
        h.step(5)
        assert h.apply("stop")["ok"] and h.d.state == "IDLE"
        assert h.apply("home")["ok"] and h.d.state == "MANUAL"
        assert h.apply("estop")["ok"] and h.d.state == "ESTOP"
        h.cmd("home")
        h.step()
        assert h.d.state == "ESTOP" and not h.kinds("command")[-1]["detail"]["ok"]
    finally:
        h.close()


@pytest.mark.parametrize("state, ok", [("IDLE", True), ("STOPPED", True), ("RUNNING", False), ("ESTOP", False),
                                       ("FAULT", False), ("MANUAL", False)])
def test_home_accepted_only_where_safe(state, ok):
    ms = mc.MachineState(state=state, manual={"verb": "home"} if state == "MANUAL" else None)
    d = mc.apply_command(ms, "home", {}, READY)
    assert d.ok == ok and (d.state.state == "MANUAL" if ok else d.state == ms)
    if ok:
        assert "manual" in d.actions and mc.servos_enabled("MANUAL")


def test_home_needs_feedback_and_no_fault():
    d = mc.apply_command(mc.MachineState(), "home", {}, mc.Facts(feedback_ok=False))
    assert not d.ok and "feedback" in d.out
    d = mc.apply_command(mc.MachineState(), "home", {}, mc.Facts(feedback_ok=True, faults=("node3_fault",)))
    assert not d.ok and "node3_fault" in d.out


def test_manual_step_guards():
    ctx = manual.ManualContext(n=3, rate_max=0.1, joint_angle_max=1.0)
    st = manual.step(ctx, {"verb": "home"}, [0.5, -0.02, 0.0], 0.0)
    assert st.u_phi[0] == pytest.approx(-0.1) and 0 < st.u_phi[1] < 0.1 and st.u_phi[2] == 0 and not st.stop
    assert manual.step(ctx, {"verb": "home"}, [0.5, 0, 0], 100.0).stop.startswith("home not reached")
    assert manual.step(ctx, {"verb": "home"}, [np.nan, 0, 0], 0.0).stop
    assert manual.step(ctx, {"verb": "home"}, [0.001, 0, 0], 0.0).done
    jog = {"verb": "jog", "joint": 1, "rate": 0.5, "duration": 1.0}
    st = manual.step(ctx, jog, [0.0, 0, 0], 0.0)
    assert st.u_phi.tolist() == [0.1, 0.0, 0.0]  # clipped to the reduced rate
    assert "further beyond" in manual.step(ctx, jog, [1.0, 0, 0], 0.2).stop
    assert manual.step(ctx, jog, [0.0, 0, 0], 1.0).done


def test_payloads_and_amrctl_requests():
    lim = pl.CommandLimits(speed_max=0.1, radius_min=0.1, n_joints=8, manual_rate_max=0.2)
    assert pl.validate_command("jog", {"joint": 3, "rate": -0.1}, lim) == {"joint": 3, "rate": -0.1, "duration": 1.0}
    for bad, word in (({"joint": 9, "rate": 0.1}, "joint"), ({"joint": 1, "rate": 0.5}, "rate"),
                      ({"joint": 1, "rate": 0.0}, "rate"), ({"joint": 1, "rate": 0.1, "duration": 60}, "duration")):
        with pytest.raises(pl.PayloadError, match=f"cmd/jog.{word}"):
            pl.validate_command("jog", bad, lim)
    with pytest.raises(pl.PayloadError, match="cmd/home.rate"):
        pl.validate_command("home", {"rate": 1.0}, lim)
    a = build_parser().parse_args(["jog", "3", "-0.05", "--duration", "2"])
    assert request(a) == ("jog", {"joint": 3, "rate": -0.05, "duration": 2.0})
    assert request(build_parser().parse_args(["home"])) == ("home", {})
