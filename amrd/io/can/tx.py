"""The transmit half of CanLink: one tick's set-points as frames on the bus.

Owns: write() (protocol 1: one Command per node in axis order, then one Sync; protocol 2, CAN FD:
CommandHigh when a node id is above 8, then one SyncCommand carrying the Sync and the set-points; both
encode the set-points of amrd.io.can.setpoints.SetPointPipeline: clamped, calibrated, in node slots, packed
for every frame of the tick at once by amrd.io.can.txframes.TickFrames), the Command counter (every node's: each write sends them all), and
send() (a failed send is counted, never raised: amrd.io.can.guard.TxAccount). How a frame goes on the bus is
chosen once per bus (amrd.io.can.fasttx.transmitter: the bus's send_raw, SocketCAN's raw socket, else
python-can's send); while a trace is written every frame is a python-can Message sent by bus.send and logged.
What it shares with the receive half is passed in: the Sync ledger (each Sync's send time), the event sink,
the own-echo record (amrd.io.can.guard.ForeignWatch) and the trace.
"""
from __future__ import annotations

import time

import can
import firmware_protocol as fp

from amrd.runtime.ports import ActuatorCommand
from amrd.io.can.fasttx import transmitter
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
        self._tx = self._tx_of = None  # how send() puts a frame on the bus (amrd.io.can.fasttx), of which bus
        able = [c is not None for c in tables.tx_cmd] if not self.fd else [s is not None for s in tables.slot]
        self.frames = TickFrames(proto, self.fd, self.node_ids, able)

    def send(self, arb: int, data: bytes, now: float) -> bool:
        bus = self.bus
        fd = self.fd
        m = None
        try:
            if self.trace.logger is not None:  # the trace keeps the Messages it logs: a fresh one per send
                m = can.Message(arbitration_id=arb, is_extended_id=False, dlc=len(data), is_fd=fd, bitrate_switch=fd)
                m.data = data  # the immutable payload as is (no bytearray copy)
                bus.send(m, timeout=0.0)
            else:
                if self._tx_of is not bus:  # chosen once per bus
                    self._tx, self._tx_of = transmitter(bus), bus
                self._tx(arb, data, fd, fd)
        except Exception as e:  # whatever a backend raises is a failed send, never the loop's problem
            self.counters["tx_errors"] += 1
            self.txa.consecutive += 1
            if self.sink.due(now, "can_tx_error"):
                sends, fails = self.txa.window()
                self.sink.event(now, "can_tx_error", f"CAN send failed: {type(e).__name__}: {one_line(e)} "
                                f"({fails} of {sends} sends failed in the last {self.txa.window_s:g} s)",
                                {"tx_errors": self.counters["tx_errors"], "window_sends": sends, "window_failures": fails})
            return False
        self.txa.consecutive = 0
        self.counters["tx_frames"] += 1
        foreign = self.foreign
        if foreign.echo:
            foreign.sent.append((arb, bytes(data)))
        if m is not None:
            self.trace.sent(m)
        return True

    def send_msg(self, msg, now) -> bool:
        try:
            arb, data = self.proto.encode(msg)
        except fp.ProtocolError as e:
            self.counters["encode_errors"] += 1
            self.sink.event(now, "can_encode_error", f"cannot encode {type(msg).__name__}: {e}")
            return False
        return self.send(arb, data, now)

    def write(self, cmd: ActuatorCommand, tick: int, now: float) -> None:
        """The tick's frames (TickFrames.order) in wire order; the last one is the Sync / SyncCommand."""
        if self.bus is None:
            return
        sp = self.setpoints.command(cmd)  # clamp + calibration + node slots, the same for both protocols
        c = self._counter = (self._counter + 1) & 0xFF
        payload = self.frames.pack(sp, c, tick)
        order = self.frames.order
        last = len(order) - 1
        send = self.send
        for k, (arb, j) in enumerate(order):
            if arb is None:  # a node only the general path can try (it counts the encode error)
                self.send_msg(fp.Command(self.node_ids[j], sp.flat[j], sp.wheels[j], sp.lift[j], sp.enable, c), now)
            elif k < last:
                send(arb, payload[j], now)
            else:
                wall = time.time()  # before the send: every answer to this Sync is stamped later
                if send(arb, payload[j], now):
                    self.ledger.sent(wall)
        self.txa.mark(now)
