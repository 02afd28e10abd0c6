"""Codec: message dataclasses <-> (arbitration id, payload bytes).

The DBC file ``amr.dbc`` is the source of truth. At import its records (:mod:`.dbc_records`: the
packaged table made from this very DBC by cantools, or the DBC parsed when it differs) are compiled by
:mod:`.layout` into one flat table per message: the *fast path* used by
:func:`encode` / :func:`decode` packs those into one little-endian integer with no cantools call
per frame. It reproduces cantools' arithmetic exactly (the scaled -> raw rounding and the range
tolerance); the tests prove it byte-identical to ``cantools`` + ``amr.dbc`` (:func:`encode_dbc` /
:func:`decode_dbc`) for every message.
"""

from __future__ import annotations

import re
from functools import lru_cache
from importlib import resources

import can
from . import dbc_records
from .layout import (Layout, check_frame, compile_records, dbc_decode, dbc_encode, decoded_faults, fault_signals,
                     gen_codec, layout_for, pack, pair, shared_message, shared_signals, wheel_angle, wrap_angle)
from .messages import (
    Command, Feedback, Message, PitchState, ProtocolError, Sync, WheelFeedback,
)

DBC_NAME = "amr.dbc"

_KINDS = ("EStop", "Sync", "Command", "Feedback", "WheelFeedback", "Reset", "Heartbeat")
_NAME_RE = re.compile(r"^(EStop|Sync|Command|Feedback|WheelFeedback|Reset|Heartbeat)(?:_(All|\d+))?$")


def dbc_path():
    """Path (a Traversable) of the packaged ``amr.dbc``."""
    return resources.files(__package__).joinpath(DBC_NAME)


@lru_cache(maxsize=1)
def records() -> dbc_records.DbcRecords:
    """The DBC's records (attributes, messages): what the layouts are compiled from (no DBC parse at import when
    the packaged table was made from this DBC)."""
    return dbc_records.records(DBC_NAME, dbc_path().read_text(encoding="ascii"))


@lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    """The cantools database of ``amr.dbc`` (loaded once, strict)."""
    import cantools

    return cantools.database.load_string(dbc_path().read_text(encoding="ascii"),
                                         database_format="dbc", strict=True)


_BY_ID, _BY_KIND = compile_records(records(), DBC_NAME, _NAME_RE)


def _dbc_attr(name: str):
    return records().attributes[name]


PROTOCOL_VERSION: int = int(_dbc_attr("ProtocolVersion"))
MAX_NODES: int = int(_dbc_attr("AmrMaxNodes"))
DEFAULT_CONTROL_RATE_HZ: int = int(_dbc_attr("AmrControlRateHz"))
DEFAULT_BITRATE: int = int(_dbc_attr("Baudrate"))
NODE_ID_MASK: int = 0x0F
ESTOP_ID: int = _BY_KIND[("EStop", 0)].frame_id
SYNC_ID: int = _BY_KIND[("Sync", 0)].frame_id
COMMAND_BASE: int = _BY_KIND[("Command", 1)].frame_id & ~NODE_ID_MASK
FEEDBACK_BASE: int = _BY_KIND[("Feedback", 1)].frame_id & ~NODE_ID_MASK
WHEEL_FEEDBACK_BASE: int = _BY_KIND[("WheelFeedback", 1)].frame_id & ~NODE_ID_MASK
RESET_BASE: int = _BY_KIND[("Reset", 0)].frame_id & ~NODE_ID_MASK
HEARTBEAT_BASE: int = _BY_KIND[("Heartbeat", 1)].frame_id & ~NODE_ID_MASK
#: Heartbeat period (s), from the DBC cycle time of Heartbeat_1.
HEARTBEAT_PERIOD_S: float = records().message("Heartbeat_1").cycle_time / 1000.0
#: EStop repeat period (s) while asserted.
ESTOP_REPEAT_S: float = records().message("EStop").cycle_time / 1000.0


def message_name(arbitration_id: int) -> str | None:
    """DBC message name of an id, or None if the id is not part of the protocol."""
    lay = _BY_ID.get(arbitration_id)
    return lay.name if lay else None


def frame_kind(arbitration_id: int) -> tuple[str, int | None] | None:
    """(kind, node) of an id, e.g. ("Command", 3), ("Sync", None), ("Reset", 0); or None."""
    lay = _BY_ID.get(arbitration_id)
    return (lay.kind, lay.node) if lay else None



def layout_of(arbitration_id: int) -> Layout | None:
    """The compiled DBC layout of an id (firmware_protocol.layout.Layout: each signal's bits, scale, offset), or
    None if the id is not part of the protocol: what a generated encoder or decoder reads."""
    return _BY_ID.get(arbitration_id)

