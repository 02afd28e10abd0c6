"""Lateral slip split into lift-transition windows and the rest: the windows, the split, and the
sequencing experiment that measures the policies of amrd.control.lift_sequence on the plant."""
import numpy as np
import pytest

from hil.studies.lift_experiment import experiment, main as experiment_main
from hil.world.plant import PlantParams
from hil.results.slip import split_slip, transition_mask

pytestmark = pytest.mark.hil

DT = 0.01


def test_transition_window_follows_a_change_of_the_commanded_set_for_one_transition_time():
    t = np.arange(1, 101) * DT
    lifted = np.zeros((100, 3), dtype=bool)
    lifted[49:, 1] = True  # axis 2 commanded lifted from t = 0.50 s
    mask = transition_mask(t, lifted, np.zeros(100, dtype=bool), 0.15)
    assert set(np.round(t[mask], 2)) == set(np.round(np.arange(50, 66) * DT, 2))  # [0.50, 0.65]


def test_transition_window_includes_the_plants_own_transitions_and_a_first_tick_change():
    t = np.arange(1, 11) * DT
    lifted = np.zeros((10, 2), dtype=bool)
    lifted[:, 0] = True  # lifted from the first tick on (all grounded before it)
    flag = np.zeros(10, dtype=bool)
    flag[8] = True
    mask = transition_mask(t, lifted, flag, 0.02)
    np.testing.assert_array_equal(mask, [True, True, True, False, False, False, False, False, True, False])


def test_split_slip_ratios_maxima_and_times():
    lat = np.array([1.0, 2.0, 3.0, 4.0]) * 1e-3
    travel = np.array([0.1, 0.1, 0.2, 0.2])
    vmax = np.array([0.001, 0.02, 0.003, 0.004])
    s = split_slip(lat, travel, vmax, np.array([False, True, False, False]), DT)
    assert s["transition"]["lateral_slip_ratio"] == pytest.approx(0.02)
    assert s["transition"]["lateral_slip_speed_max"] == 0.02 and s["transition"]["time_s"] == pytest.approx(0.01)
    assert s["steady"]["lateral_slip_ratio"] == pytest.approx(8e-3 / 0.5)
    assert s["steady"]["lateral_slip_speed_max"] == 0.004 and s["steady"]["time_s"] == pytest.approx(0.03)
    empty = split_slip(lat, travel, vmax, np.zeros(4, dtype=bool), DT)["transition"]
    assert empty["lateral_slip_ratio"] == 0.0 and empty["lateral_slip_speed_max"] == 0.0


def test_centred_lift_sequence_halves_the_previous_controllers_transition_slip():
    # ideal servos: the test is about the lift sequencing (the actuators' lag adds steady slip of its own)
    r = experiment("paper", 4.0, controllers=("previous",), policies=("at_switch", "centred"),
                   plant_params=PlantParams.ideal())["previous"]
    at, ce = r["at_switch"], r["centred"]
    assert at["mode_switches"] >= 2 and ce["mode_switches"] == at["mode_switches"]
    # at_switch: the slip is in the transitions, far above the rest of the run
    assert at["slip_transition"]["lateral_slip_ratio"] > 50 * at["slip_steady"]["lateral_slip_ratio"]
    assert ce["slip_transition"]["lateral_m"] < 0.6 * at["slip_transition"]["lateral_m"]
    assert ce["slip_transition"]["lateral_slip_speed_max"] < 0.7 * at["slip_transition"]["lateral_slip_speed_max"]
    assert ce["stability_violations"] == at["stability_violations"] == 0


def test_experiment_cli_rejects_a_scenario_it_cannot_drive(capsys):
    assert experiment_main(["--scenario", "snake", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lift_experiment: scenario 'snake'") and "Traceback" not in err
