"""The service: systemd-analyze verify on the unit, sd_notify through a test-owned NOTIFY_SOCKET,
and `amrd run` as a process that shuts down cleanly on SIGTERM (exit 0)."""
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from amrd.io.sdnotify import SdNotifier
from amrd.io.zenoh.config import free_port

ROOT = Path(__file__).resolve().parents[2]
SYSTEMD = ROOT / "systemd"


def amrd_exe() -> str:
    exe = Path(sys.executable).parent / "amrd"
    if not exe.exists():
        pytest.skip("the amrd console script is not installed in this environment")
    return str(exe)


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_unit_verifies(tmp_path):
    text = (SYSTEMD / "amrd.service").read_text()
    for key in ("Type=notify", "WatchdogSec=", "Restart=on-failure", "LimitRTPRIO=", "LimitMEMLOCK=",
                "RestrictAddressFamilies=AF_CAN AF_NETLINK AF_UNIX AF_INET AF_INET6", "/etc/amrd/${AMRD_BUILD}.yaml"):
        assert key in text, key
    unit = tmp_path / "amrd.service"
    unit.write_text(text.replace("/opt/amrd/venv/bin/amrd", amrd_exe()))
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    problems = [ln for ln in (r.stderr + r.stdout).splitlines() if "amrd.service" in ln]
    assert r.returncode == 0 and not problems, r.stderr


def test_network_file_and_example_config():
    net = (SYSTEMD / "80-can0.network").read_text()
    assert "Name=can0" in net and "BitRate=1M" in net and "RestartSec=" in net
    from amrd.build.config import load_build

    b = load_build(SYSTEMD / "amrd.yaml")
    assert b.can.interface == "socketcan" and b.can.channel == "can0"


def _recv_all(sock, until, want=None):
    msgs = []
    sock.settimeout(0.1)
    while time.monotonic() < until:
        try:
            msgs.append(sock.recv(4096).decode())
        except socket.timeout:
            pass
        if want and want(msgs):
            break
    return msgs


@pytest.mark.parametrize("abstract", [False, True])
def test_sdnotify_protocol(tmp_path, abstract):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    if abstract:
        name = f"amrd-test-{os.getpid()}-{time.monotonic_ns()}"
        sock.bind("\0" + name)
        addr = "@" + name
    else:
        addr = str(tmp_path / "notify.sock")
        sock.bind(addr)
    try:
        n = SdNotifier.from_env({"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "500000", "WATCHDOG_PID": str(os.getpid())})
        assert n.watchdog_interval == 0.5
        n.ready("IDLE")
        n.status("RUNNING: x")
        n.watchdog()
        n.stopping()
        msgs = _recv_all(sock, time.monotonic() + 2, lambda m: len(m) >= 4)
        assert msgs[0].startswith("READY=1") and "STATUS=IDLE" in msgs[0]
        assert msgs[1:] == ["STATUS=RUNNING: x", "WATCHDOG=1", "STOPPING=1"]
    finally:
        sock.close()
    # watchdog for another pid is not ours; no socket: a silent no-op
    assert SdNotifier.from_env({"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "1", "WATCHDOG_PID": "1"}).watchdog_interval is None
    SdNotifier.from_env({}).ready()
    SdNotifier("/nonexistent/socket").ready()  # never raises


def test_amrd_run_notify_and_sigterm(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    addr = str(tmp_path / "notify.sock")
    sock.bind(addr)
    port = free_port()
    env = dict(os.environ, NOTIFY_SOCKET=addr, WATCHDOG_USEC="400000")
    env.pop("WATCHDOG_PID", None)
    p = subprocess.Popen([amrd_exe(), "run", "--config", "paper-n8", "--can-interface", "virtual", "--can-channel",
                          f"svc-{os.getpid()}", "--zenoh-listen", f"tcp/127.0.0.1:{port}", "--max-seconds", "60"],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        msgs = _recv_all(sock, time.monotonic() + 40, lambda m: any("READY=1" in x for x in m)
                         and sum(x == "WATCHDOG=1" for x in m) >= 2)
        assert any(x.startswith("READY=1") for x in msgs), (msgs, p.poll())
        assert sum(x == "WATCHDOG=1" for x in msgs) >= 2
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=20)
        assert p.returncode == 0, err
        rest = _recv_all(sock, time.monotonic() + 1)
        assert any(x.startswith("STOPPING=1") for x in msgs + rest)
        assert "stopped in IDLE" in err
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5)
        sock.close()


def test_amrd_run_bad_config_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nbogus: 1\n")
    r = subprocess.run([amrd_exe(), "run", "--config", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "bogus" in r.stderr
