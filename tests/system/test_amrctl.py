"""amrctl against a fake daemon: a zenoh peer on loopback with queryables amr/R/cmd/* and a telemetry publisher.

Loopback only: every session disables multicast and gossip scouting and uses tcp/127.0.0.1 on a free port.
"""
from __future__ import annotations

import io
import json
import math
import threading
import time

import pytest
import yaml

zenoh = pytest.importorskip("zenoh")

from amrd.build.config import as_dict, load_build  # noqa: E402
from amrd.testing.inprocess import run_amrctl as run  # noqa: E402
from amrd.ctl.telemetry import normalize  # noqa: E402
from amrd import payloads  # noqa: E402
from amrd.io.zenoh.config import free_port, loopback  # noqa: E402

BUILD = load_build("paper-n8")


def telemetry(i: int, dt: float = 0.02) -> dict:
    """A telemetry document shaped like the daemon's (amrd.runtime.daemon `_telemetry`)."""
    t = i * dt
    n, n_w = BUILD.n, BUILD.n_w
    lifted = [k in (2, 3) for k in range(n)]
    return {
        "v": 1, "seq": i, "t": t, "state": "RUNNING",
        "w": [0.01 * t, 0.001 * math.sin(t), math.pi], "w_d": [0.01 * t, 0.0, math.pi],
        "phi": [0.1 * math.sin(t + k) for k in range(n)],
        "phi_dot": [0.01 * k for k in range(n - 1)] + [None],  # the daemon sends NaN as null
        "rho_dot": [0.5] * n_w,
        "u": [0.01 * k for k in range(n)] + [0.5] * n_w,
        "mode": 3, "mode_label": "lift 3,4", "lifted": lifted, "s": 0.02, "V": 1.5, "d_min": 0.12, "faults": [],
        "stop_reason": "", "pose_age_s": 0.004,
        "timing": {"ticks": i, "overruns": 0, "skipped": 0, "lateness_us": {"p50": 100.0, "p99": 400.0, "max": 900.0}},
        "obstacles": [[-0.3, 0.01 * t - 0.1]],
    }


class FakeDaemon:
    """Queryables on amr/R/cmd/* that record (verb, body) and reply from `replies`, and a publisher."""

    def __init__(self, robot: str = "amr1"):
        self.robot = robot
        self.port = free_port()
        self.session = zenoh.open(loopback(self.port, listen=True))
        self.requests: list[tuple[str, dict]] = []
        self.replies: dict[str, bytes] = {}
        self.config = as_dict(BUILD)
        self.queryable = self.session.declare_queryable(f"amr/{robot}/cmd/*", self._on_query)
        self.stopping = threading.Event()
        self.threads: list[threading.Thread] = []

    def _on_query(self, q) -> None:
        verb = str(q.key_expr).rsplit("/", 1)[-1]
        raw = q.payload.to_bytes() if q.payload is not None else b""
        self.requests.append((verb, json.loads(raw) if raw else {}))
        if verb in self.replies:
            reply = self.replies[verb]
        elif verb == "config":
            reply = payloads.reply_ok(self.config)
        elif verb == "status":
            reply = payloads.reply_ok({"state": "IDLE", "mode": 0, "faults": [], "uptime_s": 1.5})
        else:
            reply = payloads.reply_ok({"accepted": verb})
        q.reply(q.key_expr, reply)

    @property
    def args(self) -> list[str]:
        return ["-e", f"tcp/127.0.0.1:{self.port}", "--no-multicast-scouting", "--timeout", "1"]

    def publish(self, duration: float, hz: float = 50.0) -> threading.Thread:
        """Publish telemetry (and an event every 10 samples) for `duration` s, in a thread."""
        def run():
            n = int(duration * hz)
            for i in range(n):  # bounded in count and time
                if self.stopping.is_set():
                    return
                self.session.put(f"amr/{self.robot}/state", payloads.dumps(telemetry(i)))
                if i % 10 == 0:
                    self.session.put(f"amr/{self.robot}/event",
                                     payloads.event_payload(i / hz, "mode_switch", f"mode 0 -> 3 at sample {i}"))
                self.stopping.wait(1.0 / hz)

        th = threading.Thread(target=run, daemon=True)
        th.start()
        self.threads.append(th)
        return th

    def close(self) -> None:
        self.stopping.set()
        for th in self.threads:
            th.join(timeout=2)
        self.queryable.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def daemon():
    d = FakeDaemon()
    yield d
    d.close()


