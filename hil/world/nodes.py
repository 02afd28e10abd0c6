"""Virtual segment nodes: `firmware_protocol.NodeStateMachine` on a python-can bus, driving the plant.

Node i (0-based segment i, CAN id `build.node_ids[i]`) drives the yaw joint phi_i, the pitch of axis i and the
active wheels on axis i (`build.wheels_on_axis[i]`: slots 0/1 in their order of appearance in the build file).

All nodes share one bus object (each frame is received once and offered to every node, as on a real bus
where every controller sees every frame). On each SYNC every node applies its pending command; the HIL then
sets the plant's motors from the nodes' actuators and each node sends its Feedback / WheelFeedback built from
the plant's encoders at that instant. Heartbeats go out every HEARTBEAT_PERIOD_S of the given clock, and on
every state change. Time is whatever `now` the caller passes (virtual time in lock-step, monotonic in real
time), so command timeout (in SYNC ticks) and SYNC timeout (in seconds) both work on either clock.

Protocol: the build's `can.fd` selects protocol 2 (CAN FD: set-points in the broadcast SyncCommand, one
Feedback frame per node, FD frames with bit-rate switching) instead of protocol 1 (classic CAN).

The plant's own faults (`plant_faults`, at each SYNC): a fallen robot's nodes latch OVERCURRENT, a pitch
servo stalled against its axis' load latches PITCH_STALL.

Fault hooks (used by `hil.world.faults`): `rx_loss` / `tx_loss` drop frames with a seeded probability,
`silent` nodes neither receive nor transmit (a dead node), `inject_error_frames(k)` puts CAN error frames on
the bus. Miswiring (`hil.world.miswire`, the bring-up faults of docs/commissioning.md): node ids on the wrong
segments, a reversed or offset yaw encoder, a reversed yaw servo, a mirrored wheel unit, a missing node, another protocol version.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass

import can
import firmware_protocol as fp

from amrd.build.config import Build
from amrd.io.can.fastrx import reader

from hil.world.node_tx import NodeSender
from hil.world.plant import GROUNDED, LIFTED, LIFTING, LOWERING, Plant

_PITCH = {GROUNDED: fp.PitchState.GROUNDED, LIFTING: fp.PitchState.LIFTING, LIFTED: fp.PitchState.LIFTED,
          LOWERING: fp.PitchState.GROUNDING}


_STOPPED = fp.Actuators()  # a dead node's motors
_NO_WHEELS = (0.0, 0.0)  # the wheel readings of a node without wheels


_PI = math.pi
_TWO_PI = 2.0 * math.pi


def _wrap(a: float) -> float:
    return (a + _PI) % _TWO_PI - _PI


@dataclass
class BusCounters:
    rx: int = 0  # frames received from the bus
    tx: int = 0  # frames sent
    rx_dropped: int = 0  # host -> node frames dropped by fault injection
    tx_dropped: int = 0  # node -> host frames dropped by fault injection
    error_frames_sent: int = 0
    error_frames_seen: int = 0
    undecodable: int = 0
    syncs: int = 0
    send_errors: int = 0
    estop_frames: int = 0


class VirtualNodes:
    """The robot's servo nodes on one python-can bus, attached to a `Plant`.

    `pump(now)` processes every frame waiting on the bus (non-blocking) and returns the number of SYNCs
    handled; `wait_sync(now_fn, timeout)` blocks for the next SYNC (real time / cross-process).
    `on_sync(callback)`: called at each SYNC before the new commands are applied and the feedback is sent —
    the runner advances the plant to the SYNC's time there (under the previous commands).
    """

    def __init__(self, build: Build, plant: Plant, bus: can.BusABC, timeout_ticks: int | None = None,
                 seed: int = 0, sync_timeout: float | None = fp.DEFAULT_SYNC_TIMEOUT_S, miswire=None):
        """miswire: a `hil.world.miswire.Miswire` (the robot wired differently from its build file) or None."""
        self.build = build
        self.plant = plant
        self.bus = bus
        self.mis = miswire
        self.ids = list(miswire.node_ids(build) if miswire is not None else build.node_ids)
        self.slots = build.wheels_on_axis
        tt = int(timeout_ticks if timeout_ticks is not None else build.can.command_timeout_ticks)
        self.fd = bool(build.can.fd)
        self.proto = fp.protocol(2 if self.fd else 1)
        self.nodes = [fp.NodeStateMachine(nid, len(self.slots[i]), timeout_ticks=tt, sync_timeout=sync_timeout,
                                          protocol=self.proto.PROTOCOL_VERSION)
                      for i, nid in enumerate(self.ids)]
        # frames rx_loss never drops: the e-stop, and the Sync of protocol 1 (in protocol 2 the Sync frame is
        # also the command frame of nodes 1..8, so losing commands loses it too)
        self._lossless = (self.proto.ESTOP_ID,) if self.fd else (self.proto.ESTOP_ID, self.proto.SYNC_ID)
        self.rng = random.Random(seed)
        self.rx_loss = 0.0
        self.tx_loss = 0.0
        self.silent: set[int] = set(miswire.missing) if miswire is not None else set()  # 0-based segments
        # per segment: yaw encoder sign / zero offset, wheel unit mirrored (the node's +1 turns the wheel back)
        n = build.n
        self.enc_sign = [miswire.encoder_sign(i) if miswire is not None else 1.0 for i in range(n)]
        self.enc_offset = [miswire.offset.get(i, 0.0) if miswire is not None else 0.0 for i in range(n)]
        self.wheel_dir = [-1.0 if miswire is not None and i in miswire.reversed_wheel else 1.0 for i in range(n)]
        self.yaw_dir = [-1.0 if miswire is not None and i in miswire.reversed_motor else 1.0 for i in range(n)]
        for i, ver in (miswire.version.items() if miswire is not None else ()):
            self._report_version(self.nodes[i], ver)
        # several buses (can.buses; `bus` an amrd.io.can.multi.MultiBus): the channel of each segment's node
        # (its id's bus; a node id on no bus sits where its segment's build id is); a node takes the frames of its
        # own bus only, and a tick is the SYNC of every bus
        self._chan_of = None
        if build.can.buses:
            where = {k: bus["channel"] for bus in build.can.buses for k in bus["nodes"]}
            self._chan_of = [where.get(nid, where.get(build.node_ids[i])) for i, nid in enumerate(self.ids)]
            self._channels = frozenset(bus["channel"] for bus in build.can.buses)
            self._on_channel = {c: [(i, nd) for i, nd in enumerate(self.nodes) if self._chan_of[i] == c]
                                for c in set(self._chan_of)}  # the (segment, node) pairs each bus reaches
            self._synced: set = set()
        self._read = None  # the plant's readings at the last SYNC (`_readings`)
        self._enumerated = list(enumerate(self.nodes))
        self._members = self._groups()  # `apply`'s nodes per bus
        self._fb_members = {ch: [(i, nd, self.enc_sign[i], self.enc_offset[i], self.wheel_dir[i], tuple(self.slots[i]))
                                 for i, nd, *_ in g] for ch, g in self._members.items()}  # `feedback`'s
        self.counters = BusCounters()
        self._sender = NodeSender(bus, self.fd)  # how the nodes' frames go on the bus (hil.world.node_tx)
        self._take = None  # the next frame waiting or None (amrd.io.can.fastrx, chosen at the first pump)
        self._next_hb = None
        self._hb_period = fp.HEARTBEAT_PERIOD_S
        self._sync_cb = None
        self.last_sync_now = None
        self.applied = []  # per SYNC: (now, yaw rates (n,), wheel rates (n_w,), lift (n,)) — the wire truth
        self.record_applied = True
        self.max_record = 200_000

    # ------------------------------------------------------------------ configuration
    @staticmethod
    def _report_version(node: fp.NodeStateMachine, version: int) -> None:
        """Make `node`'s heartbeats report another protocol version (a node on a different firmware)."""
        from dataclasses import replace

        own = node.heartbeat
        node.heartbeat = lambda: replace(own(), protocol_version=int(version))

    def on_sync(self, cb) -> None:
        self._sync_cb = cb

    def step_plant_on_sync(self, max_dt: float | None = None, lock=None) -> None:
        """Advance the plant to each SYNC's time (under the previous commands) before applying the new ones.
        `max_dt` bounds one advance (real time: a stalled process does not make the plant jump)."""
        last = [None]

        def cb(now):
            if last[0] is not None:
                dt = now - last[0]
                if max_dt is not None:
                    dt = min(dt, max_dt)
                if dt > 0:
                    if lock is not None:
                        with lock:
                            self.plant.step(dt)
                    else:
                        self.plant.step(dt)
            last[0] = now

        self._sync_cb = cb

    def states(self) -> list[fp.NodeState]:
        return [n.state for n in self.nodes]

    def faults(self) -> list[fp.Fault]:
        return [n.faults for n in self.nodes]

    # ------------------------------------------------------------------ bus I/O
    def _send(self, frames, seg: int | None) -> None:
        if seg is not None and seg in self.silent:
            return
        if self.tx_loss:
            kept = []
            for f in frames:
                if self.rng.random() < self.tx_loss:
                    self.counters.tx_dropped += 1
                else:
                    kept.append(f)
            frames = kept
        self._sender.send(frames, self.counters)

    def inject_error_frames(self, k: int = 1, error_class: int = 0x088) -> None:
        """Put k CAN error frames on the bus (what a controller reports on a bus error). `error_class`: the
        SocketCAN error class bits (linux/can/error.h; default protocol violation | bus error)."""
        for _ in range(int(k)):
            try:
                self.bus.send(can.Message(is_error_frame=True, arbitration_id=int(error_class), data=bytes(8),
                                          is_extended_id=False))
                self.counters.error_frames_sent += 1
            except can.CanError:
                self.counters.send_errors += 1

    def heartbeats(self, now: float) -> None:
        """Send the periodic heartbeats that are due at `now` (first call: at once, as at power-on)."""
        if self._next_hb is None:
            self._next_hb = now
        if now + 1e-9 < self._next_hb:
            return
        for i, node in enumerate(self.nodes):
            self._send([node.heartbeat_frame()], i)
        while self._next_hb <= now + 1e-9:
            self._next_hb += self._hb_period

    def poll(self, now: float) -> None:
        """The nodes' own timers (heartbeats, the SYNC timeout). A node that faults on its own timer stops its
        motors at once, as the firmware does, not at the next SYNC (which may never come)."""
        changed = False  # a node's poll answers with a Heartbeat exactly when its state changed
        silent = self.silent
        for i, node in self._enumerated:
            if i not in silent:
                out = node.poll(now)
                if out:
                    changed = True
                    self._send(out, i)
        if changed:
            self.apply()

    def handle(self, msg: can.Message, now: float) -> bool:
        """One received frame; returns True if it was a SYNC."""
        c = self.counters
        c.rx += 1
        if msg.is_error_frame:
            c.error_frames_seen += 1
            return False
        if msg.is_extended_id or msg.is_remote_frame:
            c.undecodable += 1
            return False
        arb, data = msg.arbitration_id, bytes(msg.data)
        if arb not in self._lossless and self.rx_loss and self.rng.random() < self.rx_loss:
            c.rx_dropped += 1
            return False
        if arb == self.proto.ESTOP_ID:
            c.estop_frames += 1
        chan_of = self._chan_of
        ch = msg.channel if chan_of is not None else None
        silent = self.silent
        for i, node in (self._enumerated if chan_of is None else self._on_channel.get(ch, ())):
            if i in silent:
                continue
            out = node.handle(arb, data, now)
            if out:
                self._send(out, i)
        if arb == self.proto.SYNC_ID:
            return self._after_sync(now, ch)
        if arb == self.proto.ESTOP_ID:
            self.apply()  # e-stop acts at once, not at the next SYNC
        return False

    def pump(self, now: float, max_frames: int = 10_000, now_fn=None, budget_s: float | None = None) -> int:
        """Handle every frame already waiting on the bus. Returns the number of SYNCs seen.

        `now_fn` (real time): each frame is handled at its own `now_fn()`, not at the `now` of the call. A drain
        that meets Syncs still arriving may last several periods; handled at a stale time they would neither
        advance the plant nor count for the nodes' SYNC timeout, which then fires at the next fresh time. The
        heartbeats due are sent after each SYNC (a firmware's timer does not wait for its receive queue), and
        `budget_s` (real time) bounds the drain's wall time so that a caller falling behind still gets back
        to its other work (its requests) in time."""
        syncs = 0
        end = None if budget_s is None or now_fn is None else now_fn() + budget_s
        take = self._take
        if take is None:
            take = self._take = reader(self.bus)
        for _ in range(max_frames):
            msg = take()
            if msg is None:
                break
            if now_fn is not None:
                now = now_fn()
            if self.handle(msg, now):
                syncs += 1
                self.heartbeats(now)
                if end is not None and now > end:
                    break
        if now_fn is not None:
            now = now_fn()
        self.poll(now)
        self.heartbeats(now)
        return syncs

    def wait_sync(self, now_fn, timeout: float) -> bool:
        """Block until a SYNC has been handled (True) or `timeout` seconds of wall time passed (False)."""
        import time

        end = time.monotonic() + timeout
        take = self._take
        if take is None:
            take = self._take = reader(self.bus)
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return False
            msg = take()  # a frame already waiting: the fast path; else block in the bus's recv
            if msg is None:
                msg = self.bus.recv(timeout=min(left, 0.05))
            now = now_fn()
            if msg is not None and self.handle(msg, now):
                self.heartbeats(now)
                return True
            if msg is None or msg.arbitration_id != self.proto.SYNC_ID:  # the SYNC of one of several buses:
                self.poll(now)  # no node's SYNC timeout is due at it (its own nodes were just synced)
            self.heartbeats(now)

    # ------------------------------------------------------------------ plant coupling
    def apply(self, channel=None) -> None:
        """Set the plant's motors from the nodes' actuators (a silent node is dead: its motors stop); `channel`: only
        the nodes on that bus (its SYNC changed theirs alone). The values `Plant.set_yaw_rate`, `set_wheel_free` and
        `set_wheel_rate` write, written into the plant's command arrays here where they differ from what the array
        holds (a zero always: the sign of a zero is the node's); a lift request through `set_lift` where it changed
        (its pitch servos wake)."""
        members = self._members.get(channel if self._chan_of is not None else None, ())
        if not members:
            return
        p = self.plant
        silent = self.silent
        pre = fp.NodeState.PRE_OPERATIONAL
        lim = p.build.wheel_rate_max
        yaw_cmd, wheel_cmd, wheel_free, lift_req = p.yaw_cmd, p.wheel_cmd, p.wheel_free, p.lift_req
        yaw_now, wheel_now, free_now, lift_now = yaw_cmd.tolist(), wheel_cmd.tolist(), wheel_free.tolist(), \
            lift_req.tolist()
        for i, node, yd, wheels, d in members:
            dead = i in silent
            a = None if dead else node.setpoint  # the node's actuators: None stopped (zero rates, grounded)
            if a is None:
                yaw, lift, wr = 0.0, False, _STOPPED.wheel_rate
            else:
                yaw, lift, wr = a.yaw_rate, bool(a.lift), a.wheel_rate
            y = float(yd * yaw)
            if y != yaw_now[i] or y == 0.0:  # equal and not zero: the same bits
                yaw_cmd[i] = y
            if lift is not lift_now[i]:
                p.set_lift(i, lift)
            free = not dead and node.state is pre  # disabled by command
            for slot, k in wheels:
                if free is not free_now[k]:
                    wheel_free[k] = free
                w = min(max(float(d * wr[slot]), -lim), lim)
                if w != wheel_now[k] or w == 0.0:
                    wheel_cmd[k] = w

    def _groups(self) -> dict:
        """channel (None: every node) -> `apply`'s members [(segment, node, yaw direction, its wheels (slot, k),
        wheel direction)]."""
        chans = [None] + (sorted(self._on_channel) if self._chan_of is not None else [])
        return {ch: [(i, nd, self.yaw_dir[i], tuple(enumerate(self.slots[i])), self.wheel_dir[i])
                     for i, nd in (self._enumerated if ch is None else self._on_channel[ch])] for ch in chans}

    def plant_faults(self, channel=None, readings=None) -> None:
        """What the servos of the plant make their nodes report: a fallen robot's servos stall against the
        ground (OVERCURRENT on every node); a pitch servo stalled against its axis' load (PITCH_STALL).
        `channel`: only the nodes on that bus (at its SYNC); `readings`: the plant's (`_readings`), else read now."""
        p = self.plant
        stalled = (readings or self._readings())[3]
        if not p.tipped and True not in stalled:  # no servo to report (the usual SYNC)
            return
        chan_of = self._chan_of if channel is not None else None
        for i, node in enumerate(self.nodes):
            if i in self.silent or (chan_of is not None and chan_of[i] != channel):
                continue
            if p.tipped and not node.faults & fp.Fault.OVERCURRENT:
                self._send(node.report_fault(fp.Fault.OVERCURRENT), i)
            if stalled[i] and not node.faults & fp.Fault.PITCH_STALL:
                self._send(node.report_fault(fp.Fault.PITCH_STALL), i)

    def _after_sync(self, now: float, channel=None) -> bool:
        """A SYNC (on `channel` of several buses: its nodes answer). True when it completes a tick: one bus, or
        the last of the buses' SYNCs."""
        if self._sync_cb is not None:
            self._sync_cb(now)  # the runner advances the plant to `now` under the previous command
        # the encoders and the pitch servos once per tick: each bus's SYNC of a tick at the same plant time reads the
        # same (the first of a tick reads them afresh)
        read = self._read = self._readings(self._read if self._chan_of is not None and self._synced else None)
        self.plant_faults(channel, read)
        self.apply(channel)
        if self._chan_of is not None:
            self.feedback(channel, read)
            self._synced.add(channel)
            if not self._synced >= self._channels:
                return False
            self._synced.clear()
        self.counters.syncs += 1
        if self.record_applied and len(self.applied) < self.max_record:
            p = self.plant
            self.applied.append((now, p.yaw_cmd.copy(), p.wheel_cmd.copy(), p.lift_req.copy()))
        self.last_sync_now = now
        if self._chan_of is None:
            self.feedback(None, read)
        return True

    def _readings(self, tick_read=None):
        """(plant time, yaw joint encoders {i: (angle, rate)} of every joint, wheel encoders, pitch servos stalled
        [bool]) of the plant now. `tick_read`: those read at an earlier SYNC of this tick (several buses), kept while the
        plant has not moved since (its time the same: the same readings)."""
        p = self.plant
        if tick_read is not None and tick_read[0] == p.t:
            return tick_read
        return (p.t, p.joint_encoders(), p.wheel_encoders(), p.pitch_stalled().tolist())

    def feedback(self, channel=None, readings=None) -> None:
        """Every node's Feedback (`channel`: only the nodes on that bus; `readings`: the plant's, `_readings`, else read
        now)."""
        p = self.plant
        silent = self.silent
        members = self._fb_members.get(channel if self._chan_of is not None else None, ())
        _, joints, wheels, _ = readings or self._readings()
        pitch = p.pitch_states()  # after this bus's set_lift: read now
        frames = []  # every node's, in the nodes' order: sent at once (each node's frames as it built them)
        for i, node, sg, off, d, ks in members:
            if i in silent:
                continue
            yaw, yaw_rate = joints[i]
            yaw, yaw_rate = sg * yaw + off, sg * yaw_rate
            wa = wr = _NO_WHEELS  # the node's encoder turns with its motor: its own frame
            if ks:
                a0, r0 = wheels[ks[0]]
                if len(ks) > 1:
                    a1, r1 = wheels[ks[1]]
                    wa, wr = (float(d * a0), float(d * a1)), (float(d * r0), float(d * r1))
                else:
                    wa, wr = (float(d * a0), 0.0), (float(d * r0), 0.0)
            frames += node.feedback_frames((yaw + _PI) % _TWO_PI - _PI, yaw_rate, wa, wr, _PITCH[pitch[i]])  # _wrap
        self._send(frames, None)
