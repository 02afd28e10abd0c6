"""What `amrd bench` (and the daemon's tests) need to run the real daemon against a stand-in robot.

Nothing in the daemon imports this module.

* `StandInPlant`: a minimal kinematic stand-in (not the HIL): the protocol's reference nodes
  (`firmware_protocol.NodeStateMachine`) on a python-can-like bus, integrating the commanded yaw rates
  into phi per node and the head pose from the model (A w_dot = B u, through
  `amrd.control.head_velocity`). On every SYNC each node applies its command, the plant integrates one
  control period, and the nodes answer with Feedback / WheelFeedback; heartbeats every
  HEARTBEAT_PERIOD_S of plant time. The build's `can.fd` selects the protocol (2: CAN FD, the set-points
  and the Sync in one SyncCommand, one Feedback per node), as the daemon's CAN link does.
* `PlantProcess`: the stand-in in a process of its own (so that its Python never holds the GIL of the
  daemon's process), bridged to a python-can virtual bus of the daemon's process by a socketpair
  (two small forwarding threads: the daemon's CAN link is the real one, on the real virtual bus). The
  plant publishes its pose (and the paper's obstacle) over zenoh, loopback only, as mocap would.
"""
from __future__ import annotations

import os
import select
import socket
import struct
import subprocess
import sys
import threading
import time

import can
import numpy as np

import firmware_protocol as fp

from .control.inputs import head_velocity
from .model.kinematics import constraint_matrices
from .model.modes import row_mask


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


# ------------------------------------------------------------------ frames over a socket
_REC = struct.Struct("<IB64s")  # arbitration id, length, data (up to a CAN FD frame's 64 bytes): one frame


def _pack(frames) -> bytes:
    return b"".join(_REC.pack(a, len(d), bytes(d)) for a, d in frames)


def _unpack(buf: bytearray):
    """Complete records of buf -> [(arb, data)], the rest is left in buf."""
    k = len(buf) // _REC.size
    out = [(a, d[:n]) for a, n, d in _REC.iter_unpack(bytes(buf[: k * _REC.size]))]
    del buf[: k * _REC.size]
    return out


class _SocketBus:
    """The plant side: send() buffers, flush() writes the batch; recv() is not used (frames are pushed)."""

    def __init__(self, sock):
        self.sock = sock
        self.out: list = []

    def send(self, m, timeout=None):
        self.out.append((m.arbitration_id, bytes(m.data)))

    def flush(self):
        if self.out:
            data, self.out = _pack(self.out), []
            self.sock.sendall(data)


def _plant_main(fd: int, doc: dict, zenoh_port: int, pose_hz: float, seconds: float) -> None:  # pragma: no cover
    """Entry point of the plant process: frames in, frames out, pose over zenoh (loopback)."""
    from .config import parse_build
    from . import payloads as pl
    from .io.zenoh_config import loopback

    build = parse_build(doc)
    sock = socket.socket(fileno=fd)
    bus = _SocketBus(sock)
    plant = StandInPlant(build, bus)
    plant.heartbeats()
    bus.flush()
    sess = pub = None
    if zenoh_port:
        import zenoh

        sess = zenoh.open(loopback(zenoh_port, listen=False, mode="client"))
        robot = build.zenoh.robot
        pub = sess.declare_publisher(f"amr/{robot}/pose")
        opub = sess.declare_publisher(f"amr/{robot}/obstacles")
    every = max(1, int(round(build.rate_hz / pose_hz)))
    buf = bytearray()
    seq = 0
    t0 = time.monotonic()
    end = t0 + seconds
    while time.monotonic() < end:
        r, _, _ = select.select([sock], [], [], 0.05)
        if not r:
            continue
        chunk = sock.recv(65536)
        if not chunk:
            break
        buf += chunk
        for arb, data in _unpack(buf):
            syncs = plant.on_frame(can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=plant.fd))
            if syncs:
                bus.flush()
                if pub is not None and plant.syncs % every == 0:
                    seq += 1
                    pub.put(pl.pose_payload(plant.w, seq, time.time()))
                    if seq % 5 == 1:
                        t = time.monotonic() - t0
                        opub.put(pl.obstacles_payload([[-0.3, 0.01 * (t % 20.0) - 0.1]], seq, time.time()))
        bus.flush()
    if sess is not None:
        sess.close()


