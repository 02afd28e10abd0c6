"""What the frames a node receives mean, per protocol: the receive side of the reference node.

:class:`NodeFrames` turns one received frame (id, payload) into one input of the node's state machine
(:class:`firmware_protocol.node.NodeStateMachine`), without touching its state:

  ("estop", active, malformed)     EStop (a malformed EStop frame is an assertion: fail-safe)
  ("sync", tick)                   protocol 1 Sync; protocol 2 SyncCommand of a node whose slot is in CommandHigh
  ("setpoint", counter, yaw, w0, w1, enable, lift)
                                   protocol 1 Command_k; protocol 2 CommandHigh slot (nodes 9..16), not range-checked
  ("sync_setpoint", (counter, yaw, w0, w1, enable, lift), tick)
                                   protocol 2 SyncCommand of nodes 1..8: the slot, then the frame is the SYNC
                                   (counter = Tick mod 256)
  ("reset", action)                Reset_k / Reset_All
  ("bad", error_code)              a frame for this node that cannot be decoded (ErrorCode.BAD_LENGTH / BAD_VALUE)
  ("ignored",)                     any other id
"""
from __future__ import annotations

from . import codec, codec_fd
from .messages import ErrorCode, ProtocolError

_BYTES = (bytes, bytearray, memoryview)


class NodeFrames:
    """The receive decoding of node `node_id` on protocol `protocol` (1 classic, 2 CAN FD)."""

    def __init__(self, node_id: int, protocol: int):
        p = codec if protocol == 1 else codec_fd
        self._p = p
        self._fd = protocol == 2
        if self._fd:
            self._command_id = None
            self._slot_id, self._slot_len, self._slot_dec = codec_fd.slot_decoder(node_id)
            self._tick_len, self._tick_dec = codec_fd.tick_decoder()
        else:
            self._command_id = codec.frame_id("Command", node_id)
            self._slot_id = None
        self._reset_id = p.frame_id("Reset", node_id)
        self._reset_all_id = p.frame_id("Reset", 0)

    def decode(self, arb, data) -> tuple:
        """One received frame -> the node input it is (see the module docstring). Never raises."""
        if isinstance(arb, bool) or not isinstance(arb, int):
            return ("ignored",)
        p = self._p
        if arb == p.ESTOP_ID:
            try:
                _, sig = p.decode_raw(arb, data, check_range=True)
            except ProtocolError:
                return ("estop", True, True)  # fail-safe: a garbled e-stop is an e-stop
            return ("estop", bool(sig["Active"]), False)
        if arb == p.SYNC_ID and self._fd:
            return self._sync_command(data)
        if arb == p.SYNC_ID:
            try:
                _, sig = p.decode_raw(arb, data, check_range=True)
            except ProtocolError as e:
                return ("bad", _code(e))
            return ("sync", sig["Tick"])
        if arb == self._command_id:
            try:
                _, sig = codec.decode_raw(arb, data, check_range=False)
            except ProtocolError as e:
                return ("bad", _code(e))
            return ("setpoint", sig["Counter"], sig["YawRate"], sig["WheelRate0"], sig["WheelRate1"],
                    sig["Enable"], sig["Lift"])
        if arb == self._slot_id:  # protocol 2, nodes 9..16: CommandHigh
            v = self._slot(data)
            return ("bad", ErrorCode.BAD_LENGTH) if v is None else ("setpoint", *v)
        if arb == self._reset_id or arb == self._reset_all_id:
            try:
                _, sig = p.decode_raw(arb, data, check_range=True)
            except ProtocolError as e:
                return ("bad", _code(e))
            return ("reset", sig["Action"])
        return ("ignored",)

    def _slot(self, data) -> list | None:
        """Protocol 2: [sequence, YawRate, WheelRate0, WheelRate1, Enable, Lift] of this node's slot (not
        range-checked), or None for a frame of the wrong length."""
        if not isinstance(data, _BYTES) or len(data) != self._slot_len:
            return None
        return self._slot_dec(bytes(data), False)

    def _sync_command(self, data) -> tuple:
        """Protocol 2 SyncCommand: this node's slot (nodes 1..8) with counter = Tick mod 256, then the SYNC; for
        a node whose slot is in CommandHigh only the Tick."""
        if self._slot_id == codec_fd.SYNC_ID:
            v = self._slot(data)
            if v is None:
                return ("bad", ErrorCode.BAD_LENGTH)
            return ("sync_setpoint", (v[0] & 0xFF, *v[1:]), v[0])
        if not isinstance(data, _BYTES) or len(data) != self._tick_len:
            return ("bad", ErrorCode.BAD_LENGTH)
        return ("sync", self._tick_dec(bytes(data), False)[0])


def _code(e: ProtocolError) -> ErrorCode:
    return ErrorCode.BAD_LENGTH if e.kind == "length" else ErrorCode.BAD_VALUE
