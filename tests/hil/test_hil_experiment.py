"""The paper's section 5 experiment in the HIL (`amr-hil run --scenario experiment`): dT = 2 s, kappa of
the smooth controller cos(2 pi t / dT) - 1 (previous: -1), a person pushing the obstacle at the body, a
tracker's latency, jitter and dropout bursts; both controllers through the unchanged daemon."""
import numpy as np
import pytest

from hil.run.runner import GROUNDED_BASELINE, HilRun, RunOptions
from hil.run.scenario import load_scenario

pytestmark = [pytest.mark.hil, pytest.mark.xdist_group("test_hil_experiment")]  # HIL runs shared by its tests: one pytest-xdist worker runs all of them

DURATION = 30.0  # the whole scenario: the person reaches the body line only near its end
_RUNS = {}


def experiment_run(controller, **kw):
    key = (controller, repr(sorted(kw.items())))
    if key not in _RUNS:
        run = HilRun("experiment", RunOptions(controller=controller, progress=False, duration=DURATION, **kw))
        _RUNS[key] = (run, run.run())
    return _RUNS[key]


def test_experiment_scenario_is_section_5():
    sc = load_scenario("experiment")
    assert sc.build.dT == 2.0 and list(sc.build.K) == [1.0, 1.0, 1.0] and sc.build.kappa_c == 1.0
    assert sc.trajectory == {"type": "paper"}
    (ob,) = sc.obstacles
    assert ob.track is not None and ob.track.points.shape[0] > 5  # the operator's seeded moves
    assert sc.mocap.latency_s > 0 and sc.mocap.latency_jitter_s > 0 and sc.mocap.dropout > 0
    assert sc.mocap.dropout_frames > 1 and sc.mocap.noise_xy_m > 0


@pytest.mark.parametrize("controller", ["smooth", "previous"])
def test_experiment_tracks_and_avoids_the_person(controller):
    run, m = experiment_run(controller)
    assert m["final_state"] == "RUNNING", (m["fault_reason"], m["stop_reason"])
    assert m["collisions"] == 0 and m["contacts_physical"] == 0
    assert m["stability_violations"] == 0
    assert m["head_error_max_m"] < 0.01
    assert m["mode_switches"] >= 5
    assert m["mocap"]["dropped"] > 0  # the tracker did lose samples
    obs = np.array([o[0] for o in run.series["obstacles"]])
    assert np.ptp(obs[:, 1]) > 0.2  # the person moved the obstacle towards the body


def test_experiment_smooth_jumps_much_smaller_than_previous():
    _, ms = experiment_run("smooth")
    _, mp = experiment_run("previous")
    assert mp["jump_at_switch_phi_dot"] > 10 * ms["jump_at_switch_phi_dot"]
    assert mp["jump_at_switch_rho_dot"] > 10 * ms["jump_at_switch_rho_dot"]
    assert mp["max_jump_phi_dot"] > 5 * ms["max_jump_phi_dot"]  # the whole-run maxima, beside them


def test_experiment_grounded_baseline_collides():
    """Without mode switching the person's obstacle reaches the body: the avoidance is the controller's."""
    _, m = experiment_run("smooth", build_changes=GROUNDED_BASELINE)
    assert m["collisions"] >= 1


def test_experiment_is_reproducible():
    _, a = experiment_run("smooth")
    run = HilRun("experiment", RunOptions(controller="smooth", progress=False, duration=DURATION))
    b = run.run()
    for k in ("collisions", "d_min_m", "clearance_min_m", "head_error_max_m", "jump_at_switch_phi_dot",
              "max_jump_phi_dot", "mode_switches", "ticks"):
        assert a[k] == b[k], k
