"""Back inside the joint limits in the lock-step HIL (pymunk plant, virtual nodes, mocap over zenoh on
loopback): a start with joint 3 beyond limits.joint_angle stops at once (joint_limit, naming joint 3);
reset, home (MANUAL at the reduced rate) brings every joint back, and the next start runs."""
import dataclasses

import numpy as np
import pytest

pytest.importorskip("pymunk")

from amrd.control import manual  # noqa: E402
from hil.run.recording import Recorder  # noqa: E402
from hil.run.rig import Rig  # noqa: E402
from hil.run.lockstep import Lockstep  # noqa: E402
from hil.run.runner import HilRun, RunOptions  # noqa: E402

pytestmark = pytest.mark.hil


def ticks_until(drive, pred, max_ticks):
    for _ in range(max_ticks):
        drive.tick()
        if pred():
            return True
    return False


def test_joint_limit_stop_reset_home_start_in_the_lockstep_hil():
    run = HilRun("paper", RunOptions(duration=1.0, progress=False))
    phi0 = [0.0] * run.build.n
    phi0[2] = 0.2
    sc = dataclasses.replace(run.sc, phi0=tuple(phi0))
    build = run.build.with_changes(limits={"joint_angle": 0.15})
    rig = Rig(sc, build, run.o, run.seed)
    try:
        rate = build.rate_hz
        drive = Lockstep(rig, Recorder(build, rig.plant), run.o, sc.trajectory, 1.0)
        drive._connect_mocap()
        d = rig.daemon
        assert ticks_until(drive, rig.daemon_ready, int(3 * rate))
        assert rig.command("start")["ok"]
        assert ticks_until(drive, lambda: d.state == "STOPPED", 5)
        ev = [e for e in d.events if e["kind"] == "guard"][-1]
        assert ev["detail"]["guard"] == "joint_limit" and ev["detail"]["joint"] == 3 and ev["detail"]["node"] == 3
        assert rig.command("reset")["ok"]
        drive.tick()
        assert d.state == "IDLE"
        rig.command("jog", {"joint": 3, "rate": 0.05})  # further out: refused when applied
        drive.tick()
        assert d.state == "IDLE" and not [e for e in d.events if e["kind"] == "command"][-1]["detail"]["ok"]
        assert rig.command("home")["ok"]
        drive.tick()
        assert d.state == "MANUAL"
        ctx = manual.ManualContext.from_build(build)
        assert ticks_until(drive, lambda: d.state != "MANUAL", int(manual.home_timeout(ctx, ctx.rate_max) * rate))
        assert d.state == "IDLE", d.stop_reason
        assert np.abs(rig.plant.phi()).max() < 0.02  # the plant's own joints, not only the feedback
        assert rig.command("start")["ok"]
        assert not ticks_until(drive, lambda: d.state != "RUNNING", int(0.5 * rate))
    finally:
        rig.close()
