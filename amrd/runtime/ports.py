"""The small interfaces between the runtime and its I/O (implemented in amrd/io, mocked in tests).

The runtime never imports zenoh or python-can; it talks to a `BusPort` (the CAN side) and a
`NetPort` (the zenoh side) through these methods only. All of them must be non-blocking.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np


class StartRefused(RuntimeError):
    """The daemon must not start, for a reason the user resolves (e.g. another daemon already holds
    this robot's name): `amrd run` prints the one-line message and exits 2."""


@dataclass
class ActuatorCommand:
    """What the daemon wants from the nodes this tick (axis order, wheel order of the build)."""

    yaw_rate: np.ndarray  # (n,) rad/s
    wheel_rate: np.ndarray  # (n_w,) rad/s
    lift: np.ndarray  # (n,) bool
    enable: bool


@dataclass
class BusReading:
    """The latest state the nodes reported (NaN where never reported) and what happened since the
    last read. `events`: list of (kind, msg, detail) to publish; `faults`: active fault names."""

    phi: np.ndarray
    phi_dot: np.ndarray
    rho: np.ndarray
    rho_dot: np.ndarray
    pitch: list  # per axis: 'grounded' | 'lifted' | 'lifting' | 'grounding' | 'unknown'
    feedback_age: np.ndarray  # (n,) s since the last Feedback of each node (inf if never)
    node_state: list  # per axis: node state name or 'unknown'
    faults: list = field(default_factory=list)
    events: list = field(default_factory=list)
    counters: dict = field(default_factory=dict)


class BusPort(Protocol):
    def open(self, now: float) -> None: ...
    def read(self, now: float) -> BusReading: ...
    def write(self, cmd: ActuatorCommand, tick: int, now: float) -> None: ...
    # assert the e-stop on the bus: called every tick in ESTOP, sent at once and every ESTOP_REPEAT_S (100 ms)
    def estop(self, now: float) -> None: ...
    def reset(self, now: float) -> None: ...  # clear the nodes' latched faults (the reset command)
    def close(self) -> None: ...
    # optional: `feedback_age`, an amrd.runtime.loop.Ring the port fills once per read that took a frame with
    # the newest frame's age at the read [s] (the daemon's timing feedback_age_us; a port without one: none)


@dataclass
class Sample:
    """A parsed input sample, its arrival number (increments on every accepted sample) and its receipt
    time on time.monotonic() (0.0: not known; the phase lock of amrd.runtime.phaselock reads it).
    `prepared`: what the receiving thread already made of `doc` for the loop (an obstacles sample's arrays,
    amrd.runtime.intake.obstacle_arrays), so the tick does not; None: the tick makes it."""

    arrival: int
    doc: dict
    received: float = 0.0
    prepared: object = None


class NetPort(Protocol):
    def open(self, on_command: Callable) -> None: ...
    def latest_pose(self) -> Sample | None: ...
    def latest_obstacles(self) -> Sample | None: ...
    def publish_state(self, doc: dict) -> None: ...
    def publish_event(self, doc: dict) -> None: ...
    def publish_config(self, doc: dict) -> None: ...
    def counters(self) -> dict: ...
    def close(self) -> None: ...


class NullNet:
    """A NetPort without a network: inputs set by the caller (`put_pose`), outputs kept in lists.
    Used by tests and by in-process users that drive the daemon directly."""

    def __init__(self, keep: int = 1000):
        self._pose = None
        self._obs = None
        self._n_pose = 0
        self._n_obs = 0
        self.states: list = []
        self.events: list = []
        self.configs: list = []
        self._keep = keep

    def open(self, on_command=None) -> None:
        pass

    def put_pose(self, doc: dict) -> None:
        self._n_pose += 1
        self._pose = Sample(self._n_pose, doc)

    def put_obstacles(self, doc: dict) -> None:
        self._n_obs += 1
        self._obs = Sample(self._n_obs, doc)

    def latest_pose(self):
        return self._pose

    def latest_obstacles(self):
        return self._obs

    def _keep_last(self, lst, doc):
        lst.append(doc)
        if len(lst) > self._keep:
            del lst[: len(lst) - self._keep]

    def publish_state(self, doc):
        self._keep_last(self.states, doc)

    def publish_event(self, doc):
        self._keep_last(self.events, doc)

    def publish_config(self, doc):
        self._keep_last(self.configs, doc)

    def counters(self) -> dict:
        return {}

    def close(self) -> None:
        pass


class Notifier(Protocol):
    """sd_notify-like: every method must be cheap and never raise."""

    watchdog_interval: float | None

    def ready(self, status: str = "") -> None: ...
    def status(self, status: str) -> None: ...
    def watchdog(self) -> None: ...
    def stopping(self, status: str = "") -> None: ...


class NullNotifier:
    watchdog_interval = None

    def ready(self, status: str = "") -> None:
        pass

    def status(self, status: str) -> None:
        pass

    def watchdog(self) -> None:
        pass

    def stopping(self, status: str = "") -> None:
        pass
