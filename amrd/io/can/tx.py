"""The transmit half of CanLink: one tick's set-points as frames on the bus.

Owns: write() (protocol 1: one Command per node in axis order, then one Sync; protocol 2, CAN FD:
CommandHigh when a node id is above 8, then one SyncCommand carrying the Sync and the set-points; both
encode the set-points of amrd.io.can.setpoints.SetPointPipeline: clamped, calibrated, in node slots, packed
for every frame of the tick at once by amrd.io.can.txframes.TickFrames), the Command counter (every node's: each write sends them all), and
send() (a failed send is counted, never raised: amrd.io.can.guard.TxAccount). How a frame goes on the bus is
chosen once per bus (amrd.io.can.fasttx.transmitter: the bus's send_raw, SocketCAN's raw socket, else
python-can's send), and how the tick's frames go in one call where the bus has a way
(fasttx.many_transmitter: one sendmmsg on SocketCAN, one datagram on the hil's bus, one call per bus of a
MultiBus), each frame counted as sent or failed as if sent alone; while a trace is written every frame is a
python-can Message sent by bus.send and logged.
What it shares with the receive half is passed in: the Sync ledger (each Sync's send time and the number of
the Commands in effect at it, whose low 8 bits the nodes echo in their Feedback's Counter), the event sink,
the own-echo record (amrd.io.can.guard.ForeignWatch) and the trace.
"""
from __future__ import annotations

import time

import can
import firmware_protocol as fp

from amrd.runtime.ports import ActuatorCommand
from amrd.io.can.fasttx import SendManyError, many_transmitter, transmitter
from amrd.io.can.guard import ForeignWatch, TxAccount
from amrd.io.can.setpoints import SetPointPipeline
from amrd.io.can.bus import one_line
from amrd.io.can.shared import EventSink, SyncLedger
from amrd.io.can.tables import FastTables
from amrd.io.can.trace import CanTrace
from amrd.io.can.txframes import TickFrames


