"""amrctl against the real daemon on python-can's virtual bus and zenoh loopback.

Skipped until `amrd.runtime.daemon.Daemon` exists. Loopback only: the daemon listens on
tcp/127.0.0.1:PORT with multicast and gossip scouting disabled; amrctl connects there.
"""
from __future__ import annotations

import io
import json
import threading
import time

import pytest
import yaml

can = pytest.importorskip("can")
daemon_mod = pytest.importorskip("amrd.runtime.daemon")
from amrd.io.links import make_daemon  # noqa: E402

from amrd.build.config import load_build  # noqa: E402
from amrd.testing.inprocess import run_amrctl as run  # noqa: E402
from amrd.io.zenoh.config import free_port, loopback  # noqa: E402

RUN_S = 10.0




@pytest.fixture
def real_daemon():
    port = free_port()
    build = load_build("paper-n8")
    bus = can.Bus(interface="virtual", channel=f"amrctl-test-{port}")
    d = make_daemon(build, can_bus=bus, zenoh_config=loopback(port, listen=True))
    d.open()
    th = threading.Thread(target=d.run, kwargs={"until": time.monotonic() + RUN_S}, daemon=True)
    th.start()
    try:
        yield d, ["-e", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--timeout", "2"]
    finally:
        for name in ("request_shutdown", "request_stop", "stop"):
            if callable(getattr(d, name, None)):
                getattr(d, name)()
                break
        th.join(timeout=RUN_S + 2)
        if callable(getattr(d, "close", None)):
            d.close()
        bus.shutdown()


def test_amrctl_against_real_daemon(real_daemon, tmp_path):
    from rich.console import Console

    d, args = real_daemon
    rc, out, err = run(args + ["status", "--json"])
    assert rc == 0, err
    assert json.loads(out)["state"] == "IDLE"  # boots into IDLE
    rc, out, err = run(args + ["status"])
    assert rc == 0 and "IDLE" in out and "mode" in out, err

    rc, out, err = run(args + ["config"])
    assert rc == 0, err
    assert yaml.safe_load(out)["geometry"]["n"] == 8

    rc, _, err = run(args + ["call", "no-such-verb"])  # an unknown verb gets an err reply
    assert rc == 1 and err.strip()

    rc, _, err = run(args + ["trajectory", "line", "--speed", "0.02"])
    assert rc in (0, 1), err  # the daemon may refuse without a pose; it must reply either way

    buf = io.StringIO()
    rc, _, err = run(args + ["monitor", "--duration", "1.0"],
                     console=Console(file=buf, force_terminal=True, width=120, color_system=None))
    assert rc == 0, err
    assert "amr/amr1" in buf.getvalue()

    path = tmp_path / "rec.jsonl"
    rc, _, err = run(args + ["record", str(path), "--duration", "1.0"])
    assert rc == 0, err
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert lines and lines[0]["key"] == "amr/amr1/config"


def test_amrctl_drives_real_daemon_and_plots(tmp_path):
    """The daemon on a virtual CAN bus with the stand-in plant's reference nodes, a pose publisher on
    zenoh; amrctl sets a line, starts, records, stops, and plots the recording."""
    import zenoh

    from amrd.testing.lockstep import standin_build
    from amrd.testing.standin import StandInPlant

    from amrd import payloads

    build = standin_build("paper-n8", worker="thread")
    ch = build.can.channel
    port = free_port()
    plant_bus = can.Bus(interface="virtual", channel=ch)
    daemon_bus = can.Bus(interface="virtual", channel=ch)
    plant = StandInPlant(build, plant_bus)
    plant.start_thread()
    d = make_daemon(build, can_bus=daemon_bus, zenoh_config=loopback(port, listen=True))
    d.open()
    th = threading.Thread(target=d.run, kwargs={"until": time.monotonic() + RUN_S}, daemon=True)
    th.start()
    poser = zenoh.open(loopback(port, listen=False, mode="client"))  # a client listens nowhere
    stop = threading.Event()

    def publish_pose():
        for seq in range(int(RUN_S * 100)):  # bounded in count and time
            if stop.wait(0.01):
                return
            poser.put("amr/amr1/pose", payloads.pose_payload(plant.w, seq, time.time()))

    pt = threading.Thread(target=publish_pose, daemon=True)
    pt.start()
    args = ["-e", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--timeout", "2"]
    path = tmp_path / "run.jsonl"
    try:
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:  # wait for pose and CAN feedback to reach the daemon
            rc, out, _ = run(args + ["status", "--json"])
            if rc == 0 and not json.loads(out)["faults"] and json.loads(out)["pose_seq"] is not None:
                break
            time.sleep(0.1)
        rc, out, err = run(args + ["trajectory", "line", "--speed", "0.02"])
        assert rc == 0, err
        rc, out, err = run(args + ["start"])
        assert rc == 0, err
        rc, _, err = run(args + ["record", str(path), "--duration", "1.5"])
        assert rc == 0, err
        rc, out, err = run(args + ["stop"])
        assert rc == 0, err
    finally:
        stop.set()
        pt.join(timeout=2)
        poser.close()
        d.request_shutdown()
        th.join(timeout=RUN_S + 2)
        d.close()
        plant.stop_thread()
        plant_bus.shutdown()
        daemon_bus.shutdown()
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    states = [x["payload"] for x in lines if x["key"] == "amr/amr1/state"]
    assert any(s["state"] == "RUNNING" for s in states)
    rc, out, err = run(["plot", str(path), "--out", str(tmp_path / "fig")])
    assert rc == 0, err
    assert (tmp_path / "fig" / "motion.png").stat().st_size > 1000


# ---------------------------------------------------------------- trajectory --file (a head path from a CSV)
GOOD_PATH = "t,x,y,theta\n0,0,0,3.14159\n1,0.01,0,3.14159\n2,0.02,0.005,3.1\n3,0.03,0.01,3.05\n"


def test_amrctl_trajectory_file_is_sent_as_the_path_the_daemon_accepts(real_daemon, tmp_path):
    d, args = real_daemon
    f = tmp_path / "head.csv"
    f.write_text(GOOD_PATH)
    rc, out, err = run(args + ["trajectory", "--file", str(f)])
    assert rc == 0, err
    rc, out, err = run(args + ["status", "--json"])
    assert rc == 0, err
    spec = json.loads(out)["trajectory"]
    assert spec["type"] == "path" and spec["frame"] == "world"
    assert [p[0] for p in spec["points"]] == [0.0, 1.0, 2.0, 3.0] and spec["points"][2][2] == pytest.approx(0.005)
    # waypoints at a speed, relative to the start pose
    f.write_text("x,y\n0,0\n0.02,0\n0.04,0.01\n")
    rc, _, err = run(args + ["trajectory", "--file", str(f), "--path-speed", "0.02", "--path-frame", "start"])
    assert rc == 0, err
    assert d.traj_spec["type"] == "waypoints" and d.traj_spec["speed"] == pytest.approx(0.02)
    assert d.traj_spec["frame"] == "start"


def test_amrctl_trajectory_bad_file_exit_2_one_line_naming_file_and_row_nothing_sent(real_daemon, tmp_path):
    d, args = real_daemon
    f = tmp_path / "head.csv"
    f.write_text(GOOD_PATH)
    assert run(args + ["trajectory", "--file", str(f)])[0] == 0
    before = (dict(d.traj_spec), d.counters["commands_queued"])
    # time going backwards on the file's line 4: refused before any connection
    bad = tmp_path / "back.csv"
    bad.write_text("t,x,y,theta\n0,0,0,3.14159\n1,0.01,0,3.14159\n0.5,0.02,0,3.14159\n")
    rc, out, err = run(args + ["trajectory", "--file", str(bad)])
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and str(bad) in err and "line 4" in err and "increase" in err
    # faster than the daemon's build allows (limits.wheel_rate * r_w, read from its config): lines 2-3
    fast = tmp_path / "fast.csv"
    fast.write_text("t,x,y,theta\n0,0,0,3.14159\n0.01,0.02,0,3.14159\n0.02,0.04,0,3.14159\n")
    rc, _, err = run(args + ["trajectory", "--file", str(fast)])
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert str(fast) in err and "line 2-3" in err and "limits.wheel_rate" in err
    # waypoints without a speed, a row that is not numbers
    wp = tmp_path / "wp.csv"
    wp.write_text("x,y\n0,0\n0.1,0\n")
    rc, _, err = run(args + ["trajectory", "--file", str(wp)])
    assert rc == 2 and "speed" in err and len(err.strip().splitlines()) == 1
    wp.write_text("x,y\n0,0\n0.1,oops\n")
    rc, _, err = run(args + ["trajectory", "--file", str(wp), "--path-speed", "0.02"])
    assert rc == 2 and "line 3" in err and "Traceback" not in err
    assert (d.traj_spec, d.counters["commands_queued"]) == before  # the daemon got no trajectory from these


def test_amrctl_trajectory_file_checked_before_connecting():
    # nobody listens on this endpoint: a check after connecting would end in exit 3 (not reachable)
    from amrd.io.zenoh.config import free_port

    args = ["-e", f"tcp/127.0.0.1:{free_port()}", "--no-multicast-scouting", "--timeout", "0.5"]
    rc, _, err = run(args + ["trajectory", "--file", "/nonexistent/head.csv"])
    assert rc == 2 and "/nonexistent/head.csv" in err and "cannot read" in err
    rc, _, err = run(args + ["trajectory", "line", "--speed", "0.01", "--path-speed", "0.02"])
    assert rc == 2  # argparse: --path-speed belongs to --file
    rc, _, err = run(args + ["trajectory"])
    assert rc == 2 and "--file PATH" in err