@pytest.fixture
def fake(daemon):
    daemon.requests.clear()
    daemon.replies.clear()
    return daemon




@pytest.mark.parametrize("argv, verb, body", [
    (["start"], "start", {}),
    (["stop"], "stop", {}),
    (["estop"], "estop", {}),
    (["reset"], "reset", {}),
    (["trajectory", "line", "--speed", "0.02"], "trajectory", {"type": "line", "speed": 0.02}),
    (["trajectory", "arc", "--speed", "0.02", "--radius", "-0.5"], "trajectory",
     {"type": "arc", "speed": 0.02, "radius": -0.5}),
    (["trajectory", "hold"], "trajectory", {"type": "hold"}),
    (["trajectory", "paper"], "trajectory", {"type": "paper"}),
    (["status"], "status", {}),
    (["home"], "home", {}),
    (["home", "--rate", "0.1"], "home", {"rate": 0.1}),
    (["jog", "3", "-0.05", "--duration", "2"], "jog", {"joint": 3, "rate": -0.05, "duration": 2.0}),
    (["config"], "config", {}),
    (["call", "start", '{"x": 1}'], "start", {"x": 1}),
])
def test_verb_reaches_key_with_body(fake, argv, verb, body):
    rc, out, err = run(fake.args + argv)
    assert rc == 0, err
    assert fake.requests == [(verb, body)]


def test_robot_name_selects_key_space():
    d = FakeDaemon(robot="amr2")
    try:
        assert run(d.args + ["-r", "amr2", "start"])[0] == 0
        assert d.requests == [("start", {})]
        rc, _, err = run(d.args + ["start"])  # amr1 is not there
        assert rc == 3 and "amr/amr1/cmd/start" in err
    finally:
        d.close()


def test_err_reply_exit_1_with_reason(fake):
    fake.replies["start"] = payloads.reply_err("pose stale: no pose for 0.5 s")
    rc, out, err = run(fake.args + ["start"])
    assert rc == 1
    assert "pose stale: no pose for 0.5 s" in err


def test_unreadable_reply_exit_1(fake):
    fake.replies["stop"] = b"not json"
    rc, _, err = run(fake.args + ["stop"])
    assert rc == 1 and "unreadable reply" in err


def test_status_summary_and_json(fake):
    rc, out, _ = run(fake.args + ["status"])
    assert rc == 0 and "state     IDLE" in out and "uptime_s  1.5" in out and "faults    none" in out
    rc, out, _ = run(fake.args + ["status", "--json"])
    assert rc == 0 and json.loads(out)["state"] == "IDLE"


def test_config_prints_yaml(fake):
    rc, out, _ = run(fake.args + ["config"])
    assert rc == 0
    assert yaml.safe_load(out)["geometry"]["n"] == BUILD.n
    assert load_build("paper-n8").raw["name"] == yaml.safe_load(out)["name"]


def test_peer_mode_listens_nowhere_unless_told(fake):
    from amrd.ctl.link import Target

    assert json.loads(Target(mode="peer", multicast_scouting=False).zenoh_config().get_json("listen/endpoints")) == []
    conf = Target(mode="peer", listen=("tcp/127.0.0.1:0",), multicast_scouting=False).zenoh_config()
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    rc, out, err = run(["-m", "peer"] + fake.args + ["start"])
    assert rc == 0, err
    assert fake.requests == [("start", {})]


