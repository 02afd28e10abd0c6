"""The desired head path ahead: the daemon's 'plan' event (the trajectory sampled from the controller time
on), at start, at a new trajectory and every PLAN_EVERY_S while RUNNING, in lock-step."""
import numpy as np

from amrd.runtime import telemetry as tm
from amrd.testing.lockstep import LockStep, standin_build as make_build


def plans(h):
    return [e for e in h.d.events if e["kind"] == "plan"]


def test_plan_event_at_start_and_every_few_seconds_ahead_of_the_controller_time():
    h = LockStep(make_build())
    try:
        h.step(3)
        assert h.cmd("trajectory", {"type": "line", "speed": 0.02})["ok"]
        assert h.apply("start")["ok"]
        (p,) = plans(h)
        pts = np.array(p["detail"]["points"])
        assert pts.shape == (int(tm.PLAN_AHEAD_S / tm.PLAN_STEP_S) + 1, 3)
        assert pts[0, 0] == p["detail"]["t_ctrl"] and np.all(np.diff(pts[:, 0]) > 0)
        # head-first along +x at 0.02 m/s: 30 s ahead is 0.6 m further on
        assert abs((pts[-1, 1] - pts[0, 1]) - 0.02 * tm.PLAN_AHEAD_S) < 1e-6 and np.allclose(pts[:, 2], pts[0, 2])
        h.step(int(tm.PLAN_EVERY_S * h.build.rate_hz) + 1)
        assert len(plans(h)) == 2 and plans(h)[1]["detail"]["t_ctrl"] >= tm.PLAN_EVERY_S - 0.05
        assert h.apply("stop")["ok"]
        h.step(int(tm.PLAN_EVERY_S * h.build.rate_hz) + 1)
        assert len(plans(h)) == 2  # only while RUNNING
    finally:
        h.close()
