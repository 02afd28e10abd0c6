"""The paper's section 4 simulation: tracking, avoidance and smoothness, asserted with margin; the robot's
guards and rate limits (the supervisor) hold in it."""
import json

import numpy as np
import pytest

from amrd.build.config import load_build
from amrd.cli.main import main as amrd_main
from amrd.control.trajectory import Arc
from amrd.sim.simulate import simulate
from amrd.testing.inprocess import run_main

# the tests that read the module-scoped paper runs: one pytest-xdist worker runs all of them (the others, each with
# runs of its own, go to either worker)
ON_PAPER_RUNS = pytest.mark.xdist_group("test_sim")

REQUIRED = {"controller", "modes", "n_modes", "duration_s", "dt_s", "max_jump_phi_dot", "max_jump_rho_dot", "d_min_m",
            "head_error_max_m", "head_error_final_m", "min_singularity", "selections", "selection_ms_median",
            "stability_violations", "avoidance_clearance_min_m", "rate_limited_steps", "max_abs_phi_dot",
            "max_abs_rho_dot", "jump_at_switch_phi_dot", "jump_at_switch_rho_dot", "clearance_min_m", "collisions"}


def tracking_error(run, hold_s=1.0):
    """(max head error over the run, max head error away from the rate limits: not at a scaled step or within
    hold_s after one). Scaling the whole input scales w_dot too, so the head falls behind w_d while the rate
    limits act and catches up at the rate K afterwards."""
    ser = run.series
    err = np.hypot(*(ser["w"][:, :2] - ser["w_d"][:, :2]).T)
    lim = (ser["u_scale"] < 1.0).astype(float)
    near = np.convolve(lim, np.ones(int(round(hold_s / run.summary["dt_s"])) + 1))[: len(lim)] > 0
    return float(err.max()), float(err[~near].max())


@pytest.fixture(scope="module")
def paper_runs():
    b = load_build("paper-n8")
    return {c: simulate(b, controller=c, modes="reduced", duration=25.0) for c in ("smooth", "previous")}


@ON_PAPER_RUNS
@pytest.mark.parametrize("controller", ["smooth", "previous"])
def test_tracks_and_avoids(paper_runs, controller):
    s = paper_runs[controller].summary
    assert s["head_error_max_m"] < 1e-3 and s["head_error_final_m"] < 1e-4
    assert s["d_min_m"] > 0.07, "well above 5 cm"
    assert s["min_singularity"] > 0.01
    assert s["selections"] == 25 and s["stability_violations"] == 0 and s["stop_reason"] is None
    # the obstacle's closest axis distance grows once the body bends: it is not a straight pass-through
    ser = paper_runs[controller].series
    assert np.abs(ser["phi"]).max() > 0.1


@ON_PAPER_RUNS
def test_smooth_jumps_at_the_switches_100x_smaller(paper_runs):
    sm, pr = paper_runs["smooth"].summary, paper_runs["previous"].summary
    assert pr["jump_at_switch_phi_dot"] >= 100 * sm["jump_at_switch_phi_dot"]
    assert pr["jump_at_switch_rho_dot"] >= 100 * sm["jump_at_switch_rho_dot"]
    # smooth's largest change is its kappa ramp between the switches, not a jump at one
    assert sm["max_jump_phi_dot"] > 10 * sm["jump_at_switch_phi_dot"]
    assert pr["max_jump_phi_dot"] == pr["jump_at_switch_phi_dot"]


@ON_PAPER_RUNS
def test_modes_actually_switch(paper_runs):
    ser = paper_runs["smooth"].series
    assert ser["lifted"].any(axis=1).mean() > 0.5
    assert len(np.unique(ser["mode"])) >= 3


@pytest.mark.slow
def test_full_table_smooth_vs_previous():
    b = load_build("paper-n8")
    sm_run = simulate(b, "smooth", "full", duration=12.0)
    pr_run = simulate(b, "previous", "full", duration=12.0)
    sm = sm_run.summary
    assert sm["n_modes"] == 247
    assert sm["d_min_m"] > 0.07
    e_all, e_free = tracking_error(sm_run)
    assert e_all < 3e-3 and e_free < 1e-3

    # The paper's point (Fig. 5): the previous method's input jumps at the switching times, the smooth
    # one's does not. Compared where it happens — at t_k — rather than as the overall max of |du| per
    # step, which for the smooth method is a fast but continuous change between switching times.
    def switch_jumps(run):
        t, u = run.series["t"], run.series["u"]
        k = np.flatnonzero(np.isclose(np.mod(t, b.dT), 0.0, atol=1e-9) & (t > 0))
        d = np.abs(u[k] - u[k - 1])
        return d[:, : b.n].max(), d[:, b.n:].max()

    (sp, sr), (pp, pr) = switch_jumps(sm_run), switch_jumps(pr_run)
    assert pp >= 100 * sp and pr >= 100 * sr
    assert pp > 0.5 and pr > 0.5  # the previous method's jump is a real discontinuity
    assert pr_run.summary["max_jump_phi_dot"] >= pp


