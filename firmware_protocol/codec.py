"""Codec: message dataclasses <-> (arbitration id, payload bytes).

The DBC file ``amr.dbc`` is the source of truth. At import the DBC is loaded once with
cantools and every message is compiled into a flat table of (shift, length, signedness, scale,
offset, minimum, maximum) per signal: the *fast path* used by :func:`encode` / :func:`decode`
packs those into one little-endian integer with no cantools call per frame. It reproduces
cantools' arithmetic exactly (the scaled -> raw rounding and the range tolerance); the tests
prove it byte-identical to ``cantools`` + ``amr.dbc`` (:func:`encode_dbc` / :func:`decode_dbc`)
for every message.
"""

from __future__ import annotations

import math
import operator
import re
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import can
import cantools

from .messages import (
    ALL_FAULTS, FAULT_SIGNALS, Command, EStop, Fault, Feedback, Heartbeat, Message, NodeState,
    PitchState, ProtocolError, Reset, ResetAction, Sync, WheelFeedback,
)

DBC_NAME = "amr.dbc"

_KINDS = ("EStop", "Sync", "Command", "Feedback", "WheelFeedback", "Reset", "Heartbeat")
_NAME_RE = re.compile(r"^(EStop|Sync|Command|Feedback|WheelFeedback|Reset|Heartbeat)(?:_(All|\d+))?$")


def dbc_path():
    """Path (a Traversable) of the packaged ``amr.dbc``."""
    return resources.files(__package__).joinpath(DBC_NAME)


@lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    """The cantools database of ``amr.dbc`` (loaded once, strict)."""
    return cantools.database.load_string(dbc_path().read_text(encoding="ascii"),
                                         database_format="dbc", strict=True)


@dataclass(frozen=True, slots=True)
class _Sig:
    name: str
    shift: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    identity: bool  # scale 1, offset 0, integer: cantools' IdentityConversion
    mask: int
    tol: float      # cantools' range tolerance: |scale| * 1e-6


@dataclass(frozen=True, slots=True)
class _Layout:
    frame_id: int
    name: str
    kind: str
    node: int | None
    length: int
    sigs: tuple[_Sig, ...]
    index: dict  # signal name -> position in sigs


def _compile(db: cantools.database.can.Database | None = None, dbc_name: str = DBC_NAME,
             name_re: re.Pattern = _NAME_RE, fd: bool = False
             ) -> tuple[dict[int, _Layout], dict[tuple[str, int], _Layout]]:
    """Flat layouts of every message of ``db`` (default: amr.dbc), by id and by (kind, node).
    Every message must be named ``name_re``, use standard ids, be an FD frame exactly when ``fd``
    (one protocol version per DBC) and have only little-endian integer signals."""
    db = db if db is not None else database()
    by_id: dict[int, _Layout] = {}
    by_kind: dict[tuple[str, int], _Layout] = {}
    for m in db.messages:
        match = name_re.match(m.name)
        if not match or m.is_extended_frame or m.is_fd != fd or m.is_multiplexed():
            raise RuntimeError(f"{dbc_name}: unexpected message {m.name!r} (0x{m.frame_id:03X})")
        kind, suffix = match.group(1), match.group(2)
        node = 0 if suffix == "All" else (int(suffix) if suffix else None)
        sigs = []
        for s in sorted(m.signals, key=lambda s: s.start):
            if s.byte_order != "little_endian" or s.conversion.is_float or s.minimum is None \
                    or s.maximum is None:
                raise RuntimeError(f"{dbc_name}: {m.name}.{s.name}: unsupported signal layout")
            identity = type(s.conversion).__name__ == "IdentityConversion"
            sigs.append(_Sig(s.name, s.start, s.length, s.is_signed, s.scale, s.offset,
                             s.minimum, s.maximum, identity, (1 << s.length) - 1,
                             abs(s.scale) * 1e-6))
        lay = _Layout(m.frame_id, m.name, kind, node, m.length, tuple(sigs),
                      {s.name: i for i, s in enumerate(sigs)})
        by_id[m.frame_id] = lay
        by_kind[(kind, 0 if node is None else node)] = lay
    return by_id, by_kind


_BY_ID, _BY_KIND = _compile()


def _dbc_attr(name: str):
    return database().dbc.attributes[name].value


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
HEARTBEAT_PERIOD_S: float = database().get_message_by_name("Heartbeat_1").cycle_time / 1000.0
#: EStop repeat period (s) while asserted.
ESTOP_REPEAT_S: float = database().get_message_by_name("EStop").cycle_time / 1000.0


