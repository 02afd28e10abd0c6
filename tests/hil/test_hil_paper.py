"""The paper's section 4 scenario through the unchanged daemon, in lock-step on python-can's virtual bus:
both controllers, no collision, the smooth controller's input jumps much smaller; reproducibility; the other
shipped scenarios."""
import numpy as np
import pytest

from hil.run.runner import DETERMINISTIC_KEYS, GROUNDED_BASELINE, HilRun, RunOptions
from hil.run.scenario import load_scenario

pytestmark = pytest.mark.hil
# the tests that take one of the shared runs of tests/hil/conftest.py's paper_runs carry its group: one
# pytest-xdist worker runs them (and the other modules' tests of that run), each run once; the others go anywhere
ON_DEFAULT_PLANT = pytest.mark.xdist_group("paper_runs")
ON_IDEAL_PLANT = pytest.mark.xdist_group("paper_ideal_runs")


@ON_DEFAULT_PLANT
@pytest.mark.parametrize("controller", ["smooth", "previous"])
def test_paper_scenario_without_collision(paper_runs, controller):
    run, m = paper_runs(controller)
    assert m["final_state"] == "RUNNING", (m["fault_reason"], m["stop_reason"])
    assert m["running_ticks"] == int(run.duration * run.build.rate_hz)
    assert m["collisions"] == 0 and m["contacts_physical"] == 0
    assert m["clearance_min_m"] > 0.004 and m["avoidance_clearance_min_m"] > 0.02  # footprint to the disc
    assert m["tip_events"] == [] and "stability_margin_plant_min_m" in m
    assert m["stability_violations"] == 0
    assert m["head_error_max_m"] < 0.02 and m["head_error_rms_m"] < 0.005
    assert m["mode_switches"] >= 10  # the body really switched constraints around the obstacle
    assert m["lifted_axes_max"] >= 2
    assert m["slip"]["lateral_slip_ratio"] < 0.05
    assert m["ack_timeouts"] == 0
    assert m["frames"]["command_gaps"] == 0 and m["frames"]["node_timeouts"] == 0


@ON_DEFAULT_PLANT
def test_smooth_controller_jumps_much_smaller_at_the_switches(paper_runs):
    _, ms = paper_runs("smooth")
    _, mp = paper_runs("previous")
    assert ms["switch_ticks"] >= 10 and mp["switch_ticks"] >= 10
    assert ms["jump_at_switch_phi_dot"] < 0.03 * mp["jump_at_switch_phi_dot"]
    assert ms["jump_at_switch_rho_dot"] < 0.03 * mp["jump_at_switch_rho_dot"]
    assert ms["max_jump_phi_dot"] < 0.3 * mp["max_jump_phi_dot"]  # the whole-run maxima, beside them


def test_lockstep_runs_are_reproducible():
    sc = load_scenario("paper")
    sc.mocap.noise_xy_m = 0.0005  # exercise the seeded paths too
    sc.mocap.dropout = 0.05

    def go():
        return HilRun(sc, RunOptions(duration=3.0, seed=7, progress=False)).run()

    a, b = go(), go()
    for k in DETERMINISTIC_KEYS:
        assert a[k] == b[k], k


@pytest.mark.parametrize("name", ["snake", "two-obstacles"])
def test_other_shipped_scenarios(name):
    run = HilRun(name, RunOptions(progress=False))
    m = run.run()
    assert m["final_state"] == "RUNNING", (m["fault_reason"], m["stop_reason"])
    assert m["collisions"] == 0
    assert m["head_error_max_m"] < 0.03
    assert m["stability_violations"] == 0


@ON_IDEAL_PLANT
@pytest.mark.parametrize("controller", ["smooth", "previous"])
def test_slip_split_into_lift_transitions_and_the_rest(paper_runs, controller):
    # ideal servos: the test is about the split (the actuators' lag adds a steady slip of its own)
    run, m = paper_runs(controller, "ideal")
    tr, st, whole = m["slip_transition"], m["slip_steady"], m["slip"]
    assert tr["time_s"] + st["time_s"] == pytest.approx(run.duration)
    assert 0.5 < tr["time_s"] < 0.5 * run.duration  # windows of 0.15 s around the mode switches
    # the two parts make up the whole run (the plant is at rest before the start)
    assert tr["lateral_m"] + st["lateral_m"] == pytest.approx(whole["lateral_slip_ratio"] * whole["wheel_travel_m"],
                                                              abs=1e-6)
    assert max(tr["lateral_slip_speed_max"], st["lateral_slip_speed_max"]) == pytest.approx(
        whole["lateral_slip_speed_max"])
    # the grounded wheels slip more during the lift transitions than in between (the centred lift sequence
    # reduces it, see the next test)
    assert tr["lateral_slip_ratio"] > 1.2 * st["lateral_slip_ratio"]
    assert tr["lateral_slip_speed_max"] > 2 * st["lateral_slip_speed_max"]