def frame_id(kind: str, node: int | None = None) -> int:
    """CAN id of message ``kind`` (one of EStop, Sync, Command, Feedback, WheelFeedback, Reset,
    Heartbeat) for ``node``. Raises ProtocolError for an unknown kind / node."""
    lay = _BY_KIND.get((kind, node or 0))
    if lay is None:
        raise ProtocolError(f"no message {kind!r} for node {node!r}", kind="unknown_id")
    return lay.frame_id


def signal_range(kind: str, signal: str) -> tuple[float, float]:
    """(minimum, maximum) of a signal from the DBC, e.g. signal_range("Command", "YawRate")."""
    lay = _BY_KIND.get((kind, 1)) or _BY_KIND[(kind, 0)]
    s = lay.sigs[lay.index[signal]]
    return s.minimum, s.maximum


def signal_scale(kind: str, signal: str) -> float:
    """Scale (one LSB) of a signal from the DBC."""
    lay = _BY_KIND.get((kind, 1)) or _BY_KIND[(kind, 0)]
    return lay.sigs[lay.index[signal]].scale


# --------------------------------------------------------------------------- fast path
# (firmware_protocol.layout: straight-line encoders / decoders generated from the DBC at import)

_ENC: dict[int, object] = {}
_DEC: dict[int, object] = {}
for _lay in _BY_ID.values():
    _ENC[_lay.frame_id], _DEC[_lay.frame_id] = gen_codec(_lay)
del _lay


def _pack(lay: Layout, named: dict) -> bytes:
    return pack(_ENC[lay.frame_id], lay, named)


def _layout_for(kind: str, node, msg) -> Layout:
    return layout_for(_BY_KIND, MAX_NODES, kind, node, msg)


_WA_SCALE = _BY_KIND[("WheelFeedback", 1)].sigs[0].scale


def wrap_wheel_angle(a: float) -> float:
    """Wrap a finite angle to [0, 2*pi) and quantise it to the WheelFeedback LSB (2*pi/65536),
    the way WheelFeedback encodes it (a value that rounds to 2*pi is sent as 0)."""
    return wrap_angle(a, _WA_SCALE)


def signal_values(msg: Message) -> tuple[Layout, dict]:
    """Message -> (layout, {signal name: physical value}): what the encoders (fast and cantools) take."""
    t = type(msg)
    if t is Command:
        lay = _layout_for("Command", msg.node, msg)
        w0, w1 = pair(msg, "wheel_rate", msg.wheel_rate)
        named = {"YawRate": msg.yaw_rate, "WheelRate0": w0, "WheelRate1": w1,
                 "Enable": msg.enable, "Lift": msg.lift, "Counter": msg.counter}
    elif t is Sync:
        lay = _BY_KIND[("Sync", 0)]
        named = {"Tick": msg.tick}
    elif t is Feedback:
        lay = _layout_for("Feedback", msg.node, msg)
        named = {"Yaw": msg.yaw, "YawRate": msg.yaw_rate, "Pitch": msg.pitch,
                 "Counter": msg.counter, **fault_signals(msg, lay)}
    elif t is WheelFeedback:
        lay = _layout_for("WheelFeedback", msg.node, msg)
        a0, a1 = pair(msg, "wheel_angle", msg.wheel_angle)
        r0, r1 = pair(msg, "wheel_rate", msg.wheel_rate)
        named = {"WheelAngle0": wheel_angle(msg, a0, _WA_SCALE), "WheelAngle1": wheel_angle(msg, a1, _WA_SCALE),
                 "WheelRate0": r0, "WheelRate1": r1}
    else:
        shared = shared_signals(msg, _BY_KIND, MAX_NODES)
        if shared is None:
            raise ProtocolError(f"encode: not a protocol message: {msg!r}", kind="type", value=msg)
        lay, named = shared
    return lay, named


def encode(msg: Message) -> tuple[int, bytes]:
    """Message -> (arbitration_id, data). Raises ProtocolError on NaN, out-of-range values,
    wrong types or an unknown node. (Standard 11-bit ids.)"""
    lay, named = signal_values(msg)
    return lay.frame_id, _pack(lay, named)


