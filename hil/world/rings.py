"""Timing rings that are resident from the start: a long run's memory must not grow as they fill.

An `amrd.runtime.loop.Ring` of 65536 samples is 512 kB of zeros that the kernel maps lazily: none of it is
resident until written, so a ring that fills one sample per Sync (the nodes' Sync interval at 100 Hz: 11
minutes) reads as ~47 kB/min of anonymous memory growth in a soak, then stops. `resident_ring` writes every
sample once (then clears it) before the run, so that the figure the soak judges is the process's, not the
ring's pages coming in.
"""
from __future__ import annotations

from amrd.runtime.loop import Ring


def resident_ring(size: int) -> Ring:
    """An empty Ring of `size` samples whose every page has been written (about 35 ms for 65536)."""
    r = Ring(size)
    for _ in range(int(size)):
        r.add(0.0)
    r.clear()
    return r
