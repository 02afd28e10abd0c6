"""Obstacle motions: constant velocity, timed paths, the seeded person-with-a-stick model; their validation;
the HIL plant following a track."""
import numpy as np
import pytest

from amrd.sim.obstacle_paths import OBSTACLE, Track, make_track, obstacle_problems, operator_points, sampler
from amrd.build.schema import validate

OP = {"id": "stick", "radius": 0.03,
      "operator": {"start": [-0.45, -0.4], "target": [-0.45, 0.0], "closest_m": 0.02, "t_start": 1.0}}


def _doc(d):
    v, problems = validate(d, OBSTACLE)
    assert not problems, problems
    return v


def test_operator_approaches_hesitates_retreats_and_is_seeded():
    o = _doc(OP)
    P = operator_points(o["operator"], seed=0, horizon_s=120.0)
    assert (np.diff(P[:, 0]) > 0).all()
    dist = np.hypot(P[:, 1] + 0.45, P[:, 2])  # to the target
    assert dist.max() == pytest.approx(0.4) and dist.min() == pytest.approx(0.02)  # starts at start, reaches closest
    moves = np.diff(dist)
    assert (moves < -1e-9).any() and (moves > 1e-9).any() and (np.abs(moves) < 1e-12).any()  # approach, retreat, pause
    speed = np.abs(moves) / np.diff(P[:, 0])
    approach = speed[moves < -1e-9]
    assert approach.min() >= 0.02 - 1e-9 and approach.max() <= 0.06 + 1e-9 and approach.std() > 1e-3  # speed changes
    assert (P[:, 1] == -0.45).all()  # along start -> target
    np.testing.assert_array_equal(P, operator_points(o["operator"], 0, 120.0))
    assert not np.array_equal(P[:10], operator_points(o["operator"], 1, 120.0)[:10])
    tr = make_track(o, 0, 120.0)
    p, v = tr.at(0.5)
    assert p == pytest.approx([-0.45, -0.4]) and (v == 0).all()  # still before t_start


def test_path_track_piecewise_linear_held_outside():
    tr = make_track(_doc({"id": "b", "radius": 0.05, "path": [[0, 0, 0], [10, 1, 0], [20, 1, 1]]}))
    p, v = tr.at(5.0)
    assert p == pytest.approx([0.5, 0.0]) and v == pytest.approx([0.1, 0.0])
    assert tr.at(30.0)[0] == pytest.approx([1.0, 1.0]) and (tr.at(30.0)[1] == 0).all()
    cv = make_track(_doc({"id": "c", "p0": [1, 2], "vel": [0.1, 0], "t0": 2.0}))
    assert cv.at(4.0)[0] == pytest.approx([1.2, 2.0])
    pos, vel = sampler([tr, cv])(5.0)
    assert pos.shape == (2, 2) and vel.shape == (2, 2)


@pytest.mark.parametrize("doc, needle", [
    ({"id": "a"}, "exactly one of"),
    ({"id": "a", "p0": [0, 0], "path": [[0, 0, 0]]}, "exactly one of"),
    ({"id": "a", "path": [[0, 0, 0], [0, 1, 0]]}, "increase strictly"),
    ({"id": "a", "path": [[0, 0, 0], [0.01, 1, 0]]}, "speed"),
])
def test_obstacle_documents_rejected(doc, needle):
    v, problems = validate(doc, OBSTACLE)
    problems = problems or obstacle_problems(v, "obstacles[0]")
    assert problems and needle in problems[0][1]


def test_operator_ranges_must_be_ordered():
    v, problems = validate({**OP, "operator": {**OP["operator"], "speed": [0.06, 0.02]}}, OBSTACLE)
    assert problems and "low <= high" in problems[0][1]


def test_plant_follows_a_track_from_the_motion_start():
    from amrd.build.config import load_build
    from hil.world.plant import ObstacleSpec, Plant

    tr = Track("b", 0.03, points=np.array([[0.0, -0.5, -0.4], [2.0, -0.5, -0.3], [4.0, -0.5, -0.3]]))
    plant = Plant(load_build("paper-n8"), obstacles=[ObstacleSpec("b", (-0.5, -0.4), (0.0, 0.0), 0.03, track=tr)])
    plant.step(0.5)  # frozen (no motion start yet): held at the track's start
    assert plant.obstacle_positions()[0] == pytest.approx([-0.5, -0.4], abs=1e-9)
    plant.track_origin = plant.t
    plant.step(1.0)
    assert plant.obstacle_positions()[0] == pytest.approx([-0.5, -0.35], abs=1e-6)
    plant.step(2.0)
    assert plant.obstacle_positions()[0] == pytest.approx([-0.5, -0.3], abs=1e-6)
