"""`amr-hil run --serve`: the simulated robot as a live robot, driven by amrctl subprocesses over zenoh on
loopback (status, trajectory, start, record, monitor, foxglove, stop, estop, reset), ended by SIGTERM."""
import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from amrd.io.zenoh.config import free_port
from hil.cli import main as hil_main

pytestmark = pytest.mark.hil

HIL = [sys.executable, "-c", "import sys; from hil.cli import main; sys.exit(main())"]
AMRCTL = [sys.executable, "-c", "import sys; from amrd.ctl.main import main; sys.exit(main())"]
UP_TIMEOUT_S = 90.0


class Session:
    """The served robot (one subprocess, stopped by its pid) and amrctl against it."""

    def __init__(self, port: int, duration: float, scenario: str = "paper"):
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.proc = subprocess.Popen(HIL + ["run", "--serve", "--listen", self.endpoint, "--duration", str(duration),
                                            "--scenario", scenario],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.err_lines: list[str] = []  # drained as it comes: a full stderr pipe would stall the served robot
        self._reader = threading.Thread(target=self._read, args=(self.proc.stdout, self.lines), daemon=True)
        self._reader.start()
        self._err_reader = threading.Thread(target=self._read, args=(self.proc.stderr, self.err_lines), daemon=True)
        self._err_reader.start()

    @staticmethod
    def _read(stream, into: list) -> None:
        for line in stream:
            into.append(line.rstrip("\n"))

    def wait_up(self) -> str:
        end = time.monotonic() + UP_TIMEOUT_S
        while time.monotonic() < end and self.proc.poll() is None:
            up = [ln for ln in self.lines if " is up on " in ln]
            if up:
                return up[0]
            time.sleep(0.1)
        raise AssertionError(f"the served robot did not come up: rc {self.proc.poll()}, out {self.lines}")

    def ctl(self, *argv, timeout: float = 60.0) -> subprocess.CompletedProcess:
        return subprocess.run(AMRCTL + ["--no-multicast-scouting", "-e", self.endpoint, "--timeout", "5", *argv],
                              capture_output=True, text=True, timeout=timeout)

    def state(self) -> str:
        r = self.ctl("status", "--json")
        assert r.returncode in (0, 4, 5), r.stderr  # status exits by state: 4 FAULT, 5 ESTOP (docs/amrctl.md)
        return json.loads(r.stdout)["state"]

    def why(self) -> tuple:
        """What an assertion says about the served robot: its state and why it left RUNNING."""
        r = self.ctl("status", "--json")
        try:
            st = json.loads(r.stdout)
        except ValueError:
            return r.returncode, r.stderr[-300:]
        return st.get("state"), st.get("stop_reason"), st.get("fault_reason"), st.get("faults")

    def wait_state(self, want: str, timeout: float = 10.0) -> str:
        end = time.monotonic() + timeout
        st = self.state()
        while st != want and time.monotonic() < end:
            time.sleep(0.2)
            st = self.state()
        return st

    def terminate(self) -> tuple[int, str, str]:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)
        self._reader.join(timeout=5)
        self._err_reader.join(timeout=5)
        return self.proc.returncode, "\n".join(self.lines), "\n".join(self.err_lines)


SERVED_HZ = 50.0