def message_name(arbitration_id: int) -> str | None:
    """DBC message name of an id, or None if the id is not part of the protocol."""
    lay = _BY_ID.get(arbitration_id)
    return lay.name if lay else None


def frame_kind(arbitration_id: int) -> tuple[str, int | None] | None:
    """(kind, node) of an id, e.g. ("Command", 3), ("Sync", None), ("Reset", 0); or None."""
    lay = _BY_ID.get(arbitration_id)
    return (lay.kind, lay.node) if lay else None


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
#
# For every DBC message, straight-line Python source is generated once at import (constants
# inlined) and compiled: ``enc(**physical_by_signal_name) -> bytes`` and
# ``dec(data) -> [physical values in start-bit order]``. Scaled -> raw is cantools'
# ``LinearConversion.numeric_scaled_to_raw`` (divmod, then round) and the range tolerance is
# cantools' ``|scale| * 1e-6``, so the bytes are the same as cantools + amr.dbc.

def _range_error(lay: _Layout, name: str, value, where: str) -> ProtocolError:
    s = lay.sigs[lay.index[name]]
    if isinstance(value, float) and not math.isfinite(value):
        text = f"{where} {lay.name} (0x{lay.frame_id:03X}): signal {s.name} = {value!r} is not finite"
    else:
        text = (f"{where} {lay.name} (0x{lay.frame_id:03X}): signal {s.name} = {value!r} outside "
                f"[{s.minimum:g}, {s.maximum:g}]")
    return ProtocolError(text, kind="range", arbitration_id=lay.frame_id, message=lay.name,
                         signal=s.name, value=value)


def _gen_codec(lay: _Layout):
    enc = [f"def enc({', '.join(s.name for s in lay.sigs)}):"]
    terms = []
    dec = ["def dec(data, check):", "    a = _from_bytes(data, 'little')"]
    outs = []
    for i, s in enumerate(lay.sigs):
        lo, hi = repr(s.minimum - s.tol), repr(s.maximum + s.tol)
        n = s.name
        enc.append(f"    if not ({lo} <= {n} <= {hi}): raise _range_error(LAY, {n!r}, {n}, 'encode')")
        if s.identity:
            enc.append(f"    r{i} = _index({n})")
        else:
            enc.append(f"    x = {n} - {s.offset!r}")
            enc.append(f"    q, r = divmod(x, {s.scale!r})")
            enc.append(f"    r{i} = round(q) if r == 0 else round(x / {s.scale!r})")
        terms.append(f"((r{i} & {s.mask}) << {s.shift})" if s.shift else f"(r{i} & {s.mask})")
        raw = f"((a >> {s.shift}) & {s.mask})" if s.shift else f"(a & {s.mask})"
        if s.signed:
            sb = 1 << (s.length - 1)
            raw = f"(({raw} ^ {sb}) - {sb})"
        dec.append(f"    v{i} = {raw}" + ("" if s.identity else f" * {s.scale!r} + {s.offset!r}"))
        dec.append(f"    if check and not ({lo} <= v{i} <= {hi}): "
                   f"raise _range_error(LAY, {n!r}, v{i}, 'decode')")
        outs.append(f"v{i}")
    enc.append(f"    return ({' | '.join(terms)}).to_bytes({lay.length}, 'little')")
    dec.append(f"    return [{', '.join(outs)}]")
    env = {"LAY": lay, "_range_error": _range_error, "_index": operator.index,
           "_from_bytes": int.from_bytes}
    exec("\n".join(enc) + "\n\n" + "\n".join(dec) + "\n", env)  # noqa: S102 - DBC-derived
    return env["enc"], env["dec"]


_ENC: dict[int, object] = {}
_DEC: dict[int, object] = {}
for _lay in _BY_ID.values():
    _ENC[_lay.frame_id], _DEC[_lay.frame_id] = _gen_codec(_lay)
del _lay


def _pack(lay: _Layout, named: dict) -> bytes:
    try:
        return _ENC[lay.frame_id](**named)
    except TypeError as e:
        raise ProtocolError(f"encode {lay.name} (0x{lay.frame_id:03X}): wrong value type: {e}",
                            kind="type", arbitration_id=lay.frame_id, message=lay.name) from None


def _layout_for(kind: str, node, msg) -> _Layout:
    if isinstance(node, bool) or not hasattr(node, "__index__"):
        raise ProtocolError(f"encode {type(msg).__name__}: node must be an int, got {node!r}",
                            kind="type", value=node)
    lay = _BY_KIND.get((kind, node.__index__()))
    if lay is None:
        lo = 0 if kind == "Reset" else 1
        raise ProtocolError(f"encode {type(msg).__name__}: node {node} outside {lo}..{MAX_NODES}",
                            kind="range", signal="node", value=node)
    return lay