def test_unreachable_client_exit_3_fast():
    port = free_port()
    t0 = time.monotonic()
    rc, _, err = run(["-e", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--timeout", "1", "status"])
    assert rc == 3
    assert time.monotonic() - t0 < 2.0
    assert f"tcp/127.0.0.1:{port}" in err and "is amrd running" in err


def test_unreachable_peer_exit_3_within_timeout():
    port = free_port()
    t0 = time.monotonic()
    rc, _, err = run(["-m", "peer", "-e", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--timeout", "0.5", "status"])
    assert rc == 3
    assert time.monotonic() - t0 < 1.5
    assert "no reply from amr/amr1/cmd/status" in err
    assert f"is amrd running and reachable at tcp/127.0.0.1:{port}?" in err


@pytest.mark.parametrize("argv", [
    [], ["fly"], ["trajectory"], ["trajectory", "line"], ["trajectory", "line", "--speed", "nan"],
    ["trajectory", "arc", "--speed", "0.1"], ["-r", "a/b", "status"], ["--timeout", "0", "status"],
    ["call", "start", "[1]"], ["call", "a/b"], ["plot", "x.jsonl"],
])
def test_usage_errors_exit_2(argv):
    rc, _, _ = run(["-e", "tcp/127.0.0.1:9", "--no-multicast-scouting"] + argv)
    assert rc == 2


def test_record_then_plot(fake, tmp_path):
    path = tmp_path / "rec.jsonl"
    th = fake.publish(duration=1.5)
    rc, _, err = run(fake.args + ["record", str(path), "--duration", "1.0"])
    th.join(timeout=3)
    assert rc == 0, err
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert lines[0]["key"] == "amr/amr1/config" and lines[0]["payload"]["geometry"]["n"] == BUILD.n
    kinds = [x["key"].rsplit("/", 1)[-1] for x in lines]
    assert kinds.count("state") >= 10 and kinds.count("event") >= 1
    assert all("rx" in x and "payload" in x for x in lines)
    # a torn last line (killed recorder) is skipped
    with path.open("a") as f:
        f.write('{"key": "amr/amr1/state", "payl')
    out_dir = tmp_path / "fig"
    rc, out, err = run(["plot", str(path), "--out", str(out_dir)])
    assert rc == 0, err
    names = sorted(p.name for p in out_dir.iterdir())
    assert names == ["indicators.png", "motion.png", "phi.png", "phi_dot.png", "rho_dot.png", "w.png"]
    assert all((out_dir / n).stat().st_size > 1000 for n in names)


def test_plot_needs_build_without_config(tmp_path):
    path = tmp_path / "rec.jsonl"
    path.write_text("".join(json.dumps({"key": "amr/amr1/state", "rx": 1.0 + i, "payload": telemetry(i)}) + "\n"
                            for i in range(5)))
    rc, _, err = run(["plot", str(path), "--out", str(tmp_path / "a")])
    assert rc == 1 and "--build" in err
    rc, _, err = run(["plot", str(path), "--out", str(tmp_path / "b"), "--build", "paper-n8"])
    assert rc == 0, err
    assert (tmp_path / "b" / "motion.png").exists()
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    rc, _, err = run(["plot", str(empty), "--out", str(tmp_path / "c"), "--build", "paper-n8"])
    assert rc == 1 and "no telemetry" in err


def test_monitor_renders_bounded(fake):
    from rich.console import Console

    buf = io.StringIO()
    console = Console(file=buf, force_terminal=True, width=140, color_system=None)
    th = fake.publish(duration=1.5)
    t0 = time.monotonic()
    rc, _, err = run(fake.args + ["monitor", "--duration", "1.0"], console=console)
    th.join(timeout=3)
    assert rc == 0, err
    assert time.monotonic() - t0 < 3.0
    text = buf.getvalue()
    assert "RUNNING" in text
    assert "lifted axes: 3, 4" in text
    assert "mode_switch" in text and "mode 0 -> 3" in text
    assert "lateness_us p50/p99/max 100/400/900" in text
    assert "(lift 3,4)" in text and "pose age 0.004 s" in text
    assert "\x1b[" in text  # updated in place with cursor control


def test_monitor_waits_without_telemetry(fake):
    from rich.console import Console

    buf = io.StringIO()
    rc, _, _ = run(fake.args + ["monitor", "--duration", "0.3"],
                   console=Console(file=buf, force_terminal=True, width=120, color_system=None))
    assert rc == 0 and "waiting for telemetry on amr/amr1/state" in buf.getvalue()


def test_normalize_variants():
    d = normalize({"phi": [0.0, 0.1, 0.2], "u": [1, 2, 3, 4], "sigma": {"mode": 2, "lifted": [2, 3]},
                   "faults": {"stale_pose": True, "estop": False}, "stamp": 3.5})
    assert d["phi_dot"] == [1.0, 2.0, 3.0] and d["rho_dot"] == [4.0]
    assert d["mode"] == 2 and d["lifted"] == [False, True, True]
    assert d["faults"] == ["stale_pose"] and d["t"] == 3.5
    d = normalize({"w": [1, 2], "mode": True, "s": "x", "faults": "estop"})
    assert d["w"] is None and d["mode"] is None and d["s"] is None and d["faults"] == ["estop"]
    d = normalize({"phi": [None, 0.5], "w": [1, None, 2], "d_min": None})
    assert math.isnan(d["phi"][0]) and math.isnan(d["w"][1]) and d["d_min"] is None


def test_series_from_records():
    from amrd.ctl.recording import to_series

    recs = [{"key": "amr/amr1/state", "rx": 10.0 + i, "payload": telemetry(i)} for i in (2, 0, 1)]
    recs.append({"key": "amr/amr1/state", "rx": 20.0, "payload": {"v": 1, "t": 0.1, "state": "IDLE"}})
    recs.append({"key": "amr/amr1/event", "rx": 20.5, "payload": {"v": 1, "t": 0.2, "kind": "x", "msg": ""}})
    s = to_series(recs, BUILD.n, BUILD.n_w)
    assert s["t"].tolist() == pytest.approx([0.0, 0.02, 0.04, 0.1 - 0.0])
    assert s["w"].shape == (4, 3) and s["u"].shape == (4, BUILD.m) and s["phi"].shape == (4, BUILD.n)
    assert s["lifted"].dtype == bool and s["lifted"][0].tolist() == [k in (2, 3) for k in range(BUILD.n)]
    assert not s["lifted"][3].any() and math.isnan(s["w"][3, 0]) and s["mode"].tolist() == [3, 3, 3, 0]
    assert s["u"][0, BUILD.n] == 0.5 and len(s["obstacles"]) == 4


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_killed_recorder_keeps_lines(fake, tmp_path, sig):
    import signal
    import subprocess
    import sys

    path = tmp_path / "rec.jsonl"
    th = fake.publish(duration=4.0)
    p = subprocess.Popen([sys.executable, "-c", "import sys; from amrd.ctl.main import main; sys.exit(main())",
                          *fake.args, "record", str(path), "--duration", "20"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (not path.exists() or path.read_text().count("\n") < 5):
            time.sleep(0.05)
        p.send_signal(getattr(signal, sig))
        _, err = p.communicate(timeout=5)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=5)
    assert p.returncode == (0 if sig == "SIGTERM" else -signal.SIGKILL), err
    lines = path.read_text().splitlines()
    assert len(lines) >= 5
    assert all(isinstance(json.loads(x), dict) for x in lines[:-1])
    if sig == "SIGTERM":
        assert b"recorded" in err


def test_config_file_gives_endpoints(fake, tmp_path):
    f = tmp_path / "client.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:%d"] },\n'
                 '  scouting: { multicast: { enabled: false }, gossip: { enabled: false } } }\n' % fake.port)
    rc, out, err = run(["-c", str(f), "--no-multicast-scouting", "status"])
    assert rc == 0, err
    assert f"tcp/127.0.0.1:{fake.port}" in out
    rc, _, err = run(["-c", str(tmp_path / "missing.json5"), "--no-multicast-scouting", "status"])
    assert rc == 2 and "zenoh config file" in err and "missing.json5" in err and "no such file" in err


def test_nodes_table_and_exit_code(fake):
    row = {"node": 1, "segment": 1, "bus": "can0", "state": "OPERATIONAL", "protocol_version": 1,
           "heartbeat_age_s": 0.2, "feedback_age_s": 0.004, "error_code": 0, "faults": ""}
    silent = {**row, "node": 2, "segment": 2, "state": "unknown", "protocol_version": None,
              "heartbeat_age_s": None, "feedback_age_s": None}
    fake.replies["status"] = payloads.reply_ok({"state": "IDLE", "faults": [], "nodes": [row]})
    rc, out, _ = run(fake.args + ["nodes"])
    # a daemon that reports no error counters: the six counter columns (before the faults) are dashes
    assert rc == 0 and out.splitlines()[1].split() == ["1", "1", "can0", "OPERATIONAL", "1", "200", "ms", "4", "ms",
                                                       "0", "-"] + ["-"] * 6
    counted = {**row, "feedback_frames": 1200, "missed_syncs": 3, "bad_frames": 1, "heartbeat_gaps": 0,
               "fault_reports": 0, "error_reports": 2}
    fake.replies["status"] = payloads.reply_ok({"state": "IDLE", "faults": [], "nodes": [counted]})
    rc, out, _ = run(fake.args + ["nodes"])
    assert rc == 0 and out.splitlines()[1].split()[-7:] == ["1200", "3", "1", "0", "0", "2", "-"]
    fake.replies["status"] = payloads.reply_ok({"state": "IDLE", "faults": ["node2_heartbeat"], "nodes": [row, silent]})
    rc, out, _ = run(fake.args + ["nodes"])
    assert rc == 1 and "never" in out.splitlines()[2]
    rc, out, _ = run(fake.args + ["nodes", "--json"])
    assert rc == 1 and json.loads(out)[1]["node"] == 2
    rc, out, _ = run(fake.args + ["status"])
    assert "1 of 2 answering" in out
