"""Composition of the daemon's default I/O from the build file: the CAN link and the zenoh link."""
from __future__ import annotations


def can_link(build, can_bus=None, trace=None, interface=None, channel=None):
    from .can_link import CanLink

    return CanLink(build, bus=can_bus, trace=trace, interface=interface, channel=channel)


def zenoh_link(build, zenoh_config=None, **overrides):
    from .zenoh_config import from_build_section
    from .zenoh_link import ZenohLink

    conf = zenoh_config if zenoh_config is not None else from_build_section(build.section("zenoh"), **overrides)
    return ZenohLink(conf, build.zenoh.robot)
