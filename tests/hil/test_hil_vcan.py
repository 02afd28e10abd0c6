"""The HIL on a real SocketCAN bus: the daemon and the HIL in SEPARATE processes on vcan0, in lock-step.

Lock-step across processes (hil/procs/stepper.py): the daemon process runs the unchanged `Daemon` on a
`SteppedClock`; this test process owns the plant, the virtual nodes (on their own vcan0 socket) and the mocap
(zenoh, tcp/127.0.0.1). Each control period the test publishes the mocap sample, then asks the daemon process
over a pipe to tick at time t once it holds that sample; the daemon's commands + SYNC cross vcan0; the nodes
wait (bounded) for that SYNC, advance the plant, reply with feedback over vcan0. Only the clock and the
handshake cross the pipe — CAN frames go through the kernel, poses through zenoh.

Small on purpose: inside the software-emulated guest Python is 10-100x slower. It checks behaviour: frames flow
both ways, the plant moves as the daemon commands, and a node timeout trips (the nodes stop hearing the bus:
after can.command_timeout_ticks SYNCs they stop, the daemon sees it and faults).

Run twice: classic CAN (protocol 1) and CAN FD (protocol 2, `can.fd: true`: FD frames with bit-rate switching on
vcan0, which needs MTU 72 — the guest's vcan0 has it). In protocol 2 the Sync frame is also the nodes' command
frame, so "the commands stop reaching the nodes" stops their Syncs too: they stop on their Sync timeout.
"""
import os
import socket
import time

import numpy as np
import pytest

pytestmark = [pytest.mark.vcan, pytest.mark.hil]

CHANNEL = os.environ.get("AMRD_VCAN_CHANNEL", "vcan0")
WAIT_S = 120.0  # any single wait (slow emulated guest); the daemon process start-up: 600 s


def _skip_reason():
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    if not os.path.exists(f"/sys/class/net/{CHANNEL}"):
        return (f"no {CHANNEL} interface on this kernel: run `pytest -m vcan` through scripts/vcan/run-in-guest.sh "
                f"(boots a CAN-capable kernel) or create it: modprobe vcan; ip link add {CHANNEL} type vcan; "
                f"ip link set up {CHANNEL}")
    try:
        with open(f"/sys/class/net/{CHANNEL}/flags") as f:
            if not int(f.read().strip(), 16) & 0x1:
                return f"{CHANNEL} exists but is down (ip link set up {CHANNEL})"
    except OSError as e:
        return f"cannot read the state of {CHANNEL}: {e}"
    return None


def _fd_skip_reason():
    try:
        with open(f"/sys/class/net/{CHANNEL}/mtu") as f:
            mtu = int(f.read().strip())
    except (OSError, ValueError) as e:
        return f"cannot read the MTU of {CHANNEL}: {e}"
    return None if mtu >= 72 else f"{CHANNEL} has MTU {mtu}: CAN FD needs 72 (ip link set {CHANNEL} mtu 72)"


@pytest.fixture(params=[False, True], ids=["classic", "fd"])
def rig(request):
    reason = _skip_reason() or (_fd_skip_reason() if request.param else None)
    if reason:
        pytest.skip(reason)
    fd = request.param
    import can
    import zenoh

    from amrd.io.zenoh.config import free_port, loopback
    from hil.world.mocap import Mocap
    from hil.world.nodes import VirtualNodes
    from hil.world.plant import Plant
    from hil.run.runner import RunOptions, prepared_build
    from hil.run.scenario import load_scenario
    from hil.procs.stepper import StepperClient

    sc = load_scenario("paper")
    sc.plant.substep_hz = 250.0  # fewer substeps: the guest is slow; the physics stays well-conditioned
    build = prepared_build(sc, RunOptions(bus=f"socketcan:{CHANNEL}", clock="lockstep",
                                          build_changes={"can": {"fd": True}} if fd else {}))
    port = free_port()
    t0 = time.monotonic()
    daemon = StepperClient(build, f"socketcan:{CHANNEL}", port, timeout=WAIT_S)
    print(f"daemon process ready after {time.monotonic() - t0:.1f} s")
    bus = session = None
    try:
        bus = can.Bus(interface="socketcan", channel=CHANNEL, **({"fd": True} if fd else {}))
        end = time.monotonic() + WAIT_S
        while True:
            try:
                session = zenoh.open(loopback(port, listen=False))
                break
            except Exception:
                if time.monotonic() > end:
                    raise
                time.sleep(0.2)
        plant = Plant(build, sc.plant, w0=sc.w0, obstacles=sc.obstacles)
        nodes = VirtualNodes(build, plant, bus)
        nodes.step_plant_on_sync()
        # the stepper's daemon judges pose stamps on virtual UNIX time (TiedWallClock): stamp on the same
        from amrd.runtime.clock import SteppedClock, TiedWallClock

        vclock = SteppedClock(0.0)
        mocap = Mocap(plant, sc.mocap, build.zenoh.robot, session, wall=TiedWallClock(vclock))
        mocap.vclock = vclock
        yield build, daemon, plant, nodes, mocap
    finally:
        daemon.close()
        if session is not None:
            session.close()
        if bus is not None:
            bus.shutdown()


