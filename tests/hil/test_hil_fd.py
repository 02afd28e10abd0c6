"""A lock-step HIL run in CAN FD (protocol 2) end to end on python-can's virtual bus: the unchanged daemon
with `can.fd: true`, the virtual nodes speaking protocol 2, the paper scenario without collision."""
import pytest

from hil.run.runner import HilRun, RunOptions

pytestmark = pytest.mark.hil


def test_lockstep_paper_run_in_can_fd():
    run = HilRun("paper", RunOptions(duration=2.0, progress=False, build_changes={"can": {"fd": True}}))
    m = run.run()
    assert m["can_protocol"] == 2  # a node speaking protocol 1 would fault the daemon (Heartbeat.ProtocolVersion)
    assert m["final_state"] == "RUNNING", (m.get("fault_reason"), m.get("stop_reason"))
    assert m["running_ticks"] == int(run.duration * run.build.rate_hz)
    assert m["collisions"] == 0 and m["stability_violations"] == 0
    assert m["head_error_max_m"] < 0.02
    assert m["node_states"] == ["OPERATIONAL"] * run.build.n
    f, c = m["frames"], m["can_counters"]
    assert f["command_gaps"] == 0 and f["node_timeouts"] == 0
    # one SyncCommand per tick carries every node's set-points (8 nodes: no CommandHigh) ...
    assert f["syncs"] == f["nodes_rx"]
    assert c["tx_frames"] in (f["syncs"] - 1, f["syncs"])  # the daemon's counters are read before its last write
    # ... and each node answers every Sync with one Feedback frame (plus its heartbeats)
    hb = f["nodes_tx"] - run.build.n * f["syncs"]
    assert 0 <= hb <= run.build.n * (f["syncs"] * 0.1 + 12)
    assert c["decode_errors"] == 0 and c["foreign_frames"] == 0
