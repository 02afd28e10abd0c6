"""The HIL's wiring: the pymunk plant, the virtual nodes on one CAN bus object, the unchanged daemon on the
other (same channel), a zenoh session connected to the daemon (tcp/127.0.0.1, no scouting), the mocap
emulator publishing on it, and the fault injector. Nothing here is an `if hil:` in the daemon: it is given
an open python-can bus, a zenoh config and a clock, and the build sections the HIL changes."""
from __future__ import annotations

import threading
import time
import uuid

import numpy as np

from amrd import payloads
from amrd.io.zenoh.config import ZenohOpenError, free_port, make_config

from hil.world.faults import FaultInjector
from hil.world.mocap import Mocap
from hil.world.servo_timing import TimedNodes
from hil.run.options import HilError, RunOptions, parse_bus
from hil.world.plant import Plant
from hil.run.scenario import Scenario
from amrd.io.can.multi import MultiBus
from amrd.io.links import make_daemon
from amrd.runtime import phaselock
from amrd.runtime.clock import MonotonicClock, SteppedClock, SystemWallClock, TiedWallClock
from amrd.runtime.daemon import Daemon
from firmware_protocol.routing import Router
import firmware_protocol


NODES_RX_QUEUE = 2048  # frames: ~2 s of a paper-n8 robot's traffic at 100 Hz, ~1 MB of python-can messages


def open_buses(spec: str, fd: bool = False, buses=None):
    """(daemon bus, nodes bus): two python-can bus objects on the same channel; `fd`: CAN FD frames
    (python-can's virtual bus carries them as they are; socketcan opens the socket with CAN_RAW_FD_FRAMES).
    `buses`: the build's can.buses (several buses): each side an amrd.io.can.multi.MultiBus over one pair per
    bus, each bus on its own channel (virtual: a fresh one per bus; socketcan: the bus's channel).

    Virtual: the nodes' receive queue holds at most NODES_RX_QUEUE frames, as a socket's or a controller's
    buffer does: a nodes' thread that falls behind (a starved host) makes the daemon's sends fail (its
    `tx_errors`, the can_tx guard) instead of growing the daemon's process without bound (python-can's
    virtual queue is unbounded by default; a soak on a loaded host kept 87 000 frames, 20 MB, in 150 s)."""
    import can

    iface, chan = parse_bus(spec)
    if buses:
        return _open_multi(iface, fd, buses)
    if iface == "virtual":
        ch = f"amr-hil-{uuid.uuid4().hex[:12]}"
        kw = {"protocol": can.CanProtocol.CAN_FD} if fd else {}
        return (can.Bus(interface="virtual", channel=ch, **kw),
                can.Bus(interface="virtual", channel=ch, rx_queue_size=NODES_RX_QUEUE, **kw))
    kw = {"fd": True} if fd else {}
    a = can.Bus(interface="socketcan", channel=chan, **kw)
    try:
        b = can.Bus(interface="socketcan", channel=chan, **kw)
    except Exception:
        a.shutdown()
        raise
    return a, b


def _open_multi(iface: str, fd: bool, buses):
    """The daemon's and the nodes' MultiBus, routed alike (firmware_protocol.routing)."""

    pairs = []
    try:
        for b in buses:
            spec = "virtual" if iface == "virtual" else f"socketcan:{b['channel']}"
            pairs.append((b["channel"], open_buses(spec, fd=fd)))
    except BaseException:
        for _, (x, y) in pairs:
            x.shutdown()
            y.shutdown()
        raise
    proto = firmware_protocol.protocol(2 if fd else 1)
    groups = [b["nodes"] for b in buses]
    return (MultiBus([(name, d) for name, (d, _) in pairs], Router(proto, groups), fd=fd),
            MultiBus([(name, n) for name, (_, n) in pairs], Router(proto, groups), fd=fd))


