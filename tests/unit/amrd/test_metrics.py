"""The shared run metrics (amrd.sim.metrics): the footprint clearance and its collisions, eq (29)'s distance, the
jumps at the switching ticks, the avoidance window and gain, and the HIL's metrics computed by the same
functions."""
import numpy as np
import pytest

from amrd.sim import metrics as mt
from amrd.build.config import load_build
from amrd.model.kinematics import axis_points

pytestmark = pytest.mark.xdist_group("test_metrics")  # a module-scoped simulation: one pytest-xdist worker runs all of them


@pytest.fixture(scope="module")
def b():
    return load_build("paper-n8")


def straight(b, T=1):
    return np.tile([0.0, 0.0, np.pi], (T, 1)), np.zeros((T, b.n))


def test_a_point_obstacle_on_the_centre_line_is_a_collision(b):
    w, phi = straight(b)
    ax = axis_points(b, w, phi)[0]
    mid = 0.5 * (ax[2] + ax[3])  # between two axes, on the centre line
    c = mt.clearance(b, w, phi, [[mid]], None)
    assert c[0] == pytest.approx(-0.5 * b.tread)  # inside the half-tread, not 0 as to the centre line
    m = mt.run_metrics(b, [0.0], w, phi, np.zeros((1, b.m)), [0], [[mid]])
    assert m["collisions"] == 1 and m["collision_episodes"] == 1 and m["clearance_min_m"] < 0


def test_the_footprint_includes_the_wheels(b):
    """Beside an axis, just outside the half-tread but within a wheel's radius along the link: only the
    wheel reaches it; the same lateral offset midway between two axes is clear of the wheels."""
    w, phi = straight(b)
    ax = axis_points(b, w, phi)[0]
    y = 0.5 * b.tread + 0.004
    at_wheel = ax[4] + [0.5 * b.r_w, y]
    assert mt.clearance(b, w, phi, [[at_wheel]], [0.005])[0] == pytest.approx(-0.001)
    between = 0.5 * (ax[4] + ax[5]) + [0.0, y]
    assert mt.clearance(b, w, phi, [[between]], [0.005])[0] == pytest.approx(-0.001)  # the capsule edge
    far = 0.5 * (ax[4] + ax[5]) + [0.0, y + 0.002]
    assert mt.clearance(b, w, phi, [[far]], [0.005])[0] == pytest.approx(0.001)


def test_d_min_is_eq_29_to_the_edge_and_absent_obstacles_are_skipped(b):
    w, phi = straight(b, 2)
    ax = axis_points(b, w, phi)[0]
    ob = np.array([[ax[3] + [0.0, 0.10], [np.nan, np.nan]], [[np.nan, np.nan], ax[6] + [0.0, 0.05]]])
    d = mt.axis_distance(b, w, phi, ob, [0.03, 0.01])
    np.testing.assert_allclose(d, [0.07, 0.04])
    assert np.isinf(mt.clearance(b, w[:1], phi[:1], np.zeros((1, 0, 2)), None)[0])


def _u_with_ramp_and_switch(T=60, m=16, at=30, jump=0.02, ramp=0.3):
    """u: a steep continuous ramp (0.3 per tick) on ticks 5..9 and a step of `jump` at tick `at`."""
    u = np.zeros((T, m))
    u[5:10, 0] = ramp * np.arange(1, 6)
    u[10:, 0] = u[9, 0]
    u[at:, 3] += jump
    return u


@pytest.mark.parametrize("shift", [0, 1, -1])
def test_the_jump_at_a_switching_tick_is_measured_where_the_switch_is(b, shift):
    """The mode changes at tick 30 (+- one tick of recording offset): the jump there is the step, not the
    ramp elsewhere, which stays the whole-run maximum beside it."""
    T = 60
    u = _u_with_ramp_and_switch(T)
    mode = np.zeros(T, dtype=int)
    mode[30 + shift:] = 3
    w, phi = straight(b, T)
    m = mt.run_metrics(b, np.arange(T) * 0.01, w, phi, u, mode, np.zeros((T, 0, 2)))
    assert m["switch_ticks"] == 1
    assert m["jump_at_switch_phi_dot"] == pytest.approx(0.02)
    assert m["max_jump_phi_dot"] == pytest.approx(0.3)
    assert m["jump_at_switch_rho_dot"] == 0.0


