"""The firmware in its own process: the shared truth, the servo timing, and a short real-time run with the
nodes + plant and the mocap in child processes."""
import math
import os
import types

import can
import numpy as np
import pytest

import firmware_protocol as fp
from hil.run.options import HilError
from hil.run.runner import HilRun, RunOptions
from hil.world.servo_timing import TimedNodes
from hil.procs.truth_shm import Truth, create
from hil.results.attribution import canary_period

pytestmark = pytest.mark.hil


def test_truth_block_round_trip_and_a_torn_copy_is_never_returned():
    fd = create(3)
    try:
        w, r = Truth(fd, 3), Truth(fd, 3)
        assert r.read() is None  # nothing written yet
        w.write([1.0, 2.0, 0.5], [[0.1, 0.2], [0.3, 0.4]])
        got = r.read()
        assert np.allclose(got[0], [1.0, 2.0, 0.5]) and np.allclose(got[1], [[0.1, 0.2], [0.3, 0.4]])
        w._a[0] += 1.0  # the writer stopped half-way: the counter stays odd
        assert r.read() is None and r.torn_reads > 0
    finally:
        os.close(fd)


class _Plant:
    """What the nodes touch of a plant: its command arrays (written by item), lift setter, readings."""

    def __init__(self, n, n_w):
        self.yaw_cmd, self.wheel_cmd, self.lift_req = np.zeros(n), np.zeros(n_w), np.zeros(n, dtype=bool)
        self.wheel_free = np.zeros(n_w, dtype=bool)
        self.build = types.SimpleNamespace(wheel_rate_max=math.inf)  # no clamp of the wheel rates
        self.wheel_angle = np.zeros(n_w)
        self.tipped = False  # the support: a plant that never falls
        self.t = 0.0  # its time (the nodes keep a tick's encoder readings while it stays)
        self._n = n

    def pitch_stalled(self):
        return np.zeros(self._n, dtype=bool)  # pitch servos that never stall

    def set_yaw_rate(self, i, v):
        self.yaw_cmd[i] = v

    def set_lift(self, i, v):
        self.lift_req[i] = v

    def set_wheel_rate(self, k, v):
        self.wheel_cmd[k] = v

    def set_wheel_free(self, k, free):
        pass

    def encoders(self, i):
        return 0.0, 0.0

    def wheel_encoder(self, k):
        return float(self.wheel_angle[k]), 0.0

    def pitch_state(self, i):
        return "grounded"

    def joint_encoders(self, which=None):
        return {i: self.encoders(i) for i in (range(self._n) if which is None else which)}

    def wheel_encoders(self):
        return [self.wheel_encoder(k) for k in range(len(self.wheel_angle))]

    def pitch_states(self):
        return [self.pitch_state(i) for i in range(self._n)]


def _msg(frame):
    arb, data = fp.encode(frame)
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False)


def test_servo_timing_command_age_counts_a_late_command_as_the_previous_one():
    from amrd.build.config import load_build

    b = load_build("paper-n8")
    bus = can.Bus(interface="virtual", channel=f"xproc-timing-{os.getpid()}")
    try:
        nodes = TimedNodes(b, _Plant(b.n, b.n_w), bus, sync_timeout=None)
        nid = b.node_ids[0]
        # tick 1: command at 10.000, Sync at 10.001 -> age 1 ms
        nodes.handle(_msg(fp.Command(nid, 0.0, (0.0, 0.0), False, True, 1)), 10.000)
        nodes.handle(_msg(fp.Sync(1)), 10.001)
        # tick 2: the command misses its Sync (arrives after it): node 0 applies the one of 10.000 -> 11 ms
        nodes.handle(_msg(fp.Sync(2)), 10.011)
        nodes.handle(_msg(fp.Command(nid, 0.0, (0.0, 0.0), False, True, 2)), 10.0112)
        # tick 3: that late command is applied at the third Sync -> age 9.8 ms
        nodes.handle(_msg(fp.Sync(3)), 10.021)
        ages = sorted(np.round(nodes.command_age.values() * 1e3, 3))
        assert ages == [1.0, 9.8, 11.0]  # only node 0 ever had a command
        assert np.allclose(nodes.sync_interval.values(), [0.010, 0.010])
        t = nodes.timing()
        assert t["sync_interval_us"]["n"] == 2 and abs(t["sync_interval_us"]["p50"] - 10_000) < 1e-6
    finally:
        bus.shutdown()


