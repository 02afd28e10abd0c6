"""Codec of protocol version 2 (CAN FD): message dataclasses <-> (arbitration id, payload bytes).

``amr_fd.dbc`` is the source of truth of this version, compiled at import by the layout engine both
protocols share (:mod:`.layout`): one flat table per message, straight-line encoders / decoders that
the tests prove byte-identical to cantools + ``amr_fd.dbc``. This module has the functions and
constants of :mod:`.codec` under the same names (a protocol is a module;
:func:`firmware_protocol.protocol` picks one by version), plus the slot helpers of the two
broadcast set-point frames:

* ``SyncCommand`` (0x010, 64 bytes): Tick, then one 7-byte slot per node 1..8 (YawRate,
  WheelRate0, WheelRate1, Enable, Lift). A node applies its slot when it receives the frame:
  the frame is the SYNC.
* ``CommandHigh`` (0x011, 64 bytes): Counter (Tick mod 256 of the SyncCommand that follows),
  then the slots of nodes 9..16; sent before the SyncCommand, only when a node id is > 8.
* ``Feedback_k`` (0x180 + k, 16 bytes): protocol 1's Feedback_k then WheelFeedback_k payloads.

EStop, Reset and Heartbeat keep their protocol-1 ids and layouts (Heartbeat.ProtocolVersion = 2);
node ids take 5 bits (1..16).
"""

from __future__ import annotations

import re
from functools import lru_cache
from importlib import resources

import can
from . import dbc_records
from .layout import (Layout, Sig, check_frame, compile_records, dbc_decode, dbc_encode, decoded_faults, fault_signals,
                     gen_codec, layout_for, pack, pair, shared_message, shared_signals, wheel_angle, wrap_angle)
from .messages import (
    CommandHigh, FeedbackFD, MessageFD, PitchState, ProtocolError, Setpoint, SyncCommand,
)
from .word_decode import gen_word_decoder

DBC_NAME = "amr_fd.dbc"
FD = True

_NAME_RE = re.compile(r"^(EStop|SyncCommand|CommandHigh|Feedback|Reset|Heartbeat)(?:_(All|\d+))?$")
SLOT_RE = re.compile(r"^(YawRate|WheelRate0|WheelRate1|Enable|Lift)_(\d+)$")
SLOT_FIELDS = ("YawRate", "WheelRate0", "WheelRate1", "Enable", "Lift")

Frame = tuple[int, bytes]


def dbc_path():
    """Path (a Traversable) of the packaged ``amr_fd.dbc``."""
    return resources.files(__package__).joinpath(DBC_NAME)


@lru_cache(maxsize=1)
def records() -> dbc_records.DbcRecords:
    """The DBC's records (attributes, messages): what the layouts are compiled from (no DBC parse at import when
    the packaged table was made from this DBC)."""
    return dbc_records.records(DBC_NAME, dbc_path().read_text(encoding="ascii"))


@lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    """The cantools database of ``amr_fd.dbc`` (loaded once, strict)."""
    import cantools

    return cantools.database.load_string(dbc_path().read_text(encoding="ascii"),
                                         database_format="dbc", strict=True)


_BY_ID, _BY_KIND = compile_records(records(), DBC_NAME, _NAME_RE, fd=True)


def _dbc_attr(name: str):
    return records().attributes[name]


PROTOCOL_VERSION: int = int(_dbc_attr("ProtocolVersion"))
MAX_NODES: int = int(_dbc_attr("AmrMaxNodes"))
DEFAULT_CONTROL_RATE_HZ: int = int(_dbc_attr("AmrControlRateHz"))
DEFAULT_BITRATE: int = int(_dbc_attr("Baudrate"))
#: data-phase bit rate (bit-rate switching), DBC attribute BaudrateCANFD
DATA_BITRATE: int = int(_dbc_attr("BaudrateCANFD"))
NODE_ID_MASK: int = 0x1F
ESTOP_ID: int = _BY_KIND[("EStop", 0)].frame_id
SYNC_ID: int = _BY_KIND[("SyncCommand", 0)].frame_id
COMMAND_HIGH_ID: int = _BY_KIND[("CommandHigh", 0)].frame_id
FEEDBACK_BASE: int = _BY_KIND[("Feedback", 1)].frame_id & ~NODE_ID_MASK
RESET_BASE: int = _BY_KIND[("Reset", 0)].frame_id & ~NODE_ID_MASK
HEARTBEAT_BASE: int = _BY_KIND[("Heartbeat", 1)].frame_id & ~NODE_ID_MASK
HEARTBEAT_PERIOD_S: float = records().message("Heartbeat_1").cycle_time / 1000.0
ESTOP_REPEAT_S: float = records().message("EStop").cycle_time / 1000.0


