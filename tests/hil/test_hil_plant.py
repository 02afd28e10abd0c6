"""The pymunk plant on its own: geometry, servos, pitch, wheel friction, and closed-loop tracking with the
kinematic controller driving it directly (no daemon)."""
import math

import numpy as np
import pytest

from amrd.build.config import load_build
from amrd.control.trajectory import Line, paper_trajectory
from amrd.model.kinematics import axis_points, joint_points
from hil.run.direct import drive
from hil.world.plant import G, LIFTED, LIFTING, GROUNDED, LOWERING, ObstacleSpec, Plant, PlantParams

pytestmark = pytest.mark.hil


@pytest.mark.parametrize("name", ["paper-n8", "snake-n8", "dual-n8"])
def test_initial_geometry_matches_the_model(name):
    b = load_build(name)
    phi0 = 0.3 * np.sin(np.arange(b.n))
    w0 = np.array([0.1, -0.2, 2.5])
    p = Plant(b, w0=w0, phi0=phi0)
    np.testing.assert_allclose(p.w(), w0, atol=1e-12)
    np.testing.assert_allclose(p.phi(), phi0, atol=1e-12)
    ax = np.array([[bd.position.x, bd.position.y] for bd in p.links])
    np.testing.assert_allclose(ax, axis_points(b, w0, phi0), atol=1e-12)
    seg = p.segments()
    np.testing.assert_allclose(seg[1:, 0], joint_points(b, w0, phi0)[:-1], atol=1e-12)
    # one wheel per tread side; the active ones replace a tread contact
    assert len(p.wheels) == 2 * b.n
    assert sum(wh.active is not None for wh in p.wheels) == b.n_w


def test_lever_loads_of_the_ideal_preset_sum_to_the_weight_and_move_off_lifted_axes(paper):
    """The `ideal` preset keeps the lever rule along the chain (no tipping)."""
    p = Plant(paper, PlantParams.ideal())
    total = (paper.head_mass + paper.seg_mass.sum()) * G
    grounded = p.axis_load.copy()
    assert grounded.sum() == pytest.approx(total)
    p.set_lift(2, True)
    p.set_lift(3, True)
    p.step(0.2)
    assert p.axis_load.sum() == pytest.approx(total)
    assert p.axis_load[2] == p.axis_load[3] == 0.0
    assert p.axis_load[1] > grounded[1] and p.axis_load[4] > grounded[4]


def test_yaw_servo_rate_sign_and_encoder(paper):
    """A rate command on joint i turns phi_i at that rate (the wheels hold the rest of the body)."""
    p = Plant(paper, phi0=np.zeros(paper.n))
    p.set_yaw_rate(7, 0.5)  # the tail joint: the last link swings about its joint
    for _ in range(20):
        p.step(0.01)
    yaw, rate = p.encoders(7)
    assert yaw == pytest.approx(0.1, abs=0.01)
    assert rate == pytest.approx(0.5, rel=0.05)
    assert np.abs(p.phi()[:7]).max() < 0.01


def test_pitch_transition_fades_grip(paper):
    p = Plant(paper, PlantParams(pitch_transition_s=0.1))
    assert p.pitch_state(3) == GROUNDED
    p.set_lift(3, True)
    p.step(0.05)
    assert p.pitch_state(3) == LIFTING and 0.4 < p.grip[3] < 0.6
    p.step(0.06)
    assert p.pitch_state(3) == LIFTED and p.grip[3] == 0.0
    assert all(wh.joint.max_force == 0.0 for wh in p.wheels if wh.axis == 3)  # a lifted wheel exerts nothing
    p.set_lift(3, False)
    p.step(0.05)
    assert p.pitch_state(3) == LOWERING
    p.step(0.06)
    assert p.pitch_state(3) == GROUNDED


def test_plant_takes_the_pitch_transition_time_from_the_build(paper):
    b = paper.with_changes(limits={"pitch_transition_s": 0.05})
    p = Plant(b)
    assert p.pitch_transition_s == 0.05
    p.set_lift(2, True)
    p.step(0.06)
    assert p.pitch_state(2) == LIFTED
    assert Plant(paper).pitch_transition_s == paper.pitch_transition_s == 0.15
    assert Plant(b, PlantParams(pitch_transition_s=0.3)).pitch_transition_s == 0.3  # an explicit override wins


