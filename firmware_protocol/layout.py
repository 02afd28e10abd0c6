"""The layout engine both protocol codecs are built on: a DBC compiled into flat message layouts and
straight-line encoders / decoders.

At import a codec takes its DBC's records (:mod:`.dbc_records`: a table made from the DBC by cantools)
and :func:`compile_records` turns every message into a :class:`Layout`: a flat table of (shift, length, signedness, scale, offset, minimum, maximum) per signal.
:func:`gen_codec` generates, once per layout, ``enc(**physical_by_signal_name) -> bytes`` and
``dec(data, check) -> [physical values in start-bit order]`` with the constants inlined: one little-endian
integer per frame, no cantools call; a signal whose every raw value is in range (a fault flag, a full-width
counter) has no range check to make. Scaled -> raw is cantools' ``LinearConversion.numeric_scaled_to_raw``
(divmod, then round) and the range tolerance is cantools' ``|scale| * 1e-6``, so the bytes are the same as
cantools + the DBC (the codecs' tests prove it for every message of both DBCs).

Also here: the checks every codec makes the same way (a frame's id and length, a message's node, a pair
field, a wheel angle), the fault bits of Feedback (messages.FAULT_SIGNALS) and the signals of the messages
both protocols share (Heartbeat, EStop, Reset).
"""

from __future__ import annotations

import math
import operator
import re
from dataclasses import dataclass

from .dbc_records import DbcRecords, from_database
from .messages import ALL_FAULTS, FAULT_SIGNALS, EStop, Fault, Heartbeat, NodeState, ProtocolError, Reset, ResetAction

#: (Feedback signal name, bit of messages.Fault) of every fault flag
FAULT_BITS = tuple((name, int(f).bit_length() - 1) for f, name in FAULT_SIGNALS.items())
_ALL_FAULTS = int(ALL_FAULTS)
_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True, slots=True)
class Sig:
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
class Layout:
    frame_id: int
    name: str
    kind: str
    node: int | None
    length: int
    sigs: tuple[Sig, ...]
    index: dict  # signal name -> position in sigs


def compile_dbc(db: cantools.database.can.Database, dbc_name: str, name_re: re.Pattern, fd: bool = False
                ) -> tuple[dict[int, Layout], dict[tuple[str, int], Layout]]:
    """:func:`compile_records` of a cantools database."""
    return compile_records(from_database(db), dbc_name, name_re, fd)


def compile_records(recs: DbcRecords, dbc_name: str, name_re: re.Pattern, fd: bool = False
                    ) -> tuple[dict[int, Layout], dict[tuple[str, int], Layout]]:
    """Flat layouts of every message of a DBC's records (dbc_records), by id and by (kind, node).
    Every message must be named ``name_re``, use standard ids, be an FD frame exactly when ``fd``
    (one protocol version per DBC) and have only little-endian integer signals."""
    by_id: dict[int, Layout] = {}
    by_kind: dict[tuple[str, int], Layout] = {}
    for m in recs.messages:
        match = name_re.match(m.name)
        if not match or m.is_extended or m.is_fd != fd or m.multiplexed:
            raise RuntimeError(f"{dbc_name}: unexpected message {m.name!r} (0x{m.frame_id:03X})")
        kind, suffix = match.group(1), match.group(2)
        node = 0 if suffix == "All" else (int(suffix) if suffix else None)
        sigs = []
        for s in sorted(m.signals, key=lambda s: s.start):
            if s.byte_order != "little_endian" or s.is_float or s.minimum is None or s.maximum is None:
                raise RuntimeError(f"{dbc_name}: {m.name}.{s.name}: unsupported signal layout")
            sigs.append(Sig(s.name, s.start, s.length, s.is_signed, s.scale, s.offset,
                             s.minimum, s.maximum, s.identity, (1 << s.length) - 1,
                             abs(s.scale) * 1e-6))
        lay = Layout(m.frame_id, m.name, kind, node, m.length, tuple(sigs),
                      {s.name: i for i, s in enumerate(sigs)})
        by_id[m.frame_id] = lay
        by_kind[(kind, 0 if node is None else node)] = lay
    return by_id, by_kind


def range_error(lay: Layout, name: str, value, where: str) -> ProtocolError:
    s = lay.sigs[lay.index[name]]
    if isinstance(value, float) and not math.isfinite(value):
        text = f"{where} {lay.name} (0x{lay.frame_id:03X}): signal {s.name} = {value!r} is not finite"
    else:
        text = (f"{where} {lay.name} (0x{lay.frame_id:03X}): signal {s.name} = {value!r} outside "
                f"[{s.minimum:g}, {s.maximum:g}]")
    return ProtocolError(text, kind="range", arbitration_id=lay.frame_id, message=lay.name,
                         signal=s.name, value=value)