def test_daemon_and_hil_in_separate_processes_on_vcan(rig):
    build, daemon, plant, nodes, mocap = rig
    dt = 1.0 / build.rate_hz
    n = build.n
    k = [0]

    fd = nodes.fd

    def tick(ack=True, sync_wait=WAIT_S):
        t = k[0] * dt
        mocap.vclock.set(max(mocap.vclock.now(), t))
        mocap.update(t)
        rep = daemon.tick(t, pose_seq=mocap.seq if ack else 0, obs_seq=mocap.obs_seq if ack else 0)
        assert rep["ok"], rep
        got_sync = nodes.wait_sync(lambda: t, timeout=sync_wait)
        nodes.pump(t)
        k[0] += 1
        return rep, got_sync

    t_run = time.monotonic()
    # connect: the daemon's zenoh subscriber has to see the mocap (route set-up takes wall time)
    end = time.monotonic() + WAIT_S
    rep, _ = tick(ack=False)
    while not rep["has_pose"]:
        assert time.monotonic() < end, "the daemon process never received a pose over zenoh"
        mocap.publish(plant.w(), plant.obstacle_positions())
        time.sleep(0.1)
        rep = daemon.tick(k[0] * dt)
    # IDLE until every node has reported (heartbeats + feedback over vcan0)
    for _ in range(60):
        rep, got_sync = tick()
        if rep["feedback"] and not rep["faults"] and k[0] > 10:
            break
    assert got_sync, "no SYNC from the daemon process reached the nodes over vcan0"
    assert rep["feedback"] and not rep["faults"], rep
    assert nodes.counters.rx > 0 and nodes.counters.tx > 0
    status = daemon.request(op="status")["status"]
    assert status["counters"]["can_rx_frames"] > 0 and status["counters"]["can_tx_frames"] > 0  # both ways
    assert all(nd.protocol == (2 if fd else 1) for nd in nodes.nodes)

    assert daemon.command("trajectory", {"type": "paper"})["ok"]
    assert daemon.command("start")["ok"]
    rep, _ = tick()
    assert rep["state"] == "RUNNING", rep
    x0 = plant.w()[0]
    for _ in range(40):
        rep, _ = tick()
        assert rep["state"] == "RUNNING", rep
        # the plant's motors are exactly what the daemon commanded this tick (within one LSB of the DBC)
        np.testing.assert_allclose(plant.yaw_cmd, rep["u"][:n], atol=2e-4)
        np.testing.assert_allclose(plant.wheel_cmd, rep["u"][n:], atol=2e-3)
    moved = plant.w()[0] - x0
    assert moved == pytest.approx(0.01 * 40 * dt, rel=0.3)  # the paper's 0.01 m/s, head-first (+x)

    # a node timeout: the commands stop reaching the nodes (SYNCs still do): they time out; the daemon faults
    nodes.rx_loss = 1.0
    for _ in range(30):
        rep, _ = tick(sync_wait=2.0 if fd else WAIT_S)  # FD: the Sync is dropped with the commands
        if rep["state"] == "FAULT":
            break
    assert rep["state"] == "FAULT", rep
    assert any("command_timeout" in f or "_fault" in f for f in rep["faults"]), rep["faults"]
    assert all(s.name == "FAULT" for s in nodes.states())
    assert not plant.wheel_cmd.any() and not plant.yaw_cmd.any()
    print(f"{k[0]} lock-step ticks across processes in {time.monotonic() - t_run:.1f} s")


