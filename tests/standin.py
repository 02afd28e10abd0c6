"""A minimal kinematic stand-in plant for the daemon's tests (not the HIL): the protocol's reference
nodes (`firmware_protocol.NodeStateMachine`) on a python-can bus, integrating the commanded yaw
rates into phi per node and the head pose from the model (A w_dot = B u, through
`amrd.control.head_velocity`). On every SYNC each node applies its command, the plant integrates
one control period, and the nodes answer with Feedback / WheelFeedback; heartbeats every
HEARTBEAT_PERIOD_S of plant time.
"""
from __future__ import annotations

import threading
import time

import can
import numpy as np

import firmware_protocol as fp
from amrd.control.inputs import head_velocity
from amrd.model.kinematics import constraint_matrices
from amrd.model.modes import row_mask


class StandInPlant:
    def __init__(self, build, bus: can.BusABC, w0=(0.0, 0.0, np.pi), dt=None, timeout_ticks=10):
        self.build = build
        self.bus = bus
        self.dt = dt or 1.0 / build.rate_hz
        self.n, self.n_w = build.n, build.n_w
        ids = build.section("can")["node_ids"] or list(range(1, build.n + 1))
        self.node_ids = ids
        used = [0] * build.n
        self.slots = []
        for j in build.wheel_axis:
            self.slots.append((int(j), used[j]))
            used[j] += 1
        self.nodes = [fp.NodeStateMachine(ids[i], used[i], timeout_ticks=timeout_ticks, sync_timeout=None)
                      for i in range(build.n)]
        self.w = np.array(w0, dtype=float)
        self.phi = np.zeros(build.n)
        self.phi_dot = np.zeros(build.n)
        self.rho = np.zeros(build.n_w)
        self.rho_dot = np.zeros(build.n_w)
        self.t = 0.0
        self.syncs = 0
        self._hb_next = 0.0
        self.silent: set[int] = set()  # node indices that stop answering (fault injection)
        self.frames_in = 0
        self._thread = None
        self._stop = threading.Event()

    # ---- bus I/O
    def _send(self, frames):
        for arb, data in frames:
            try:
                self.bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
            except can.CanError:
                pass

    def pump(self, max_frames=10_000) -> int:
        """Handle every frame waiting on the bus (lock-step use). Returns the number of SYNCs seen."""
        syncs = 0
        for _ in range(max_frames):
            m = self.bus.recv(timeout=0.0)
            if m is None:
                break
            syncs += self.on_frame(m)
        return syncs

    def on_frame(self, m) -> int:
        self.frames_in += 1
        if m.is_error_frame:
            return 0
        out = []
        for i, node in enumerate(self.nodes):
            fr = node.handle(m.arbitration_id, bytes(m.data))
            if i not in self.silent:
                out += fr
        self._send(out)
        if m.arbitration_id == fp.SYNC_ID:
            self.step()
            return 1
        return 0

    def heartbeats(self):
        self._send([n.heartbeat_frame() for i, n in enumerate(self.nodes) if i not in self.silent])

    # ---- physics
    def step(self):
        b = self.build
        act = [n.actuators for n in self.nodes]
        yaw = np.array([a.yaw_rate for a in act])
        lifted = np.array([a.lift for a in act], dtype=bool)
        rho_dot = np.zeros(self.n_w)
        for k, (j, slot) in enumerate(self.slots):
            rho_dot[k] = act[j].wheel_rate[slot]
        u = np.concatenate((yaw, rho_dot))
        if np.any(u != 0.0):
            A, B = constraint_matrices(b, self.w, self.phi)
            w_dot = head_velocity(A, B, row_mask(b, lifted), u)
            self.w = self.w + self.dt * np.asarray(w_dot)
        self.phi = self.phi + self.dt * yaw
        self.phi_dot = yaw
        self.rho = self.rho + self.dt * rho_dot
        self.rho_dot = rho_dot
        self.t += self.dt
        self.syncs += 1
        out = []
        for i, node in enumerate(self.nodes):
            if i in self.silent:
                continue
            wa, wr = [0.0, 0.0], [0.0, 0.0]
            for k, (j, slot) in enumerate(self.slots):
                if j == i:
                    wa[slot], wr[slot] = float(self.rho[k]), float(self.rho_dot[k])
            pitch = fp.PitchState.LIFTED if act[i].lift else fp.PitchState.GROUNDED
            out += node.feedback_frames(float(self.phi[i]), float(yaw[i]), tuple(wa), tuple(wr), pitch)
        self._send(out)
        if self.t >= self._hb_next:
            self._hb_next = self.t + fp.HEARTBEAT_PERIOD_S
            self.heartbeats()

    # ---- free-running (real-time tests)
    def start_thread(self):
        def main():
            while not self._stop.is_set():
                m = self.bus.recv(timeout=0.02)
                if m is not None:
                    self.on_frame(m)
        self._thread = threading.Thread(target=main, name="standin-plant", daemon=True)
        self._thread.start()

    def stop_thread(self):
        self._stop.set()
        if self._thread:
            self._thread.join(timeout=2.0)


