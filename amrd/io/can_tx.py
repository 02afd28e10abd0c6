"""The transmit half of CanLink: one tick's set-points as frames on the bus.

Owns: write() (protocol 1: one Command per node in axis order, then one Sync; protocol 2, CAN FD:
CommandHigh when a node id is above 8, then one SyncCommand carrying the Sync and the set-points; both
encode the set-points of amrd.io.can_setpoints.SetPointPipeline: clamped, calibrated, in node slots),
and _send (a failed send is counted, never raised: amrd.io.can_guard.TxAccount; the Sync's send
time goes into the Sync ring the receive half reads).

CanSender is a mixin: the state it uses (_bus, the encoder tables, _counter, the Sync ring, _txa,
_foreign, _trace, counters) is CanLink's, set up in CanLink.__init__.
"""
from __future__ import annotations

import time

import can
import firmware_protocol as fp

from ..runtime.ports import ActuatorCommand
from .can_setpoints import NodeSetpoints
from .can_setup import one_line


class CanSender:
    """write()'s work and the one-frame sends estop() / reset() use."""

    def _send(self, arb: int, data: bytes, now: float) -> bool:
        m = can.Message(arbitration_id=arb, is_extended_id=False, dlc=len(data), is_fd=self.fd,
                        bitrate_switch=self.fd)
        m.data = data  # the immutable payload as is (no bytearray copy; a receiver's deepcopy shares it)
        try:
            self._bus.send(m, timeout=0.0)
        except Exception as e:  # whatever a backend raises is a failed send, never the loop's problem
            self.counters["tx_errors"] += 1
            self._txa.consecutive += 1
            if self._due(now, "can_tx_error"):
                sends, fails = self._txa.window()
                self._event(now, "can_tx_error", f"CAN send failed: {type(e).__name__}: {one_line(e)} "
                            f"({fails} of {sends} sends failed in the last {self.tx_window:g} s)",
                            {"tx_errors": self.counters["tx_errors"], "window_sends": sends, "window_failures": fails})
            return False
        self._txa.consecutive = 0
        self.counters["tx_frames"] += 1
        foreign = self._foreign
        if foreign.echo:
            foreign.sent.append((arb, bytes(data)))
        trace = self._trace
        if trace.logger is not None:
            trace.sent(m)
        return True

    def _send_msg(self, msg, now) -> bool:
        try:
            arb, data = self.proto.encode(msg)
        except fp.ProtocolError as e:
            self.counters["encode_errors"] += 1
            self._event(now, "can_encode_error", f"cannot encode {type(msg).__name__}: {e}")
            return False
        return self._send(arb, data, now)

    def write(self, cmd: ActuatorCommand, tick: int, now: float) -> None:
        if self._bus is None:
            return
        sp = self.setpoints.command(cmd)  # clamp + calibration + node slots, the same for both protocols
        if self.fd:
            self._write_fd(sp, tick, now)
        else:
            self._write_classic(sp, tick, now)
        self._txa.mark(now)

    def _write_classic(self, sp: NodeSetpoints, tick: int, now: float) -> None:
        """Protocol 1: one Command per node in axis order, then the Sync."""
        yaw, wheels, lift, enable = sp.yaw, sp.wheels, sp.lift, sp.enable
        counter = self._counter
        for i in range(self.n):
            y, (w0, w1) = yaw[i], wheels[i]
            c = counter[i] = (counter[i] + 1) & 0xFF
            fast = self._tx_cmd[i]
            if fast is None:
                self._send_msg(fp.Command(self.node_ids[i], y, (w0, w1), lift[i], enable, c), now)
                continue
            try:
                data = fast[1](YawRate=y, WheelRate0=w0, WheelRate1=w1, Enable=enable, Lift=lift[i], Counter=c)
            except fp.ProtocolError as e:
                self.counters["encode_errors"] += 1
                self._event(now, "can_encode_error", f"cannot encode Command: {e}")
                continue
            self._send(fast[0], data, now)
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
                self._send(fid, enc(Counter=t16 & 0xFF, **frames[1]), now)
            except fp.ProtocolError as e:
                self.counters["encode_errors"] += 1
                self._event(now, "can_encode_error", f"cannot encode CommandHigh: {e}")
        fid, enc = self._tx_sync
        try:
            data = enc(Tick=t16, **frames[0])
        except fp.ProtocolError as e:
            self.counters["encode_errors"] += 1
            self._event(now, "can_encode_error", f"cannot encode SyncCommand: {e}")
            return
        self._send_sync(fid, data, now)

    def _send_sync(self, fid: int, data: bytes, now: float) -> None:
        """The tick's Sync frame; its send wall time goes into the Sync ring the receive half reads."""
        wall = time.time()  # before the send: every answer to this Sync is stamped later
        if self._send(fid, data, now):
            self._sync_ring[self._syncs % len(self._sync_ring)] = wall
            self._syncs += 1
