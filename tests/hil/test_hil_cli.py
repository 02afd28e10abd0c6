"""`amr-hil` command line."""
import json

import pytest

from hil.cli import main

pytestmark = pytest.mark.hil

REQUIRED = ("collisions", "collision_episodes", "clearance_min_m", "d_min_m", "avoidance_clearance_min_m",
            "head_error_rms_m", "head_error_max_m", "stability_violations", "jump_at_switch_phi_dot",
            "jump_at_switch_rho_dot", "max_jump_phi_dot", "max_jump_rho_dot", "mode_switches", "ticks", "overruns",
            "lateness_us", "pose_to_can_us", "tip_events", "stability_margin_plant_min_m")


def test_run_json_prints_one_object_with_the_metrics(capsys, tmp_path):
    rc = main(["run", "--duration", "1.5", "--json", "--seed", "3", "--controller", "previous",
               "--report", str(tmp_path / "rep")])
    out = capsys.readouterr()
    assert rc == 0, out.err
    lines = [x for x in out.out.splitlines() if x.strip()]
    assert len(lines) == 1
    m = json.loads(lines[0])
    for k in REQUIRED:
        assert k in m, k
    assert set(m["lateness_us"]) >= {"p50", "p99", "max"} and set(m["pose_to_can_us"]) >= {"p50", "p99"}
    assert m["controller"] == "previous" and m["seed"] == 3 and m["clock"] == "lockstep"
    files = {p.name for p in (tmp_path / "rep").iterdir()}
    assert {"paper_previous_motion.png", "paper_previous_w.png", "paper_previous_indicators.png",
            "paper_previous_phi_dot.png", "paper_previous_rho_dot.png", "paper_previous_metrics.json"} <= files
    assert "paper_previous_lateness.png" not in files  # lock-step: no wall-clock lateness, no empty figure
    assert "\r" not in out.err  # no progress line when stderr is not a terminal


def test_usage_errors(capsys, tmp_path):
    assert main(["check", "paper"]) == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nmocap: {rate_hz: -1}\n")
    assert main(["run", "--scenario", str(bad)]) == 2
    assert "mocap.rate_hz" in capsys.readouterr().err
    assert main(["run", "--bus", "udp_multicast", "--duration", "0.1"]) == 2
    assert main(["list"]) == 0
    capsys.readouterr()
    for cpus, says in (("x", "CPU numbers separated by commas"), ("4096", "CPUs of this host")):
        assert main(["run", "--clock", "realtime", "--nodes", "process", "--child-cpus", cpus, "--duration", "0.1"]) == 2
        err = capsys.readouterr().err
        assert "--child-cpus" in err and says in err and "Traceback" not in err


def test_compare_runs_both_controllers_and_overlays(capsys, tmp_path):
    rc = main(["run", "--duration", "3", "--json", "--seed", "1", "--compare", "--report", str(tmp_path)])
    out = capsys.readouterr()
    assert rc == 0, out.err
    doc = json.loads(out.out)
    assert doc["smooth"]["controller"] == "smooth" and doc["previous"]["controller"] == "previous"
    assert doc["smooth"]["seed"] == doc["previous"]["seed"] == 1
    r = doc["jump_ratio"]["jump_at_switch_phi_dot"]
    assert r == doc["previous"]["jump_at_switch_phi_dot"] / doc["smooth"]["jump_at_switch_phi_dot"]
    assert r > 10.0  # the previous method's input jumps at the switching times
    rw = doc["jump_ratio"]["max_jump_phi_dot"]
    assert rw == doc["previous"]["max_jump_phi_dot"] / doc["smooth"]["max_jump_phi_dot"] < r  # whole run beside
    assert doc["verdict"]["pass"], doc["verdict"]
    assert (tmp_path / "paper_phi_dot_compare.png").stat().st_size > 10_000
    assert (tmp_path / "paper_smooth_motion.png").exists() and (tmp_path / "paper_previous_motion.png").exists()
    g = doc["grounded"]  # the baseline: same scenario and seed, nothing ever lifted
    assert g["baseline"] == "grounded" and g["seed"] == 1 and g["duration_s"] == 3
    assert g["mode_switches"] == 0 and g["lifted_axes_max"] == 0
    assert doc["smooth"]["lifted_axes_max"] >= 2
    for m in (doc["smooth"], doc["previous"], g):
        assert all(k in m for k in REQUIRED) and "slip_transition" in m and "slip_steady" in m
    for c in ("smooth", "previous"):  # t_2 = 2 s: over [2, 3] s the grounded body already nears the obstacle
        assert doc[c]["avoidance_gain_m"] is not None
