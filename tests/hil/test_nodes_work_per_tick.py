"""The virtual nodes' work per tick of a fast robot: at 1 kHz on two CAN FD buses (the robot bench's n8 row) the
plant's once-per-call computations (the support solve, the slip sample) and the recording come at most every 5 ms of
plant time, as for a 100 Hz robot, and a bus's SYNC sets the motors of its own nodes only. In lock-step, on
python-can's virtual buses: counts, no wall clock."""
import can
import firmware_protocol as fp
import pytest

from amrd.build.config import load_build
from hil.run.recording import Recorder
from hil.run.rig import open_buses
from hil.run.scenario import load_scenario
from hil.world.nodes import VirtualNodes
from hil.world.plant import Plant

pytestmark = pytest.mark.hil

TWO_BUSES = [{"channel": "can0", "nodes": [1, 2, 3, 4]}, {"channel": "can1", "nodes": [5, 6, 7, 8]}]


def build_at(hz: float, buses=None):
    b = load_build("paper-n8")
    return b.with_changes(control={"rate_hz": hz}, can={"fd": True, "buses": buses})


class Counting:
    """Counts the calls of `name` in `module` (monkeypatched), calling through."""

    def __init__(self, monkeypatch, module, name):
        self.n = 0
        f = getattr(module, name)

        def counted(*a, **kw):
            self.n += 1
            return f(*a, **kw)

        monkeypatch.setattr(module, name, counted)


def drive(build, ticks: int, monkeypatch):
    """`ticks` lock-step ticks of the build's rate: every node enabled, turning slowly; -> (nodes, plant, counts)."""
    sc = load_scenario("paper")
    plant = Plant(build, sc.plant, w0=sc.w0, phi0=sc.phi0, obstacles=sc.obstacles)
    host, bus = open_buses("virtual", fd=True, buses=build.can.buses) if build.can.buses else open_buses(
        "virtual", fd=True)
    nodes = VirtualNodes(build, plant, bus)
    nodes.step_plant_on_sync()
    solves = Counting(monkeypatch, Plant, "_support")
    slips = Counting(monkeypatch, Plant, "_accumulate_slip")
    applied = []  # the bus of each setting of the motors (None: every node's)
    apply = VirtualNodes.apply
    monkeypatch.setattr(VirtualNodes, "apply", lambda self, channel=None: (applied.append(channel),
                                                                          apply(self, channel))[1])
    fed = {nid: 0 for nid in build.node_ids}
    try:
        for k in range(ticks):
            now = k / build.rate_hz
            on = k >= 2  # an enable edge after two disabled ticks
            sp = {nid: fp.Setpoint(yaw_rate=0.05 if on else 0.0, enable=on) for nid in build.node_ids}
            for arb, data in fp.protocol(2).encode_tick(k, sp):
                host.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=True,
                                      bitrate_switch=True))
            assert nodes.wait_sync(lambda: now, timeout=1.0)
            nodes.pump(now)
            while (m := host.recv(0.0)) is not None:
                if m.arbitration_id & ~fp.protocol(2).NODE_ID_MASK == fp.protocol(2).FEEDBACK_BASE:
                    fed[m.arbitration_id & fp.protocol(2).NODE_ID_MASK] += 1
    finally:
        host.shutdown()
        bus.shutdown()
    return nodes, plant, {"solves": solves.n, "slips": slips.n, "sets": applied, "fed": fed}


def test_a_1khz_robot_on_two_buses_costs_the_plant_what_a_200hz_one_does(monkeypatch):
    ticks = 200  # 0.2 s
    nodes, plant, c = drive(build_at(1000.0, TWO_BUSES), ticks, monkeypatch)
    assert {s.name for s in nodes.states()} == {"OPERATIONAL"}
    assert set(c["fed"].values()) == {ticks}  # every node answered every SYNC on its own bus
    bound = int(round(ticks / 1000.0 / 0.005)) + 1  # once per 5 ms of plant time (SAMPLE_MIN_S), not per tick
    assert c["solves"] <= bound, c  # no pitch moves: no per-substep solve either
    assert c["slips"] <= bound, c
    assert c["solves"] >= bound - 2 and c["slips"] >= bound - 2, c  # still sampled on that grid
    assert sorted(c["sets"]) == ["can0"] * ticks + ["can1"] * ticks, c  # each bus's SYNC set its nodes', once a tick
    assert plant.yaw_cmd.tolist() == [0.05] * 8
    plant.yaw_cmd[:] = 9.0
    nodes.apply("can1")  # a bus's nodes only: segments 5..8
    assert plant.yaw_cmd.tolist() == [9.0] * 4 + [0.05] * 4


def test_a_100hz_robot_still_solves_its_support_and_samples_its_slip_every_step(monkeypatch):
    ticks = 20
    nodes, plant, c = drive(build_at(100.0), ticks, monkeypatch)
    assert {s.name for s in nodes.states()} == {"OPERATIONAL"}
    assert c["solves"] == ticks - 1 and c["slips"] == ticks - 1, c  # the first SYNC steps nothing


def test_the_real_time_recording_samples_every_5_ms_of_motion_whatever_the_rate():
    from hil.run.recording import REALTIME_EVERY_S

    b = build_at(1000.0, TWO_BUSES)
    sc = load_scenario("paper")
    plant = Plant(b, sc.plant, w0=sc.w0, phi0=sc.phi0, obstacles=sc.obstacles)
    rec = Recorder(b, plant, every_s=REALTIME_EVERY_S)
    for k in range(100):  # 0.1 s at 1 kHz
        rec.record(k / 1000.0, None)
    t = rec.arrays()["t"]
    assert len(t) == 20 and t[0] == 0.0 and abs(t[1] - REALTIME_EVERY_S) < 1e-9
    every = Recorder(b, plant)  # lock-step: every period
    for k in range(10):
        every.record(k / 1000.0, None)
    assert len(every.arrays()["t"]) == 10


def test_a_run_whose_nodes_acted_on_old_syncs_says_so():
    from hil.results.metrics import nodes_behind

    late = {"sync_age_us": {"p50": 1.2e6, "p99": 3.1e6, "max": 3.2e6, "n": 19731}, "nodes_cpu_pct": 93.2}
    msg = nodes_behind(late, 0.001)
    assert msg.startswith("the nodes' process fell behind its Syncs at 93 % of a core: a Sync waited 3100 ms (p99")
    assert "period 1 ms" in msg
    assert nodes_behind({"sync_age_us": {"p50": 400.0, "p99": 900.0, "max": 2e3, "n": 9000}}, 0.001) is None
    assert nodes_behind({}, 0.001) is None  # lock-step: no such figure
