"""The plant's own physics: the support (compliant contacts, margin, tipping), the actuators (velocity loops,
play, encoders, pitch torque) and the `plant:` section of a scenario."""
import math

import numpy as np
import pytest

from amrd.build.config import load_build
from amrd.model.stability import stability_margin
from amrd.build.schema import ConfigError
from hil.world.actuators import Encoders, PitchServos, VelocityLoops
from hil.world.plant import G, LIFTING, Plant, PlantParams
from hil.world.plant_params import LoopParams, PitchParams
from hil.run.scenario import load_scenario, parse_scenario
from hil.world.support import contact_loads, support_margin

pytestmark = pytest.mark.hil


def _weight(b):
    return (b.head_mass + b.seg_mass.sum()) * G


@pytest.mark.parametrize("name", ["paper-n8", "snake-n8", "dual-n8"])
def test_compliant_loads_hold_the_weight_and_its_moments(name):
    """sum f_c = m g and sum f_c p_c = m g G (the three equilibrium equations), every f_c >= 0."""
    b = load_build(name)
    p = Plant(b, w0=(0.1, -0.2, 2.5), phi0=0.4 * np.sin(np.arange(b.n)))
    f, pts, g = p.contact_load, p.contact_points(), p.centre_of_mass()
    assert f.min() >= 0.0
    assert f.sum() == pytest.approx(_weight(b), rel=1e-9)
    np.testing.assert_allclose((f[:, None] * pts).sum(0), _weight(b) * g, atol=1e-9)


def test_a_contact_cannot_pull_and_the_released_ones_are_not_pressed():
    """A square of springs with G near one edge: the far contacts are released (0), the rest hold the weight
    and the moments."""
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]])
    g = np.array([0.95, 0.5])
    f = contact_loads(pts, np.ones(5), g, 10.0)
    assert f.min() >= 0.0 and f[0] == f[3] == 0.0
    assert f.sum() == pytest.approx(10.0)
    np.testing.assert_allclose((f[:, None] * pts).sum(0), 10.0 * g, atol=1e-9)
    # a stiffer contact takes more of the load (stiffness-weighted)
    f2 = contact_loads(pts, np.array([1.0, 1.0, 1.0, 1.0, 5.0]), np.array([0.5, 0.5]), 10.0)
    assert f2[4] > f2[0]


def test_lifting_an_axis_moves_its_load_to_its_neighbours(paper):
    p = Plant(paper)
    before = p.axis_load.copy()
    p.set_lift(2, True)
    p.set_lift(3, True)
    p.step(0.3)
    assert p.axis_load[2] == p.axis_load[3] == 0.0
    assert p.axis_load.sum() == pytest.approx(_weight(paper))
    assert p.axis_load[1] > before[1] and p.axis_load[4] > before[4]


def test_the_plant_margin_agrees_with_the_controller_model():
    """Two independent derivations of the support margin (the plant's and amrd.model's) agree."""
    rng = np.random.default_rng(3)
    seen_inside = seen_outside = False
    for name in ("paper-n8", "dual-n8"):
        b = load_build(name)
        for _ in range(5):
            w0, phi0 = np.array([0.2, 0.1, rng.uniform(-3, 3)]), rng.uniform(-0.8, 0.8, b.n)
            lifted = rng.random(b.n) < 0.4
            p = Plant(b, PlantParams.ideal(), w0=w0, phi0=phi0)
            p.pitch.grip[:] = (~lifted).astype(float)
            ref = float(stability_margin(b, w0, phi0, lifted))
            if ref > 0.0:  # inside: the same distance to the hull's boundary
                assert p.support_margin() == pytest.approx(ref, abs=1e-9)
            else:  # outside: the plant's is the distance to the hull, the model's to an edge's line
                assert p.support_margin() <= 0.0
                seen_outside = True
            seen_inside = seen_inside or ref > 0.0
    assert seen_inside and seen_outside


def test_support_margin_signs():
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert support_margin(sq, (0.5, 0.5)) == pytest.approx(0.5)
    assert support_margin(sq, (1.2, 0.5)) == pytest.approx(-0.2)
    assert support_margin(sq[:2], (0.5, 0.3)) == pytest.approx(-0.3)  # a line holds nothing off it
    assert support_margin(sq[:0], (0.0, 0.0)) == -math.inf


def test_an_unsupported_robot_tips_and_lies_still(paper):
    """Lifting axes 1-6 of the straight robot leaves its centre of mass far in front of axes 7-8: a tip event
    (time, grounded set, margin < 0), and a fallen robot that its wheels no longer drive."""
    p = Plant(paper)
    for i in range(6):
        p.set_lift(i, True)
    for _ in range(30):
        p.step(0.01)
    assert p.tipped and len(p.tip_events) == 1
    ev = p.tip_events[0]
    assert ev["grounded"] == [7, 8] and ev["margin_m"] < 0.0 and 0.1 < ev["t"] < 0.3
    assert p.support_summary()["stability_margin_plant_min_m"] == ev["margin_m"]
    w = p.w()
    for k in range(paper.n_w):
        p.set_wheel_rate(k, 10.0)
    p.set_yaw_rate(3, 1.0)
    for _ in range(20):
        p.step(0.01)
    np.testing.assert_allclose(p.w(), w, atol=1e-9)


def test_the_ideal_preset_cannot_tip(paper):
    p = Plant(paper, PlantParams.ideal())
    for i in range(6):
        p.set_lift(i, True)
    p.step(0.3)
    assert not p.tipped and p.tip_events == []


def test_a_stable_lift_does_not_tip_and_reports_its_margin(paper):
    p = Plant(paper)
    p.set_lift(3, True)
    p.set_lift(4, True)
    p.step(0.3)
    assert not p.tipped
    assert 0.0 < p.margin_min < 0.06


