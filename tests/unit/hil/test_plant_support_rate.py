"""The support solved every SUPPORT_MOVING_S while a pitch moves, not every substep: the same robot to a tolerance.

paper-n8 driven on its wheels and turning, stepped at 1 kHz as a 1 kHz robot's nodes step it, lifts axis 3 and lowers it
again (two pitch transitions of 0.15 s, the support solved at every substep of them before). With servos without play
the run with the solve every 2 ms follows the every-substep one within 10 um and 1e-4 rad; with the xm430 servos'
play (yaw 0.25 deg, wheels 1 deg) a load a substep older moves a joint within its play: within 2 plays of yaw and
2 mm. The grip is the same to 1e-3, the support margin as the pose, and neither run tips."""
import math
from dataclasses import replace

import numpy as np
import pytest

from hil.world.plant import SUPPORT_MOVING_S, Plant, PlantParams
from hil.world.plant_params import GEARMOTOR_WHEEL, XM430_YAW

pytestmark = pytest.mark.hil

H = 0.001  # a 1 kHz caller
NO_PLAY = PlantParams(yaw=replace(XM430_YAW, backlash_rad=0.0), wheel=replace(GEARMOTOR_WHEEL, backlash_rad=0.0))


def run(build, params, moving_s: float):
    p = Plant(build, params, w0=(0.0, 0.0, math.pi))
    p.support_moving_s = moving_s
    calls = [0]
    solve = p._support

    def counted():
        calls[0] += 1
        solve()

    p._support = counted
    for k in range(build.n_w):
        p.set_wheel_rate(k, 3.0)
    w, phi, grip, margin = [], [], [], []
    for j in range(700):
        t = j * H
        for i in range(build.n):
            p.set_yaw_rate(i, 0.2 * math.sin(2.0 * math.pi * t + i))
        p.set_lift(2, 0.1 <= t < 0.4)  # axis 3: lifted at 0.1 s, lowered at 0.4 s
        p.step(H)
        w.append(p.w())
        phi.append(p.phi())
        grip.append(p.grip.copy())
        margin.append(p.support_margin(0.5))
    return p, np.array(w), np.array(phi), np.array(grip), np.array(margin), calls[0]


@pytest.mark.parametrize("preset, xy_m, angle_rad", [("no play", 1e-5, 1e-4),
                                                     ("xm430", 2e-3, 2.0 * XM430_YAW.backlash_rad)])
def test_the_support_solved_every_2_ms_of_a_lift_moves_the_robot_as_every_substep(paper, preset, xy_m, angle_rad):
    params = NO_PLAY if preset == "no play" else PlantParams()
    assert SUPPORT_MOVING_S == pytest.approx(0.002)
    ref, w0, phi0, g0, m0, n0 = run(paper, params, 0.0)
    new, w1, phi1, g1, m1, n1 = run(paper, params, SUPPORT_MOVING_S)
    assert g0[:, 2].min() == 0.0 and g0[-1, 2] == 1.0  # the axis went up and came down again
    assert np.abs(w0[-1, :2] - w0[0, :2]).max() > 0.05  # the robot moved (> 5 cm)
    assert n1 < 0.7 * n0, (n0, n1)  # fewer solves: the transitions' about halved
    assert np.abs(w1[:, :2] - w0[:, :2]).max() < xy_m
    assert np.abs(w1[:, 2] - w0[:, 2]).max() < angle_rad
    assert np.abs(phi1 - phi0).max() < angle_rad
    assert np.abs(g1 - g0).max() < 1e-3
    assert np.abs(m1 - m0).max() < xy_m  # [m] the support margin along the run, as the pose
    assert not ref.tipped and not new.tipped
    assert new.margin_min == pytest.approx(ref.margin_min, abs=xy_m)
