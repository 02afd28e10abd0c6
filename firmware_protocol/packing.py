"""The expressions of the generated frame packers: a signal's raw value from its physical value, and that raw value
placed at the signal's bits of its frame's little-endian integer, from the signal's compiled DBC layout
(:class:`.layout.Sig`: start bit, length, scale, offset, mask).

Both packers that write a frame as straight-line code build it from these: the nodes' Feedback
(:mod:`.feedback_pack`) and the daemon's Command / Sync / SyncCommand / CommandHigh of a tick
(``amrd.io.can.txframes``). Neither checks a range: their callers hand them values inside the DBC ranges.

The raw value is ``round((value - offset) / scale)``: the same integer as cantools' scaled-to-raw (the codecs'
encoders, :func:`.layout.gen_codec`: ``q, r = divmod(x, scale)``, then ``round(q)`` if ``r == 0`` else
``round(x / scale)``, with ``x = value - offset``) for every float value. Where the remainder is not 0 both are
``round(x / scale)``; where it is 0, ``x`` is an integer multiple k of ``scale`` and divmod's quotient is ``x``
less that zero remainder, divided by ``scale``: the very division ``x / scale`` (correctly rounded: the float
nearest k, an integer), so ``round(q)`` is ``round(x / scale)`` again; a NaN or an infinity raises in ``round``
both ways. Cut to the signal's
width (``& mask``), a negative raw value is its two's complement, as the DBC's signed signals store it.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .layout import Sig


def raw_value(s: Sig, value: str) -> str:
    """The expression of signal `s`'s raw value (not yet cut to its width) for the physical value `value` (an
    expression): `value` itself for an identity signal (scale 1, offset 0, an integer), else
    ``round((value - offset) / scale)``."""
    if s.identity:
        return value
    x = f"({value} - {float(s.offset)!r})" if s.offset else value
    return f"round({x} / {float(s.scale)!r})"


def placed(s: Sig, raw: str) -> str:
    """The expression of the raw value `raw` cut to signal `s`'s width and shifted to its start bit: its term of
    the frame's integer."""
    return f"(({raw} & {s.mask}) << {s.shift})" if s.shift else f"({raw} & {s.mask})"


def frame_bytes(terms: list[str], length: int) -> str:
    """The expression of a frame's `length` payload bytes from its signals' terms (``placed``): their bitwise or,
    little-endian (no term: all zero)."""
    return f"({' | '.join(terms) or '0'}).to_bytes({length}, 'little')"


#: struct's code of a little-endian unsigned word of this many bytes
WORD_CODES = {1: "B", 2: "H", 4: "I", 8: "Q"}


def word_runs(spans, length: int) -> list[tuple[int, int, list]] | None:
    """A frame's bytes as words for struct: `spans` [(start bit, width, item), ...] of its fields -> [(first byte,
    bytes, [items]), ...] in byte order, each word the bytes of a run of fields sharing bytes, of 1, 2, 4 or 8 bytes
    (the bytes between words hold no field); None where a run has another size or passes the frame's `length`."""
    runs: list = []
    for start, width, item in sorted(spans, key=lambda q: q[0]):
        lo, hi = start // 8, (start + width - 1) // 8
        if runs and lo <= runs[-1][1]:
            runs[-1][1] = max(runs[-1][1], hi)
            runs[-1][2].append(item)
        else:
            runs.append([lo, hi, [item]])
    words = [(lo, hi - lo + 1, items) for lo, hi, items in runs]
    if any(n not in WORD_CODES for _, n, _ in words) or (words and words[-1][0] + words[-1][1] > length):
        return None
    return words


def word_format(words: list, length: int) -> str:
    """struct's format of `word_runs`' words in a frame of `length` bytes (pad bytes between and after them)."""
    fmt, at = "<", 0
    for lo, n, _ in words:
        fmt += "x" * (lo - at) + WORD_CODES[n]
        at = lo + n
    return fmt + "x" * (length - at)
