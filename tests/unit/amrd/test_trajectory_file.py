"""Trajectories a user brings: path / waypoints specs -> a smooth w_d(t) with its derivative, the daemon's
payload validation, CSV files, and the HIL scenario's `trajectory.file`."""
import json
import math
import pathlib

import numpy as np
import pytest

from amrd import payloads as pl
from amrd.control.trajectory import Path, from_spec, path_from_spec, validate_path_samples
from amrd.build.schema import ConfigError
from amrd.trajectory_file import load_trajectory_csv, parse_trajectory_csv

LIMITS = pl.CommandLimits(speed_max=30.0 * 0.038, radius_min=0.176)


def _circle(n=60, r=0.3, T=60.0):
    t = np.linspace(0.0, T, n)
    a = 2 * np.pi * t / T
    return t, np.column_stack([r * np.cos(a), r * np.sin(a), a + np.pi / 2 + np.pi])


def test_path_interpolates_samples_and_its_derivative_is_the_rate():
    t, w = _circle()
    p = validate_path_samples(t, w, speed_max=1.0)
    for i in (0, 7, 30, 59):
        np.testing.assert_allclose(p(t[i])[0], w[i], atol=1e-12)
    h = 1e-5
    for tau in (3.3, 17.1, 41.9):
        fd = (p(tau + h)[0] - p(tau - h)[0]) / (2 * h)
        np.testing.assert_allclose(p(tau)[1], fd, atol=1e-7)
    # on a circle of 0.3 m in 60 s the spline's speed is the circle's, 2 pi 0.3 / 60
    assert np.hypot(*p(30.0)[1][:2]) == pytest.approx(2 * np.pi * 0.3 / 60, rel=1e-3)
    assert (p(-1.0)[1] == 0).all() and (p(100.0)[1] == 0).all()  # held outside the samples


def test_path_heading_unwrapped_across_pi():
    t = np.arange(5.0)
    th = np.array([3.0, 3.1, -3.1, -3.0, -2.9])  # crosses +-pi: +0.083 rad per step, no jump
    w = np.column_stack([-0.001 * t, 0 * t, th])
    p = validate_path_samples(t, w, speed_max=1.0)
    assert abs(p(2.5)[1][2] - 0.1) < 0.05
    assert math.cos(p(2.0)[0][2] - th[2]) == pytest.approx(1.0)


@pytest.mark.parametrize("rows, needle", [
    ([[0, 0, 0, 0], [1, 0.01, 0, 0], [1, 0.02, 0, 0]], "not after"),
    ([[0, 0, 0, 0], [1, 0.2, 0, 0]], "a jump of 0.2 m"),
    ([[0, 0, 0, 0], [1, 0.01, 0, 1.0]], "heading jump"),
    ([[0, 0, 0, 0], [0.01, 0.04, 0, 0]], "beyond limits.wheel_rate * r_w"),
    ([[0, 0, 0, 0]], "at least 2"),
    ([[0, 0, 0]], "expected 4 numbers"),
    ([[0, 0, 0, float("nan")], [1, 0, 0, 0]], "finite"),
])
def test_path_command_rejected_with_one_line(rows, needle):
    with pytest.raises(pl.PayloadError) as e:
        pl.validate_command("trajectory", {"type": "path", "points": rows}, LIMITS)
    assert needle in str(e.value) and "\n" not in str(e.value) and str(e.value).startswith("cmd/trajectory.")


def test_path_command_through_parse_command_and_from_spec():
    t, w = _circle()
    body = json.dumps({"v": 1, "type": "path", "points": np.column_stack([t, w]).tolist(), "frame": "start"})
    spec = pl.parse_command("trajectory", body.encode(), LIMITS)
    assert spec["type"] == "path" and spec["frame"] == "start" and len(spec["points"]) == 60
    w0 = (1.0, 2.0, 0.5)
    traj = from_spec(spec, w0, t0=10.0)  # the daemon's call: from the pose at the start
    # frame start: the first point at the head, the file's axes turned by the head's heading θ_h - π
    np.testing.assert_allclose(traj(10.0)[0][:2], w0[:2], atol=1e-12)
    assert traj(10.0)[0][2] == pytest.approx(w[0, 2] + w0[2] - math.pi)
    assert np.hypot(*traj(40.0)[1][:2]) == pytest.approx(2 * np.pi * 0.3 / 60, rel=1e-3)
    assert traj.describe()["points"] == 60
    world = from_spec({**spec, "frame": "world"}, w0, t0=0.0)
    np.testing.assert_allclose(world(0.0)[0], w[0], atol=1e-12)


def test_waypoints_timed_by_speed_head_first():
    spec = pl.validate_command("trajectory", {"type": "waypoints", "points": [[0, 0], [0.1, 0], [0.2, 0.1]],
                                              "speed": 0.02}, LIMITS)
    p = from_spec(spec, (0, 0, math.pi))
    assert isinstance(p, Path) and p.duration == pytest.approx((0.1 + math.hypot(0.1, 0.1)) / 0.02)
    np.testing.assert_allclose(p(p.duration)[0][:2], [0.2, 0.1], atol=1e-12)
    # travelling +x head-first: theta = pi (the body trails in +e(theta))
    assert math.cos(p(0.0)[0][2] - math.pi) == pytest.approx(1.0)
    with pytest.raises(pl.PayloadError, match="speed"):
        pl.validate_command("trajectory", {"type": "waypoints", "points": [[0, 0], [1, 0]], "speed": 5.0}, LIMITS)
    with pytest.raises(pl.PayloadError, match="distinct"):
        pl.validate_command("trajectory", {"type": "waypoints", "points": [[0, 0], [0, 0]], "speed": 0.01}, LIMITS)


