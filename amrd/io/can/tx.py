"""The transmit half of CanLink: one tick's set-points as frames on the bus.

Owns: write() (protocol 1: one Command per node in axis order, then one Sync; protocol 2, CAN FD:
CommandHigh when a node id is above 8, then one SyncCommand carrying the Sync and the set-points; both
encode the set-points of amrd.io.can.setpoints.SetPointPipeline: clamped, calibrated, in node slots),
the per-node Command counters, and send() (a failed send is counted, never raised:
amrd.io.can.guard.TxAccount). What it shares with the receive half is passed in: the Sync ledger (each
Sync's send time), the event sink, the own-echo record (amrd.io.can.guard.ForeignWatch) and the trace.
"""
from __future__ import annotations

import time

import can
import firmware_protocol as fp

from amrd.runtime.ports import ActuatorCommand
from amrd.io.can.guard import ForeignWatch, TxAccount
from amrd.io.can.setpoints import NodeSetpoints, SetPointPipeline
from amrd.io.can.bus import one_line
from amrd.io.can.shared import EventSink, SyncLedger
from amrd.io.can.tables import FastTables
from amrd.io.can.trace import CanTrace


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
        self._counter = [0] * self.n
        self._msgs: dict = {}  # arbitration id -> the can.Message sent on it (send())
        t = tables
        self._tx_cmd, self._tx_sync, self._tx_high = t.tx_cmd, t.tx_sync, t.tx_high
        self._slot, self._idle_sync, self._idle_high = t.slot, t.idle_sync, t.idle_high

    def send(self, arb: int, data: bytes, now: float) -> bool:
        traced = self.trace.logger is not None
        m = None if traced else self._msgs.get(arb)
        if m is None:  # one can.Message per id, reused: a bus's send() has encoded the frame when it returns
            # (python-can's contract; its virtual bus deep-copies it), and building one costs more than the send's
            # own bookkeeping. A trace keeps the Messages it logs: a fresh one each send while tracing.
            m = can.Message(arbitration_id=arb, is_extended_id=False, dlc=len(data), is_fd=self.fd,
                            bitrate_switch=self.fd)
            if not traced:
                self._msgs[arb] = m
        m.data = data  # the immutable payload as is (no bytearray copy; a receiver's deepcopy shares it)
        m.dlc = len(data)
        try:
            self.bus.send(m, timeout=0.0)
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
        trace = self.trace
        if trace.logger is not None:
            trace.sent(m)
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
        if self.bus is None:
            return
        sp = self.setpoints.command(cmd)  # clamp + calibration + node slots, the same for both protocols
        if self.fd:
            self._write_fd(sp, tick, now)
        else:
            self._write_classic(sp, tick, now)
        self.txa.mark(now)

    def _write_classic(self, sp: NodeSetpoints, tick: int, now: float) -> None:
        """Protocol 1: one Command per node in axis order, then the Sync."""
        yaw, wheels, lift, enable = sp.yaw, sp.wheels, sp.lift, sp.enable
        counter = self._counter
        for i in range(self.n):
            y, (w0, w1) = yaw[i], wheels[i]
            c = counter[i] = (counter[i] + 1) & 0xFF
            fast = self._tx_cmd[i]
            if fast is None:
                self.send_msg(fp.Command(self.node_ids[i], y, (w0, w1), lift[i], enable, c), now)
                continue
            try:
                data = fast[1](YawRate=y, WheelRate0=w0, WheelRate1=w1, Enable=enable, Lift=lift[i], Counter=c)
            except fp.ProtocolError as e:
                self.counters["encode_errors"] += 1
                self.sink.event(now, "can_encode_error", f"cannot encode Command: {e}")
                continue
            self.send(fast[0], data, now)
        fid, enc = self._tx_sync
        self._send_sync(fid, enc(Tick=tick & 0xFFFF), now)

    def _write_fd(self, sp: NodeSetpoints, tick: int, now: float) -> None:
        """Protocol 2: CommandHigh (nodes 9..16, if the build has any), then the SyncCommand (the Sync
        with nodes 1..8), the set-points in each node's slot."""
        yaw, wheels, lift, enable = sp.yaw, sp.wheels, sp.lift, sp.enable
        frames = (dict(self._idle_sync), dict(self._idle_high))
        for i in range(self.n):
            s = self._slot[i]
            if s is None:
                continue
            named = frames[s[0]]
            names = s[1]
            named[names["YawRate"]] = yaw[i]
            named[names["WheelRate0"]] = wheels[i][0]
            named[names["WheelRate1"]] = wheels[i][1]
            named[names["Enable"]] = enable
            named[names["Lift"]] = lift[i]
        t16 = tick & 0xFFFF
        if self._tx_high is not None:
            fid, enc = self._tx_high
            try:
                self.send(fid, enc(Counter=t16 & 0xFF, **frames[1]), now)
            except fp.ProtocolError as e:
                self.counters["encode_errors"] += 1
                self.sink.event(now, "can_encode_error", f"cannot encode CommandHigh: {e}")
        fid, enc = self._tx_sync
        try:
            data = enc(Tick=t16, **frames[0])
        except fp.ProtocolError as e:
            self.counters["encode_errors"] += 1
            self.sink.event(now, "can_encode_error", f"cannot encode SyncCommand: {e}")
            return
        self._send_sync(fid, data, now)

    def _send_sync(self, fid: int, data: bytes, now: float) -> None:
        """The tick's Sync frame; its send wall time goes into the Sync ring the receive half reads."""
        wall = time.time()  # before the send: every answer to this Sync is stamped later
        if self.send(fid, data, now):
            self.ledger.sent(wall)
