"""Robots behind a zenoh router: the router watch, failover of a client daemon, the HIL fleet of 3
robots, the router killed mid-run (the robots keep control and reconnect), a client daemon whose poses come
through the router (pose_stale), amrctl list / monitor --all / --robot.

Loopback only: every session has multicast and gossip scouting disabled and explicit tcp/127.0.0.1 endpoints;
the routers are zenoh-python sessions in router mode in subprocesses this test starts (hil.procs.router) and
stops or kills by their pid. Every run and wait is bounded.
"""
from __future__ import annotations

import io
import json
import threading
import time

import pytest

zenoh = pytest.importorskip("zenoh")
can = pytest.importorskip("can")

from amrd.build.config import ConfigError, load_build  # noqa: E402
from amrd.ctl.main import main as amrctl  # noqa: E402
from amrd.io.zenoh.router_watch import RouterWatch  # noqa: E402
from amrd.io.zenoh.config import free_port, make_config  # noqa: E402
from amrd.io.zenoh.link import ZenohLink  # noqa: E402
from hil.studies.fleet import Fleet, FleetOptionError, FleetOptions  # noqa: E402
from hil.procs.router import RouterProcess  # noqa: E402


def _wait(cond, timeout: float, step: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return cond()


# ---------------------------------------------------------------- the watch (pure)
def test_router_watch_first_connection_is_silent_then_loss_and_reconnect():
    w = RouterWatch()
    assert w.update(True, "A", 0.0) == []
    ev = w.update(False, "A", 1.0)
    assert [k for k, _, _ in ev] == ["router_lost"] and w.losses == 1 and not w.connected
    ev = w.update(True, "B", 3.5)
    assert [k for k, _, _ in ev] == ["router_connected"]
    assert ev[0][2]["outage_s"] == pytest.approx(2.5) and w.reconnects == 1
    assert w.update(True, "B", 4.0) == []  # the same transport reported twice: nothing changed


def test_router_watch_one_of_two_routers_lost_is_not_a_loss():
    w = RouterWatch()
    w.update(True, "A", 0.0)
    assert [k for k, _, _ in w.update(True, "B", 0.1)] == ["router_changed"]
    assert [k for k, _, _ in w.update(False, "A", 0.2)] == ["router_changed"]
    assert w.losses == 0 and w.connected


# ---------------------------------------------------------------- a client daemon's link: failover
def test_client_link_fails_over_to_the_second_router_and_stays_alive_there():
    with RouterProcess() as ra, RouterProcess() as rb:
        conf = make_config(mode="client", connect=[ra.endpoint, rb.endpoint], reconnect_max_s=0.2)
        link = ZenohLink(conf, "fo1")
        link.open(lambda verb, body: b'{"ok": true, "result": {}}')
        room = zenoh.open(make_config(mode="client", connect=[rb.endpoint]))
        try:
            assert link.counters()["routers"] == 1
            first = link.routers.routers.copy()
            (ra if ra.zid in first else rb).kill()
            assert _wait(lambda: link.counters()["router_reconnects"] >= 1, 10.0), link.counters()
            c = link.counters()
            assert c["router_lost"] == 1 and c["routers"] == 1 and link.routers.routers != first
            kinds = [e["kind"] for e in link.link_events]
            assert kinds == ["router_lost", "router_connected"]
            alive = _wait(lambda: any(r.ok is not None for r in room.liveliness().get("amr/fo1/alive", timeout=0.5)), 5.0)
            assert alive  # the token was declared again on the new router
        finally:
            link.close()
            room.close()


def test_build_client_mode_with_listen_is_one_line_error():
    b = load_build("paper-n8")
    with pytest.raises(ConfigError, match="zenoh.listen.*a zenoh client does not listen"):
        b.with_changes(zenoh={"mode": "client", "connect": ["tcp/127.0.0.1:7447"], "listen": ["tcp/127.0.0.1:7448"]})
    with pytest.raises(ConfigError, match="zenoh.connect.*a zenoh client needs a router"):
        b.with_changes(zenoh={"mode": "client", "connect": [], "listen": []})


# ---------------------------------------------------------------- the HIL fleet
# The two real-time fleet runs judge the router and the fleet, not the robots' guards (tests/unit and
# tests/hil/test_hil_realtime judge those): the guards' timeouts are widened so that a shared two-core host
# starving a robot's process for up to ~0.5 s (measured: 0.24 s pose gaps, 120 ms bus silences under a load
# average of 10-15) does not trip it; a longer stall still does, and the assertion names the robot's reason.
# Both are `starvation_excused` (tests/conftest.py): they must pass unless the canary saw the host starved. A busy
# process of another session (even at nice 10) took one of the two cores from the fleet's session; each robot's
# process leads a session of its own (docs/fleet.md), and no robot's loops run while another opens its rig.
HOST_TOLERANT = {"safety": {"pose_timeout_s": 1.0, "heartbeat_timeout_s": 1.5, "feedback_timeout_s": 0.5,
                            "loop_stall_s": 0.5}}


def _calm_scenario(tmp_path) -> str:
    """The paper scenario with its obstacle moving away from the bodies instead of across them: the robots drive
    the paper's line without having to avoid it. A starved robot avoiding the crossing obstacle late collided or
    stopped on a joint's limit (seen under a load average of 8-13; its lock-step run is clean), which says nothing
    about the router."""
    import yaml

    from hil.run.scenario import load_scenario

    doc = dict(load_scenario("paper").raw)
    doc["obstacles"] = [{**ob, "vel": [0.0, -abs(ob["vel"][1])]} for ob in doc["obstacles"]]
    path = tmp_path / "paper-calm.yaml"
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def _why(r: dict) -> tuple:
    """What an assertion about robot r says: its state, its FAULT / stop reason and its trips (with their causes)."""
    return r["robot"], r["error"], r["final_state"], r["fault_reason"], r["stop_reason"], r["trips"]


@pytest.mark.starvation_excused
def test_fleet_of_three_robots_through_one_router(tmp_path):
    # 50 Hz with the plant's substeps and the mocap scaled alike (FleetOptions.rate_hz: the same steps and poses
    # per period, half the CPU): three robot processes (plant, 8 virtual nodes, mocap and daemon each), the router
    # and the room share two cores; the router, not the control rate, is what this test is about. (With the
    # daemons alone at 50 Hz every plant still stepped at 1 kHz and every mocap at 100 Hz; under a load average
    # of 9-13 the router outage run below passed 4 of 6 times scaled, 0 of 6 with the 1 kHz plant.)
    m = Fleet(FleetOptions(robots=3, duration=5.0, seed=3, rate_hz=50.0, build_changes=HOST_TOLERANT,
                           scenario=_calm_scenario(tmp_path))).run()
    names = [r["robot"] for r in m["robots"]]
    assert names == ["amr1", "amr2", "amr3"]
    # 3 robots x 20 Hz telemetry through the router on a quiet host; on a starved one the loops tick less and
    # send less (seen: 21-26 per s under a load average of 12-14): a quarter of it, minus losses
    assert m["router_own"] and m["router_telemetry_per_s"] > 0.25 * 3 * 20.0, (m["router_telemetry_per_s"],
                                                                               m["load_avg"])
    for r in m["robots"]:
        assert r["error"] is None, _why(r)
        assert r["final_state"] == "RUNNING", _why(r)
        assert r["collisions"] == 0, _why(r)
        # 20 Hz over a window of ~4 s less the last second's (~60 on a quiet host); the router lost < 20 %
        assert r["telemetry_sent"] > 10 and r["telemetry_loss"] < 0.2, (r["telemetry_sent"], r["telemetry_loss"],
                                                                        m["load_avg"])
        assert r["rtt_status_ms"]["n"] > 0 and r["rtt_start_ms"]["n"] > 0  # commands through the router
        assert r["router_lost"] == 0
    # every robot's telemetry went to the room under its own name
    assert len({(r["robot"], r["telemetry_received"]) for r in m["robots"]}) == 3


@pytest.mark.starvation_excused
def test_router_killed_mid_run_robots_keep_control_and_reconnect(tmp_path):
    down_s = 1.5
    m = Fleet(FleetOptions(robots=2, duration=7.0, seed=5, outage=(2.0, down_s), rate_hz=50.0,
                           build_changes=HOST_TOLERANT, scenario=_calm_scenario(tmp_path))).run()
    out = m["outage"]
    assert out["router_pid_killed"] is not None
    rate = m["rate_hz"]  # the daemons' control rate [Hz] (50 here, not paper-n8's 100)
    for r in m["robots"]:
        name = r["robot"]
        assert r["error"] is None, _why(r)
        before, during = out["before"][name], out["during"][name]
        assert before["state"] == during["state"] == "RUNNING", _why(r)  # kept control while the router was gone
        # the loop kept ticking: one that waited on the router would have ~0; a starved host ran it at 44 % of
        # its rate (load average 12), a quiet one at ~100 %
        assert during["ticks"] - before["ticks"] > 0.25 * rate * down_s, (during, before, m["load_avg"])
        assert during["router_lost"] == 1  # the loss was reported
        assert r["final_state"] == "RUNNING", _why(r)
        assert r["router_reconnects"] >= 1 and r["reconnected_s"] is not None and r["reconnected_s"] < 5.0
        assert "router_connected" in r["room_events"]  # the room heard of it after the outage
        assert r["room_last_rx_s"] > out["router_ready_at_s"]  # telemetry reached the room again


def test_client_daemon_with_poses_through_the_router_stops_on_pose_stale_when_it_is_lost():
    m = Fleet(FleetOptions(robots=1, duration=6.0, seed=7, outage=(1.5, 1.5), daemon_mode="client")).run()
    r = m["robots"][0]
    assert r["error"] is None, r
    assert m["outage"]["before"]["amr1"]["state"] == "RUNNING"
    assert r["final_state"] == "STOPPED" and "pose stale" in r["stop_reason"], r
    assert r["router_lost"] == 1 and r["router_reconnects"] >= 1


def test_fleet_options_errors_name_the_option():
    with pytest.raises(FleetOptionError, match="--robots"):
        Fleet(FleetOptions(robots=0))
    with pytest.raises(FleetOptionError, match="--router-outage 5:5"):
        Fleet(FleetOptions(duration=6.0, outage=(5.0, 5.0)))
    with pytest.raises(FleetOptionError, match="drop --router"):
        Fleet(FleetOptions(router="tcp/127.0.0.1:7447", outage=(1.0, 1.0)))


# ---------------------------------------------------------------- amrctl over a fleet
@pytest.fixture
def two_daemons_behind_a_router():
    from amrd.runtime.daemon import Daemon

    from amrd.io.links import make_daemon
    run_s = 10.0
    router = RouterProcess().start()
    parts = []
    try:
        for name in ("amrA", "amrB"):
            build = load_build("paper-n8").with_changes(zenoh={"robot": name})
            bus = can.Bus(interface="virtual", channel=f"fleet-ctl-{name}-{free_port()}")
            conf = make_config(mode="peer", listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[router.endpoint])
            d = make_daemon(build, can_bus=bus, zenoh_config=conf)
            d.open()
            th = threading.Thread(target=d.run, kwargs={"until": time.monotonic() + run_s}, daemon=True)
            th.start()
            parts.append((d, th, bus))
        yield router, ["-e", router.endpoint, "--no-multicast-scouting", "--timeout", "1.5"]
    finally:
        for d, th, bus in parts:
            d.request_shutdown()
            th.join(timeout=run_s + 2)
            d.close()
            bus.shutdown()
        router.stop()


def _ctl(argv, console=None):
    out, err = io.StringIO(), io.StringIO()
    rc = amrctl(argv, out=out, err=err, console=console)
    return rc, out.getvalue(), err.getvalue()


def test_amrctl_list_monitor_all_and_robot_through_the_router(two_daemons_behind_a_router):
    from rich.console import Console

    router, args = two_daemons_behind_a_router
    rc, out, err = _ctl(args + ["list", "--json"])
    assert rc == 0, err
    rows = json.loads(out)
    assert sorted(rows) == ["amrA", "amrB"]
    assert all(r["alive"] and r["status"]["state"] == "IDLE" for r in rows.values())
    assert all(r["status"]["counters"]["net_routers"] == 1 for r in rows.values())
    rc, out, _ = _ctl(args + ["list"])
    assert rc == 0 and len(out.strip().splitlines()) == 2 and "amrB" in out and "IDLE" in out
    rc, out, err = _ctl(args + ["--robot", "amrB", "status", "--json"])
    assert rc == 0 and json.loads(out)["state"] == "IDLE", err
    buf = io.StringIO()
    rc, _, err = _ctl(args + ["monitor", "--all", "--duration", "1.0"],
                      console=Console(file=buf, width=200, force_terminal=False))
    assert rc == 0, err
    text = buf.getvalue()
    assert "amrA" in text and "amrB" in text and "IDLE" in text


def test_amrctl_list_without_robots_says_so(tmp_path):
    with RouterProcess() as router:
        rc, out, _ = _ctl(["-e", router.endpoint, "--no-multicast-scouting", "--timeout", "0.5", "list"])
    assert rc == 3 and "no robot alive" in out


# ---------------------------------------------------------------- a process per robot, the control rate
def test_fleet_robots_in_processes_of_their_own_start_together_and_are_stopped_by_pid():
    import os

    m = Fleet(FleetOptions(robots=2, duration=4.0, seed=11, rate_hz=50.0)).run()
    assert m["robot_process"] and m["rate_hz"] == 50.0
    pids = [r["pid"] for r in m["robots"]]
    assert len(set(pids)) == 2 and os.getpid() not in pids
    for r in m["robots"]:
        assert r["error"] is None and r["final_state"] == "RUNNING", r
        assert r["cpu_pct"] is not None and r["cpu_pct"] > r["loop_cpu_pct"] > 0  # the process holds the loop
        assert r["telemetry_sent"] > 20 and r["telemetry_loss"] < 0.2 and r["rtt_status_ms"]["n"] > 0
    assert m["start_spread_s"] < 1.0  # the start gate: both motions began together
    assert m["room_cpu_pct"] is not None and m["hil_cpu_pct_per_robot"] > 0
    for pid in pids:  # every robot's process ended with the run
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_fleet_scaled_scenario_keeps_the_steps_per_control_period():
    from hil.studies.fleet_robot import scaled_scenario

    sc = scaled_scenario("paper", 50.0)
    assert sc.build.rate_hz == 100.0  # the build's rate is set by the fleet's build change, not here
    assert sc.plant.substep_hz == pytest.approx(500.0) and sc.mocap.rate_hz == pytest.approx(50.0)
    same = scaled_scenario("paper", None)
    assert same.plant.substep_hz == 1000.0 and same.mocap.rate_hz == 100.0


def test_fleet_rate_and_scenario_errors_are_one_line_before_any_robot_starts(capsys):
    from hil.cli import main as hil_main

    with pytest.raises(FleetOptionError, match="--rate: got 0"):
        Fleet(FleetOptions(rate_hz=0.0))
    assert hil_main(["fleet", "--robots", "2", "--rate", "5000"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--rate" in err and "Traceback" not in err
    assert hil_main(["fleet", "--scenario", "no-such-scenario"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no-such-scenario" in err


def test_fleet_one_process_runs_every_robot_in_this_process():
    m = Fleet(FleetOptions(robots=1, duration=3.0, seed=13, rate_hz=50.0, robot_process=False)).run()
    r = m["robots"][0]
    assert not m["robot_process"] and r["pid"] is None and r["cpu_pct"] is None
    assert r["error"] is None and r["final_state"] == "RUNNING", r
    assert r["loop_cpu_pct"] > 0 and m["hil_cpu_pct_per_robot"] > r["loop_cpu_pct"]
    assert r["telemetry_received"] > 10