def test_path_too_many_points_is_refused():
    rows = [[0.01 * i, 0.0001 * i, 0, 0] for i in range(1001)]
    with pytest.raises(pl.PayloadError, match="at most 1000"):
        pl.validate_command("trajectory", {"type": "path", "points": rows}, LIMITS)


def test_csv_errors_name_the_line():
    with pytest.raises(ConfigError, match=r"f.csv: line 5: t = 0.5 s is not after t = 1 s of line 4"):
        parse_trajectory_csv("t,x,y,theta\n0,0,0,3.1\n# a comment\n1,0.01,0,3.1\n0.5,0.02,0,3.1\n", "f.csv", speed_max=1)
    with pytest.raises(ConfigError, match="line 1-2: speed"):
        parse_trajectory_csv("0,0,0,0\n1,0.04,0,0\n", "f.csv", speed_max=0.01)
    with pytest.raises(ConfigError, match="three columns without a header"):
        parse_trajectory_csv("0,0,0\n1,0,0\n", "f.csv")
    with pytest.raises(ConfigError, match="not a row of numbers"):
        parse_trajectory_csv("0,0\n1,zero\n", "f.csv", speed=0.01)
    with pytest.raises(ConfigError, match="header"):
        parse_trajectory_csv("a,b\n0,0\n", "f.csv")


def test_csv_path_equals_the_inline_document():
    doc = parse_trajectory_csv("t,x,y,theta\n0,0,0,3.14\n2,0.02,0,3.14\n4,0.04,0.01,3.14\n", "f.csv", speed_max=1)
    assert doc == {"type": "path", "frame": "world", "points": [[0, 0, 0, 3.14], [2, 0.02, 0, 3.14], [4, 0.04, 0.01, 3.14]]}


def test_scenario_trajectory_from_a_csv_file(tmp_path):
    from hil.run.scenario import load_scenario

    (tmp_path / "p.csv").write_text("x,y\n0,0\n0.1,0\n0.2,0.05\n")
    (tmp_path / "s.yaml").write_text("name: s\ntrajectory: {type: waypoints, file: p.csv, speed: 0.01}\n")
    sc = load_scenario(tmp_path / "s.yaml")
    assert sc.trajectory["type"] == "waypoints" and len(sc.trajectory["points"]) == 3
    assert sc.reference == sc.trajectory  # reference null: the trajectory itself
    (tmp_path / "bad.yaml").write_text("name: s\ntrajectory: {type: waypoints, file: p.csv, speed: 9.0}\n")
    with pytest.raises(ConfigError, match="trajectory.file.*speed"):
        load_scenario(tmp_path / "bad.yaml")


def test_path_spec_speed_limit_in_from_spec():
    with pytest.raises(ValueError, match="beyond"):
        path_from_spec({"type": "path", "points": [[0, 0, 0, 0], [1, 0.04, 0, 0]]}, (0, 0, 0), speed_max=0.01)


@pytest.mark.parametrize("theta_h", [math.pi, math.pi / 2, 0.3, -2.0])
def test_frame_start_is_the_heads_frame(theta_h):
    """docs/examples/s-curve.csv with --path-frame start: it ends 0.32 m straight ahead of the head (its +x),
    whatever the head's attitude, and its lateral excursion stays the file's (±3 cm), not rotated aside."""
    root = pathlib.Path(__file__).resolve().parents[3]
    spec = load_trajectory_csv(root / "docs/examples/s-curve.csv", speed=0.02, frame="start")
    w0 = (0.5, -0.2, theta_h)
    p = from_spec(spec, w0)
    ahead = np.array([math.cos(theta_h - math.pi), math.sin(theta_h - math.pi)])  # direction of travel
    left = np.array([-ahead[1], ahead[0]])
    end = p(p.duration)[0][:2] - np.array(w0[:2])
    assert end @ ahead == pytest.approx(0.32, abs=1e-9) and end @ left == pytest.approx(0.0, abs=1e-9)
    ts = np.linspace(0.0, p.duration, 200)
    lateral = [(p(t)[0][:2] - np.array(w0[:2])) @ left for t in ts]
    assert max(abs(x) for x in lateral) < 0.035
    np.testing.assert_allclose(p(0.0)[0][:2], w0[:2], atol=1e-12)


def test_missing_speed_names_the_callers_flag():
    with pytest.raises(ConfigError) as e:
        parse_trajectory_csv("x,y\n0,0\n0.1,0\n", "wp.csv")
    assert "give --path-speed V" in str(e.value) and "amrd sim" not in str(e.value)
    with pytest.raises(ConfigError, match="give trajectory.speed in the scenario"):
        parse_trajectory_csv("x,y\n0,0\n0.1,0\n", "wp.csv", speed_from="trajectory.speed in the scenario")
