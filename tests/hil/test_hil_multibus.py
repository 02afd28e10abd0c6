"""The HIL with the robot on two CAN FD buses (`can.buses`): the virtual nodes of each bus on their own
python-can virtual channel, the unchanged daemon on an amrd.io.can.multi.MultiBus. A lock-step run of the paper
scenario gives the same figures as on one bus; with the nodes in their own process (real time, bounded) each bus
is a socket pair of its own and both ends a MultiBus."""
import pytest

from hil.results.metrics import DETERMINISTIC_KEYS
from hil.run.options import HilError
from hil.run.runner import HilRun, RunOptions

pytestmark = pytest.mark.hil

TWO_BUSES = {"fd": True, "buses": [{"channel": "can0", "nodes": [1, 2, 3, 4]}, {"channel": "can1", "nodes": [5, 6, 7, 8]}]}
SAME = tuple(k for k in DETERMINISTIC_KEYS if k != "frames") + ("node_states", "can_protocol")
#: the link's counters that depend on the wall time the host took (a stall of this shared VM), not the wiring
WALL_TIME_COUNTERS = ("rx_overflow", "rx_stale_frames", "rx_behind_budget")


def wired(counters):
    return {k: v for k, v in counters.items() if k not in WALL_TIME_COUNTERS}


def test_lockstep_paper_run_on_two_fd_buses_gives_the_one_bus_figures():
    m1 = HilRun("paper", RunOptions(duration=1.0, progress=False, build_changes={"can": {"fd": True}})).run()
    run = HilRun("paper", RunOptions(duration=1.0, progress=False, build_changes={"can": TWO_BUSES}))
    m2 = run.run()
    assert m2["final_state"] == "RUNNING", (m2.get("fault_reason"), m2.get("stop_reason"))
    assert {k: m2[k] for k in SAME} == {k: m1[k] for k in SAME}
    assert wired(m2["can_counters"]) == wired(m1["can_counters"])  # the link sees one robot: same frames, no errors
    f1, f2 = m1["frames"], m2["frames"]
    assert f2["syncs"] == f1["syncs"] and f2["nodes_tx"] == f1["nodes_tx"]
    assert f2["nodes_rx"] == 2 * f1["nodes_rx"]  # each bus's nodes got that bus's SyncCommand
    assert f2["command_gaps"] == 0 and f2["node_timeouts"] == 0
    assert [b.names for b in (run.rig.bus_daemon, run.rig.bus_nodes)] == [("can0", "can1")] * 2


def test_realtime_run_with_the_nodes_in_their_own_process_on_two_fd_buses():
    run = HilRun("paper", RunOptions(clock="realtime", nodes="process", duration=3.0, progress=False,
                                     cyclictest=False, build_changes={"can": TWO_BUSES}))
    m = run.run()
    assert run.rig.bus_daemon.names == ("can0", "can1")  # the daemon's side: one MultiBus over two socket pairs
    assert m["nodes"] == "process" and m["can_protocol"] == 2
    assert m["ticks"] >= 0.5 * 3.0 * run.build.rate_hz
    f = m["frames"]
    # every Sync went out on both buses; each bus's nodes answered on theirs
    assert f["syncs"] > 100 and f["nodes_rx"] >= 2 * f["syncs"] and f["nodes_tx"] > 0
    assert m["sync_interval_us"]["n"] > 100 and m["feedback_age_us"]["n"] > 100
    assert set(m["tick_split_us"]) >= {"read", "supervise", "write", "publish", "tick"}
    if m["final_state"] != "RUNNING":  # a trip on this shared VM is reported with its cause, not hidden
        assert m["stop_reason"] or m["fault_reason"]
    for ch in (run.rig.nodes_proc, run.rig.mocap_proc):
        assert ch.proc.poll() is not None


def test_socketcan_bus_names_one_channel_per_bus():
    with pytest.raises(HilError, match="name one channel each, e.g. socketcan:vcan0,vcan1"):
        HilRun("paper", RunOptions(bus="socketcan:vcan0", build_changes={"can": TWO_BUSES}))
    run = HilRun("paper", RunOptions(bus="socketcan:vcan0,vcan1", build_changes={"can": TWO_BUSES}))
    assert [b["channel"] for b in run.build.can.buses] == ["vcan0", "vcan1"]
