"""Opening the CAN bus and saying, in one line, why it cannot be opened.

Owns: CanSetupError (a configuration error: `amrd run` exits 2), open_bus (the build's `can` section
-> a python-can bus, an amrd.io.can.multi.MultiBus with `can.buses`; udp_multicast refused, it leaves the
machine) and the translation of the OS errors of SocketCAN into the command that fixes them.
"""
from __future__ import annotations

import errno

import can

import firmware_protocol
from firmware_protocol.routing import Router

from amrd.build.schema import ConfigError
from amrd.io.can.bus import one_line
from amrd.io.can.multi import MultiBus


class CanSetupError(ConfigError):
    """The CAN bus or the CAN trace cannot be used as configured; str() is one line naming the
    interface / file and what to change (amrd run exits 2 on it, like a configuration error)."""

    def __init__(self, what: str, msg: str):
        super().__init__([("", msg)], what)


def open_bus(section: dict, interface: str | None = None, channel: str | None = None) -> can.BusABC:
    """A python-can bus from the build's `can` section (overrides from the command line); with
    `can.buses` an amrd.io.can.multi.MultiBus over one bus per channel. Raises CanSetupError (one
    line, the fix named) when an interface cannot be opened."""
    buses = section.get("buses")
    if not buses:
        return _open_one(section, interface, channel or section["channel"])
    if channel:
        raise CanSetupError("--can-channel", f"this build has {len(buses)} CAN buses (can.buses): set their "
                                             f"channels there, not with --can-channel")
    opened = []
    try:
        for b in buses:
            opened.append((b["channel"], _open_one(section, interface, b["channel"])))
    except BaseException:
        for _, bus in opened:
            try:
                bus.shutdown()
            except Exception:
                pass
        raise
    router = Router(firmware_protocol.protocol(2 if section.get("fd") else 1), [b["nodes"] for b in buses])
    return MultiBus(opened, router, fd=bool(section.get("fd")))


def _open_one(section: dict, interface: str | None, chan: str) -> can.BusABC:
    """One python-can bus on `chan` with the section's interface and bit rates."""
    iface = interface or section["interface"]
    if iface == "udp_multicast":
        raise CanSetupError("can.interface", "udp_multicast is not allowed (it leaves the machine); use virtual or socketcan")
    kw = {}
    if iface not in ("socketcan", "virtual"):
        kw["bitrate"] = section["bitrate"]  # socketcan: the bitrate is set by networkd / ip link
    if section.get("fd"):
        kw["fd"] = True  # socketcan: CAN_RAW_FD_FRAMES; the data bit rate is the interface's (ip link ... dbitrate)
        if iface == "virtual":
            kw["protocol"] = can.CanProtocol.CAN_FD
        elif iface != "socketcan":
            kw["data_bitrate"] = section["data_bitrate"]
    try:
        return can.Bus(interface=iface, channel=chan, **kw)
    except OSError as e:
        raise CanSetupError(f"CAN {iface}:{chan}", _os_error_fix(e, iface, chan)) from None
    except (can.CanInterfaceNotImplementedError, ImportError) as e:
        raise CanSetupError(f"CAN {iface}:{chan}", f"python-can interface {iface!r} is not available here ({one_line(e)}): "
                            f"set can.interface / --can-interface to socketcan or virtual") from None
    except (can.CanError, ValueError, TypeError) as e:
        raise CanSetupError(f"CAN {iface}:{chan}", f"cannot open the bus ({type(e).__name__}: {one_line(e)}): check "
                            f"can.interface / can.channel (--can-interface, --can-channel)") from None


def _os_error_fix(e: OSError, iface: str, chan: str) -> str:
    """One line for an OSError from opening a bus: what is missing and the command that fixes it."""
    code = e.errno
    why = e.strerror or one_line(e)
    if code in (errno.EAFNOSUPPORT, errno.EPROTONOSUPPORT) and iface == "socketcan":
        return (f"this kernel has no SocketCAN ({why}): load the CAN modules (`sudo modprobe can-raw`; "
                f"`sudo modprobe vcan` for a virtual vcan bus) or run with --can-interface virtual")
    if code == errno.ENODEV:
        return (f"no CAN network interface {chan!r} ({why}): check --can-channel (`ip link show type can`), "
                f"add a vcan (`ip link add dev {chan} type vcan`) or use --can-interface virtual")
    if code == errno.ENETDOWN:
        return f"CAN interface {chan!r} is down ({why}): `sudo ip link set {chan} up` (type can bitrate N for a real bus)"
    if code in (errno.EPERM, errno.EACCES):
        return f"not permitted to open {chan!r} ({why}): run as a user allowed to use {iface}"
    return f"cannot open the bus ({why}): check can.interface / can.channel or run with --can-interface virtual"
