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