def served_scenario(tmp_path) -> str:
    """The paper scenario served at SERVED_HZ, its plant's substeps and mocap scaled alike (the same steps and poses
    per period), with the guards' timeouts widened: what these tests judge is amrctl driving a served robot, not
    its timing. The obstacle moves away from the body instead of across it: it moves from the first RUNNING to
    the session's end, and a session of amrctl subprocesses on a loaded host lasts over a minute, long enough for
    the paper's obstacle to walk into the robot the test has stopped (collisions=1121, a joint pushed past its
    limit), which said nothing about amrctl. At 100 Hz the whole robot (plant at 1 kHz, 8 nodes, mocap, daemon, zenoh) is one process under
    one interpreter lock; on a shared two-core host (load average 10-15) it got 15 % of a core, its nodes' thread
    fell behind the daemon's frames, the nodes' receive queue filled and the daemon's sends failed (IDLE with
    can_tx_rate, start refused), or heartbeats came late (RUNNING -> FAULT nodeK_heartbeat / can_bus_silent)."""
    import yaml

    from hil.run.scenario import load_scenario

    sc = load_scenario("paper")
    f = SERVED_HZ / sc.build.rate_hz
    doc = dict(sc.raw)
    doc["plant"] = {**doc.get("plant", {}), "substep_hz": sc.plant.substep_hz * f}
    doc["mocap"] = {**doc.get("mocap", {}), "rate_hz": sc.mocap.rate_hz * f}
    doc["obstacles"] = [{**ob, "vel": [0.0, -abs(ob["vel"][1])]} for ob in doc["obstacles"]]  # away (-y)
    doc["build_overrides"] = {**(doc.get("build_overrides") or {}), "control": {"rate_hz": SERVED_HZ},
                              "safety": {"pose_timeout_s": 1.0, "heartbeat_timeout_s": 1.5,
                                         "feedback_timeout_s": 0.5, "loop_stall_s": 0.5}}
    path = tmp_path / "paper-served.yaml"
    path.write_text(yaml.safe_dump(doc))
    return str(path)


@pytest.fixture
def session(tmp_path):
    s = Session(free_port(), duration=240.0, scenario=served_scenario(tmp_path))
    yield s
    s.terminate()


@pytest.mark.starvation_excused
def test_served_robot_is_driven_by_amrctl(session, tmp_path):
    up = session.wait_up()
    assert session.endpoint in up and "daemon IDLE" in up
    assert any(f"amrctl -e {session.endpoint}" in ln for ln in session.lines)  # the operator's next command

    r = session.ctl("status")
    assert r.returncode == 0 and "IDLE" in r.stdout and "faults      none" in r.stdout, r.stdout + r.stderr
    r = session.ctl("trajectory", "paper")
    assert r.returncode == 0 and "at the next start" in r.stdout, r.stdout + r.stderr
    r = session.ctl("start")
    assert r.returncode == 0 and "RUNNING" in r.stdout, r.stdout + r.stderr

    rec = tmp_path / "session.jsonl"
    r = session.ctl("record", str(rec), "--duration", "2")
    assert r.returncode == 0, r.stderr
    lines = [json.loads(ln) for ln in rec.read_text().splitlines() if ln.strip()]
    states = [ln["payload"].get("state") for ln in lines if ln["key"].endswith("/state")]
    assert states.count("RUNNING") >= 10, (states[-3:], session.why())  # telemetry while the robot moves

    pytest.importorskip("rich")
    r = session.ctl("monitor", "--duration", "1.5")
    assert r.returncode == 0 and "RUNNING" in r.stdout, r.stderr

    r = session.ctl("stop")
    assert r.returncode == 0, r.stderr
    assert session.wait_state("STOPPED") == "STOPPED"
    r = session.ctl("estop")
    assert r.returncode == 0 and "ESTOP" in r.stdout, r.stderr
    assert session.wait_state("ESTOP") == "ESTOP"
    r = session.ctl("status")
    # every node latches the e-stop: one grouped entry, not 16 names
    assert "node1-8: estop" in r.stdout and "node2_estop" not in r.stdout, r.stdout
    r = session.ctl("reset")
    assert r.returncode == 0, r.stderr
    assert session.wait_state("IDLE") == "IDLE"

    rc, out, err = session.terminate()
    assert rc == 0, err
    assert "session ended after" in out and "final_state=IDLE" in out and "collisions=0" in out, out.splitlines()[-2:]


