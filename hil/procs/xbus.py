"""The HIL's side of the cross-process CAN bus (`amrd.testing.socketbus`: `SocketBus`, one python-can bus on
each end of an unnamed AF_UNIX socket pair): what the HIL measures on it and how it routes a robot on
several buses over it.

`AgeTap` wraps any bus and keeps the age of selected frames when they are taken by the reader (the
feedback age as the daemon's CAN link uses it), through recv() and recv_nowait() alike; `feedback_ids`
are the frames it times; `multi` is one side of a robot on several buses as one MultiBus.
"""
from __future__ import annotations

import time

import firmware_protocol as fp
from amrd.io.can.fastrx import reader
from amrd.io.can.multi import MultiBus
from firmware_protocol.routing import Router
from hil.world.rings import resident_ring
import firmware_protocol


def feedback_ids(build) -> list[int]:
    """The arbitration ids of the build's nodes' joint and wheel feedback frames (what `AgeTap` watches)."""
    return [base | (nid & fp.NODE_ID_MASK) for nid in build.node_ids
            for base in (fp.FEEDBACK_BASE, fp.WHEEL_FEEDBACK_BASE)]


class AgeTap:
    """A bus seen through a tap: frames whose id is in `ids` are timed when `recv` hands them over,
    age = time.time() - msg.timestamp [s] into `ages` (a Ring). Everything else is the wrapped bus's."""

    def __init__(self, bus, ids, ring_size: int = 65536):
        self._bus = bus
        self.wrapped = bus  # what a CAN trace names the frames by (amrd.io.can.trace.CanTrace.attach)
        self._ids = frozenset(int(i) for i in ids)
        self.ages = resident_ring(ring_size)  # resident now: its filling is not the daemon's growth
        self._take = reader(bus)  # the wrapped bus's fast path (its recv_nowait, or its recv(timeout=0.0))

    def recv(self, timeout=None):
        m = self._bus.recv(timeout)
        if m is not None and m.arbitration_id in self._ids and m.timestamp:
            self.ages.add(max(0.0, time.time() - m.timestamp))
        return m

    def recv_nowait(self):
        """The wrapped bus's next frame or None (amrd.io.can.fastrx), timed as recv() times it."""
        m = self._take()
        if m is not None and m.arbitration_id in self._ids and m.timestamp:
            self.ages.add(max(0.0, time.time() - m.timestamp))
        return m

    def __getattr__(self, name):
        return getattr(self._bus, name)


def multi(ends, build):
    """One side of a robot on several buses (the build's can.buses) as an amrd.io.can.multi.MultiBus:
    `ends` one open python-can bus per bus, in the order of can.buses, routed as firmware_protocol.routing
    routes the build's node groups. The daemon and the nodes' process build theirs alike."""

    buses = build.can.buses
    fd = bool(build.can.fd)
    router = Router(firmware_protocol.protocol(2 if fd else 1), [b["nodes"] for b in buses])
    return MultiBus([(b["channel"], e) for b, e in zip(buses, ends)], router, fd=fd)
