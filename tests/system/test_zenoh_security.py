"""Loopback: with the robot's zenoh configuration (systemd/zenoh-robot.json5: usrpwd + access
control), a session without credentials cannot connect, an authenticated observer cannot command,
and an operator can start the robot on the poses of the mocap user. The whole role x key x action
matrix: tests/system/test_zenoh_acl_matrix.py."""
import json
import time
from pathlib import Path

import can
import pytest

zenoh = pytest.importorskip("zenoh")

from amrd import payloads as pl
from amrd.io.zenoh.config import free_port, make_config
from amrd.runtime.daemon import Daemon
from amrd.io.links import make_daemon
from amrd.testing.standin import StandInPlant
from amrd.testing.lockstep import standin_build as make_build

ROBOT_CONF = Path(__file__).resolve().parents[2] / "systemd" / "zenoh-robot.json5"


def client(port, user=None, password=None):
    return zenoh.open(make_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"], user=user, password=password))


def query(s, verb, body=b"", timeout=1.5):
    out = []
    for r in s.get(f"amr/amr1/cmd/{verb}", payload=body, timeout=timeout):
        if r.ok:
            out.append(json.loads(r.ok.payload.to_bytes()))
    return out


def test_only_operators_can_start(tmp_path):
    users = tmp_path / "zenoh-users.txt"
    users.write_text("operator:op-secret\nmonitor:mon-secret\nmocap:mocap-secret\n")
    port = free_port()
    conf = make_config(mode="peer", listen=[f"tcp/127.0.0.1:{port}"], config_file=str(ROBOT_CONF),
                       extra={"transport/auth/usrpwd/dictionary_file": str(users),
                              "transport/auth/usrpwd/user": "amrd", "transport/auth/usrpwd/password": "x"})
    build = make_build(safety={"pose_timeout_s": 5.0, "feedback_timeout_s": 5.0, "heartbeat_timeout_s": 10.0})
    ch = build.can.channel
    dbus, pbus = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    plant = StandInPlant(build, pbus)
    d = make_daemon(build, can_bus=dbus, zenoh_config=conf)
    d.open()
    plant.heartbeats()
    plant.start_thread()
    import threading

    loop = threading.Thread(target=d.run, kwargs={"until": d.clock.now() + 30}, daemon=True)
    loop.start()
    sessions = []
    try:
        op = client(port, "operator", "op-secret")
        mon = client(port, "monitor", "mon-secret")
        mocap = client(port, "mocap", "mocap-secret")
        anon = client(port)
        sessions += [op, mon, mocap, anon]
        time.sleep(0.5)
        mocap.put("amr/amr1/pose", pl.pose_payload(plant.w, 1, time.time()))
        time.sleep(0.3)
        # no credentials: no transport to the robot at all
        assert query(anon, "start") == []
        assert query(anon, "status") == []
        # authenticated, but not an operator: the cmd keys are denied
        assert query(mon, "start") == []
        # but it may watch telemetry
        got = []
        sub = mon.declare_subscriber("amr/amr1/state", lambda smp: got.append(1))
        time.sleep(0.5)
        assert got
        assert d.state == "IDLE"
        # the operator may
        for i in range(5):
            mocap.put("amr/amr1/pose", pl.pose_payload(plant.w, 2 + i, time.time()))
            time.sleep(0.02)
        r = query(op, "start")
        assert r and r[0]["ok"], r
        assert d.state == "RUNNING"
        sub.undeclare()
    finally:
        for s in sessions:
            s.close()
        d.request_shutdown()
        loop.join(10)
        d.close()
        plant.stop_thread()
        dbus.shutdown()
        pbus.shutdown()
