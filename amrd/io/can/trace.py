"""The optional CAN trace: every sent and received frame in a python-can log file.

Owns: opening the trace (`can.trace` / --can-trace; python-can's `can.Logger` picks the format from the
suffix, amrd.build.config.TRACE_SUFFIXES; a trace that cannot be created is a CanSetupError), the channel it
names (the bus's own, else the configured one), the direction of each frame (T / R) and closing it.
A failing writer never reaches the control loop.
"""
from __future__ import annotations

import copy
import time
from pathlib import Path

import can
from can.interfaces.virtual import VirtualBus

from amrd.build.config import TRACE_SUFFIXES
from amrd.io.can.bus import one_line
from amrd.io.can.setup import CanSetupError


class CanTrace:
    """The trace writer of one link. `logger` is None when no trace is written (the receive hot
    path checks it: a traced frame takes the general path)."""

    def __init__(self, path: str | None, channel: str):
        self.path = path
        self.channel = str(channel)
        self.channels_of = None
        self.rename = False
        self.logger = None

    def open(self) -> None:
        """Open the file when one was asked for; CanSetupError when it cannot be written."""
        if self.path:
            self.logger = open_trace(self.path)

    def attach(self, bus, configured) -> None:
        """Name the channel of the bus now open; a bus over several channels (amrd.io.can.multi) says
        which ones a frame goes on (`channels_of`): a sent frame is logged once per channel."""
        self.channels_of = getattr(bus, "channels_of", None)
        self.channel = channel_name(bus, configured)
        # python-can's virtual bus stamps received frames with its in-process channel id: the trace names them
        # by the link's channel instead
        self.rename = isinstance(bus, VirtualBus)

    def received(self, m) -> None:
        """Log a received frame (backends that do not name the channel, virtual: the trace names the bus)."""
        if m.channel is None or self.rename:
            m.channel = self.channel
        try:
            self.logger.on_message_received(m)
        except Exception:
            pass

    def sent(self, m) -> None:
        """Log a transmitted frame: ` T` / `Tx` in the trace, not ` R`, stamped now; once per channel
        it went on."""
        m.timestamp = time.time()
        m.is_rx = False
        route = self.channels_of
        chans = route(m.arbitration_id) if route is not None else (self.channel,)
        try:
            for k, ch in enumerate(chans):
                one = m if k == 0 else copy.copy(m)  # a writer that keeps the message keeps its own channel
                one.channel = ch
                self.logger.on_message_received(one)
        except Exception:
            pass

    def close(self) -> None:
        if self.logger is not None:
            try:
                self.logger.stop()
            except Exception:
                pass
            self.logger = None


def channel_name(bus, configured) -> str:
    """The channel a trace names for this bus: the backend's own name (socketcan `channel`), else the configured
    one (python-can's writers would write `vcan0` for every bus). A virtual bus's channel lives in one process
    only (the HIL opens one under a fresh name per run): the configured name, stable from run to run."""
    if isinstance(bus, VirtualBus):
        return str(configured)
    for attr in ("channel_id", "channel"):
        v = getattr(bus, attr, None)
        if isinstance(v, (str, int)) and not isinstance(v, bool) and str(v):
            return str(v)
    return str(configured)


def open_trace(path: str):
    """can.Logger for `path`, or CanSetupError naming the file, the reason and the formats."""
    formats = ", ".join(TRACE_SUFFIXES)
    suffix = Path(path).suffix.lower()
    if suffix not in TRACE_SUFFIXES:
        raise CanSetupError(f"CAN trace {path!r}", f"unknown trace format {suffix or '(no extension)'!r}: set "
                            f"--can-trace / can.trace to a file name ending in one of {formats}")
    try:
        return can.Logger(path)
    except OSError as e:
        why = e.strerror or one_line(e)
        raise CanSetupError(f"CAN trace {path!r}", f"cannot create the file ({why}): set --can-trace / can.trace to "
                            f"a writable path ending in one of {formats}") from None
    except Exception as e:
        raise CanSetupError(f"CAN trace {path!r}", f"cannot open the trace ({type(e).__name__}: {one_line(e)}): set "
                            f"--can-trace / can.trace to a writable path ending in one of {formats}") from None