def _slots() -> dict[int, tuple[int, dict[str, str]]]:
    """node -> (id of the frame holding its slot, {slot field: DBC signal name})."""
    out: dict[int, tuple[int, dict[str, str]]] = {}
    for kind in ("SyncCommand", "CommandHigh"):
        lay = _BY_KIND[(kind, 0)]
        for s in lay.sigs:
            m = SLOT_RE.match(s.name)
            if m:
                node = int(m.group(2))
                out.setdefault(node, (lay.frame_id, {}))[1][m.group(1)] = s.name
    return out


_SLOTS = _slots()
#: node ids whose slot is in SyncCommand / in CommandHigh, in slot order
SYNC_NODES: tuple[int, ...] = tuple(sorted(k for k, (f, _) in _SLOTS.items() if f == SYNC_ID))
HIGH_NODES: tuple[int, ...] = tuple(sorted(k for k, (f, _) in _SLOTS.items() if f == COMMAND_HIGH_ID))


def message_name(arbitration_id: int) -> str | None:
    lay = _BY_ID.get(arbitration_id)
    return lay.name if lay else None


def frame_kind(arbitration_id: int) -> tuple[str, int | None] | None:
    """(kind, node) of an id, e.g. ("Feedback", 3), ("SyncCommand", None), ("Reset", 0); or None."""
    lay = _BY_ID.get(arbitration_id)
    return (lay.kind, lay.node) if lay else None



def layout_of(arbitration_id: int) -> Layout | None:
    """The compiled DBC layout of an id (firmware_protocol.layout.Layout: each signal's bits, scale, offset), or
    None if the id is not part of the protocol: what a generated encoder or decoder reads."""
    return _BY_ID.get(arbitration_id)

def frame_id(kind: str, node: int | None = None) -> int:
    """CAN id of message ``kind`` (EStop, SyncCommand, CommandHigh, Feedback, Reset, Heartbeat)
    for ``node``. Raises ProtocolError for an unknown kind / node."""
    lay = _BY_KIND.get((kind, node or 0))
    if lay is None:
        raise ProtocolError(f"no message {kind!r} for node {node!r} in protocol 2", kind="unknown_id")
    return lay.frame_id


def _sig(kind: str, signal: str) -> Sig:
    lay = _BY_KIND.get((kind, 1)) or _BY_KIND[(kind, 0)]
    if signal not in lay.index and kind in ("SyncCommand", "CommandHigh"):
        first = SYNC_NODES[0] if kind == "SyncCommand" else HIGH_NODES[0]
        signal = f"{signal}_{first}"  # every slot has the same range: the first slot's
    return lay.sigs[lay.index[signal]]


def signal_range(kind: str, signal: str) -> tuple[float, float]:
    """(minimum, maximum) of a signal from the DBC; for a slot field, e.g.
    signal_range("SyncCommand", "YawRate"), the range of every node's slot."""
    s = _sig(kind, signal)
    return s.minimum, s.maximum


def signal_scale(kind: str, signal: str) -> float:
    return _sig(kind, signal).scale


_ENC: dict[int, object] = {}
_DEC: dict[int, object] = {}
for _lay in _BY_ID.values():
    _ENC[_lay.frame_id], _DEC[_lay.frame_id] = gen_codec(_lay)
del _lay

_WA_SCALE = _BY_KIND[("Feedback", 1)].sigs[_BY_KIND[("Feedback", 1)].index["WheelAngle0"]].scale


def wrap_wheel_angle(a: float) -> float:
    """Wrap a finite angle to [0, 2*pi), quantised to the Feedback WheelAngle LSB (as protocol 1)."""
    return wrap_angle(a, _WA_SCALE)


def _slot_values(msg, nodes: tuple[int, ...], named: dict) -> None:
    sps = msg.setpoints
    if not isinstance(sps, (tuple, list)) or len(sps) > len(nodes):
        raise ProtocolError(f"encode {type(msg).__name__}: setpoints must be a tuple of at most "
                            f"{len(nodes)} Setpoint, got {sps!r}", kind="type", signal="setpoints",
                            value=sps)
    for i, k in enumerate(nodes):
        sp = sps[i] if i < len(sps) else _IDLE
        if not isinstance(sp, Setpoint):
            raise ProtocolError(f"encode {type(msg).__name__}: setpoints[{i}] must be a Setpoint, "
                                f"got {sp!r}", kind="type", signal="setpoints", value=sp)
        w0, w1 = pair(msg, "wheel_rate", sp.wheel_rate)
        names = _SLOTS[k][1]
        named[names["YawRate"]] = sp.yaw_rate
        named[names["WheelRate0"]] = w0
        named[names["WheelRate1"]] = w1
        named[names["Enable"]] = sp.enable
        named[names["Lift"]] = sp.lift


_IDLE = Setpoint()


def _layout_for(kind: str, node, msg) -> Layout:
    return layout_for(_BY_KIND, MAX_NODES, kind, node, msg)


