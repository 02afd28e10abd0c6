"""The commissioning CAN master: it alone drives the bus while amrctl commission runs (the daemon is stopped).

`tick(cmds)` sends one Command to every known node (the ones in `cmds` with their set-points, every other
one disabled: enable=0, zero rates, grounded), one Sync, lets one control period pass (`wait(dt)`: a sleep on
a real bus, the HIL's lock-step step in tests) and drains what the nodes answered. Raw values only: nothing
here knows a calibration. Another master on the bus (a Sync, Command or Reset this master did not send) and
an e-stop from anywhere are recorded (`foreign`, `estop_seen`) for the procedure to stop on. Each Feedback is
placed on the Sync it answers (`fb_sync`) by the counter it carries (protocol 1: the counter of the Command in
effect, which this master sent just before that Sync; protocol 2: the Sync's tick mod 256), so neither a drain
that runs late nor a node that answers late shifts a measured time; a counter this master did not send falls
back to the frame's receive stamp. `sync_time` gives when a Sync was sent.

`fd=True` speaks protocol 2 (CAN FD, the build's can.fd): the set-points travel in the tick's SyncCommand
(CommandHigh first for nodes 9..16) and each node answers one FeedbackFD; the bus may be a MultiBus over
several buses (can.buses), which routes each frame to the bus of its node.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import can
import firmware_protocol as fp

_HOST = (fp.Sync, fp.Command, fp.Reset, fp.SyncCommand, fp.CommandHigh)
SYNC_HISTORY = 1024  # Syncs remembered for `sync_time` (10 s at 100 Hz: longer than any one measurement)


@dataclass
class NodeView:
    """The latest raw state one node id reported."""

    node: int
    heartbeats: int = 0
    state: str = "unknown"
    version: int | None = None
    n_wheels: int | None = None
    yaw: float = math.nan
    yaw_rate: float = math.nan
    pitch: str = "unknown"
    faults: int = 0
    wheel_angle: tuple = (math.nan, math.nan)
    wheel_rate: tuple = (math.nan, math.nan)
    fb_tick: int = -1  # the master's tick of the last Feedback
    fb_sync: int = -1  # the Sync the last Feedback answers (by its receive stamp: robust to a late drain)


@dataclass
class Master:
    bus: can.BusABC
    rate_hz: float
    wait: object  # wait(dt): let dt seconds pass (real sleep, or the HIL's lock-step)
    nodes: dict = field(default_factory=dict)  # node id -> NodeView (every id heard)
    foreign: list = field(default_factory=list)  # descriptions of foreign master frames
    estop_seen: bool = False
    bad_frames: int = 0
    tick_no: int = 0
    t: float = 0.0  # seconds of commissioning so far (tick count / rate on the master's own timeline)
    clock: object = None  # clock() -> s for `sync_time` (real time: time.monotonic); None: the timeline `t`
    fd: bool = False  # protocol 2 (CAN FD) instead of protocol 1
    _counter: dict = field(default_factory=dict)  # node -> the counter of its last Command
    _counter_tick: dict = field(default_factory=dict)  # node -> the Sync its last Command preceded
    _syncs: deque = field(default_factory=lambda: deque(maxlen=SYNC_HISTORY))  # (wall stamp, clock time, Sync no.)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def proto(self):
        return fp.protocol(2 if self.fd else 1)

    def _send(self, msg) -> None:
        self._send_frame(self.proto.encode(msg))

    def _send_frame(self, frame) -> None:
        arb, data = frame
        self.bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=self.fd,
                                  bitrate_switch=self.fd), timeout=0.1)

    def listen(self, seconds: float) -> None:
        """Let `seconds` pass without sending anything, collecting what arrives (Discover)."""
        k = max(1, int(math.ceil(seconds * self.rate_hz)))
        for _ in range(k):
            self.wait(self.dt)
            self.t += self.dt
            self.drain()

    def tick(self, cmds: dict | None = None) -> None:
        """One control period: Commands to every known node (cmds: node -> (yaw_rate, (w0, w1), lift, enable);
        any other node disabled), Sync, wait, drain."""
        cmds = cmds or {}
        if self.fd:
            self._tick_fd(cmds)
        else:
            for nid in sorted(self.nodes):
                yaw, wheels, lift, enable = cmds.get(nid, (0.0, (0.0, 0.0), False, False))
                c = self._counter[nid] = (self._counter.get(nid, 0) + 1) & 0xFF
                self._counter_tick[nid] = self.tick_no
                self._send(fp.Command(nid, float(yaw), (float(wheels[0]), float(wheels[1])), bool(lift), bool(enable),
                                      c))
            self._syncs.append((time.time(), self.clock() if self.clock is not None else self.t, self.tick_no))
            self._send(fp.Sync(self.tick_no & 0xFFFF))
        self.tick_no += 1
        self.wait(self.dt)
        self.t += self.dt
        self.drain()

    def _tick_fd(self, cmds: dict) -> None:
        """Protocol 2: every set-point in the tick's frames (absent nodes: a disabled zero slot)."""
        sp = {}
        for nid in sorted(self.nodes):
            yaw, wheels, lift, enable = cmds.get(nid, (0.0, (0.0, 0.0), False, False))
            sp[nid] = fp.Setpoint(float(yaw), (float(wheels[0]), float(wheels[1])), bool(lift), bool(enable))
        frames = self.proto.encode_tick(self.tick_no & 0xFFFF, sp)
        for f in frames[:-1]:
            self._send_frame(f)
        self._syncs.append((time.time(), self.clock() if self.clock is not None else self.t, self.tick_no))
        self._send_frame(frames[-1])  # the SyncCommand: the tick's Sync

    def sync_time(self, number: int) -> float | None:
        """When Sync `number` was sent (the master's clock), None when it is no longer remembered."""
        for _, t, k in reversed(self._syncs):
            if k == number:
                return t
        return None

    def _sync_of_counter(self, node: int, counter: int, stamp: float) -> int:
        """The Sync a Feedback with `counter` answers: protocol 1, the one after the Command `node` got with that
        counter; protocol 2, the last Sync whose tick mod 256 is `counter`. Either lies at most 255 Syncs before
        the one the receive stamp names (a node answers after the Sync, never before); outside that, or for a
        counter this master never sent, the stamp's Sync."""
        by_stamp = self._answered_sync(stamp)
        if self.fd:
            k = by_stamp - ((by_stamp - counter) & 0xFF)
        else:
            last = self._counter.get(node)
            if last is None:
                return by_stamp
            k = self._counter_tick[node] - ((last - counter) & 0xFF)
        return k if 0 <= by_stamp - k <= 0xFF and k >= 0 else by_stamp

    def _answered_sync(self, stamp: float) -> int:
        """The Sync a node frame received with wall stamp `stamp` answers: the last one sent before it (the
        latest one when the backend does not stamp frames)."""
        if stamp and self._syncs and stamp >= self._syncs[0][0]:
            for w, _, k in reversed(self._syncs):
                if w <= stamp:
                    return k
        return self.tick_no - 1

    def estop(self) -> None:
        self._send(fp.EStop(True))

    def drain(self, max_frames: int = 10_000) -> None:
        for _ in range(max_frames):
            m = self.bus.recv(timeout=0.0)
            if m is None:
                return
            if m.is_error_frame or m.is_remote_frame:
                continue
            try:
                msg = self.proto.from_can_message(m)
            except fp.ProtocolError:
                self.bad_frames += 1
                continue
            if isinstance(msg, fp.EStop):
                if msg.active:
                    self.estop_seen = True
                continue
            if isinstance(msg, _HOST):
                self.foreign.append(f"{type(msg).__name__} 0x{m.arbitration_id:03X}")
                continue
            v = self.nodes.get(msg.node)
            if v is None:
                v = self.nodes[msg.node] = NodeView(msg.node)
            if isinstance(msg, fp.Heartbeat):
                v.heartbeats += 1
                v.state = fp.NodeState(msg.state).name
                v.version = int(msg.protocol_version)
                v.n_wheels = int(msg.n_wheels)
            elif isinstance(msg, fp.Feedback):
                v.yaw, v.yaw_rate = msg.yaw, msg.yaw_rate
                v.pitch = fp.PitchState(msg.pitch).name
                v.faults = int(msg.faults)
                v.fb_tick = self.tick_no
                v.fb_sync = self._sync_of_counter(msg.node, int(msg.counter), m.timestamp)
            elif isinstance(msg, fp.FeedbackFD):
                v.yaw, v.yaw_rate = msg.yaw, msg.yaw_rate
                v.pitch = fp.PitchState(msg.pitch).name
                v.faults = int(msg.faults)
                v.wheel_angle, v.wheel_rate = tuple(msg.wheel_angle), tuple(msg.wheel_rate)
                v.fb_tick = self.tick_no
                v.fb_sync = self._sync_of_counter(msg.node, int(msg.counter), m.timestamp)
            elif isinstance(msg, fp.WheelFeedback):
                v.wheel_angle, v.wheel_rate = tuple(msg.wheel_angle), tuple(msg.wheel_rate)
