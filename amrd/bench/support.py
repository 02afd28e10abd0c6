"""What `amrd bench` (and the daemon's tests) need to run the real daemon against a stand-in robot.

Nothing in the daemon imports this module.

* `StandInPlant` (amrd.testing.standin): the minimal kinematic stand-in robot.
* `PlantProcess`: the stand-in in a process of its own (so that its Python never holds the GIL of the
  daemon's process), on the cross-process stand-in bus (amrd.testing.socketbus, `plant_bus`): the
  daemon's CAN link is the real one, its bus the other end of the pair (as the HIL's `--nodes process`).
  The plant publishes its pose (and the paper's obstacle) over zenoh, loopback only, as mocap would.
"""
from __future__ import annotations

import os
import select
import socket
import subprocess
import sys
import time

import can


from amrd.testing.socketbus import SocketBus, socket_pair
from amrd.testing.standin import StandInPlant
from amrd import payloads as pl
from amrd.build.config import parse_build
from amrd.io.zenoh.config import loopback


def _plant_main(fd: int, doc: dict, zenoh_port: int, pose_hz: float, seconds: float) -> None:  # pragma: no cover
    """Entry point of the plant process: frames in, frames out (its end of the socket pair), pose over zenoh
    (loopback)."""

    build = parse_build(doc)
    bus = SocketBus(socket.socket(fileno=fd))
    plant = StandInPlant(build, bus)
    sess = pub = None
    if zenoh_port:
        import zenoh

        sess = zenoh.open(loopback(zenoh_port, listen=False, mode="client"))
        robot = build.zenoh.robot
        pub = sess.declare_publisher(f"amr/{robot}/pose")
        opub = sess.declare_publisher(f"amr/{robot}/obstacles")
    plant.heartbeats()  # the first frames: from now on this process reads what the daemon sends (`wait_ready`)
    # the pose at pose_hz on this process's own clock, as a motion-capture system runs (not on the daemon's
    # Syncs: a pose sent right after each Sync always lands just after a tick, and the tick's phase lock,
    # which moves the tick to just after the pose, could then never catch it)
    period = 1.0 / pose_hz
    seq = 0
    t0 = time.monotonic()
    end = t0 + seconds
    next_pose = t0 + period
    try:
        while True:
            now = time.monotonic()
            if now >= end:
                break
            if pub is not None and now >= next_pose:
                next_pose += period * max(1, int((now - next_pose) / period) + 1)  # a late pose is not bunched
                seq += 1
                pub.put(pl.pose_payload(plant.w, seq, time.time()))
                if seq % 5 == 1:
                    t = now - t0
                    opub.put(pl.obstacles_payload([[-0.3, 0.01 * (t % 20.0) - 0.1]], seq, time.time()))
            m = bus.recv(timeout=max(0.0, min(0.05, next_pose - time.monotonic())) if pub is not None else 0.05)
            if m is not None:
                plant.on_frame(m)
    except can.CanOperationError:  # the bench closed its end
        pass
    finally:
        bus.shutdown()
        if sess is not None:
            sess.close()


class PlantProcess:
    """The stand-in plant in its own process, on `end`: the plant's end of an amrd.testing.socketbus pair
    whose other end (a SocketBus) is the daemon's CAN bus. Bounded by `seconds`; close() stops it (by its
    pid)."""

    def __init__(self, build, end: socket.socket, zenoh_port: int = 0, pose_hz: float = 100.0,
                 seconds: float = 120.0, cpu: int | None = None):
        code = ("import sys, json; from amrd.bench.support import _plant_main; "
                "_plant_main(int(sys.argv[1]), json.loads(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), "
                "float(sys.argv[5]))")
        import json

        self.proc = subprocess.Popen([sys.executable, "-c", code, str(end.fileno()), json.dumps(build.raw),
                                      str(zenoh_port), str(pose_hz), str(seconds)],
                                     pass_fds=(end.fileno(),), stdin=subprocess.DEVNULL, close_fds=True)
        end.close()
        if cpu is not None and hasattr(os, "sched_setaffinity"):
            try:
                os.sched_setaffinity(self.proc.pid, {cpu})
            except OSError:
                pass

    def wait_ready(self, bus: SocketBus, timeout_s: float = 60.0) -> None:
        """Wait (at most timeout_s) until the plant's first frames (its nodes' heartbeats) wait on `bus`, the
        daemon's end, without taking them: from then on the plant reads what the daemon sends (before, the
        socket's buffer would fill and the daemon's sends fail). RuntimeError when it does not come up."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if select.select([bus.fileno()], [], [], 0.1)[0]:
                return
            if self.proc.poll() is not None:
                raise RuntimeError(f"the stand-in plant's process exited with {self.proc.returncode}")
        raise RuntimeError(f"the stand-in plant's process sent nothing within {timeout_s:g} s")

    def close(self):
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5.0)


def plant_bus(channel: str) -> tuple[SocketBus, socket.socket]:
    """(the daemon's CAN bus named `channel`, the plant's end to give to `PlantProcess`): a fresh
    amrd.testing.socketbus pair."""
    mine, theirs = socket_pair()
    return SocketBus(mine, channel=channel), theirs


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
import numpy as np
cpu, nice, t_start, seconds, block_s, seed = (int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]),
                                              float(sys.argv[5]), int(sys.argv[6]))
os.sched_setaffinity(0, {cpu})
os.nice(nice)
from amrd.build.config import load_build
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