@ON_DEFAULT_PLANT
@pytest.mark.parametrize("controller", ["smooth", "previous"])
def test_centred_lift_sequence_reduces_the_slip_of_the_transitions(paper_runs, controller):
    """control.lift_sequence centred (the default: changing axes commanded T_p/2 before t_k) against at_switch
    (pitch and rows together): less lateral slip in the transition windows, the same avoidance."""
    _, m = paper_runs(controller)
    at = HilRun("paper", RunOptions(controller=controller, progress=False,
                                    build_changes={"control": {"lift_sequence": "at_switch"}})).run()
    assert m["slip_transition"]["lateral_slip_ratio"] < 0.8 * at["slip_transition"]["lateral_slip_ratio"]
    assert m["slip"]["lateral_slip_ratio"] < at["slip"]["lateral_slip_ratio"]
    assert m["collisions"] == at["collisions"] == 0
    assert abs(m["avoidance_clearance_min_m"] - at["avoidance_clearance_min_m"]) < 0.005


@ON_DEFAULT_PLANT
def test_hil_metrics_are_the_shared_ones_of_the_true_state(paper_runs):
    """The HIL's d_min_m and clearance are amrd.sim.metrics' (the sim's) applied to the plant's true state; the
    avoidance window starts at t_2 and leaves out the approach of the grounded first interval."""
    from amrd.sim.metrics import axis_distance
    from hil.results.metrics import padded_obstacles, true_clearance

    run, m = paper_runs("smooth")
    r = run.series
    t, c = true_clearance(run)
    d = axis_distance(run.build, r["w_true"], r["phi_true"], padded_obstacles(r["obstacles"]),
                      run.plant.obstacle_radii())
    assert m["d_min_m"] == d.min() and m["clearance_min_m"] == c.min()
    late = t >= 2 * run.build.dT - 1e-9
    assert (~late).any() and m["avoidance_clearance_min_m"] == c[late].min() > m["clearance_min_m"]


@ON_DEFAULT_PLANT
def test_grounded_baseline_collides_where_the_modes_avoid(paper_runs):
    """Every axis grounded (a mode table of the all-grounded mode alone): nothing lifts, the obstacle hits the
    body; the avoidance of the mode selection is the difference in avoidance_clearance_min_m."""
    run = HilRun("paper", RunOptions(progress=False, build_changes=GROUNDED_BASELINE))
    g = run.run()
    assert len(run.daemon.table) == 1
    assert g["final_state"] == "RUNNING" and g["mode_switches"] == 0 and g["lifted_axes_max"] == 0
    assert g["collisions"] >= 1 and g["contacts_physical"] >= 1 and g["avoidance_clearance_min_m"] < 0
    for c in ("smooth", "previous"):
        _, m = paper_runs(c)
        assert m["collisions"] == 0 and m["avoidance_clearance_min_m"] > g["avoidance_clearance_min_m"] + 0.05


def test_all_grounded_both_controllers_give_the_same_input(paper, rng):
    """The grounded baseline is one run: with every row in A_sigma, B_sigma = B is square and invertible, the
    null-space term of (17) and (21) vanishes and both give u = B^-1 A v."""
    from amrd.control.step import control_step
    from amrd.model.modes import mode_table

    rows = mode_table(paper).rows[0]
    w, phi = np.array([0.02, -0.01, 3.0]), 0.3 * rng.standard_normal(paper.n)
    args = (0.3, 0.0, w, phi, rows, np.array([0.0, 0.0, np.pi]), np.array([0.01, 0.0, 0.0]),
            np.array([[-0.3, -0.05]]))
    us, up = control_step(paper, "smooth", *args).u, control_step(paper, "previous", *args).u
    np.testing.assert_allclose(us, up, rtol=1e-9, atol=1e-12)
    assert np.abs(us).max() > 1e-3