def signal_values(msg: MessageFD) -> tuple[Layout, dict]:
    """Message -> (layout, {signal name: physical value}): what the encoders (fast and cantools) take."""
    t = type(msg)
    if t is SyncCommand:
        lay = _BY_KIND[("SyncCommand", 0)]
        named = {"Tick": msg.tick}
        _slot_values(msg, SYNC_NODES, named)
    elif t is CommandHigh:
        lay = _BY_KIND[("CommandHigh", 0)]
        named = {"Counter": msg.counter}
        _slot_values(msg, HIGH_NODES, named)
    elif t is FeedbackFD:
        lay = _layout_for("Feedback", msg.node, msg)
        faults = fault_signals(msg, lay)  # checked before the pairs, as protocol 1 checks it first
        a0, a1 = pair(msg, "wheel_angle", msg.wheel_angle)
        r0, r1 = pair(msg, "wheel_rate", msg.wheel_rate)
        named = {"Yaw": msg.yaw, "YawRate": msg.yaw_rate, "Pitch": msg.pitch, "Counter": msg.counter,
                 "WheelAngle0": wheel_angle(msg, a0, _WA_SCALE), "WheelAngle1": wheel_angle(msg, a1, _WA_SCALE),
                 "WheelRate0": r0, "WheelRate1": r1, **faults}
    else:
        shared = shared_signals(msg, _BY_KIND, MAX_NODES)
        if shared is None:
            raise ProtocolError(f"encode: not a protocol-2 message: {msg!r}", kind="type", value=msg)
        lay, named = shared
    return lay, named


def _pack(lay: Layout, named: dict) -> bytes:
    return pack(_ENC[lay.frame_id], lay, named)


def encode(msg: MessageFD) -> Frame:
    """Message -> (arbitration_id, data). Raises ProtocolError on NaN, out-of-range values,
    wrong types or an unknown node."""
    lay, named = signal_values(msg)
    return lay.frame_id, _pack(lay, named)


def encode_tick(tick: int, setpoints: dict[int, Setpoint]) -> list[Frame]:
    """The frames of one control tick, in sending order: CommandHigh (only if a node of
    ``setpoints`` is one of HIGH_NODES), then the SyncCommand. Nodes absent from ``setpoints``
    get a disabled zero slot."""
    out = []
    if any(k in setpoints for k in HIGH_NODES):
        out.append(encode(CommandHigh(tick & 0xFF, tuple(setpoints.get(k, _IDLE) for k in HIGH_NODES))))
    out.append(encode(SyncCommand(tick, tuple(setpoints.get(k, _IDLE) for k in SYNC_NODES))))
    return out


def _setpoints(lay: Layout, v: list, nodes: tuple[int, ...]) -> tuple[Setpoint, ...]:
    ix = lay.index
    out = []
    for k in nodes:
        n = _SLOTS[k][1]
        out.append(Setpoint(v[ix[n["YawRate"]]], (v[ix[n["WheelRate0"]]], v[ix[n["WheelRate1"]]]),
                            bool(v[ix[n["Lift"]]]), bool(v[ix[n["Enable"]]])))
    return tuple(out)


def _build(lay: Layout, v: list) -> MessageFD:
    k = lay.kind
    ix = lay.index
    if k == "SyncCommand":
        return SyncCommand(v[ix["Tick"]], _setpoints(lay, v, SYNC_NODES))
    if k == "CommandHigh":
        return CommandHigh(v[ix["Counter"]], _setpoints(lay, v, HIGH_NODES))
    if k == "Feedback":
        return FeedbackFD(lay.node, v[ix["Yaw"]], v[ix["YawRate"]], PitchState(v[ix["Pitch"]]),
                          decoded_faults(lay, v), v[ix["Counter"]], (v[ix["WheelAngle0"]], v[ix["WheelAngle1"]]),
                          (v[ix["WheelRate0"]], v[ix["WheelRate1"]]))
    m = shared_message(lay, v)
    if m is None:  # pragma: no cover
        raise AssertionError(k)
    return m


def decode(arbitration_id: int, data: bytes) -> MessageFD:
    """(arbitration_id, data) -> message. Raises only ProtocolError. Reserved bits are ignored."""
    lay, data = check_frame(_BY_ID, arbitration_id, data, " (protocol 2)")
    return _build(lay, _DEC[lay.frame_id](data, True))


def decode_raw(arbitration_id: int, data: bytes, check_range: bool = False) -> tuple[str, dict]:
    """(message name, {signal: physical value}), as :func:`firmware_protocol.codec.decode_raw`."""
    lay, data = check_frame(_BY_ID, arbitration_id, data, " (protocol 2)")
    return lay.name, dict(zip(lay.index, _DEC[lay.frame_id](data, check_range)))