def range_always_holds(s: Sig) -> bool:
    """Whether every raw value of the signal decodes inside its range (a 1-bit fault flag, an 8-bit counter
    of 0..255): the decoder's range check could never fail and is left out. Decoding is monotonic in the
    raw value (one multiplication and one addition, each rounded monotonically), so the two extreme raw
    values, decoded as the decoder decodes them, decide it."""
    r_lo, r_hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.signed else (0, s.mask)
    lo, hi = s.minimum - s.tol, s.maximum + s.tol
    if s.identity:
        return lo <= r_lo and r_hi <= hi
    return all(lo <= r * s.scale + s.offset <= hi for r in (r_lo, r_hi))


def gen_codec(lay: Layout):
    enc = [f"def enc({', '.join(s.name for s in lay.sigs)}):"]
    terms = []
    dec = ["def dec(data, check):", "    a = _from_bytes(data, 'little')"]
    outs = []
    for i, s in enumerate(lay.sigs):
        lo, hi = repr(s.minimum - s.tol), repr(s.maximum + s.tol)
        n = s.name
        enc.append(f"    if not ({lo} <= {n} <= {hi}): raise range_error(LAY, {n!r}, {n}, 'encode')")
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
        if not range_always_holds(s):
            dec.append(f"    if check and not ({lo} <= v{i} <= {hi}): "
                       f"raise range_error(LAY, {n!r}, v{i}, 'decode')")
        outs.append(f"v{i}")
    enc.append(f"    return ({' | '.join(terms)}).to_bytes({lay.length}, 'little')")
    dec.append(f"    return [{', '.join(outs)}]")
    env = {"LAY": lay, "range_error": range_error, "_index": operator.index,
           "_from_bytes": int.from_bytes}
    exec("\n".join(enc) + "\n\n" + "\n".join(dec) + "\n", env)  # noqa: S102 - DBC-derived
    return env["enc"], env["dec"]




def pack(enc, lay: Layout, named: dict) -> bytes:
    """``enc`` (the compiled encoder of ``lay``) applied to the signals by name; a wrong value type is a
    ProtocolError naming the message."""
    try:
        return enc(**named)
    except TypeError as e:
        raise ProtocolError(f"encode {lay.name} (0x{lay.frame_id:03X}): wrong value type: {e}",
                            kind="type", arbitration_id=lay.frame_id, message=lay.name) from None


def layout_for(by_kind: dict, max_nodes: int, kind: str, node, msg) -> Layout:
    """The layout of message ``kind`` for ``node`` (an int; ``msg`` names the message in the error)."""
    if isinstance(node, bool) or not hasattr(node, "__index__"):
        raise ProtocolError(f"encode {type(msg).__name__}: node must be an int, got {node!r}",
                            kind="type", value=node)
    lay = by_kind.get((kind, node.__index__()))
    if lay is None:
        lo = 0 if kind == "Reset" else 1
        raise ProtocolError(f"encode {type(msg).__name__}: node {node} outside {lo}..{max_nodes}",
                            kind="range", signal="node", value=node)
    return lay


def pair(msg, field: str, v) -> tuple:
    """A two-value field of ``msg`` (wheel_rate, wheel_angle) as (a, b)."""
    try:
        a, b = v
    except (TypeError, ValueError):
        raise ProtocolError(f"encode {type(msg).__name__}: {field} must be a pair, got {v!r}",
                            kind="type", signal=field, value=v) from None
    return a, b


def wrap_angle(a: float, lsb: float) -> float:
    """A finite angle wrapped to [0, 2*pi) and quantised to a 16-bit wheel angle's LSB `lsb` (2*pi/65536),
    the way Feedback / WheelFeedback encode it (a value that rounds to 2*pi is sent as 0)."""
    return (round(math.fmod(a, _TWO_PI) / lsb) % 65536) * lsb


def wheel_angle(msg, a, lsb: float) -> float:
    """`wrap_angle` of a message's wheel angle; ProtocolError naming ``msg`` for a value that is no finite number."""
    try:
        return wrap_angle(a, lsb)
    except (TypeError, ValueError, OverflowError):
        raise ProtocolError(f"encode {type(msg).__name__}: wheel_angle {a!r} is not a finite number",
                            kind="range", signal="wheel_angle", value=a) from None


def fault_signals(msg, lay: Layout) -> dict:
    """``msg.faults`` (a Feedback's fault bit field) as {fault signal name: 0 or 1}; ProtocolError for a value
    that is no int or has an undefined bit."""
    try:
        faults = operator.index(msg.faults)
    except TypeError:
        raise ProtocolError(f"encode {type(msg).__name__}: faults must be an int, got {msg.faults!r}",
                            kind="type", signal="faults", value=msg.faults) from None
    if faults & ~_ALL_FAULTS or faults < 0:
        raise ProtocolError(f"encode {type(msg).__name__}: faults 0x{faults:X} has undefined bits "
                            f"(defined: 0x{_ALL_FAULTS:X})", kind="range",
                            arbitration_id=lay.frame_id, message=lay.name, signal="faults", value=faults)
    return {name: (faults >> bit) & 1 for name, bit in FAULT_BITS}