@pytest.mark.starvation_excused
def test_served_robot_in_foxglove(session):
    pytest.importorskip("foxglove")
    from websockets.sync.client import connect

    from amrd.ctl import foxglove_scene as fs
    from test_foxglove import SUBPROTOCOLS, _wait_listening

    session.wait_up()
    assert session.ctl("trajectory", "paper").returncode == 0
    assert session.ctl("start").returncode == 0
    ws_port = free_port()
    fox = subprocess.Popen(AMRCTL + ["--no-multicast-scouting", "-e", session.endpoint, "foxglove", "--port",
                                     str(ws_port), "--duration", "60"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert _wait_listening(ws_port, 30.0), "amrctl foxglove did not listen"
        with connect(f"ws://127.0.0.1:{ws_port}", subprotocols=SUBPROTOCOLS, open_timeout=10) as ws:
            channels, end = {}, time.monotonic() + 10.0
            while fs.TOPIC_SIGNALS not in channels and time.monotonic() < end:
                m = ws.recv(timeout=10)
                if isinstance(m, str) and json.loads(m).get("op") == "advertise":
                    channels.update({c["topic"]: c for c in json.loads(m)["channels"]})
            cid = channels[fs.TOPIC_SIGNALS]["id"]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": cid}]}))
            sig, end = None, time.monotonic() + 10.0
            while sig is None and time.monotonic() < end:
                m = ws.recv(timeout=10)
                if isinstance(m, bytes) and m[0] == 0x01:
                    sig = json.loads(m[13:])
        assert sig is not None and sig["state"] == "RUNNING", (sig and sig["state"], session.why())
        os.kill(fox.pid, signal.SIGTERM)  # the operator's stop (systemd's, Ctrl-C's alike): a clean close, exit 0
        out, err = fox.communicate(timeout=60)
        assert fox.returncode == 0, err
        assert f"amrd at {session.endpoint}" in out
    finally:
        if fox.poll() is None:
            os.kill(fox.pid, signal.SIGTERM)
            fox.wait(timeout=10)


@pytest.mark.parametrize("argv, says", [
    (["--serve", "--listen", "tcp/0.0.0.0:7447"], "loopback endpoint"),
    (["--serve", "--listen", "udp/127.0.0.1:7447"], "loopback endpoint"),
    (["--serve", "--clock", "lockstep"], "real time"),
    (["--serve", "--report", "out"], "--report is not available with --serve"),
    (["--serve", "--duration", "-1"], "--duration"),
    (["--listen", "tcp/127.0.0.1:7447"], "--listen needs --serve"),
    (["--serve", "--nodes", "process"], "--nodes process / --child-priority are not available with --serve"),
])
def test_serve_usage_errors_are_one_line(capsys, argv, says):
    assert hil_main(["run", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]


def test_serve_port_in_use_is_one_line_exit_3():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run(HIL + ["run", "--serve", "--listen", f"tcp/127.0.0.1:{port}", "--duration", "5"],
                           capture_output=True, text=True, timeout=120)
    assert r.returncode == 3
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and f"tcp/127.0.0.1:{port}" in err[0] and "in use" in err[0] and "--listen" in err[0]
    assert "is up on" not in r.stdout


def test_serve_keeps_the_can_trace():
    """--can-trace with --serve reaches the daemon's CAN link (it was dropped: no file, nothing said)."""
    from argparse import Namespace

    from hil.cli import serve_options

    args = Namespace(bus=None, duration=None, seed=0, controller="smooth", listen=None, can_fd=False,
                     can_trace="session.log")
    opts = serve_options(args)
    assert opts.can_trace == "session.log" and opts.serve and opts.clock == "realtime"


def test_compare_report_lines_say_whose_files():
    from hil.cli import report_line

    smooth = {"controller": "smooth", "report": {"dir": "out/demo", "files": ["a"] * 8}}
    assert report_line(smooth) == "report: out/demo (8 files of the smooth run)"
    assert report_line({"report": {"dir": "out/x", "files": ["a"]}}) == "report: out/x (1 file)"
