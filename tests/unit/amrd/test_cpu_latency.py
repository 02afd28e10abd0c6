"""The PM QoS CPU latency request (realtime.cpu_dma_latency_us): the configured value is written to the
device, the file is held open while the loop runs and closed when it ends; a request the daemon may not make
is one journal line, never a failure. A stand-in file takes the device's place."""
import os
import struct

import can
import pytest

from amrd.build.config import ConfigError
from amrd.io.links import make_daemon
from amrd.runtime import cpu_latency
from amrd.runtime.clock import SteppedClock
from amrd.runtime.cpu_latency import CpuLatencyRequest
from amrd.runtime.ports import NullNet
from amrd.testing.lockstep import standin_build as make_build


def _open(fd: int) -> bool:
    try:
        os.fstat(fd)
        return True
    except OSError:
        return False


def test_the_value_is_written_and_held_until_release(tmp_path):
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    req = CpuLatencyRequest(25, path=str(dev))
    r = req.acquire()
    assert r["applied"] and r["knob"] == "cpu_dma_latency_us" and r["requested"] == 25
    assert struct.unpack("i", dev.read_bytes()) == (25,)
    fd = req.fd
    assert req.held and _open(fd)
    req.release()
    assert not req.held and not _open(fd)
    req.release()  # idempotent


def test_not_requested_touches_nothing(tmp_path):
    dev = tmp_path / "absent"
    r = CpuLatencyRequest(None, path=str(dev)).acquire()
    assert not r["applied"] and r["detail"] == "not requested" and not dev.exists()


@pytest.mark.parametrize("error, words", [(PermissionError, "not permitted"), (FileNotFoundError, "does not exist")])
def test_a_request_that_cannot_be_made_is_a_one_line_report(monkeypatch, error, words):
    def refuse(*a, **k):
        raise error(13, "refused")

    monkeypatch.setattr(os, "open", refuse)
    req = CpuLatencyRequest(0)
    r = req.acquire()
    assert not r["applied"] and not req.held
    assert words in r["detail"] and "\n" not in r["detail"]


def test_the_daemon_holds_it_while_its_loop_runs_and_an_unprivileged_one_is_one_event(tmp_path, monkeypatch):
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    b = make_build().with_changes(realtime={"cpu_dma_latency_us": 10})
    for path, held_expected in ((str(dev), True), (str(tmp_path / "no-such-device"), False)):
        monkeypatch.setattr(cpu_latency, "DEVICE", path)
        bus = can.Bus(interface="virtual", channel=b.can.channel)
        d = make_daemon(b, clock=SteppedClock(), can_bus=bus, net_port=NullNet())
        held = []
        d.loop.observers.append(lambda *a: held.append(d.cpu_latency.held))
        try:
            assert d.run(max_ticks=5) == "max_ticks"
            released = not d.cpu_latency.held
        finally:
            d.close()
            bus.shutdown()
        assert held == [held_expected] * 5 and released
        ev = [e for e in d.events if e["kind"] == "realtime" and "cpu_dma_latency_us" in e["msg"]]
        assert len(ev) == (0 if held_expected else 1), ev
        if held_expected:
            assert struct.unpack("i", dev.read_bytes()) == (10,)


@pytest.mark.parametrize("value", [-1, 1.5, "0", 2_000_000])
def test_the_build_refuses_a_bad_value_in_one_line(value):
    with pytest.raises(ConfigError) as e:
        make_build().with_changes(realtime={"cpu_dma_latency_us": value})
    msg = str(e.value)
    assert "realtime.cpu_dma_latency_us" in msg and "\n" not in msg.strip()