class PlantProcess:
    """The stand-in plant in its own process, bridged to a python-can virtual `channel` of this process.

    Two forwarding threads here (they block in I/O, so they hold the GIL only to copy frames). Bounded
    by `seconds`; close() stops everything (the process by its pid)."""

    def __init__(self, build, channel: str, zenoh_port: int = 0, pose_hz: float = 100.0, seconds: float = 120.0,
                 cpu: int | None = None):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.fd = bool(build.can.fd)
        a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        code = ("import sys, json; from amrd.benchsupport import _plant_main; "
                "_plant_main(int(sys.argv[1]), json.loads(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), "
                "float(sys.argv[5]))")
        import json

        self.proc = subprocess.Popen([sys.executable, "-c", code, str(b.fileno()), json.dumps(build.raw),
                                      str(zenoh_port), str(pose_hz), str(seconds)],
                                     pass_fds=(b.fileno(),), stdin=subprocess.DEVNULL, close_fds=True)
        b.close()
        if cpu is not None and hasattr(os, "sched_setaffinity"):
            try:
                os.sched_setaffinity(self.proc.pid, {cpu})
            except OSError:
                pass
        self.sock = a
        self._stop = threading.Event()
        self.frames_out = self.frames_in = 0
        self._t = [threading.Thread(target=self._to_plant, name="bench-to-plant", daemon=True),
                   threading.Thread(target=self._from_plant, name="bench-from-plant", daemon=True)]
        for t in self._t:
            t.start()

    def _to_plant(self):
        bus, sock = self.bus, self.sock
        while not self._stop.is_set():
            m = bus.recv(timeout=0.05)
            if m is None:
                continue
            batch = [(m.arbitration_id, m.data)]
            for _ in range(256):
                m = bus.recv(timeout=0.0)
                if m is None:
                    break
                batch.append((m.arbitration_id, m.data))
            self.frames_out += len(batch)
            try:
                sock.sendall(_pack(batch))
            except OSError:
                return

    def _from_plant(self):
        buf = bytearray()
        sock, bus = self.sock, self.bus
        while not self._stop.is_set():
            r, _, _ = select.select([sock], [], [], 0.05)
            if not r:
                continue
            try:
                chunk = sock.recv(65536)
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            for arb, data in _unpack(buf):
                self.frames_in += 1
                bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=self.fd,
                                     bitrate_switch=self.fd))

    def close(self):
        self._stop.set()
        for t in self._t:
            t.join(timeout=2.0)
        try:
            self.sock.close()
        except OSError:
            pass
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5.0)
        self.bus.shutdown()


# ------------------------------------------------------------------ where the tasks actually run
_POLICY = {0: "SCHED_OTHER", 1: "SCHED_FIFO", 2: "SCHED_RR", 3: "SCHED_BATCH", 5: "SCHED_IDLE", 6: "SCHED_DEADLINE"}


def task_placement(pid: int, tid: int | None = None) -> list[dict]:
    """What the kernel says about the threads of process `pid` (only thread `tid` when given), read from
    /proc/<pid>/task/<tid>/{stat,status}: name, CPUs allowed, scheduling policy, RT priority, nice and
    the CPU it last ran on. Empty list when the process is gone or /proc is not there."""
    base = f"/proc/{int(pid)}/task"
    try:
        tids = [int(tid)] if tid is not None else sorted(int(t) for t in os.listdir(base))
    except OSError:
        return []
    out = []
    for t in tids[:256]:
        try:
            with open(f"{base}/{t}/stat") as f:
                stat = f.read()
            with open(f"{base}/{t}/status") as f:
                status = f.read()
        except OSError:
            continue
        rest = stat[stat.rindex(")") + 2:].split()  # rest[0] is field 3 (state) of proc(5)'s stat
        allowed = next((ln.split(":", 1)[1].strip() for ln in status.splitlines()
                        if ln.startswith("Cpus_allowed_list:")), "?")
        out.append({"tid": t, "comm": stat[stat.index("(") + 1: stat.rindex(")")], "cpus_allowed": allowed,
                    "policy": _POLICY.get(int(rest[38]), rest[38]), "rt_priority": int(rest[37]),
                    "nice": int(rest[16]), "last_cpu": int(rest[36])})
    return out


_LOAD = r"""
import json, os, sys, time
cpu, nice, t_start, seconds, block_s, seed = (int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]),
                                              float(sys.argv[5]), int(sys.argv[6]))
os.sched_setaffinity(0, {cpu})
os.nice(nice)
import numpy as np
from amrd.config import load_build
from amrd.control.selection import Prediction, select_mode
from amrd.control.trajectory import paper_trajectory
from amrd.model.modes import mode_table
b = load_build("paper-n8")
tab = mode_table(b, "full")
pred = Prediction(t_k=5.0, w=np.array([0.5, 0.0, 0.0]), phi=0.2 * np.sin(np.arange(b.n)), trajectory=paper_trajectory(),
                  obstacles=np.array([[0.9, 0.25]]), obstacle_vel=np.array([[0.0, -0.1]]))
select_mode(b, tab, pred)
rng = np.random.default_rng(seed)
order = []
while len(order) * block_s < seconds:
    order += [True, False] if rng.random() < 0.5 else [False, True]
blocks, n = [], 0
while time.monotonic() < t_start:
    time.sleep(0.0005)
end = t_start
for on in order:
    a, e = end, end + block_s
    if a >= t_start + seconds:
        break
    if on:
        while time.monotonic() < e:
            select_mode(b, tab, pred)
            n += 1
    else:
        time.sleep(max(0.0, e - time.monotonic()))
    end = time.monotonic()
    blocks.append((a, end, on))
print(json.dumps({"blocks": blocks, "selections": n}))
"""


class SelectionLoad:
    """The selection worker's load without the daemon: a process on `cpu` at `nice` (the worker's
    placement) that runs full-table selections back to back in blocks of `block_s` seconds and sleeps in
    others, in a seeded random order balanced per pair, from `t_start` (time.monotonic, shared by the
    processes) for `seconds`. `result()` -> {"blocks": [(start, end, on)], "selections": n}."""

    def __init__(self, cpu: int, nice: int, t_start: float, seconds: float, block_s: float = 0.3, seed: int = 0):
        self.proc = subprocess.Popen([sys.executable, "-c", _LOAD, str(cpu), str(nice), repr(t_start), repr(seconds),
                                      repr(block_s), str(seed)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.timeout = max(0.0, t_start - time.monotonic()) + seconds + 60.0

    def result(self) -> dict:
        import json

        try:
            out, err = self.proc.communicate(timeout=self.timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate(timeout=5)
            raise RuntimeError("selection load did not finish in time")
        if self.proc.returncode != 0:
            raise RuntimeError(f"selection load failed: {err.strip().splitlines()[-1:]}")
        return json.loads(out)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)
