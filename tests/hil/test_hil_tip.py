"""The stability guard against a plant that can fall: the shipped `tip` scenario forces a statically unstable
mode. With the guard off the plant tips (a tip event, every node faulted, the run's verdict says tipped);
with the guard on the same scenario stands."""
import pytest

from hil.cli import main
from hil.run.runner import HilRun, RunOptions

pytestmark = pytest.mark.hil


def test_the_unstable_mode_tips_the_plant_with_the_guard_off():
    m = HilRun("tip", RunOptions()).run()
    assert m["tipped"] and len(m["tip_events"]) == 1
    ev = m["tip_events"][0]
    assert ev["grounded"] == [7, 8] and ev["margin_m"] < 0.0
    assert m["stability_margin_plant_min_m"] == ev["margin_m"]
    assert m["final_state"] == "FAULT" and "overcurrent" in m["fault_reason"]


def test_the_guard_keeps_the_same_scenario_standing():
    m = HilRun("tip", RunOptions(build_changes={"stability": {"enabled": True}})).run()
    assert not m["tipped"] and m["tip_events"] == []
    assert m["stability_margin_plant_min_m"] > 0.0
    assert m["final_state"] == "RUNNING"


def test_the_cli_verdict_says_tipped(capsys):
    assert main(["run", "--scenario", "tip", "--duration", "2.5"]) == 1
    err = capsys.readouterr().err
    assert "tipped at t=" in err and "[7, 8]" in err
