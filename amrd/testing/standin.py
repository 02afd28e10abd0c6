"""The stand-in robot of the daemon's tests, the bench and the adversary scripts (not the HIL).

`StandInPlant`: a minimal kinematic stand-in: the protocol's reference nodes
(`firmware_protocol.NodeStateMachine`) on a python-can-like bus, integrating the commanded yaw rates
into phi per node and the head pose from the model (A w_dot = B u, through
`amrd.control.head_velocity`). On every SYNC each node applies its command, the plant integrates one
control period, and the nodes answer with Feedback / WheelFeedback; heartbeats every
HEARTBEAT_PERIOD_S of plant time. The build's `can.fd` selects the protocol (2: CAN FD, the set-points
and the Sync in one SyncCommand, one Feedback per node), as the daemon's CAN link does.
"""
from __future__ import annotations

import threading

import can
import numpy as np

import firmware_protocol as fp
from amrd.control.inputs import head_velocity
from amrd.model.kinematics import constraint_matrices
from amrd.model.modes import row_mask


class StandInPlant:
    def __init__(self, build, bus, w0=(0.0, 0.0, np.pi), dt=None, timeout_ticks=10):
        self.build = build
        self.bus = bus
        self.dt = dt or 1.0 / build.rate_hz
        self.n, self.n_w = build.n, build.n_w
        self.node_ids = list(build.node_ids)
        self.slots = build.wheel_slots  # wheel k -> (axis, slot)
        self.fd = bool(build.can.fd)
        self.sync_id = fp.protocol(2 if self.fd else 1).SYNC_ID  # protocol 2: the SyncCommand
        self.nodes = [fp.NodeStateMachine(nid, len(ks), timeout_ticks=timeout_ticks, sync_timeout=None,
                                          protocol=2 if self.fd else 1)
                      for nid, ks in zip(self.node_ids, build.wheels_on_axis)]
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
                self.bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=self.fd,
                                          bitrate_switch=self.fd))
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
        if m.arbitration_id == self.sync_id:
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
            for slot, k in enumerate(b.wheels_on_axis[i]):
                wa[slot], wr[slot] = float(self.rho[k]), float(self.rho_dot[k])
            pitch = fp.PitchState.LIFTED if act[i].lift else fp.PitchState.GROUNDED
            out += node.feedback_frames(float(self.phi[i]), float(yaw[i]), tuple(wa), tuple(wr), pitch)
        self._send(out)
        if self.t >= self._hb_next:
            self._hb_next = self.t + fp.HEARTBEAT_PERIOD_S
            self.heartbeats()

    # ---- free-running in a thread of the caller's process (competes for its GIL)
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
