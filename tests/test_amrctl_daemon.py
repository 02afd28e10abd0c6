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

from amrd.config import load_build  # noqa: E402
from amrd.ctl import main  # noqa: E402
from amrd.io.zenoh_config import free_port, loopback  # noqa: E402

RUN_S = 10.0


def run(argv, console=None):
    out, err = io.StringIO(), io.StringIO()
    rc = main(argv, out=out, err=err, console=console)
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture
def real_daemon():
    port = free_port()
    build = load_build("paper-n8")
    bus = can.Bus(interface="virtual", channel=f"amrctl-test-{port}")
    d = daemon_mod.Daemon(build, can_bus=bus, zenoh_config=loopback(port, listen=True))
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
