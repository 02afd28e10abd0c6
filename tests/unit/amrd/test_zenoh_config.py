"""Zenoh configurations listen only where they are told: never on zenoh's per-mode default tcp/[::]:0."""
import json
import os
import subprocess
import time

import pytest

from amrd.io.zenoh.config import free_port, loopback, make_config


def test_no_listen_endpoints_unless_given():
    for mode in ("peer", "client"):
        conf = make_config(mode=mode, connect=["tcp/127.0.0.1:7447"])
        assert json.loads(conf.get_json("listen/endpoints")) == []
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
        assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    conf = loopback(7447, listen=True)
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]


@pytest.mark.skipif(subprocess.run(["sh", "-c", "command -v ss"], capture_output=True).returncode != 0,
                    reason="ss (iproute2) is not installed")
def test_sessions_listen_only_on_loopback():
    import zenoh

    port = free_port()
    a = zenoh.open(loopback(port, listen=True))
    b = zenoh.open(loopback(port, listen=False))
    try:
        time.sleep(0.3)
        out = subprocess.run(["ss", "-ltnH", "-p"], capture_output=True, text=True, timeout=10).stdout
        mine = [line for line in out.splitlines() if f"pid={os.getpid()}," in line]
        assert mine, out
        for line in mine:
            local = line.split()[3]
            assert local.startswith("127.0.0.1:"), f"listening beyond loopback: {line}"
        assert any(f"127.0.0.1:{port}" in line for line in mine)
    finally:
        b.close()
        a.close()