RT_SECONDS = float(os.environ.get("AMRD_VCAN_RT_SECONDS", "20"))
RT_RATIO = 5.0  # each timing figure's excess over its ideal, at most this many times cyclictest's p99
# The CI's guest is software-emulated (scripts/vcan/run-in-guest.sh exports AMRD_VCAN_EMULATED=1): Python runs
# 10-100x slower there, so the real-time tests run the paper scenario at RT_EMULATED_HZ with the plant's substeps
# and the mocap scaled alike (the same steps and poses per period) and the guards' timeouts widened in proportion.
# The figures are judged as ratios against cyclictest in the same guest run either way.
RT_EMULATED_HZ = float(os.environ.get("AMRD_VCAN_RT_HZ", "10"))


def _rt_skip_reason():
    """Why the two real-time vcan tests do not run here, or None. AMRD_VCAN_RT: 1 runs them, 0 does not, unset
    (auto) runs them unless the guest is software-emulated: there they fail every time (their xfail reasons:
    the worker processes do not start within 60 s, the in-process mocap starves) after a minute or more each,
    which only lengthens CI; under KVM or on a host with vcan0 they run."""
    rt = os.environ.get("AMRD_VCAN_RT", "auto")
    if rt == "0":
        return "AMRD_VCAN_RT=0: the real-time vcan tests are switched off"
    if rt != "1" and os.environ.get("AMRD_VCAN_EMULATED") == "1":
        return ("software-emulated guest (no KVM): the real-time vcan runs cannot keep up there (see the xfail "
                "reason); they run under KVM or on a host with vcan0 (AMRD_VCAN_RT=1 runs them here anyway)")
    return None


def _rt_scenario(tmp_path):
    """'paper', or under emulation its document at RT_EMULATED_HZ (a scenario file in tmp_path)."""
    if os.environ.get("AMRD_VCAN_EMULATED") != "1":
        return "paper"
    import yaml

    from hil.run.scenario import load_scenario

    sc = load_scenario("paper")
    f = RT_EMULATED_HZ / sc.build.rate_hz
    doc = dict(sc.raw)
    doc["plant"] = {**doc.get("plant", {}), "substep_hz": max(100.0, sc.plant.substep_hz * f)}
    doc["mocap"] = {**doc.get("mocap", {}), "rate_hz": sc.mocap.rate_hz * f}
    slow = 1.0 / f  # how much longer every period is
    doc["build_overrides"] = {"control": {"rate_hz": RT_EMULATED_HZ},
                              "safety": {"pose_timeout_s": 0.2 * slow, "heartbeat_timeout_s": 0.5 * slow,
                                         "loop_stall_s": 0.1 * slow, "feedback_timeout_s": 0.1 * slow}}
    path = tmp_path / "paper-emulated.yaml"
    path.write_text(yaml.safe_dump(doc))
    return str(path)


@pytest.mark.xfail(reason="fails inside the software-emulated guest: in the last guest run (host load average 10) the daemon had no pose within 60 s (the mocap and selection worker processes did not start within 60 s); the earlier start refusal (pose stale 3.8 s) matched the pose clock fault fixed in amrd.runtime.poseclock", strict=False)
def test_realtime_with_the_nodes_in_their_own_process_on_vcan_against_cyclictest(tmp_path):
    """Real time, not lock-step: the daemon's own loop here, the nodes + plant in a process of their own on
    their own vcan0 socket, the mocap in a third process. The servos' figures are judged as ratios against
    cyclictest's p99 in the same run (the guest's own scheduling latency), not in absolute microseconds:
      Sync interval p99 - period, command age p99, feedback age p99 - period  <=  RT_RATIO x cyclictest p99
    (+ one period of slack for the command and feedback ages, which include a hop through the kernel).

    In the software-emulated guest (AMRD_VCAN_EMULATED=1, the CI's: no KVM) the run is the scaled one of
    `_rt_scenario`, and the Sync interval is not judged against cyclictest: there the nodes' process needs
    tens of ms of CPU per Sync on two emulated vCPUs shared with the daemon, the mocap and cyclictest, so
    when it reads a Sync is set by its own CPU time, not by the OS's wake-up latency (measured in two guest
    runs: p99 174 and 306 ms, max 206 and 500 ms, for a 100 ms period: 20x and 52x cyclictest's p99 of
    3.7-3.9 ms). What is judged there: the robot held (RUNNING, no node timeout), the Syncs came at the
    period (p50), the command and feedback ages and the loop's lateness as ratios against cyclictest; the
    Sync interval is printed."""
    import shutil

    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    reason = _rt_skip_reason()
    if reason:
        pytest.skip(reason)
    if not shutil.which("cyclictest"):
        pytest.skip("cyclictest is not on PATH in this guest (rt-tests): the figures cannot be judged")
    from hil.run.runner import HilRun, RunOptions

    run = HilRun(_rt_scenario(tmp_path), RunOptions(bus=f"socketcan:{CHANNEL}", clock="realtime", nodes="process",
                                     duration=RT_SECONDS, progress=False))
    m = run.run()
    period_us = 1e6 / run.build.rate_hz
    ct = m["cyclictest_us"]["p99"]
    si, ca, fb = m["sync_interval_us"], m["command_age_us"], m["feedback_age_us"]
    ratios = {"sync_interval": (si["p99"] - period_us) / ct, "command_age": (ca["p99"] - period_us) / ct,
              "feedback_age": (fb["p99"] - period_us) / ct, "lateness": m["lateness_us"]["p99"] / ct}
    print(f"vcan real time: cyclictest p99 {ct:.0f} us; sync interval {si}; command age {ca}; feedback age {fb}; "
          f"ratios vs cyclictest p99 {ratios}; final state {m['final_state']}")
    assert si["n"] > 0.5 * RT_SECONDS * run.build.rate_hz and abs(si["p50"] - period_us) < 0.2 * period_us
    assert m["final_state"] == "RUNNING", (m.get("fault_reason"), m.get("stop_reason"))
    if os.environ.get("AMRD_VCAN_EMULATED") == "1":
        assert ratios["lateness"] <= RT_RATIO, ratios
    else:
        assert ratios["sync_interval"] <= RT_RATIO, ratios
    assert ratios["command_age"] <= RT_RATIO, ratios
    assert ratios["feedback_age"] <= RT_RATIO, ratios
    assert m["frames"]["node_timeouts"] == 0


