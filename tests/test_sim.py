"""The paper's section 4 simulation: tracking, avoidance and smoothness, asserted with margin."""
import json
import subprocess
import sys

import numpy as np
import pytest

from amrd.config import load_build
from amrd.sim import simulate

REQUIRED = {"controller", "modes", "n_modes", "duration_s", "dt_s", "max_jump_phi_dot", "max_jump_rho_dot", "d_min_m",
            "head_error_max_m", "head_error_final_m", "min_singularity", "selections", "selection_ms_median",
            "stability_violations"}


@pytest.fixture(scope="module")
def paper_runs():
    b = load_build("paper-n8")
    return {c: simulate(b, controller=c, modes="reduced", duration=25.0) for c in ("smooth", "previous")}


@pytest.mark.parametrize("controller", ["smooth", "previous"])
def test_tracks_and_avoids(paper_runs, controller):
    s = paper_runs[controller].summary
    assert s["head_error_max_m"] < 1e-3 and s["head_error_final_m"] < 1e-4
    assert s["d_min_m"] > 0.07, "well above 5 cm"
    assert s["min_singularity"] > 0.01
    assert s["selections"] == 25 and s["stability_violations"] == 0
    # the obstacle's closest axis distance grows once the body bends: it is not a straight pass-through
    ser = paper_runs[controller].series
    assert np.abs(ser["phi"]).max() > 0.1


def test_smooth_jumps_at_least_8x_smaller(paper_runs):
    sm, pr = paper_runs["smooth"].summary, paper_runs["previous"].summary
    assert pr["max_jump_phi_dot"] >= 8 * sm["max_jump_phi_dot"]
    assert pr["max_jump_rho_dot"] >= 8 * sm["max_jump_rho_dot"]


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
    assert sm["d_min_m"] > 0.07 and sm["head_error_max_m"] < 1e-3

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
    s = simulate(load_build(name), "smooth", "reduced", duration=15.0).summary
    assert s["head_error_max_m"] < 1e-3 and s["d_min_m"] > 0.05 and s["selection_fallbacks"] == 0


def test_cli_json_and_plots(tmp_path):
    r = subprocess.run([sys.executable, "-m", "amrd.cli", "sim", "--duration", "4", "--json", "--plot", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert REQUIRED <= set(doc)
    assert doc["controller"] == "smooth" and doc["modes"] == "reduced" and doc["n_modes"] == 8
    names = {p.name for p in tmp_path.iterdir()}
    for f in ("smooth_reduced_motion.png", "smooth_reduced_w.png", "smooth_reduced_indicators.png",
              "smooth_reduced_phi_dot.png", "smooth_reduced_rho_dot.png", "phi_dot_compare.png"):
        assert f in names
        assert (tmp_path / f).stat().st_size > 10_000