class Rig:
    """Everything a run drives, opened in the constructor (closed again if a part fails), `close()`d once.

    The plant's obstacles start frozen (`freeze_obstacles(False)` when the motion starts). `lock` guards
    the plant against the real-time threads (the nodes' SYNC step, the mocap's sample, the recording)."""

    def __init__(self, sc: Scenario, build, opts: RunOptions, seed: int):
        self.sc, self.build, self.opts = sc, build, opts
        self.lock = threading.Lock()
        self.daemon = self.session = self.mocap = self.bus_daemon = self.bus_nodes = None
        try:
            self._open(seed)
        except BaseException:
            self.close()
            raise

    def _open(self, seed: int) -> None:
        import zenoh

        sc, b, o = self.sc, self.build, self.opts
        lockstep = o.clock == "lockstep"
        for s in sc.obstacles:
            s.repeat_s = (sc.soak_repeat_s or sc.duration_s) if o.soak else None
        params = sc.plant
        if o.miswire is not None and o.miswire.plant_changes():
            import dataclasses

            params = dataclasses.replace(params, **o.miswire.plant_changes())
        self.plant = Plant(b, params, w0=sc.w0, phi0=sc.phi0, obstacles=sc.obstacles)
        self._obst_vel = [tuple(ob.vel) for ob in sc.obstacles]
        self.freeze_obstacles(True)
        self.bus_daemon, self.bus_nodes = open_buses(o.bus, fd=bool(b.can.fd), buses=b.can.buses)
        sync_timeout = 0.1 if lockstep else 0.5  # real time: survive the VM's CPU steals
        self.nodes = TimedNodes(b, self.plant, self.bus_nodes, seed=seed, sync_timeout=sync_timeout, miswire=o.miswire)
        self.nodes.max_record = 0 if o.soak else o.max_record
        self.nodes.record_applied = not o.soak
        if o.listen:
            from hil.run.serve import parse_listen

            host, self.port = parse_listen(o.listen)
        else:
            host, self.port = "127.0.0.1", free_port()
        self.endpoint = f"tcp/{host}:{self.port}"
        self.clock = SteppedClock(0.0) if lockstep else MonotonicClock()
        # pose stamps: virtual UNIX time in lock-step (ages are virtual, deterministic), the host's otherwise
        self.wall = TiedWallClock(self.clock) if lockstep else SystemWallClock()
        self.daemon = make_daemon(b, clock=self.clock, can_bus=self.bus_daemon, can_trace=o.can_trace,
                                  zenoh_config=self._daemon_zenoh(), wall_clock=self.wall)

        self.phase_lock = phaselock.attach(self.daemon, b)
        try:
            self.daemon.open()
        except ZenohOpenError as e:
            raise HilError(f"{e}" + (" (--listen)" if o.listen else "")) from None
        for _ in range(50):  # the daemon listens now; connect (bounded retries)
            try:
                self.session = zenoh.open(self._mocap_zenoh())
                break
            except Exception:
                time.sleep(0.05)
        if self.session is None:
            raise HilError(f"cannot connect a zenoh session to the daemon on {self.endpoint}")
        self.mocap = Mocap(self.plant, sc.mocap, b.zenoh.robot, self.session, seed=seed + 1,
                           wall=self.wall)
        self.faults = FaultInjector(sc.faults, self.plant, self.nodes, self.mocap, self.command)
        self.nodes.step_plant_on_sync(max_dt=None if lockstep else 5.0 * (1.0 / b.rate_hz), lock=self.lock)

    def _daemon_zenoh(self):
        """The daemon listens on its local port (the mocap's link); with routers (a fleet) it also connects there."""
        o = self.opts
        if not o.zenoh_connect:
            return make_config(mode="peer", listen=[self.endpoint])
        listen = [] if o.zenoh_mode == "client" else [self.endpoint]
        return make_config(mode=o.zenoh_mode, listen=listen, connect=list(o.zenoh_connect),
                           user=o.zenoh_user, password=o.zenoh_password, reconnect_max_s=o.zenoh_reconnect_s)

    def _mocap_zenoh(self):
        """The HIL's session (mocap, telemetry): the daemon's own port, or the routers for a client daemon."""
        o = self.opts
        if o.zenoh_connect and o.zenoh_mode == "client":
            return make_config(mode="client", connect=list(o.zenoh_connect), user=o.zenoh_user,
                               password=o.zenoh_password, reconnect_max_s=o.zenoh_reconnect_s)
        return make_config(mode="peer", connect=[self.endpoint])

    def command(self, verb: str, payload: bytes | dict = b"") -> dict:
        """A daemon command, as amrctl sends it; the reply document (or ok false with what came back)."""
        if isinstance(payload, dict):
            payload = payloads.dumps(payload)
        rep = self.daemon.handle_command(verb, payload)
        try:
            return payloads.loads(rep, "reply")
        except Exception:
            return {"ok": False, "error": repr(rep)}

    def freeze_obstacles(self, frozen: bool) -> None:
        """Constant-velocity obstacles stop or move; tracked ones follow their track from now on (motion time)."""
        for ob, v in zip(self.plant.obstacles, self._obst_vel):
            ob.velocity = (0.0, 0.0) if frozen else v
        self.plant.track_origin = None if frozen else self.plant.t

    def daemon_ready(self) -> bool:
        """The daemon has a pose and every node's feedback, and no fault."""
        d = self.daemon
        r = d.reading
        return d.w is not None and r is not None and bool(np.isfinite(r.phi).all()) and not d.faults

    def wait_daemon_ready(self, timeout_s: float) -> bool:
        """Wait (at most timeout_s, polling every 20 ms) until daemon_ready(); whether it is."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not self.daemon_ready():
            time.sleep(0.02)
        return self.daemon_ready()

    def close(self) -> None:
        close_parts((self.daemon, "close"), (self.mocap, "close"), (self.session, "close"),
                    (self.bus_nodes, "shutdown"), (self.bus_daemon, "shutdown"))


def close_parts(*parts) -> None:
    """Each (part, method name) in order: the method called on every part that is not None; what one of
    them raises does not keep the others open."""
    for part, stop in parts:
        if part is None:
            continue
        try:
            getattr(part, stop)()
        except Exception:
            pass
