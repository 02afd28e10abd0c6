"""The HIL's side of the cross-process CAN bus (`amrd.testing.socketbus`: `SocketBus`, one python-can bus on
each end of an unnamed AF_UNIX socket pair): how it routes a robot on several buses over it.

`multi` is one side of a robot on several buses as one MultiBus. The daemon's side is the bus itself, not a
tap on it: the feedback age the HIL reports is the daemon's CAN link's own (amrd.io.can.rx, the daemon's timing
`feedback_age_us`), measured once per read, not per frame in the daemon's drain.
"""
from __future__ import annotations

from amrd.io.can.multi import MultiBus
from firmware_protocol.routing import Router
import firmware_protocol


def multi(ends, build):
    """One side of a robot on several buses (the build's can.buses) as an amrd.io.can.multi.MultiBus:
    `ends` one open python-can bus per bus, in the order of can.buses, routed as firmware_protocol.routing
    routes the build's node groups. The daemon and the nodes' process build theirs alike."""

    buses = build.can.buses
    fd = bool(build.can.fd)
    router = Router(firmware_protocol.protocol(2 if fd else 1), [b["nodes"] for b in buses])
    return MultiBus([(b["channel"], e) for b, e in zip(buses, ends)], router, fd=fd)