def test_slip_samples_add_up_to_the_run_and_flag_transitions(paper):
    p = Plant(paper, phi0=0.2 * np.sin(np.arange(paper.n)))
    for k in range(paper.n_w):
        p.set_wheel_rate(k, 1.0)
    p.set_yaw_rate(3, 0.4)  # a turning joint against the wheels: the body scrubs sideways
    samples = []
    for i in range(40):
        if i == 10:
            p.set_lift(5, True)
        p.step(0.01)
        samples.append(p.take_slip_sample())
    flags = [s["transition"] for s in samples]
    assert not any(flags[:10]) and all(flags[10:25]) and not any(flags[26:])  # 0.15 s = 15 steps of 10 ms
    assert sum(s["lateral_m"] for s in samples) == pytest.approx(p.slip["lateral_m"])
    assert sum(s["travel_m"] for s in samples) == pytest.approx(p.slip["travel_m"])
    assert max(s["lat_speed_max"] for s in samples) == p.slip["lat_speed_max"] > 0.0
    assert p.take_slip_sample() == {"lateral_m": 0.0, "travel_m": 0.0, "lat_speed_max": 0.0, "transition": False}


def test_driven_wheels_roll_the_robot_head_first(paper):
    """rho_dot > 0 drives head-first (docs/design.md §Model): with a straight body along -x, the head moves +x at r_w rho_dot."""
    p = Plant(paper)
    for k in range(paper.n_w):
        p.set_wheel_rate(k, 1.0)
    for _ in range(50):
        p.step(0.01)
    x0 = p.w()[0]
    p.step(0.1)
    v = (p.w()[0] - x0) / 0.1
    assert v == pytest.approx(paper.r_w * 1.0, rel=0.02)
    assert abs(p.w()[1]) < 1e-4 and abs(p.w()[2] - math.pi) < 1e-3
    s = p.slip_summary()
    assert s["rolling_slip_ratio"] < 0.02 and s["lateral_slip_ratio"] < 0.02


def test_friction_limit_lets_a_wheel_slip():
    """With mu = 0 nothing holds the body: a driven wheel imposes nothing."""
    b = load_build("paper-n8")
    p = Plant(b, PlantParams(mu=0.0))
    for k in range(b.n_w):
        p.set_wheel_rate(k, 5.0)
    for _ in range(20):
        p.step(0.01)
    assert abs(p.w()[0]) < 1e-6 and abs(p.w()[1]) < 1e-6
    assert p.slip_summary()["wheel_travel_m"] < 1e-6


def test_direct_drive_tracks_the_paper_line_with_small_slip(paper):
    """The kinematic controller (eq 21) drives the plant directly: the plant follows the commanded joint and
    wheel rates (head on the line within 2 mm, slip a fraction of a percent)."""
    # ideal servos: the test is about the controller and the contacts, not the actuators' lag
    pl = Plant(paper, PlantParams.ideal(), obstacles=[ObstacleSpec("o1", (-0.3, -0.1), (0.0, 0.01), 0.03)])
    r = drive(paper, pl, paper_trajectory(), duration=12.0, controller="smooth")
    err = np.hypot(*(r["w"][:, :2] - r["w_d"][:, :2]).T)
    assert err.max() < 2e-3
    assert r["clearance"].min() > 0.0
    assert r["margin"].min() > 0.0
    assert np.unique(r["mode"]).size > 1  # axes were lifted and grounded again
    s = pl.slip_summary()
    assert s["lateral_slip_ratio"] < 0.02 and s["rolling_slip_ratio"] < 0.02


def test_direct_drive_snake_from_a_curved_start():
    b = load_build("snake-n8")
    phi0 = 0.5 * np.sin(np.arange(8) * math.pi / 2.5 + 0.3)
    w0 = (0.0, 0.0, math.pi)
    pl = Plant(b, w0=w0, phi0=phi0)
    r = drive(b, pl, Line(w0, 0.0, 0.01), duration=6.0)
    err = np.hypot(*(r["w"][:, :2] - r["w_d"][:, :2]).T)
    assert err.max() < 5e-3
    assert pl.w()[0] > 0.05  # propelled by the joints alone (n_w = 0)


def test_plant_is_deterministic(paper):
    def go():
        p = Plant(paper, obstacles=[ObstacleSpec("o", (-0.3, -0.1), (0.0, 0.01), 0.03)])
        for i in range(100):
            for j in range(paper.n):
                p.set_yaw_rate(j, 0.3 * math.sin(0.1 * i + j))
            for k in range(paper.n_w):
                p.set_wheel_rate(k, 0.5)
            p.set_lift(4, i > 50)
            p.step(0.01)
        return np.concatenate((p.w(), p.phi(), p.obstacle_positions().ravel()))

    np.testing.assert_array_equal(go(), go())


def test_obstacle_collision_is_measured_and_physical(paper):
    """An obstacle driven through the body: clearance goes negative and the rigid obstacle pushes the robot."""
    p = Plant(paper, obstacles=[ObstacleSpec("o", (-0.5, -0.2), (0.0, 0.5), 0.03)])
    cl = []
    for _ in range(60):
        p.step(0.01)
        cl.append(p.clearance())
    assert min(cl) < 0.0
    assert p.contacts >= 1