def test_velocity_loop_bandwidth_acceleration_and_play():
    h = 1e-3
    lp = VelocityLoops(1, LoopParams(bandwidth_hz=10.0))
    for _ in range(int(round(1.0 / (2 * math.pi * 10.0) / h))):  # one time constant
        lp.step(np.array([1.0]), h)
    assert lp.rate[0] == pytest.approx(1.0 - math.exp(-1.0), abs=0.02)
    acc = VelocityLoops(1, LoopParams(bandwidth_hz=1000.0, accel_max=10.0))
    for _ in range(50):
        acc.step(np.array([5.0]), h)
    assert acc.rate[0] == pytest.approx(0.5, rel=1e-6)  # 10 rad/s^2 for 50 ms
    play = VelocityLoops(1, LoopParams(backlash_rad=0.01))
    engaged = [bool(play.step(np.array([1.0 if k < 100 else -1.0]), h)[1][0]) for k in range(130)]
    assert engaged[99] and not any(engaged[101:109]) and engaged[112]  # 10 ms to cross 0.01 rad at 1 rad/s


def test_an_output_turned_from_outside_crosses_its_play_then_is_held():
    """A motor holding still whose output is turned (a wheel rolled by the chain) is free only within its play:
    after b / out_rate the gap closes and the loop holds the output."""
    h = 1e-3
    play = VelocityLoops(1, LoopParams(backlash_rad=0.01))
    engaged = [bool(play.step(np.array([0.0]), h, np.array([1.0]))[1][0]) for _ in range(8)]
    assert not any(engaged[:4]) and engaged[-1]  # from the middle of the play: b/2 = 5 ms at 1 rad/s
    assert play.gap[0] == pytest.approx(-0.005)
    still = VelocityLoops(1, LoopParams(backlash_rad=0.01))
    assert not any(bool(still.step(np.array([0.0]), h)[1][0]) for _ in range(50))  # nothing turns it: it stays


@pytest.mark.parametrize("preset", ["xm430", "ideal"])
def test_held_wheels_stop_the_robot_after_their_play_free_ones_let_it_roll(paper, preset):
    """One wheel driven at 3 rad/s for 0.3 s: with the other wheels' servos on and commanded 0 the robot moves at
    most about their play (r_w b / 2, plus slip), with their servos off it rolls about w t r_w."""
    params = PlantParams() if preset == "xm430" else PlantParams.ideal()
    moved = {}
    for free in (False, True):
        p = Plant(paper, params)
        w0 = p.w().copy()
        for k in range(1, paper.n_w):
            p.set_wheel_free(k, free)
        p.set_wheel_rate(0, 3.0)
        for _ in range(30):
            p.step(0.01)
        moved[free] = float(np.hypot(*(p.w()[:2] - w0[:2])))
    assert moved[False] < paper.r_w * params.wheel.backlash_rad + 1e-4
    assert moved[True] > 0.5 * 3.0 * 0.3 * paper.r_w


def test_encoders_quantise_and_lag():
    e = Encoders(LoopParams(counts_per_rev=4096, latency_s=0.002))
    a, r = e.read(0.1, 2.0)
    q = 2 * math.pi / 4096
    assert a == pytest.approx(round((0.1 - 0.004) / q) * q) and r == 2.0
    assert abs(a - 0.096) <= q / 2


def test_pitch_servo_slows_under_load_and_stalls_beyond_its_torque():
    T = np.full(2, 0.1)
    ps = PitchServos(T, PitchParams(torque_nm=1.0, arm_m=0.05, stall_fault_s=0.2))
    req = np.array([True, True])
    load = np.array([10.0, 25.0])  # 0.5 N·m: half speed; 1.25 N·m: beyond the torque
    for _ in range(100):
        ps.step(req, load, 1e-3)
    assert ps.grip[0] == pytest.approx(0.5, abs=1e-6) and ps.grip[1] == 1.0
    assert not ps.stall_faults()[1]
    for _ in range(150):
        ps.step(req, load, 1e-3)
    assert ps.stall_faults().tolist() == [False, True]


def test_a_weak_pitch_servo_cannot_lift_a_loaded_axis(paper):
    p = Plant(paper, PlantParams(pitch=PitchParams(torque_nm=0.1, arm_m=0.05, stall_fault_s=0.3)))
    p.set_lift(0, True)  # the head's axis carries the head: ~5 N x 0.05 m > 0.1 N·m
    p.step(0.5)
    assert p.pitch_state(0) == LIFTING and p.grip[0] == 1.0
    assert p.pitch_stalled()[0]


def test_scenario_plant_section_presets_and_errors():
    sc = load_scenario("paper")
    assert sc.plant.preset == "xm430" and sc.plant.support == "compliant" and sc.plant.yaw.counts_per_rev == 4096
    doc = {"name": "x", "plant": {"preset": "ideal", "yaw": {"latency_s": 0.01}, "mu": 0.5}}
    p = parse_scenario(doc).plant
    assert p.support == "lever" and not p.tipping and p.yaw.latency_s == 0.01 and p.mu == 0.5
    assert math.isinf(p.yaw.bandwidth_hz)
    with pytest.raises(ConfigError) as e:
        parse_scenario({"name": "x", "plant": {"yaw": {"bandwith_hz": 3}}})
    assert "plant.yaw" in str(e.value) and "bandwith_hz" in str(e.value)
    with pytest.raises(ConfigError) as e:
        parse_scenario({"name": "x", "plant": {"preset": "perfect"}})
    assert "plant.preset" in str(e.value)
