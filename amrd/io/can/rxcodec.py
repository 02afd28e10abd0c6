"""The receive path's lean decoders: one node frame's payload -> the few values the CAN link keeps, in one
struct unpack, with the protocol's own range checks; built once per frame id from the DBC.

firmware_protocol's compiled decoder (`fast_decoder`) decodes every signal of a frame into a list, a shift
and a mask per signal of one big integer (a protocol-2 Feedback: 19 signals, ~1.5 us). The link reads a few
of them: Feedback's Yaw, YawRate, Pitch, its fault flags (as one word) and its Counter (which Sync it answers:
amrd.io.can.shared.SyncLedger), the wheel angles and rates, a Heartbeat's State, ErrorCode and
ProtocolVersion. `lean_decoder(proto, frame_id, kind)` makes a function `dec(data) -> tuple | None` that
reads exactly those, each from the byte-aligned unit of the payload that holds it (one precompiled
struct.Struct for the frame), with the same arithmetic as the protocol's decoder (`raw * scale + offset`: the
same floats), and range-checks every signal of the frame whose range the
protocol checks (firmware_protocol.layout.range_always_holds: the same signals, the same bounds); a value
out of range returns None, and the caller hands the frame to the general path, which reports it as
before. The signal layout comes from the protocol's DBC (`proto.records()`, compiled by
firmware_protocol.layout.compile_records); a frame whose signals cannot be read this way (a unit of 3, 5, 6 or 7
bytes, overlapping units) or whose lean decoder disagrees with the protocol's on a set of probe payloads
gets the protocol's decoder wrapped to the same interface: slower, never different.

Output (positions the drain reads):
  JOINT  (Yaw, YawRate, Pitch raw, fault-flag word, Counter)   FEEDBACK (the Counter at COUNTER, 4)
  WHEELS (WheelAngle0, WheelAngle1, WheelRate0, WheelRate1)
  a Feedback with wheels (protocol 2): JOINT + WHEELS (9 values, the wheels from 5)
  HEARTBEAT (State, ErrorCode, ProtocolVersion)
The fault-flag word has the flags' bits packed from the lowest flag's bit; `fault_bits` gives (bit in the
word, firmware_protocol.Fault bit) to assemble the Fault value when the word is not zero.
"""
from __future__ import annotations

import functools
import random
import re
import struct

import firmware_protocol as fp
from firmware_protocol.layout import FAULT_BITS, compile_records, range_always_holds

__all__ = ["JOINT", "WHEELS", "HEARTBEAT", "COUNTER", "fault_bits", "lean_decoder"]

JOINT = ("Yaw", "YawRate", "Pitch")
WHEELS = ("WheelAngle0", "WheelAngle1", "WheelRate0", "WheelRate1")
HEARTBEAT = ("State", "ErrorCode", "ProtocolVersion")
#: a Feedback's Counter in its lean decoder's output (after JOINT and the fault-flag word); its wheels follow
COUNTER = len(JOINT) + 1
_FLAGS = tuple(name for name, _ in FAULT_BITS)
_NAME = re.compile(r"^([A-Za-z]+)(?:_(All|\d+))?$")  # every message name of both DBCs: Kind or Kind_node
_UNIT = {1: "B", 2: "H", 4: "I", 8: "Q"}
_PROBES = 64  # random payloads a lean decoder must decode as the protocol's decoder does


@functools.lru_cache(maxsize=None)
def _layouts(proto) -> dict:
    """frame id -> firmware_protocol.layout.Layout of the protocol's DBC."""
    by_id, _ = compile_records(proto.records(), proto.DBC_NAME, _NAME, bool(getattr(proto, "FD", False)))
    return by_id


def fault_bits(proto, frame_id: int) -> tuple:
    """(bit in the fault-flag word, Fault bit) of a Feedback id's flags."""
    lay = _layouts(proto)[frame_id]
    lo = min(lay.sigs[lay.index[n]].shift for n in _FLAGS)
    return tuple((lay.sigs[lay.index[name]].shift - lo, bit) for name, bit in FAULT_BITS)