def shared_signals(msg, by_kind: dict, max_nodes: int) -> tuple[Layout, dict] | None:
    """(layout, {signal name: physical value}) of a message both protocols have alike (Heartbeat, EStop,
    Reset); None for any other."""
    t = type(msg)
    if t is Heartbeat:
        return layout_for(by_kind, max_nodes, "Heartbeat", msg.node, msg), {
            "State": msg.state, "ErrorCode": msg.error_code, "ProtocolVersion": msg.protocol_version,
            "NWheels": msg.n_wheels, "TimeoutTicks": msg.timeout_ticks, "GapCount": msg.gap_count,
            "RejectCount": msg.reject_count, "BadFrameCount": msg.bad_frame_count}
    if t is EStop:
        return by_kind[("EStop", 0)], {"Active": msg.active}
    if t is Reset:
        return layout_for(by_kind, max_nodes, "Reset", msg.node, msg), {"Action": msg.action}
    return None


def decoded_faults(lay: Layout, v: list) -> Fault:
    """The fault bit field of a decoded Feedback (``v`` its values in ``lay``'s order)."""
    faults = 0
    for name, bit in FAULT_BITS:
        faults |= v[lay.index[name]] << bit
    return Fault(faults)


def shared_message(lay: Layout, v: list):
    """The message both protocols have alike (Heartbeat, EStop, Reset) decoded from its values ``v`` in
    ``lay``'s order; None for another kind."""
    k, ix = lay.kind, lay.index
    if k == "Heartbeat":
        return Heartbeat(lay.node, NodeState(v[ix["State"]]), v[ix["ErrorCode"]],
                         v[ix["ProtocolVersion"]], v[ix["NWheels"]], v[ix["TimeoutTicks"]],
                         v[ix["GapCount"]], v[ix["RejectCount"]], v[ix["BadFrameCount"]])
    if k == "EStop":
        return EStop(bool(v[0]))
    if k == "Reset":
        return Reset(lay.node, ResetAction(v[0]))
    return None


def dbc_encode(db: cantools.database.can.Database, lay: Layout, named: dict) -> bytes:
    """The reference encoder: ``named`` (signal -> physical value) through cantools and the DBC ``db``."""
    import cantools

    try:
        return bytes(db.get_message_by_frame_id(lay.frame_id).encode(named, scaling=True, strict=True))
    except (cantools.database.EncodeError, ValueError, OverflowError, TypeError) as e:
        raise ProtocolError(f"encode {lay.name}: {e}", kind="range", arbitration_id=lay.frame_id,
                            message=lay.name) from None


def dbc_decode(db: cantools.database.can.Database, lay: Layout, data: bytes) -> list:
    """The reference decoder: ``data`` through cantools and the DBC ``db``, the values in ``lay``'s order,
    range-checked as the compiled decoder checks them."""
    signals = db.get_message_by_frame_id(lay.frame_id).decode(data, decode_choices=False, scaling=True)
    values = [signals[s.name] for s in lay.sigs]
    for s, v in zip(lay.sigs, values):
        if not s.minimum - s.tol <= v <= s.maximum + s.tol:
            raise range_error(lay, s.name, v, "decode")
    return values


def check_frame(by_id: dict, arbitration_id, data, unknown_note: str = "") -> tuple[Layout, bytes]:
    """(layout, payload bytes) of a received frame; ProtocolError for a wrong type, an id of no message
    (``unknown_note`` appended to the text) or a wrong length."""
    if isinstance(arbitration_id, bool) or not isinstance(arbitration_id, int):
        raise ProtocolError(f"decode: arbitration id must be an int, got {arbitration_id!r}",
                            kind="type", value=arbitration_id)
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"decode 0x{arbitration_id:X}: data must be bytes, got "
                            f"{type(data).__name__}", kind="type", arbitration_id=arbitration_id)
    lay = by_id.get(arbitration_id)
    if lay is None:
        raise ProtocolError(f"decode: unknown arbitration id 0x{arbitration_id:X}{unknown_note}",
                            kind="unknown_id", arbitration_id=arbitration_id)
    data = bytes(data)
    if len(data) != lay.length:
        raise ProtocolError(f"decode {lay.name} (0x{arbitration_id:03X}): length {len(data)}, "
                            f"expected {lay.length}", kind="length", arbitration_id=arbitration_id,
                            message=lay.name, value=len(data))
    return lay, data