def _pair(msg, field: str, v) -> tuple:
    try:
        a, b = v
    except (TypeError, ValueError):
        raise ProtocolError(f"encode {type(msg).__name__}: {field} must be a pair, got {v!r}",
                            kind="type", signal=field, value=v) from None
    return a, b


_TWO_PI = 2.0 * math.pi
_WA_SCALE = _BY_KIND[("WheelFeedback", 1)].sigs[0].scale
_FAULT_BITS = tuple((name, int(f).bit_length() - 1) for f, name in FAULT_SIGNALS.items())
_ALL_FAULTS = int(ALL_FAULTS)


def wrap_wheel_angle(a: float) -> float:
    """Wrap a finite angle to [0, 2*pi) and quantise it to the WheelFeedback LSB (2*pi/65536),
    the way WheelFeedback encodes it (a value that rounds to 2*pi is sent as 0)."""
    return (round(math.fmod(a, _TWO_PI) / _WA_SCALE) % 65536) * _WA_SCALE


def _wrap(msg, a) -> float:
    try:
        return wrap_wheel_angle(a)
    except (TypeError, ValueError, OverflowError):
        raise ProtocolError(f"encode {type(msg).__name__}: wheel_angle {a!r} is not a finite "
                            f"number", kind="range", signal="wheel_angle", value=a) from None


def _signal_values(msg: Message) -> tuple[_Layout, dict]:
    """Message -> (layout, {signal name: physical value})."""
    t = type(msg)
    if t is Command:
        lay = _layout_for("Command", msg.node, msg)
        w0, w1 = _pair(msg, "wheel_rate", msg.wheel_rate)
        named = {"YawRate": msg.yaw_rate, "WheelRate0": w0, "WheelRate1": w1,
                 "Enable": msg.enable, "Lift": msg.lift, "Counter": msg.counter}
    elif t is Sync:
        lay = _BY_KIND[("Sync", 0)]
        named = {"Tick": msg.tick}
    elif t is Feedback:
        lay = _layout_for("Feedback", msg.node, msg)
        try:
            faults = operator.index(msg.faults)
        except TypeError:
            raise ProtocolError(f"encode Feedback: faults must be an int, got {msg.faults!r}",
                                kind="type", signal="faults", value=msg.faults) from None
        if faults & ~_ALL_FAULTS or faults < 0:
            raise ProtocolError(f"encode Feedback: faults 0x{faults:X} has undefined bits "
                                f"(defined: 0x{_ALL_FAULTS:X})", kind="range",
                                arbitration_id=lay.frame_id, message=lay.name, signal="faults",
                                value=faults)
        named = {"Yaw": msg.yaw, "YawRate": msg.yaw_rate, "Pitch": msg.pitch,
                 "Counter": msg.counter}
        for name, bit in _FAULT_BITS:
            named[name] = (faults >> bit) & 1
    elif t is WheelFeedback:
        lay = _layout_for("WheelFeedback", msg.node, msg)
        a0, a1 = _pair(msg, "wheel_angle", msg.wheel_angle)
        r0, r1 = _pair(msg, "wheel_rate", msg.wheel_rate)
        named = {"WheelAngle0": _wrap(msg, a0), "WheelAngle1": _wrap(msg, a1),
                 "WheelRate0": r0, "WheelRate1": r1}
    elif t is Heartbeat:
        lay = _layout_for("Heartbeat", msg.node, msg)
        named = {"State": msg.state, "ErrorCode": msg.error_code,
                 "ProtocolVersion": msg.protocol_version, "NWheels": msg.n_wheels,
                 "TimeoutTicks": msg.timeout_ticks, "GapCount": msg.gap_count,
                 "RejectCount": msg.reject_count, "BadFrameCount": msg.bad_frame_count}
    elif t is EStop:
        lay = _BY_KIND[("EStop", 0)]
        named = {"Active": msg.active}
    elif t is Reset:
        lay = _layout_for("Reset", msg.node, msg)
        named = {"Action": msg.action}
    else:
        raise ProtocolError(f"encode: not a protocol message: {msg!r}", kind="type", value=msg)
    return lay, named