def fast_encoder(kind: str, node: int | None = None):
    """(frame id, enc) of the compiled encoder of ``kind`` / ``node``: ``enc(**signals)`` takes
    every DBC signal by name (SyncCommand: Tick, YawRate_1, ..., Lift_8) and returns the payload."""
    fid = frame_id(kind, node)
    return fid, _ENC[fid]


def fast_decoder(arbitration_id: int):
    """(kind, node, length, signal index, dec) for a protocol-2 id, or None (as codec.fast_decoder)."""
    lay = _BY_ID.get(arbitration_id)
    if lay is None:
        return None
    return lay.kind, lay.node, lay.length, dict(lay.index), _DEC[arbitration_id]


def slot_signals(node: int) -> tuple[int, dict[str, str]]:
    """(id of the frame carrying ``node``'s set-points, {slot field: signal name}); ProtocolError
    for a node without a slot."""
    got = _SLOTS.get(node)
    if got is None:
        raise ProtocolError(f"protocol 2 has no set-point slot for node {node!r} (1..{MAX_NODES})",
                            kind="range", signal="node", value=node)
    return got[0], dict(got[1])


def slot_decoder(node: int, words: bool = True):
    """(frame id, length, dec) decoding only ``node``'s slot of its set-point frame:
    ``dec(data, check)`` -> [sequence, YawRate, WheelRate0, WheelRate1, Enable, Lift] where the
    sequence is the SyncCommand's Tick or the CommandHigh's Counter. For a node's receive path:
    the other nodes' slots are neither decoded nor range-checked. `words`: read from the frame's words
    (:mod:`.word_decode`; ``data`` of the frame's length), else from its one integer (the same values)."""
    fid, names = slot_signals(node)
    lay = _BY_ID[fid]
    seq = "Tick" if fid == SYNC_ID else "Counter"
    want = [seq] + [names[f] for f in SLOT_FIELDS]
    sigs = tuple(lay.sigs[lay.index[n]] for n in want)
    sub = Layout(lay.frame_id, lay.name, lay.kind, None, lay.length, sigs,
                     {s.name: i for i, s in enumerate(sigs)})
    return fid, lay.length, (gen_word_decoder(sub) if words else None) or gen_codec(sub)[1]


def tick_decoder(words: bool = True):
    """(length, dec) decoding only the Tick of a SyncCommand: ``dec(data, check)`` -> [Tick]
    (the receive path of a node whose slot is in CommandHigh); `words` as for `slot_decoder`."""
    lay = _BY_ID[SYNC_ID]
    sigs = (lay.sigs[lay.index["Tick"]],)
    sub = Layout(lay.frame_id, lay.name, lay.kind, None, lay.length, sigs, {"Tick": 0})
    return lay.length, (gen_word_decoder(sub) if words else None) or gen_codec(sub)[1]


# --------------------------------------------------------------------------- cantools path

def encode_dbc(msg: MessageFD) -> Frame:
    """Reference encoder: cantools + amr_fd.dbc (slow; for tests)."""
    lay, named = signal_values(msg)
    return lay.frame_id, dbc_encode(database(), lay, named)


def decode_dbc(arbitration_id: int, data: bytes) -> MessageFD:
    """Reference decoder: cantools + amr_fd.dbc, then the same range check and dataclass."""
    lay, data = check_frame(_BY_ID, arbitration_id, data, " (protocol 2)")
    return _build(lay, dbc_decode(database(), lay, data))


# --------------------------------------------------------------------------- python-can

def to_can_message(msg: MessageFD, timestamp: float = 0.0) -> can.Message:
    """Message -> can.Message: a CAN FD frame with bit-rate switching, standard 11-bit id."""
    arb, data = encode(msg)
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=True,
                       bitrate_switch=True, timestamp=timestamp)


def from_can_message(m: can.Message) -> MessageFD:
    """can.Message -> message. Raises only ProtocolError (extended-id, remote and error frames
    are not part of the protocol; a classic frame is decoded when its length fits, so a classic
    e-stop button still stops the robot)."""
    try:
        ext, rtr, err = m.is_extended_id, m.is_remote_frame, m.is_error_frame
        arb, data, dlc = m.arbitration_id, m.data, m.dlc
    except AttributeError:
        raise ProtocolError(f"from_can_message: not a can.Message: {m!r}", kind="type") from None
    if err or rtr or ext:
        what = "error" if err else "remote" if rtr else "extended-id"
        raise ProtocolError(f"from_can_message: {what} frame 0x{arb:X} is not part of the "
                            f"protocol", kind="frame", arbitration_id=arb)
    data = bytes(data or b"")
    if dlc != len(data):
        raise ProtocolError(f"from_can_message 0x{arb:X}: dlc {dlc} != {len(data)} data bytes",
                            kind="length", arbitration_id=arb)
    return decode(arb, data)
