"""The paper's section 4 scenario through the unchanged daemon, in lock-step on python-can's virtual bus:
both controllers, no collision, the smooth controller's input jumps much smaller; reproducibility; the other
shipped scenarios."""
import pytest

from hil.runner import DETERMINISTIC_KEYS, HilRun, RunOptions
from hil.scenario import load_scenario

pytestmark = pytest.mark.hil

_RUNS = {}


def paper_run(controller):
    if controller not in _RUNS:
        run = HilRun("paper", RunOptions(controller=controller, progress=False))
        _RUNS[controller] = (run, run.run())
    return _RUNS[controller]


@pytest.mark.parametrize("controller", ["smooth", "previous"])
def test_paper_scenario_without_collision(controller):
    run, m = paper_run(controller)
    assert m["final_state"] == "RUNNING", (m["fault_reason"], m["stop_reason"])
    assert m["running_ticks"] == int(run.duration * run.build.rate_hz)
    assert m["collisions"] == 0 and m["contacts_physical"] == 0
    assert m["clearance_min_m"] > 0.02
    assert m["stability_violations"] == 0
    assert m["head_error_max_m"] < 0.02 and m["head_error_rms_m"] < 0.005
    assert m["mode_switches"] >= 10  # the body really switched constraints around the obstacle
    assert m["lifted_axes_max"] >= 2
    assert m["slip"]["lateral_slip_ratio"] < 0.05
    assert m["ack_timeouts"] == 0
    assert m["frames"]["command_gaps"] == 0 and m["frames"]["node_timeouts"] == 0


def test_smooth_controller_jumps_much_smaller():
    _, ms = paper_run("smooth")
    _, mp = paper_run("previous")
    assert ms["max_jump_phi_dot"] < 0.3 * mp["max_jump_phi_dot"]
    assert ms["max_jump_rho_dot"] < 0.3 * mp["max_jump_rho_dot"]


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