def test_a_jump_two_ticks_from_the_switch_is_not_the_switch_s(b):
    T = 60
    u = _u_with_ramp_and_switch(T)
    mode = np.zeros(T, dtype=int)
    mode[32:] = 3
    w, phi = straight(b, T)
    m = mt.run_metrics(b, np.arange(T) * 0.01, w, phi, u, mode, np.zeros((T, 0, 2)))
    assert m["jump_at_switch_phi_dot"] == 0.0 and m["max_jump_phi_dot"] == pytest.approx(0.3)


def test_invalid_ticks_count_neither_as_jumps_nor_as_switches(b):
    T = 60
    u = _u_with_ramp_and_switch(T)
    mode = np.zeros(T, dtype=int)
    mode[30:] = 3
    valid = np.ones(T, dtype=bool)
    valid[:12] = False  # the ramp before RUNNING
    valid[30] = False  # the switching tick itself
    w, phi = straight(b, T)
    m = mt.run_metrics(b, np.arange(T) * 0.01, w, phi, u, mode, np.zeros((T, 0, 2)), valid=valid)
    assert m["switch_ticks"] == 0 and m["jump_at_switch_phi_dot"] == 0.0 and m["max_jump_phi_dot"] == 0.0


def test_avoidance_window_and_gain_at_matched_times(b):
    t = np.arange(0, 5.0, 0.01)
    c = np.where(t < 1.5, 0.01, 0.08)  # close at the start, clear once the selection acts
    tb = np.arange(0.5, 4.0, 0.01)  # the baseline starts later and ends earlier: only shared ticks count
    cb = np.full(tb.shape, 0.05)
    cb[(tb > 3.0) & (tb < 3.2)] = -0.02
    assert mt.avoidance_gain(t, c, tb, cb, 2.0) == pytest.approx(0.08 - (-0.02))
    assert mt.avoidance_gain(t, c, tb, cb, 0.0) == pytest.approx(0.01 - (-0.02))
    cb[(tb > 3.0) & (tb < 3.2)] = 0.05
    assert mt.avoidance_gain(t, c, tb, cb, 2.0) == pytest.approx(0.03)
    assert mt.avoidance_gain(t, c, tb + 10.0, cb, 2.0) is None  # no shared tick


def test_jump_ratio_from_the_switching_ticks_with_the_whole_run_beside():
    sm = {"jump_at_switch_phi_dot": 0.002, "jump_at_switch_rho_dot": 0.0, "max_jump_phi_dot": 0.2,
          "max_jump_rho_dot": 0.1}
    pr = {"jump_at_switch_phi_dot": 1.6, "jump_at_switch_rho_dot": 1.0, "max_jump_phi_dot": 1.6,
          "max_jump_rho_dot": 1.0}
    r = mt.jump_ratio(sm, pr)
    assert r["jump_at_switch_phi_dot"] == pytest.approx(800.0) and r["max_jump_phi_dot"] == pytest.approx(8.0)
    assert r["jump_at_switch_rho_dot"] is None  # smooth's is 0: no ratio


def test_plant_stability_read_from_the_plant_or_empty():
    from hil.results.metrics import plant_stability

    class Bare:
        pass

    class Tipping:
        tip_events = [{"t": 3.2, "grounded": [1, 2], "margin_m": -0.004}]
        stability_margin_plant_min_m = -0.004

    assert plant_stability(Bare()) == {"tip_events": [], "stability_margin_plant_min_m": None}
    assert plant_stability(Tipping()) == {"tip_events": [{"t": 3.2, "grounded": [1, 2], "margin_m": -0.004}],
                                          "stability_margin_plant_min_m": -0.004}


def test_compare_verdict_fails_on_a_collision_no_gain_or_no_smoother_switch():
    from hil.results.metrics import compare_verdict

    def doc(**over):
        sm = {"collisions": 0, "avoidance_gain_m": 0.09}
        pr = {"collisions": 0, "avoidance_gain_m": 0.08}
        d = {"smooth": sm, "previous": pr, "jump_ratio": {"jump_at_switch_phi_dot": 128.0}}
        for k, v in over.items():
            c, key = k.split("__")
            (d[c] if c != "ratio" else d["jump_ratio"])[key] = v
        return d

    ok = compare_verdict(doc())
    assert ok["pass"] and "+90 mm" in ok["why"] and "128x" in ok["why"]
    assert not compare_verdict(doc(previous__collisions=3))["pass"]
    assert not compare_verdict(doc(smooth__avoidance_gain_m=-0.001))["pass"]
    bad = compare_verdict(doc(ratio__jump_at_switch_phi_dot=0.9))
    assert not bad["pass"] and "ratio 0.90" in bad["why"]