def _fields(kind: str) -> tuple:
    """The values of a frame kind, in output order (the fault flags as one entry, `None`)."""
    if kind == "Feedback":
        return JOINT + (None, "Counter")
    if kind == "WheelFeedback":
        return WHEELS
    if kind == "FeedbackWheels":
        return JOINT + (None, "Counter") + WHEELS
    if kind == "Heartbeat":
        return HEARTBEAT
    raise ValueError(f"lean_decoder: no lean decoder for {kind!r}")


def _spans(lay, fields, sig: dict, checked: list) -> dict:
    """name -> (first bit, bits) of each span to read: the named values, the fault flags as one span
    ("flags"), every range-checked signal."""
    spans = {}
    for name in fields:
        if name is None:
            fl = [sig[n] for n in _FLAGS]
            lo = min(s.shift for s in fl)
            spans["flags"] = (lo, max(s.shift + s.length for s in fl) - lo)
        else:
            s = sig[name]
            spans[name] = (s.shift, s.length)
    for s in checked:
        spans.setdefault(s.name, (s.shift, s.length))
    return spans


def _units(spans: dict):
    """The byte-aligned unit (1, 2, 4 or 8 bytes) holding each span -> ({first byte: size}, {span: its unit's
    first byte}), or None for a span no unit holds."""
    units, where = {}, {}
    for name, (first, bits) in spans.items():
        b0, b1 = first // 8, (first + bits - 1) // 8
        size = b1 - b0 + 1
        if size not in _UNIT:
            size = next((k for k in sorted(_UNIT) if k >= size), None)
            if size is None:
                return None
        if b0 in units:
            size = max(size, units[b0])
        units[b0] = size
        where[name] = b0
    return units, where


def _unpacker(units: dict, signed_units: set, length: int):
    """The Struct that reads every unit (signed where a unit is exactly one signed signal) and each unit's
    variable name -> (Struct, {first byte: name}), or None when units overlap or pass the frame's end."""
    fmt, pos, names = "<", 0, {}
    for b0 in sorted(units):
        if b0 < pos:
            return None  # overlapping units
        size = units[b0]
        if b0 + size > length:
            return None
        code = _UNIT[size]
        fmt += ("x" * (b0 - pos)) + (code.lower() if b0 in signed_units else code)
        names[b0] = f"u{b0}"
        pos = b0 + size
    return struct.Struct(fmt), names


def _source(lay, kind: str) -> tuple[str, struct.Struct] | None:
    """The lean decoder's source and its Struct, or None (a layout it cannot read in whole units)."""
    sig = {s.name: s for s in lay.sigs}
    fields = _fields(kind)
    checked = [s for s in lay.sigs if not range_always_holds(s)]
    spans = _spans(lay, fields, sig, checked)
    got = _units(spans)
    if got is None:
        return None
    units, where = got
    signed_units = {where[n] for n, (first, bits) in spans.items()
                    if n in sig and sig[n].signed and first == 8 * where[n] and bits == 8 * units[where[n]]}
    got = _unpacker(units, signed_units, lay.length)
    if got is None:
        return None
    st, names = got

    def raw(name: str) -> str:
        first, bits = spans[name]
        b0 = where[name]
        size = units[b0]
        u = names[b0]
        shift = first - 8 * b0
        mask = (1 << bits) - 1
        r = u if shift == 0 and bits == 8 * size else (f"(({u} >> {shift}) & {mask})" if shift else f"({u} & {mask})")
        s = sig.get(name)
        if s is not None and s.signed and b0 not in signed_units:
            sb = 1 << (s.length - 1)
            r = f"(({r} ^ {sb}) - {sb})"
        return r

    def value(name: str) -> str:  # the protocol decoder's expression (layout.gen_codec): the same values
        s = sig[name]
        if s.identity or (type(s.scale) is int and s.scale == 1 and type(s.offset) is int and s.offset == 0):
            return raw(name)  # an int times 1 plus 0 is that int
        if type(s.offset) is int and s.offset == 0 and s.scale > 0:
            return f"{raw(name)} * {s.scale!r}"  # + 0 changes no value of a positive scale (not even 0.0)
        return f"{raw(name)} * {s.scale!r} + {s.offset!r}"

    lines = ["def dec(data):", f"    {', '.join(names[b] for b in sorted(units))}{',' if len(units) == 1 else ''} = _unpack(data)"]
    held = {}  # a checked value kept for the output
    for k, s in enumerate(checked):
        lo, hi = repr(s.minimum - s.tol), repr(s.maximum + s.tol)
        held[s.name] = f"c{k}"
        lines.append(f"    c{k} = {value(s.name)}")
        lines.append(f"    if not ({lo} <= c{k} <= {hi}): return None")
    outs = [_flags_expr(sig, spans, where, names) if name is None else (held.get(name) or value(name)) for name in fields]
    lines.append(f"    return ({', '.join(outs)},)")
    return "\n".join(lines) + "\n", st