def test_nodes_process_refuses_a_fault_scenario_with_a_clear_error():
    from hil.run.scenario import Fault, load_scenario

    sc = load_scenario("paper")
    sc.faults = [Fault("pose_dropout", 1.0, duration_s=0.1)]
    with pytest.raises(HilError, match="--nodes process: scenario .* injects faults.*--nodes thread"):
        HilRun(sc, RunOptions(clock="realtime", nodes="process", duration=1.0, progress=False)).run()


def test_nodes_process_needs_the_realtime_clock():
    from hil.cli import main

    assert main(["run", "--nodes", "process", "--duration", "0.5"]) == 2


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return not any(line.startswith("State:") and "Z" in line.split()[1] for line in f)
    except OSError:
        return False


def test_realtime_run_with_the_nodes_in_their_own_process_reports_servo_timing():
    run = HilRun("paper", RunOptions(clock="realtime", nodes="process", duration=4.0, progress=False,
                                     cyclictest=False))
    m = run.run()
    period_us = 1e6 / run.build.rate_hz
    assert m["nodes"] == "process"
    assert m["ticks"] >= 0.6 * 4.0 * run.build.rate_hz
    si, ca, fb = m["sync_interval_us"], m["command_age_us"], m["feedback_age_us"]
    # the Syncs as the nodes' process receives them: at the daemon's period (medians are robust to VM stalls)
    assert si["n"] > 100 and abs(si["p50"] - period_us) < 0.2 * period_us
    assert ca["n"] > 100 and 0.0 < ca["p50"] < period_us  # commands sent before their Sync, applied at it
    # the daemon reads the feedback of Sync k at tick k + 1: most of a period old, never older than the timeout
    assert fb["n"] > 100 and 0.2 * period_us < fb["p50"] < 1.5 * period_us
    # the daemon's own figure (its CAN link's, one sample per read that took a frame), not a tap's per frame
    assert fb["n"] <= m["ticks"] + m["skipped"], (fb, m["ticks"])
    assert set(run.rig.daemon.stats["feedback_age_us"]) == {"p50", "p99", "max", "n"}
    # the stall canary wakes at its own period (a tenth of the witness threshold, at least the control period)
    cn = m["stall_witnesses"]["canary"]
    assert cn["period_ms"] == pytest.approx(canary_period(run.build) * 1e3)
    assert cn["wakes"] > 0, cn
    assert m["frames"]["syncs"] > 100 and m["frames"]["nodes_tx"] > 0 and m["mocap"]["published"] > 100
    assert len(run.series["t"]) > 100  # the nodes' process recorded the run
    assert m["final_state"] in ("RUNNING", "STOPPED", "FAULT")
    if m["final_state"] == "RUNNING":
        assert m["collisions"] == 0 and m["head_error_max_m"] < 0.02
    else:
        assert m["stop_reason"] or m["fault_reason"]
    for ch in (run.rig.nodes_proc, run.rig.mocap_proc):  # the children are gone
        assert ch.proc.poll() is not None and not _alive(ch.pid)


def test_phase_ab_measures_both_conditions_in_one_run():
    from hil.studies.phase_ab import run_ab

    r = run_ab(nodes="process", blocks=1, block_s=1.5, settle_s=0.5)
    assert [b["condition"] for b in r["per_block"]] == ["on", "off"]
    for c in ("on", "off"):
        assert r[c]["pose_to_can_us"]["n"] > 20 and r[c]["lateness_us"]["n"] > 20
        assert r[c]["pose_to_can_us"]["p50"] > 0.0
    assert r["phase_lock"]["updates"] > 0  # the lock followed the poses in the "on" block
    assert r["keep_on_by_default"] == (r["halves_p50"] and r["lateness_p99_not_raised"])


def test_phase_ab_rejects_blocks_shorter_than_their_settling():
    from hil.studies.phase_ab import main

    assert main(["--blocks", "1", "--block-s", "1", "--settle-s", "2"]) == 2
