"""A layout's decoder that reads its signals from the frame's little-endian words (struct), not from the frame's one
integer: the nodes' receive path of the frames of every tick (a SyncCommand's Tick and one node's slot, a CommandHigh
slot), which :func:`.layout.gen_codec`'s decoder reads by shifting a 512-bit integer once per signal.

:func:`gen_word_decoder` generates ``dec(data, check)`` with :func:`.layout.gen_codec`'s contract and values: each
signal's raw value the same bits (its word's, shifted and cut to its width; two's complement where signed), the same
scale and offset arithmetic, the same range checks in the same order (tests/unit/firmware_protocol/test_word_decode.py
compares both over random frames). It needs ``data`` at least as long as the frame (the nodes check the length first)
and signals that fill whole words of 1, 2, 4 or 8 bytes (:func:`.packing.word_runs`); for any other layout it gives
None and the caller keeps gen_codec's.
"""
from __future__ import annotations

import struct

from .layout import Layout, range_always_holds, range_error
from .packing import word_format, word_runs


def gen_word_decoder(lay: Layout):
    """``dec(data, check) -> [physical values in the layout's signal order]``, or None (see the module docstring)."""
    runs = word_runs([(s.shift, s.length, i) for i, s in enumerate(lay.sigs)], lay.length)
    if runs is None or not runs:
        return None
    words = ", ".join(f"w{j}" for j in range(len(runs)))
    lines = ["def dec(data, check):", f"    {words}, = _unpack(data)"]
    word_of = {i: (j, lo) for j, (lo, _, items) in enumerate(runs) for i in items}
    for i, s in enumerate(lay.sigs):
        j, lo = word_of[i]
        rel = s.shift - 8 * lo
        raw = f"((w{j} >> {rel}) & {s.mask})" if rel else f"(w{j} & {s.mask})"
        if s.signed:
            sb = 1 << (s.length - 1)
            raw = f"(({raw} ^ {sb}) - {sb})"
        lines.append(f"    v{i} = {raw}" + ("" if s.identity else f" * {s.scale!r} + {s.offset!r}"))
    for i, s in enumerate(lay.sigs):  # gen_codec's checks, in its order, after the values (none raises on reading)
        if not range_always_holds(s):
            lo, hi = repr(s.minimum - s.tol), repr(s.maximum + s.tol)
            lines.append(f"    if check and not ({lo} <= v{i} <= {hi}): raise range_error(LAY, {s.name!r}, v{i}, "
                         "'decode')")
    lines.append(f"    return [{', '.join(f'v{i}' for i in range(len(lay.sigs)))}]")
    env = {"LAY": lay, "range_error": range_error, "_unpack": struct.Struct(word_format(runs, lay.length)).unpack_from}
    exec("\n".join(lines) + "\n", env)  # noqa: S102 - DBC-derived
    return env["dec"]
