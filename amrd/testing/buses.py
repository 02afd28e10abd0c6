"""Bus doubles and helpers for tests and adversary scripts: python-can virtual buses only (in process,
nothing on the network)."""
from __future__ import annotations

import contextlib
import itertools
import os

import can
import numpy as np

from amrd.runtime.ports import ActuatorCommand

_channel_no = itertools.count(1)


def virtual_channel(prefix: str = "amrd-test") -> str:
    """A fresh python-can virtual channel name (buses on different channels never see each other)."""
    return f"{prefix}-{os.getpid()}-{next(_channel_no)}"


@contextlib.contextmanager
def opened_link(build, channel: str):
    """A CanLink of `build` opened on the virtual `channel` and a peer bus there (the nodes' side):
    yields (link, peer); the link closed and both buses shut down at the end."""
    from amrd.io.can.link import CanLink

    mine, peer = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    link = CanLink(build, bus=mine)
    link.open(0.0)
    try:
        yield link, peer
    finally:
        link.close()
        mine.shutdown()
        peer.shutdown()


def drain(bus, limit: int = 100_000) -> list:
    """Every frame waiting on `bus` now (at most `limit`), without blocking."""
    out = []
    for _ in range(limit):
        m = bus.recv(timeout=0.0)
        if m is None:
            break
        out.append(m)
    return out


def command(b, yaw: float = 0.0, wheel: float = 0.0, lift: bool = False, enable: bool = True) -> ActuatorCommand:
    """An actuator command for build `b` with the same yaw rate, wheel rate and lift on every axis."""
    return ActuatorCommand(np.full(b.n, yaw), np.full(b.n_w, wheel), np.full(b.n, lift), enable)


class FlakyBus(can.BusABC):
    """A virtual bus whose send raises `exc` on every `every`-th call (0: never); `calls` counts sends."""

    def __init__(self, channel, every: int = 0, exc: Exception = RuntimeError("driver hiccup")):
        self.inner = can.Bus(interface="virtual", channel=channel)
        self.every, self.exc, self.calls = every, exc, 0
        super().__init__(channel=channel)

    def send(self, m, timeout=None):
        self.calls += 1
        if self.every and self.calls % self.every == 0:
            raise self.exc
        self.inner.send(m, timeout)

    def _recv_internal(self, timeout):
        return self.inner._recv_internal(timeout)

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


class ScriptedBus(can.BusABC):
    """A bus in the test's hands: `send` keeps every frame in `sent`; `recv` returns the frames `queue`d, in
    order and unchanged (timestamps as given: a heartbeat gap or a late Feedback without waiting for one)."""

    def __init__(self, channel: str = "scripted"):
        self.sent: list = []
        self.waiting: list = []
        super().__init__(channel=channel)

    def queue(self, arbitration_id: int, data: bytes, timestamp: float, is_fd: bool = False) -> None:
        self.waiting.append(can.Message(arbitration_id=arbitration_id, data=data, timestamp=timestamp,
                                        is_extended_id=False, is_fd=is_fd, bitrate_switch=is_fd))

    def send(self, m, timeout=None):
        self.sent.append(m)

    def _recv_internal(self, timeout):
        return (self.waiting.pop(0) if self.waiting else None), False
