"""A node's Feedback frames packed by one generated function: the send side of the reference node at every SYNC.

:func:`feedback_packer` generates, for one node of one protocol, ``pack(yaw, yaw_rate, pitch, faults, counter,
wa0, wa1, wr0, wr1) -> [(id, bytes), ...]``: protocol 1 the Feedback, then the WheelFeedback of a node with
wheels; protocol 2 the one Feedback carrying the wheel state. Each frame is the little-endian bytes of its
signals' raw values: where the signals fill whole bytes of 1, 2, 4 or 8 (every Feedback of both DBCs), one
`struct.pack` of those words, each the bitwise or of its signals at their bits (the same bytes as the frame's one
integer, which is the code of any other layout), with the layout (start bit, length, scale, offset) of the codecs' own compiled DBC
(``proto.layout_of``, :mod:`.layout`) inlined: no message dataclass, no dictionary of signal names, no keyword call.
The expressions are :mod:`.packing`'s (the daemon's tick frames are built from the same): raw =
round((value - offset) / scale), the codecs' integer for every value, cut to the signal's width; a wheel angle
wrapped and quantised by :func:`.layout.wrap_angle` first, whose quantum k is its raw value (`wrap_is_raw` checks it
for every k once). So the bytes are those of ``encode(Feedback(...))`` (tests: the packer against the codecs over
random values, both protocols).

What it leaves to its caller (:meth:`.node.NodeStateMachine.feedback_frames`): the values are already valid, as
the node makes its readings before it sends them: yaw and the rates inside their DBC ranges, finite wheel angles,
pitch a PitchState, faults defined bits only, counter 0..255. It checks nothing.
"""
from __future__ import annotations

import math
import operator
import struct
from functools import lru_cache

from .layout import FAULT_BITS, wrap_angle
from .packing import frame_bytes, raw_value, word_format, word_runs

_TWO_PI = 2.0 * math.pi

#: the packer's arguments, in order, and the signal each one fills (the fault bits come from `faults`)
ARGS = ("yaw", "yaw_rate", "pitch", "faults", "counter", "wa0", "wa1", "wr0", "wr1")
_SIGNAL_ARG = {"Yaw": "yaw", "YawRate": "yaw_rate", "Pitch": "pitch", "Counter": "counter",
               "WheelAngle0": "wa0", "WheelAngle1": "wa1", "WheelRate0": "wr0", "WheelRate1": "wr1"}
_FAULT_BIT = dict(FAULT_BITS)


@lru_cache(maxsize=None)
def wrap_is_raw(lsb: float, length: int) -> bool:
    """Whether every wrapped wheel angle k lsb (k = 0 .. 2**length - 1, what `wrap_angle` gives) encodes to raw k, so
    that the raw value is `wrap_angle`'s k itself (checked over every k: the packer then skips the round trip)."""
    for k in range(1 << length):
        x = k * lsb
        q, r = divmod(x, lsb)
        if (round(q) if r == 0 else round(x / lsb)) != k:
            return False
    return True


def _frame_parts(lay, lines: list) -> list[tuple[str, int, int]]:
    """The frame's fields (expression of the raw value cut to its width, start bit, width) of layout `lay`
    (firmware_protocol.layout.Layout, the codecs' own); lines the field expressions need are appended to `lines`."""
    parts = []
    faults = []  # (bit of Fault, start bit) of the fault flags
    for s in sorted(lay.sigs, key=lambda s: s.shift):
        if s.name in _FAULT_BIT:
            faults.append((_FAULT_BIT[s.name], s.shift))
            continue
        arg = _SIGNAL_ARG.get(s.name)
        if arg is None:
            raise RuntimeError(f"{lay.name}.{s.name}: a signal the Feedback packer does not know")
        if s.identity:
            raw = raw_value(s, f"_index({arg})")
        elif s.name.startswith("WheelAngle") and s.offset == 0.0 and s.length == 16 and wrap_is_raw(s.scale, 16):
            raw = f"(round(_fmod({arg}, {_TWO_PI!r}) / {s.scale!r}) % {1 << s.length})"  # wrap_angle's k
        else:
            raw = raw_value(s, f"_wrap({arg}, {s.scale!r})" if s.name.startswith("WheelAngle") else arg)
        parts.append((f"({raw} & {s.mask})", s.shift, s.length))
    if faults:
        shifts = {start - bit for bit, start in faults}
        bits = sorted(bit for bit, _ in faults)
        if len(shifts) == 1 and bits == list(range(bits[0], bits[0] + len(bits))):  # one contiguous field
            d = shifts.pop()
            field = ((1 << len(bits)) - 1) << bits[0]
            parts.append((f"((_index(faults) & {field}) >> {bits[0]})" if bits[0] else f"(_index(faults) & {field})",
                          bits[0] + d, len(bits)))
        else:
            lines.append("    f = _index(faults)")
            parts += [(f"((f >> {bit}) & 1)", start, 1) for bit, start in faults]
    return parts


def _frame_code(lay, lines: list, env: dict, words: bool = True) -> str:
    """Append the lines computing the payload of the frame with layout `lay` to `lines` -> the expression of its
    bytes: where its fields fill whole little-endian words, one struct.pack of the words (each the bitwise or of its
    fields at their bits within it; the bytes between them zero), else the frame's one little-endian integer."""
    parts = _frame_parts(lay, lines)
    runs = word_runs([(b, n, (e, b)) for e, b, n in parts], lay.length) if words else None
    if runs is None:
        return frame_bytes([f"({e} << {b})" if b else e for e, b, _ in parts], lay.length)
    args = [" | ".join(f"({e} << {b - 8 * lo})" if b - 8 * lo else e for e, b in fields) for lo, _, fields in runs]
    name = f"_pack{len(env)}"
    env[name] = struct.Struct(word_format(runs, lay.length)).pack
    return f"{name}({', '.join(args)})"


def feedback_packer(proto, node_id: int, n_wheels: int, words: bool = True):
    """The generated ``pack(yaw, yaw_rate, pitch, faults, counter, wa0, wa1, wr0, wr1)`` of node `node_id`
    (`n_wheels` 0..2) on `proto` (a codec module, :func:`firmware_protocol.protocol`) -> its frames after a SYNC.
    `words`: a frame whose fields fill whole words packed by struct (else, and for any other, its one integer)."""
    fd = proto.PROTOCOL_VERSION == 2
    lays = [proto.layout_of(proto.frame_id("Feedback", node_id))]
    if not fd and n_wheels:
        lays.append(proto.layout_of(proto.frame_id("WheelFeedback", node_id)))
    lines = [f"def pack({', '.join(ARGS)}):"]
    env = {"_index": operator.index, "_wrap": wrap_angle, "_fmod": math.fmod}
    frames = []
    for i, lay in enumerate(lays):
        frames.append(f"({lay.frame_id}, {_frame_code(lay, lines, env, words)})")
    lines.append(f"    return [{', '.join(frames)}]")
    exec("\n".join(lines) + "\n", env)  # noqa: S102 - DBC-derived
    return env["pack"]