@pytest.mark.parametrize("name", ["snake-n8", "dual-n8"])
def test_other_builds(name):
    run = simulate(load_build(name), "smooth", "reduced", duration=15.0)
    s = run.summary
    e_all, e_free = tracking_error(run)
    assert e_all < 5e-3 and e_free < 1e-3 and s["d_min_m"] > 0.05 and s["selection_fallbacks"] == 0


@ON_PAPER_RUNS
@pytest.mark.parametrize("controller", ["smooth", "previous"])
def test_rate_limits_honoured_like_the_robot(paper_runs, controller):
    b = load_build("paper-n8")
    run = paper_runs[controller]
    s, ser = run.summary, run.series
    assert s["max_abs_phi_dot"] <= b.joint_rate_max and s["max_abs_rho_dot"] <= b.wheel_rate_max
    assert s["rate_limited_steps"] == int((ser["u_scale"] < 1.0).sum()) > 0  # the limits actually act here
    assert s["max_abs_phi_dot"] == b.joint_rate_max  # and are reached, not undershot


@ON_PAPER_RUNS
def test_first_interval_all_grounded_and_the_avoidance_window(paper_runs):
    b = load_build("paper-n8")
    run = paper_runs["smooth"]
    ser, s = run.series, run.summary
    first = ser["t"] < b.dT
    assert not ser["lifted"][first].any() and (ser["mode"][first] == 0).all()
    late = ser["t"] >= 2 * b.dT - 1e-9
    assert s["avoidance_from_s"] == 2 * b.dT
    assert s["avoidance_clearance_min_m"] == ser["clearance"][late].min()
    assert s["clearance_min_m"] == ser["clearance"].min() < s["avoidance_clearance_min_m"]  # the start is closer


@ON_PAPER_RUNS
def test_grounded_table_is_the_avoidance_reference(paper_runs):
    b = load_build("paper-n8")
    g = simulate(b, "smooth", "grounded", duration=25.0)
    sg = g.summary
    assert sg["modes"] == "grounded" and sg["n_modes"] == 1 and sg["mode_switches"] == 0
    assert not g.series["lifted"].any()
    assert sg["head_error_max_m"] < 1e-3 and sg["stability_violations"] == 0
    # lifting is what keeps the body away from the obstacle: both controllers beat the grounded robot
    assert sg["collisions"] > 0 and sg["clearance_min_m"] < 0  # the point obstacle runs through its body
    for c in ("smooth", "previous"):
        assert paper_runs[c].summary["collisions"] == 0
        assert paper_runs[c].summary["avoidance_clearance_min_m"] > sg["avoidance_clearance_min_m"] + 0.05


def test_grounded_table_from_the_build_file():
    from amrd.model.modes import mode_table

    b = load_build("paper-n8").with_changes(modes={"table": "grounded"})
    t = mode_table(b)
    assert t.kind == "grounded" and len(t) == 1 and not t.lifted.any() and t.rows.all()
    s = simulate(b, duration=2.0).summary
    assert s["modes"] == "grounded" and s["n_modes"] == 1


def test_sim_ends_at_a_stop_request():
    """A tight arc bends the body beyond a 0.1 rad joint limit during the all-grounded first interval: the
    supervisor's joint-limit stop ends the run there, as the daemon would stop the robot."""
    b = load_build("paper-n8").with_changes(limits={"joint_angle": 0.1})
    run = simulate(b, "smooth", "reduced", duration=5.0, trajectory=Arc((0.0, 0.0, np.pi), 0.0, 0.05, 0.3))
    s = run.summary
    assert s["stop_reason"].startswith("joint_limit: joint ") and 0.0 < s["stopped_at_s"] < b.dT
    assert len(run.series["t"]) == int(round(s["stopped_at_s"] / s["dt_s"]))
    assert np.abs(run.series["phi"]).max() <= 0.1  # every recorded step within the limit