def pose_doc(w, seq, stamp=None):
    return {"seq": int(seq), "stamp": float(time.time() if stamp is None else stamp), "w": [float(x) for x in w]}


_channel_no = [0]


def virtual_channel(prefix="amrd-test") -> str:
    """A fresh python-can virtual channel name (buses on different channels never see each other)."""
    import os

    _channel_no[0] += 1
    return f"{prefix}-{os.getpid()}-{_channel_no[0]}"


def test_build(name="paper-n8", worker="inline", **sections):
    """A shipped build on a fresh virtual CAN channel, with optional section overrides."""
    from amrd.config import load_build

    b = load_build(name)
    can_sec = {"interface": "virtual", "channel": virtual_channel()}
    can_sec.update(sections.pop("can", {}))
    rt = {"selection_worker": worker, "freeze_gc": False}
    rt.update(sections.pop("realtime", {}))
    return b.with_changes(can=can_sec, realtime=rt, **sections)


class LockStep:
    """Daemon + stand-in plant + in-process pose input (NullNet) on a SteppedClock: deterministic.

    step(): publish the plant's pose (unless `pose_paused`), one daemon tick, the plant answers,
    the clock advances one period.
    """

    def __init__(self, build, w0=(0.0, 0.0, np.pi), net=None):
        from amrd.runtime.clock import SteppedClock
        from amrd.runtime.daemon import Daemon
        from amrd.runtime.ports import NullNet

        self.build = build
        ch = build.section("can")["channel"]
        self.dbus = can.Bus(interface="virtual", channel=ch)
        self.pbus = can.Bus(interface="virtual", channel=ch)
        self.plant = StandInPlant(build, self.pbus, w0=w0)
        self.clock = SteppedClock(100.0)
        self.net = net or NullNet()
        self.d = Daemon(build, clock=self.clock, can_bus=self.dbus, net_port=self.net)
        self.seq = 0
        self.pose_paused = False
        self.pose_override = None
        self.d.open()
        self.plant.heartbeats()

    def publish_pose(self, w=None):
        self.seq += 1
        self.net.put_pose(pose_doc(self.plant.w if w is None else w, self.seq))

    def step(self, n=1):
        for _ in range(n):
            if not self.pose_paused:
                self.publish_pose(self.pose_override)
            self.d.tick()
            self.plant.pump()
            self.clock.advance(self.d.period)

    def cmd(self, verb, body=b"{}"):
        """A command through handle_command, applied by the next step()."""
        import json

        r = json.loads(self.d.handle_command(verb, body if isinstance(body, bytes) else json.dumps(body).encode()))
        return r

    def apply(self, verb, body=b"{}"):
        """Command + one step; returns the event of its outcome."""
        r = self.cmd(verb, body)
        if not r["ok"]:
            return r
        self.step()
        ev = [e for e in self.d.events if e["kind"] == "command" and e["detail"].get("verb") == verb]
        return {"ok": ev[-1]["detail"]["ok"], "msg": ev[-1]["msg"]}

    def kinds(self, kind):
        return [e for e in self.d.events if e["kind"] == kind]

    def close(self):
        self.d.close()
        self.pbus.shutdown()
        self.dbus.shutdown()