def encode(msg: Message) -> tuple[int, bytes]:
    """Message -> (arbitration_id, data). Raises ProtocolError on NaN, out-of-range values,
    wrong types or an unknown node. (Standard 11-bit ids.)"""
    lay, named = _signal_values(msg)
    return lay.frame_id, _pack(lay, named)


def _check_frame(arbitration_id, data) -> tuple[_Layout, bytes]:
    if isinstance(arbitration_id, bool) or not isinstance(arbitration_id, int):
        raise ProtocolError(f"decode: arbitration id must be an int, got {arbitration_id!r}",
                            kind="type", value=arbitration_id)
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"decode 0x{arbitration_id:X}: data must be bytes, got "
                            f"{type(data).__name__}", kind="type", arbitration_id=arbitration_id)
    lay = _BY_ID.get(arbitration_id)
    if lay is None:
        raise ProtocolError(f"decode: unknown arbitration id 0x{arbitration_id:X}",
                            kind="unknown_id", arbitration_id=arbitration_id)
    data = bytes(data)
    if len(data) != lay.length:
        raise ProtocolError(f"decode {lay.name} (0x{arbitration_id:03X}): length {len(data)}, "
                            f"expected {lay.length}", kind="length", arbitration_id=arbitration_id,
                            message=lay.name, value=len(data))
    return lay, data


def _build(lay: _Layout, v: list) -> Message:
    k = lay.kind
    ix = lay.index
    if k == "Command":
        return Command(lay.node, v[ix["YawRate"]], (v[ix["WheelRate0"]], v[ix["WheelRate1"]]),
                       bool(v[ix["Lift"]]), bool(v[ix["Enable"]]), v[ix["Counter"]])
    if k == "Sync":
        return Sync(v[0])
    if k == "Feedback":
        faults = 0
        for name, bit in _FAULT_BITS:
            faults |= v[ix[name]] << bit
        return Feedback(lay.node, v[ix["Yaw"]], v[ix["YawRate"]], PitchState(v[ix["Pitch"]]),
                        Fault(faults), v[ix["Counter"]])
    if k == "WheelFeedback":
        return WheelFeedback(lay.node, (v[ix["WheelAngle0"]], v[ix["WheelAngle1"]]),
                             (v[ix["WheelRate0"]], v[ix["WheelRate1"]]))
    if k == "Heartbeat":
        return Heartbeat(lay.node, NodeState(v[ix["State"]]), v[ix["ErrorCode"]],
                         v[ix["ProtocolVersion"]], v[ix["NWheels"]], v[ix["TimeoutTicks"]],
                         v[ix["GapCount"]], v[ix["RejectCount"]], v[ix["BadFrameCount"]])
    if k == "EStop":
        return EStop(bool(v[0]))
    if k == "Reset":
        return Reset(lay.node, ResetAction(v[0]))
    raise AssertionError(k)  # pragma: no cover


def decode(arbitration_id: int, data: bytes) -> Message:
    """(arbitration_id, data) -> message. Raises only ProtocolError: unknown id, wrong length,
    out-of-range field, wrong argument types. Reserved bits are ignored."""
    lay, data = _check_frame(arbitration_id, data)
    return _build(lay, _DEC[lay.frame_id](data, True))


def decode_raw(arbitration_id: int, data: bytes, check_range: bool = False) -> tuple[str, dict]:
    """(message name, {signal: physical value}) without building a dataclass; with
    ``check_range=False`` out-of-range values are returned, not raised (the node state machine
    uses this to tell *which* field of a command is out of range). Id/length errors raise
    ProtocolError."""
    lay, data = _check_frame(arbitration_id, data)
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
    lay, named = _signal_values(msg)
    m = database().get_message_by_frame_id(lay.frame_id)
    try:
        data = m.encode(named, scaling=True, strict=True)
    except (cantools.database.EncodeError, ValueError, OverflowError, TypeError) as e:
        raise ProtocolError(f"encode {lay.name}: {e}", kind="range", arbitration_id=lay.frame_id,
                            message=lay.name) from None
    return lay.frame_id, bytes(data)


def decode_dbc(arbitration_id: int, data: bytes) -> Message:
    """Reference decoder: cantools + amr.dbc, then the same range check and dataclass."""
    lay, data = _check_frame(arbitration_id, data)
    m = database().get_message_by_frame_id(arbitration_id)
    signals = m.decode(data, decode_choices=False, scaling=True)
    values = [signals[s.name] for s in lay.sigs]
    for s, v in zip(lay.sigs, values):
        if not s.minimum - s.tol <= v <= s.maximum + s.tol:
            raise _range_error(lay, s.name, v, "decode")
    return _build(lay, values)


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
