"""The real daemon against the stand-in robot, in lock-step (deterministic): what the daemon's tests and the
adversary scripts drive. `standin_build` gives a shipped build on a fresh virtual CAN channel with the
selection inline (no worker thread) and the garbage collector left alone; `events_within`, a selector's
journal lines once its reaper has appended them."""
from __future__ import annotations

import json
import time

import can
import numpy as np

from amrd.build.config import load_build
from amrd.io.links import make_daemon
from amrd.runtime.clock import SteppedClock, TiedWallClock
from amrd.runtime.ports import NullNet

from amrd.testing.buses import virtual_channel
from amrd.testing.standin import StandInPlant


def pose_doc(w, seq, stamp=None) -> dict:
    """A pose document (docs/zenoh-api.md) of head pose `w` (3,), stamped now unless `stamp` is given."""
    return {"seq": int(seq), "stamp": float(time.time() if stamp is None else stamp), "w": [float(x) for x in w]}


def standin_build(name="paper-n8", worker="inline", **sections):
    """A shipped build on a fresh virtual CAN channel, with optional section overrides."""
    b = load_build(name)
    can_sec = {"interface": "virtual", "channel": virtual_channel()}
    can_sec.update(sections.pop("can", {}))
    rt = {"selection_worker": worker, "freeze_gc": False}
    rt.update(sections.pop("realtime", {}))
    return b.with_changes(can=can_sec, realtime=rt, **sections)


def events_within(selector, timeout: float = 5.0) -> list:
    """The selector's journal lines (`take_events`) once there is one, waiting up to `timeout` seconds: a lost
    worker's line is appended by its reaper thread, a few ms after the loss. [] if none came."""
    end = time.monotonic() + timeout
    for _ in range(int(timeout / 0.01) + 1):
        if selector.has_events() or time.monotonic() >= end:
            break
        time.sleep(0.01)
    return selector.take_events()


class LockStep:
    """Daemon + stand-in plant + in-process pose input (NullNet) on a SteppedClock: deterministic.

    step(): publish the plant's pose (unless `pose_paused`), one daemon tick, the plant answers,
    the clock advances one period. Poses follow the time contract (docs/zenoh-api.md): seq strictly
    increasing, stamped with the capture time on `wall`, UNIX time tied to the stepped clock (the
    daemon's wall clock too).
    """

    def __init__(self, build, w0=(0.0, 0.0, np.pi), net=None, dbus=None, clock=None, daemon_wall=None):
        """daemon_wall(wall) -> the daemon's own wall clock (default: the mocap's `wall`); `stamp_offset`
        [s] puts the mocap's clock ahead (> 0) or behind (< 0) of it."""
        self.build = build
        ch = build.can.channel
        self.dbus = dbus if dbus is not None else can.Bus(interface="virtual", channel=ch)
        self.pbus = can.Bus(interface="virtual", channel=ch)
        self.plant = StandInPlant(build, self.pbus, w0=w0)
        self.clock = clock if clock is not None else SteppedClock(100.0)
        self.wall = TiedWallClock(self.clock)
        self.net = net or NullNet()
        self.daemon_wall = daemon_wall(self.wall) if daemon_wall is not None else self.wall
        self.d = make_daemon(build, clock=self.clock, can_bus=self.dbus, net_port=self.net,
                             wall_clock=self.daemon_wall)
        self.stamp_offset = 0.0
        self.seq = 0
        self.pose_paused = False
        self.pose_override = None
        self.d.open()
        self.plant.heartbeats()

    def publish_pose(self, w=None, seq=None, stamp=None):
        """The plant's pose (or `w`); next seq and the capture time now unless given."""
        self.seq = self.seq + 1 if seq is None else seq
        self.net.put_pose(pose_doc(self.plant.w if w is None else w, self.seq,
                                   self.wall.now() + self.stamp_offset if stamp is None else stamp))

    def step(self, n=1):
        for _ in range(n):
            if not self.pose_paused:
                self.publish_pose(self.pose_override)
            self.d.tick()
            self.plant.pump()
            self.clock.advance(self.d.period)

    def cmd(self, verb, body=b"{}"):
        """A command through handle_command, applied by the next step()."""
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