@pytest.mark.xfail(reason="fails inside the software-emulated guest: in the last guest run (host load average 10) it started (the earlier pose-stale start refusal matched the pose clock fault fixed in amrd.runtime.poseclock) and ran 51 s, then stopped on pose stale 2.09 s > 2.0 s with no stall witnessed (cyclictest max 10 ms): the in-process mocap thread starved by the HIL process itself at 10 Hz", strict=False)
def test_realtime_run_on_vcan_attributes_every_trip(tmp_path):
    """The daemon's own fixed-rate loop on vcan0 in real time beside cyclictest and the canary: a trip out of
    RUNNING is allowed only when a witness saw the host stall in its window (the trip attribution)."""
    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    reason = _rt_skip_reason()
    if reason:
        pytest.skip(reason)
    from hil.run.runner import HilRun, RunOptions

    from test_hil_realtime import assert_trips_are_the_hosts

    m = HilRun(_rt_scenario(tmp_path), RunOptions(bus=f"socketcan:{CHANNEL}", clock="realtime", duration=4.0, progress=False,
                                   keep_series=False)).run()
    assert m["ticks"] > 0 and m["frames"]["nodes_rx"] > 0
    assert_trips_are_the_hosts(m)


SECOND = os.environ.get("AMRD_VCAN_CHANNEL_2", "vcan1")


def test_lockstep_run_on_two_fd_buses_vcan0_and_vcan1():
    """The robot on two CAN FD buses (`can.buses`), one vcan each: the daemon's MultiBus and the nodes' (in this
    process, lock-step) send every frame on its bus through the kernel; the run goes as on one bus. Small: the
    guest is slow."""
    reason = _skip_reason() or _fd_skip_reason()
    if not reason and not os.path.exists(f"/sys/class/net/{SECOND}"):
        reason = f"no {SECOND} interface: ip link add {SECOND} type vcan; ip link set up {SECOND}"
    if reason:
        pytest.skip(reason)
    from hil.run.runner import HilRun, RunOptions

    buses = [{"channel": CHANNEL, "nodes": [1, 2, 3, 4]}, {"channel": SECOND, "nodes": [5, 6, 7, 8]}]
    run = HilRun("paper", RunOptions(bus=f"socketcan:{CHANNEL},{SECOND}", clock="lockstep", duration=0.5,
                                     progress=False, build_changes={"can": {"fd": True, "buses": buses}}))
    m = run.run()
    assert m["final_state"] == "RUNNING", (m.get("fault_reason"), m.get("stop_reason"))
    f = m["frames"]
    assert f["node_timeouts"] == 0 and f["nodes_rx"] >= 2 * f["syncs"] > 0  # each bus carried its SyncCommand
    assert m["can_counters"]["decode_errors"] == 0 and m["can_counters"]["foreign_frames"] == 0
