"""The soak loop in miniature (lock-step, seconds instead of minutes): the obstacle pass repeats, memory is
sampled, the series are not kept."""
import pytest

from hil.cli import _soak_summary
from hil.run.runner import HilRun, RunOptions
from hil.run.scenario import load_scenario

pytestmark = pytest.mark.hil


def test_soak_repeats_the_obstacle_pass_with_bounded_recording():
    sc = load_scenario("paper")
    sc.soak_repeat_s = 1.5
    run = HilRun(sc, RunOptions(duration=4.0, soak=True, keep_series=False, cyclictest=False, progress=False,
                                rss_every_s=0.5))
    m = _soak_summary(run.run())
    assert max(run.plant.obst.pass_start) >= 3.0  # restarted at least twice
    assert run.series["t"].size == 0  # nothing kept per tick
    assert m["rss_kb"]["samples"] >= 2 and m["rss_kb"]["start"] > 0
    assert m["collisions"] == 0 and m["final_state"] == "RUNNING"
    assert set(m["lost_frames"]) >= {"command_gaps", "rx_overflow", "tx_errors"}
    assert m["faults"]["node_timeouts"] == 0
    assert m["trips"] == [] and m["verdict"]["pass"]
    crit = m["verdict"]["criteria"]  # 4 s: shorter than the warm-up, and lock-step has no telemetry subscriber
    assert crit["rss"]["pass"] is None and crit["trips"]["pass"] and crit["telemetry"]["pass"] is None
    assert set(m["rss"]["processes"]) >= {"daemon"} and m["rss"]["warmup_s"] == 120.0


def test_soak_text_output_states_each_criterion(capsys):
    import re

    from hil.cli import main

    # lock-step runs faster than the wall clock: a warm-up of 0 and samples every 0.1 s of wall time judge it
    rc = main(["soak", "--clock", "lockstep", "--minutes", "0.1", "--warmup", "0", "--rss-every", "0.1"])
    out = capsys.readouterr().out
    rss = re.search(r"^  rss       (PASS|FAIL): anonymous resident memory (grew more than 1024 kB )?after the "
                    r"warm-up \(0 s\)(.*)daemon [+-]\d+ kB", out, re.M)
    assert rss, out  # a 6-second run judged from its start: it may have grown while it warms up
    assert "  trips     PASS: no trip of the daemon's own" in out and "  telemetry not judged" in out
    assert (rc, "soak verdict: PASS" in out) == ((0, True) if rss.group(1) == "PASS" else (1, False))


def test_soak_records_a_trip_and_recovers_from_it():
    from hil.run.scenario import Fault

    sc = load_scenario("paper")
    sc.soak_repeat_s = 2.0
    sc.faults = [Fault("pose_dropout", 1.0, duration_s=0.5)]
    run = HilRun(sc, RunOptions(duration=4.0, soak=True, keep_series=False, cyclictest=False, progress=False))
    m = _soak_summary(run.run())
    rec = m["recoveries"]
    assert len(rec) >= 1
    assert rec[0]["state"] == "STOPPED" and "pose stale" in rec[0]["reason"]
    assert 1.0 <= rec[0]["t_s"] <= 1.5
    assert any(r["recovered"] for r in rec)
    assert m["final_state"] == "RUNNING"
    # lock-step: virtual time has no host stall, so the trip is the daemon's own and the verdict judges it
    assert m["trips"][0]["cause"] == "pose_stale" and m["trips"][0]["state"] == "STOPPED"
    assert m["trips_by_cause"].get("pose_stale", 0) >= 1 and "host_stall" not in m["trips_by_cause"]
    assert not m["verdict"]["pass"] and m["verdict"]["judged_trips"] == len(m["trips"])
