"""The build a HIL run gives the daemon, and the --bus spec."""
import pytest

from hil.run.options import HilError, RunOptions, parse_bus, prepared_build
from hil.run.scenario import load_scenario

pytestmark = pytest.mark.hil


def test_prepared_build_lockstep_selects_inline_and_realtime_keeps_the_worker():
    sc = load_scenario("paper")
    lock = prepared_build(sc, RunOptions(clock="lockstep", controller="previous"))
    real = prepared_build(sc, RunOptions(clock="realtime", bus="socketcan:vcan0"))
    assert lock.realtime.selection_worker == "inline"  # lock-step determinism
    assert real.realtime.selection_worker == sc.build.realtime.selection_worker
    assert lock.zenoh.telemetry_hz == lock.rate_hz  # lock-step: every tick, the recording is made from it
    xproc = prepared_build(sc, RunOptions(clock="realtime", nodes="process"))  # recorded in the nodes' process
    for b in (real, xproc):  # real time: the robot's rate, whichever runs the nodes
        assert b.zenoh.telemetry_hz == sc.build.zenoh.telemetry_hz < b.rate_hz
    assert lock.controller == "previous" and real.controller == sc.controller
    assert (lock.can.interface, real.can.interface) == ("virtual", "socketcan")
    assert real.can.channel == "vcan0"


def test_build_changes_merge_into_the_prepared_sections():
    sc = load_scenario("paper")
    b = prepared_build(sc, RunOptions(build_changes={"zenoh": {"robot": "amr7"}, "safety": {"pose_timeout_s": 0.4}}))
    assert b.zenoh.robot == "amr7" and b.zenoh.telemetry_hz == b.rate_hz
    assert b.safety.pose_timeout_s == 0.4


def test_bus_spec():
    assert parse_bus("virtual") == ("virtual", None)
    assert parse_bus("socketcan:vcan0") == ("socketcan", "vcan0")
    for bad in ("socketcan:", "can0", ""):
        with pytest.raises(HilError, match="expected 'virtual' or 'socketcan:CHANNEL'"):
            parse_bus(bad)



def test_trace_memory_names_the_processes_it_traces():
    from hil.run.options import traced

    assert [traced(t, "daemon") for t in ("", "all", "daemon", "nodes", True)] == [False, True, True, False, True]
    assert [traced(t, "nodes") for t in ("", "all", "daemon", "nodes", True)] == [False, True, False, True, True]