class CanSender:
    """write()'s work and the one-frame sends estop() / reset() use. `bus`: the open bus (None: closed;
    the link sets it)."""

    def __init__(self, proto, node_ids: list, tables: FastTables, setpoints: SetPointPipeline,
                 ledger: SyncLedger, sink: EventSink, txa: TxAccount, foreign: ForeignWatch, trace: CanTrace):
        self.proto = proto
        self.fd = bool(getattr(proto, "FD", False))
        self.n = len(node_ids)
        self.node_ids = list(node_ids)
        self.setpoints = setpoints
        self.ledger = ledger
        self.sink = sink
        self.counters = sink.counters
        self.txa = txa
        self.foreign = foreign
        self.trace = trace
        self.bus = None
        self._counter = 0  # the last Command counter sent (protocol 1): every node's, each write sends them all
        self._number = 0  # the last Command number (protocol 1): the counter unwrapped, the Sync ledger's key
        self._tx = self._tx_of = None  # how a frame goes on the bus (amrd.io.can.fasttx), of which bus
        self._many = None  # how several go in one call (fasttx.many_transmitter), of the same bus, or None
        able = [c is not None for c in tables.tx_cmd] if not self.fd else [s is not None for s in tables.slot]
        self.frames = TickFrames(proto, self.fd, self.node_ids, able)

    def use_transmitters(self, bus, tx, many) -> None:
        """Send on `bus` through `tx` (one frame) and `many` (the tick's frames in one call; None: frame by frame)
        instead of amrd.io.can.fasttx's choice: the bench's stand-in SocketCAN socket and its A/B of the two."""
        self._tx, self._many, self._tx_of = tx, many, bus

    def send(self, arb: int, data: bytes, now: float) -> bool:
        """One frame (estop(), reset(), the general path); whether it went out."""
        return self._send_all(((arb, data),), now, None)

    def _send_all(self, frames, now: float, sync: int | None) -> bool:
        """`frames` ((arbitration id, payload), ...) in order, each counted as sent or failed (a failure never
        raised); `sync` not None: the last one is the tick's Sync and `sync` the number of the Commands in
        effect at it (protocol 1: the Command counter unwrapped; protocol 2: the tick), both go into the Sync
        ledger when it went out. Returns whether the last frame went out."""
        bus = self.bus
        fd = self.fd
        trace = self.trace
        traced = trace.logger is not None  # the trace keeps the Messages it logs: a fresh one per send
        if not traced and self._tx_of is not bus:  # chosen once per bus
            self._tx, self._many, self._tx_of = transmitter(bus), many_transmitter(bus), bus
        if not traced and self._many is not None and len(frames) > 1:
            return self._send_many(frames, now, sync)
        tx = self._tx
        counters = self.counters
        txa = self.txa
        foreign = self.foreign
        last = len(frames) - 1
        ok = False
        wall = 0.0
        for k, (arb, data) in enumerate(frames):
            if sync is not None and k == last:
                wall = time.time()  # before the send: every answer to this Sync is stamped later
            m = None
            try:
                if traced:
                    m = can.Message(arbitration_id=arb, is_extended_id=False, dlc=len(data), is_fd=fd, bitrate_switch=fd)
                    m.data = data  # the immutable payload as is (no bytearray copy)
                    bus.send(m, timeout=0.0)
                else:
                    tx(arb, data, fd, fd)
            except Exception as e:  # whatever a backend raises is a failed send, never the loop's problem
                self._failed(e, now)
                ok = False
                continue
            txa.consecutive = 0
            counters["tx_frames"] += 1
            if foreign.echo:
                foreign.sent.append((arb, bytes(data)))
            if m is not None:
                trace.sent(m)
            ok = True
        if sync is not None and ok:
            self.ledger.sent(wall, sync)
        return ok

    def _send_many(self, frames, now: float, sync: int | None) -> bool:
        """_send_all's frames in one call of the bus's send_many (fasttx's contract: every frame tried, the ones
        that did not go out named), each then counted in order as _send_all counts a frame sent alone."""
        wall = time.time() if sync is not None else 0.0  # before the call: every answer to the Sync is stamped later
        try:
            self._many(frames, self.fd, self.fd)
            failures = None
        except SendManyError as e:
            failures = dict(e.failures)
        except Exception as e:  # not the contract: none of them taken as sent
            failures = dict.fromkeys(range(len(frames)), e)
        foreign = self.foreign
        if failures is None:
            self.txa.consecutive = 0
            self.counters["tx_frames"] += len(frames)
            if foreign.echo:
                foreign.sent.extend([(arb, bytes(data)) for arb, data in frames])
            ok = True
        else:
            for k, (arb, data) in enumerate(frames):
                e = failures.get(k)
                if e is not None:
                    self._failed(e, now)
                    continue
                self.txa.consecutive = 0
                self.counters["tx_frames"] += 1
                if foreign.echo:
                    foreign.sent.append((arb, bytes(data)))
            ok = len(frames) - 1 not in failures
        if sync is not None and ok:
            self.ledger.sent(wall, sync)
        return ok

    def _failed(self, e: Exception, now: float) -> None:
        self.counters["tx_errors"] += 1
        self.txa.consecutive += 1
        if self.sink.due(now, "can_tx_error"):
            sends, fails = self.txa.window()
            self.sink.event(now, "can_tx_error", f"CAN send failed: {type(e).__name__}: {one_line(e)} "
                            f"({fails} of {sends} sends failed in the last {self.txa.window_s:g} s)",
                            {"tx_errors": self.counters["tx_errors"], "window_sends": sends, "window_failures": fails})

    def send_msg(self, msg, now) -> bool:
        try:
            arb, data = self.proto.encode(msg)
        except fp.ProtocolError as e:
            self.counters["encode_errors"] += 1
            self.sink.event(now, "can_encode_error", f"cannot encode {type(msg).__name__}: {e}")
            return False
        return self.send(arb, data, now)

    def write(self, cmd: ActuatorCommand, tick: int, now: float) -> None:
        """The tick's frames (TickFrames.order) in wire order; the last one is the Sync / SyncCommand. The Sync
        goes into the ledger with the number of the Commands in effect at it, whose low 8 bits a node answering
        it echoes in its Feedback's Counter: protocol 1, every node's Command counter of this write, unwrapped;
        protocol 2, the tick (the SyncCommand's Counter and every slot's is the tick mod 256)."""
        if self.bus is None:
            return
        sp = self.setpoints.command(cmd)  # clamp + calibration + node slots, the same for both protocols
        self._number += 1
        c = self._counter = self._number & 0xFF
        number = tick if self.fd else self._number
        frames = self.frames
        packed = frames.pack(sp, c, tick)
        if frames.plain:  # the common case: the whole tick in one pass
            self._send_all(packed, now, number)
        else:  # a node only the general path can try (it counts the encode error), at its place
            last = len(frames.order) - 1
            for k, (arb, j) in enumerate(frames.order):
                if arb is None:
                    self.send_msg(fp.Command(self.node_ids[j], sp.flat[j], sp.wheels[j], sp.lift[j], sp.enable, c), now)
                else:
                    self._send_all((packed[j],), now, number if k == last else None)
        self.txa.mark(now)