def _build(lay: Layout, v: list) -> Message:
    k = lay.kind
    ix = lay.index
    if k == "Command":
        return Command(lay.node, v[ix["YawRate"]], (v[ix["WheelRate0"]], v[ix["WheelRate1"]]),
                       bool(v[ix["Lift"]]), bool(v[ix["Enable"]]), v[ix["Counter"]])
    if k == "Sync":
        return Sync(v[0])
    if k == "Feedback":
        return Feedback(lay.node, v[ix["Yaw"]], v[ix["YawRate"]], PitchState(v[ix["Pitch"]]),
                        decoded_faults(lay, v), v[ix["Counter"]])
    if k == "WheelFeedback":
        return WheelFeedback(lay.node, (v[ix["WheelAngle0"]], v[ix["WheelAngle1"]]),
                             (v[ix["WheelRate0"]], v[ix["WheelRate1"]]))
    m = shared_message(lay, v)
    if m is None:  # pragma: no cover
        raise AssertionError(k)
    return m


def decode(arbitration_id: int, data: bytes) -> Message:
    """(arbitration_id, data) -> message. Raises only ProtocolError: unknown id, wrong length,
    out-of-range field, wrong argument types. Reserved bits are ignored."""
    lay, data = check_frame(_BY_ID, arbitration_id, data)
    return _build(lay, _DEC[lay.frame_id](data, True))


def decode_raw(arbitration_id: int, data: bytes, check_range: bool = False) -> tuple[str, dict]:
    """(message name, {signal: physical value}) without building a dataclass; with
    ``check_range=False`` out-of-range values are returned, not raised (the node state machine
    uses this to tell *which* field of a command is out of range). Id/length errors raise
    ProtocolError."""
    lay, data = check_frame(_BY_ID, arbitration_id, data)
    return lay.name, dict(zip(lay.index, _DEC[lay.frame_id](data, check_range)))


def fast_encoder(kind: str, node: int | None = None):
    """(frame id, enc) of the compiled fast path for message ``kind`` of ``node``: ``enc(**signals)``
    takes the physical value of every DBC signal by name (e.g. Command: YawRate, WheelRate0, WheelRate1,
    Enable, Lift, Counter) and returns the payload bytes, identical to :func:`encode` (same range
    checks, ProtocolError on out-of-range / non-finite values). For a sender's per-tick hot loop: no
    dataclass, no validation of the message object. Raises ProtocolError for an unknown kind / node."""
    fid = frame_id(kind, node)
    return fid, _ENC[fid]


def fast_decoder(arbitration_id: int):
    """(kind, node, length, signal index {name: position}, dec) for a protocol id, or None:
    ``dec(data, True)`` -> the physical values in the order of the index, with the same range checks
    as :func:`decode` (ProtocolError); the caller checks the frame's length first. For a receiver's hot
    loop: no dataclass per frame."""
    lay = _BY_ID.get(arbitration_id)
    if lay is None:
        return None
    return lay.kind, lay.node, lay.length, dict(lay.index), _DEC[arbitration_id]


# --------------------------------------------------------------------------- cantools path

def encode_dbc(msg: Message) -> tuple[int, bytes]:
    """Reference encoder: the same message through cantools + amr.dbc (slow; for tests)."""
    lay, named = signal_values(msg)
    return lay.frame_id, dbc_encode(database(), lay, named)


def decode_dbc(arbitration_id: int, data: bytes) -> Message:
    """Reference decoder: cantools + amr.dbc, then the same range check and dataclass."""
    lay, data = check_frame(_BY_ID, arbitration_id, data)
    return _build(lay, dbc_decode(database(), lay, data))


# --------------------------------------------------------------------------- python-can

def to_can_message(msg: Message, timestamp: float = 0.0) -> can.Message:
    """Message -> can.Message (classic CAN, standard 11-bit id)."""
    arb, data = encode(msg)
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=False,
                       timestamp=timestamp)


def from_can_message(m: can.Message) -> Message:
    """can.Message -> message. Raises only ProtocolError (also for extended-id, remote, error
    and CAN FD frames, which the protocol never uses)."""
    try:
        ext, rtr, err, fd = m.is_extended_id, m.is_remote_frame, m.is_error_frame, m.is_fd
        arb, data, dlc = m.arbitration_id, m.data, m.dlc
    except AttributeError:
        raise ProtocolError(f"from_can_message: not a can.Message: {m!r}", kind="type") from None
    if err or rtr or fd or ext:
        what = "error" if err else "remote" if rtr else "CAN FD" if fd else "extended-id"
        raise ProtocolError(f"from_can_message: {what} frame 0x{arb:X} is not part of the "
                            f"protocol", kind="frame", arbitration_id=arb)
    data = bytes(data or b"")
    if dlc != len(data):
        raise ProtocolError(f"from_can_message 0x{arb:X}: dlc {dlc} != {len(data)} data bytes",
                            kind="length", arbitration_id=arb)
    return decode(arb, data)