def _flags_expr(sig: dict, spans: dict, where: dict, names: dict) -> str:
    """The fault-flag word's expression: its unit shifted to the flags' first bit, masked to the flags."""
    lo = spans["flags"][0]
    mask = 0
    for n in _FLAGS:
        mask |= 1 << (sig[n].shift - lo)
    b0 = where["flags"]
    shift = lo - 8 * b0
    u = names[b0]
    return f"(({u} >> {shift}) & {mask})" if shift else f"({u} & {mask})"


def _reference(proto, frame_id: int, kind: str):
    """The protocol's own decoder in the lean interface: dec(data) -> the output tuple, None out of range."""
    _, _, _, ix, full = proto.fast_decoder(frame_id)
    lay = _layouts(proto)[frame_id]
    flags = [(ix[n], lay.sigs[lay.index[n]].shift - min(lay.sigs[lay.index[f]].shift for f in _FLAGS))
             for n in _FLAGS] if kind != "Heartbeat" and kind != "WheelFeedback" else []
    fields = _fields(kind)
    error = fp.ProtocolError

    def dec(data):
        try:
            v = full(data, True)
        except error:
            return None
        out = []
        for name in fields:
            if name is None:
                w = 0
                for i, k in flags:
                    w |= v[i] << k
                out.append(w)
            else:
                out.append(v[ix[name]])
        return tuple(out)

    return dec


@functools.lru_cache(maxsize=None)
def _compiled(src: str, fmt: str):
    """The function of a lean decoder's source: one for every frame of the same layout (every node's Feedback
    shares one: one code object for the drain to run, whatever the node)."""
    env = {"_unpack": struct.Struct(fmt).unpack_from}
    exec(src, env)  # noqa: S102 - generated from the protocol's DBC, as firmware_protocol's own decoders
    return env["dec"]


@functools.lru_cache(maxsize=None)
def lean_decoder(proto, frame_id: int, kind: str):
    """(One per protocol, id and kind, built at the first call.) dec(data) -> the values of `kind` ("Feedback", "WheelFeedback", "FeedbackWheels": protocol 2's Feedback,
    "Heartbeat") of a payload of the frame's length, or None when a signal is out of the protocol's range."""
    ref = _reference(proto, frame_id, kind)
    lay = _layouts(proto)[frame_id]
    got = _source(lay, kind)
    if got is None:
        return ref
    dec = _compiled(got[0], got[1].format)
    rng = random.Random(frame_id)
    probes = [bytes(lay.length), b"\xff" * lay.length] + [rng.randbytes(lay.length) for _ in range(_PROBES)]
    for data in probes:
        a, b = dec(data), ref(data)
        if a != b or (a is not None and any(type(x) is not type(y) for x, y in zip(a, b))):
            return ref  # never different from the protocol: its decoder, wrapped
    return dec