def test_sim_stop_at_the_first_step_json_safe():
    phi0 = np.zeros(8)
    phi0[3] = 1.6  # beyond limits.joint_angle = 1.57 from the start
    s = simulate(load_build("paper-n8"), "smooth", "reduced", duration=2.0, phi0=phi0).summary
    assert s["stopped_at_s"] == 0.0 and "1.600 rad" in s["stop_reason"]
    assert s["d_min_m"] is None and s["head_error_max_m"] is None
    json.dumps(s, allow_nan=False)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-n8", "snake-n8", "dual-n8"])
@pytest.mark.parametrize("controller", ["smooth", "previous"])
def test_full_table_selection_never_trips_the_stability_guard(name, controller):
    """The selector checks stability at t_k too and with a cushion over the guard's margin: on the full table of
    every shipped build, for both controllers, the guard does not have to ground the body."""
    run = simulate(load_build(name), controller, "full", duration=25.0)
    s = run.summary
    assert s["stability_violations"] == 0 and s["stop_reason"] is None and s["selection_fallbacks"] == 0
    lifted = run.series["lifted"].any(axis=1)
    assert lifted.mean() > 0.3
    assert run.series["margin"][lifted].min() > load_build(name).stability.margin_m


def test_cli_json_and_plots(tmp_path):
    r = _amrd("sim", "--duration", "4", "--json", "--plot", tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert REQUIRED <= set(doc)
    assert doc["controller"] == "smooth" and doc["modes"] == "reduced" and doc["n_modes"] == 8
    assert doc["max_abs_phi_dot"] <= load_build("paper-n8").joint_rate_max
    names = {p.name for p in tmp_path.iterdir()}
    for f in ("smooth_reduced_motion.png", "smooth_reduced_w.png", "smooth_reduced_indicators.png",
              "smooth_reduced_phi_dot.png", "smooth_reduced_rho_dot.png", "phi_dot_compare.png"):
        assert f in names
        assert (tmp_path / f).stat().st_size > 10_000


def test_cli_grounded_table():
    r = _amrd("sim", "--duration", "2", "--modes", "grounded", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert REQUIRED <= set(doc) and doc["modes"] == "grounded" and doc["n_modes"] == 1 and doc["mode_switches"] == 0


def _amrd(*argv):
    """amrd's command line in this process (exit code, stdout, stderr as a subprocess would give them)."""
    return run_main(amrd_main, argv)


def _sim_cli(*argv):
    return _amrd("sim", "--json", *argv)


def test_sim_flags_reach_the_build_and_the_start(tmp_path):
    """--dT, --kappa-c, --K and --head-error: the paper's figures without editing code."""
    from argparse import Namespace

    from amrd.sim.inputs import sim_inputs

    b = load_build("paper-n8")
    args = Namespace(dT=2.0, kappa_c=0.5, K=[2.0, 2.0, 1.0], head_error=[0.01, -0.02, 0.1], trajectory=None,
                     path_speed=None, path_frame="world", obstacles=None, seed=0, duration=10.0)
    b2, kw = sim_inputs(args, b)
    assert b2.dT == 2.0 and b2.kappa_c == 0.5 and list(b2.K) == [2.0, 2.0, 1.0]
    np.testing.assert_allclose(kw["w0"], [0.01, -0.02, np.pi + 0.1])
    r = simulate(b2, duration=10.0, **kw)
    assert r.summary["selections"] == 5  # dT = 2 s over 10 s
    err = np.hypot(*(r.series["w"][:, :2] - r.series["w_d"][:, :2]).T)
    assert err[0] == pytest.approx(np.hypot(0.01, 0.02)) and err[-1] < 1e-4  # converges at K


def test_sim_trajectory_and_obstacles_from_files(tmp_path):
    (tmp_path / "s.csv").write_text("x,y\n0,0\n0.05,0.02\n0.10,0.0\n0.15,-0.02\n0.2,0\n")
    (tmp_path / "o.yaml").write_text(
        "obstacles:\n"
        "  - {id: a, radius: 0.05, p0: [-0.3, -0.2], vel: [0.0, 0.01]}\n"
        "  - {id: b, radius: 0.03, path: [[0, -0.9, 0.3], [10, -0.9, 0.12], [20, -0.8, 0.25]]}\n")
    p = _sim_cli("--duration", "12", "--trajectory", str(tmp_path / "s.csv"), "--path-speed", "0.015",
                 "--obstacles", str(tmp_path / "o.yaml"))
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["head_error_max_m"] < 0.01  # the file's path is followed
    # both files' obstacles are in the run: the 5 cm disc crossing at 1 cm/s reaches the footprint (its edge
    # passes within the half-tread of the centre line), and the footprint counts it, tick by tick
    assert s["clearance_min_m"] < 0 and s["collisions"] > 0 and s["collision_episodes"] >= 1
    assert s["d_min_m"] < 0.05 and s["mode_switches"] > 0


@pytest.mark.parametrize("argv, needle", [
    (["--trajectory", "MISSING.csv"], "cannot read trajectory file"),
    (["--obstacles", "MISSING.yaml"], "cannot read obstacles file"),
    (["--dT", "0.1"], "selection_lead_s"),
    (["--K", "1,2"], "expected 3 comma-separated"),
])
def test_sim_bad_inputs_one_line(argv, needle):
    p = _sim_cli("--duration", "1", *argv)
    assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr


def test_sim_obstacle_radius_in_cost_and_collisions():
    """The same obstacle with a radius: d_min is measured to its edge (smaller by the radius), and a radius
    that reaches the footprint (centre line widened by the half-tread) is a collision."""
    from amrd.sim.metrics import clearance

    b = load_build("paper-n8")
    pt = simulate(b, duration=6.0)
    rad = simulate(b, duration=6.0, obstacle_radius=[0.03])
    assert rad.summary["d_min_m"] < pt.summary["d_min_m"] - 0.02
    assert rad.summary["clearance_min_m"] < pt.summary["clearance_min_m"]
    w, phi = np.array([[0.0, 0.0, np.pi]]), np.zeros((1, b.n))
    y = 0.5 * b.tread + 0.04  # 4 cm beside the body's edge
    assert clearance(b, w, phi, [[[-0.5, y]]], [0.03])[0] == pytest.approx(0.01)
    assert clearance(b, w, phi, [[[-0.5, y]]], [0.05])[0] < 0


def test_sim_compare_gives_the_avoidance_gain_over_grounded():
    p = _sim_cli("--duration", "6", "--compare")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert set(doc) == {"smooth", "previous", "grounded", "jump_ratio"}
    for c in ("smooth", "previous"):
        assert REQUIRED <= set(doc[c]) and doc[c]["avoidance_gain_m"] > 0.02
    r = doc["jump_ratio"]
    assert r["jump_at_switch_phi_dot"] == doc["previous"]["jump_at_switch_phi_dot"] / doc["smooth"]["jump_at_switch_phi_dot"]
    assert r["max_jump_phi_dot"] == doc["previous"]["max_jump_phi_dot"] / doc["smooth"]["max_jump_phi_dot"]


def test_sim_lead_of_one_period_switches_and_a_shorter_one_is_refused():
    b = load_build("paper-n8")
    s = simulate(b.with_changes(realtime={"selection_lead_s": 1.0 / b.rate_hz}), duration=4.0).summary
    assert s["selections"] == 4 and s["selection_fallbacks"] == 0 and s["mode_switches"] >= 2
    from amrd.build.config import ConfigError

    for lead in (0.0, 0.5 / b.rate_hz):  # no tick falls in [t_k - lead, t_k): it would never switch
        with pytest.raises(ConfigError) as e:
            b.with_changes(realtime={"selection_lead_s": lead})
        msg = str(e.value)
        assert "realtime.selection_lead_s" in msg and "expected >= one control period" in msg and "\n" not in msg


def test_sim_paper_preset_selects_at_t0_from_the_state_at_t_k_without_rate_limits():
    from argparse import Namespace

    from amrd.sim.inputs import sim_inputs

    args = Namespace(dT=None, kappa_c=None, K=None, head_error=None, trajectory=None, path_speed=None,
                     path_frame="world", obstacles=None, seed=0, duration=3.0, paper=True)
    b, kw = sim_inputs(args, load_build("paper-n8"))
    assert kw["select_at"] == "t_k" and b.selection.prediction_dt == 0.01 and b.mode_table == "full"
    runs = {c: simulate(b, controller=c, duration=3.0, **kw) for c in ("smooth", "previous")}
    for r in runs.values():
        s = r.summary
        assert s["n_modes"] == 247 and s["rate_limited_steps"] == 0 and s["stop_reason"] is None
        assert s["selections"] == 3  # t_0, t_1, t_2: t_0 selects too
    # from the state at t_0 the previous controller lifts at once (the robot-safe default runs [t_0, t_1) grounded)
    assert runs["previous"].series["lifted"][0].any()
    pr, sm = runs["previous"].summary, runs["smooth"].summary
    assert pr["max_abs_phi_dot"] > load_build("paper-n8").joint_rate_max  # no rate limit caps it
    assert pr["jump_at_switch_phi_dot"] > 100 * sm["jump_at_switch_phi_dot"]
