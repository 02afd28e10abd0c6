"""Composition of the daemon's default I/O from the build file: the CAN link and the zenoh link."""
from __future__ import annotations
from amrd.io.can.link import CanLink
from amrd.io.zenoh.config import from_build_section
from amrd.io.zenoh.link import ZenohLink
from amrd.runtime.daemon import Daemon


def can_link(build, can_bus=None, trace=None, interface=None, channel=None):

    return CanLink(build, bus=can_bus, trace=trace, interface=interface, channel=channel)


def zenoh_link(build, zenoh_config=None, **overrides):

    conf = zenoh_config if zenoh_config is not None else from_build_section(build.section("zenoh"), **overrides)
    return ZenohLink(conf, build.zenoh.robot, fifo_priority=build.realtime.zenoh_fifo_priority)


def make_daemon(build, clock=None, can_bus=None, zenoh_config=None, notify=None, *, bus_port=None, net_port=None,
                can_trace=None, wall_clock=None):
    """The composition root: a Daemon with its default links built from the build file (or the given bus /
    zenoh config / ports). The runtime itself never imports the io layer."""

    if bus_port is None:
        bus_port = can_link(build, can_bus, trace=can_trace)
    if net_port is None:
        net_port = zenoh_link(build, zenoh_config)
    return Daemon(build, clock=clock, notify=notify, bus_port=bus_port, net_port=net_port, wall_clock=wall_clock)
